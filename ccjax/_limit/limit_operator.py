"""`limit_operator(mesh, levels=k)`: limit positions, tangents and normals at the level-`k` vertices as JAX
operators (the analogue of OpenSubdiv's `Far::LimitStencilTable`); the masks themselves are `masks`."""

import equinox as eqx
import jax
import jax.numpy as jnp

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
    n_base_vertices)`; `mesh` (the level-`k` `Mesh`), `base_mesh`, `levels`.

    Call `.positions(x)`, `.tangents(x) -> (du, dv)` and `.normals(x)` with base control points
    `x (n_base_vertices, d)` (normals need `d = 3`). Works under `jit`, `grad`, `vmap`.
    """

    position: StencilOperator
    tangent1: StencilOperator
    tangent2: StencilOperator
    mesh: Mesh = eqx.field(static=True)
    base_mesh: Mesh = eqx.field(static=True)
    levels: int = eqx.field(static=True)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.position(x)

    def positions(self, x: jax.Array) -> jax.Array:
        """`(n_vertices_k, d)` limit positions."""
        return self.position(x)

    def tangents(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """`(du, dv)`, each `(n_vertices_k, d)`: the two limit tangents (see the module docstring)."""
        return self.tangent1(x), self.tangent2(x)

    def normals(self, x: jax.Array) -> jax.Array:
        """`(n_vertices_k, 3)` unit normals `du x dv / |du x dv|` (zero at isolated vertices)."""
        du, dv = self.tangents(x)
        return safe_normalize(jnp.cross(du, dv))


def limit_operator(mesh: Mesh, levels: int = 0, *, dtype=None) -> LimitOperator:
    """Limit stencils at every vertex of the level-`levels` refinement of `mesh`.

    **Arguments:** `mesh`: the control cage; `levels`: refinement level `k >= 0` whose vertices are
    pushed to the limit; `dtype`: device weight dtype (JAX's default float by default).

    **Returns:** a `LimitOperator`; `limit_operator(mesh, levels=k).positions(x)` is `(n_vertices_k, d)`.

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
    return LimitOperator(*ops, meshes[-1], mesh, int(levels))
