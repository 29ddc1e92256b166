"""`limit_operator(mesh, levels)`: limit positions, tangents and normals at the level-`k` vertices as JAX
operators (the analogue of OpenSubdiv's `Far::LimitStencilTable`); the masks themselves are `masks`."""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._operators.stencil import StencilOperator
from .._operators.vectors import safe_normalize
from .._refinement.hierarchy import compose, hierarchy
from .._topology.mesh import Mesh
from .masks import limit_masks

__all__ = ["LimitOperator", "limit_operator"]


class LimitOperator(eqx.Module):
    """Limit positions, tangents and normals at the vertices of the level-`k` mesh (OpenSubdiv's
    `LimitStencilTable`), from the control points of the base mesh.

    **Attributes:** `position`, `tangent1`, `tangent2`: `StencilOperator`s of shape `(n_vertices_k,
    n_base_vertices)` (the tangents as `ccjax._limit.masks` defines them); `levels`: `k`.

    Call `.positions(x)`, `.tangents(x) -> (du, dv)` and `.normals(x)` with base control points
    `x (n_base_vertices, d)` (normals need `d = 3`). Works under `jit`, `grad`, `vmap`; operators of equal
    topology share compiled code (the tables are pytree leaves, `levels` the only static field).
    """

    position: StencilOperator
    tangent1: StencilOperator
    tangent2: StencilOperator
    levels: int = eqx.field(static=True)

    @property
    def shape(self) -> tuple[int, int]:
        """`(n_vertices_k, n_base_vertices)`."""
        return self.position.shape

    def __call__(self, x: Float[ArrayLike, "n_base_vertices d"]) -> Float[Array, "n_vertices_k d"]:
        """The limit positions, as `positions(x)`."""
        return self.position(x)

    def positions(self, x: Float[ArrayLike, "n_base_vertices d"]) -> Float[Array, "n_vertices_k d"]:
        """Limit positions of the level-`k` vertices.

        **Arguments:** `x`, `(n_base_vertices, d)` control points.

        **Returns:** `(n_vertices_k, d)`.
        """
        return self.position(x)

    def tangents(
        self, x: Float[ArrayLike, "n_base_vertices d"]
    ) -> tuple[Float[Array, "n_vertices_k d"], Float[Array, "n_vertices_k d"]]:
        """The two limit tangents of the level-`k` vertices (see `ccjax._limit.masks` for their scale).

        **Arguments:** `x`, `(n_base_vertices, d)` control points.

        **Returns:** `(du, dv)`, each `(n_vertices_k, d)`.
        """
        return self.tangent1(x), self.tangent2(x)

    def normals(self, x: Float[ArrayLike, "n_base_vertices 3"]) -> Float[Array, "n_vertices_k 3"]:
        """Unit normals `du x dv / |du x dv|` of the level-`k` vertices.

        **Arguments:** `x`, `(n_base_vertices, 3)` control points.

        **Returns:** `(n_vertices_k, 3)` (zero at isolated vertices).
        """
        du, dv = self.tangents(x)
        return safe_normalize(jnp.cross(du, dv))


def limit_operator(mesh: Mesh, levels: int, *, dtype=None) -> LimitOperator:
    """Limit stencils at every vertex of the level-`levels` refinement of `mesh`.

    **Arguments:**

    - `mesh`: the control cage.
    - `levels`: refinement level `k >= 0` whose vertices are pushed to the limit (`0`: the cage's own vertices).
    - `dtype`: device weight dtype (JAX's default float by default).

    **Returns:** a `LimitOperator`; `limit_operator(mesh, k).positions(x)` is `(n_vertices_k, d)`, in the vertex
    order of `ccjax.hierarchy(mesh, k).mesh`.

    !!! Example
        ```python
        lim = ccjax.limit_operator(mesh, levels=2)
        p = lim.positions(points)           # on the limit surface
        n = lim.normals(points)             # unit normals
        ```
    """
    meshes, matrices = hierarchy(mesh, levels)
    composite = compose(matrices, mesh.n_vertices)
    masks = limit_masks(meshes[-1])
    ops = [StencilOperator.from_scipy(m @ composite, dtype=dtype) for m in masks]
    return LimitOperator(*ops, int(levels))
