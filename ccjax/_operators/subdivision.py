"""`subdivision_operator(mesh, levels=k)`: `k` levels of Catmull-Clark refinement as one JAX operator.

The composite level-`k` table is built on the host with scipy (as OpenSubdiv's factorized `StencilTable`);
reverse mode chains the per-level transposes (fewer weights in all than the composite's transpose).
"""

import equinox as eqx
import jax
import numpy as np
import scipy.sparse as sp

from .._refinement.hierarchy import compose, hierarchy
from .._topology.mesh import Mesh
from .stencil import StencilOperator

__all__ = ["SubdivisionOperator", "subdivision_operator"]


class _Hierarchy:
    """Host-side record of a refinement: the meshes of every level and the per-level scipy matrices.

    Hashed by identity (it is static metadata of a `SubdivisionOperator`); per-level device operators are
    built on first use of `SubdivisionOperator.levels` and kept here.
    """

    def __init__(self, meshes: list[Mesh], matrices: list[sp.csr_array], dtype):
        self.meshes = meshes
        self.matrices = matrices
        self.dtype = dtype
        self.level_operators: tuple[StencilOperator, ...] | None = None


class SubdivisionOperator(eqx.Module):
    """`k` levels of Catmull-Clark refinement as one operator from the control points to level `k`.

    **Attributes:** `mesh` (the level-`k` `Mesh`), `base_mesh`, `meshes` (levels `0..k`), `levels` (the
    per-level `StencilOperator`s, level 1 first, built on first access), `composite` (the `StencilOperator`
    from the control points straight to level `k`). `op(x)`, `op.T`, `op.shape`, `op.nnz` and
    `op.to_scipy()` refer to the composite.
    """

    composite: StencilOperator
    hierarchy: _Hierarchy = eqx.field(static=True)

    @property
    def mesh(self) -> Mesh:
        return self.hierarchy.meshes[-1]

    @property
    def base_mesh(self) -> Mesh:
        return self.hierarchy.meshes[0]

    @property
    def meshes(self) -> tuple[Mesh, ...]:
        return tuple(self.hierarchy.meshes)

    @property
    def levels(self) -> tuple[StencilOperator, ...]:
        hierarchy = self.hierarchy
        if hierarchy.level_operators is None:
            hierarchy.level_operators = tuple(
                StencilOperator.from_scipy(m, dtype=hierarchy.dtype) for m in hierarchy.matrices
            )
        return hierarchy.level_operators

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.composite(x)

    @property
    def T(self) -> StencilOperator:
        return self.composite.T

    @property
    def shape(self) -> tuple[int, int]:
        return self.composite.shape

    @property
    def nnz(self) -> int:
        return self.composite.nnz

    def to_scipy(self) -> sp.csr_array:
        return self.composite.to_scipy()

    def as_dense(self) -> np.ndarray:
        return self.composite.as_dense()


def subdivision_operator(mesh: Mesh, levels: int = 1, *, dtype=None) -> SubdivisionOperator:
    """Builds the operator for `levels` uniform Catmull-Clark refinements of `mesh`.

    **Arguments:**

    - `mesh`: the control cage's `Mesh`.
    - `levels`: number of refinement levels `k >= 0`.
    - `dtype`: weight dtype on device; defaults to JAX's default float (float64 under `jax_enable_x64`).

    **Returns:** a `SubdivisionOperator` mapping `(n_vertices, d)` control points to the
    `(op.mesh.n_vertices, d)` level-`k` points.

    !!! Example
        ```python
        mesh, points = ccjax.load_obj("cage.obj")
        op = ccjax.subdivision_operator(mesh, levels=2)
        refined = op(points)            # (op.mesh.n_vertices, 3)
        ```
    """
    meshes, matrices = hierarchy(mesh, levels)
    composite = compose(matrices, mesh.n_vertices)
    # Forward: the composite table (one gather pass, as OpenSubdiv's factorized stencils). Reverse: the
    # per-level transposes, fewer weights in all than the composite's transpose and cheaper to build.
    transposes = [m.T for m in reversed(matrices)] if matrices else [composite.T]
    operator = StencilOperator.from_factors([composite], transposes, dtype=dtype)
    return SubdivisionOperator(operator, _Hierarchy(meshes, matrices, dtype))


