"""`subdivision_operator(mesh, levels)`: `levels` Catmull-Clark refinements as one JAX operator.

The operator applies the levels one after the other, each as two gather stages (face points, then vertex and
edge points reading the face points; see `levels`), and reverse mode applies the per-level transposed tables
in the opposite order. On the torus benchmark this streams 17M table entries (mostly indices only) where the
composite level-3 table holds 33.6M weights, and the tables are built straight from the meshes, without
sparse products or transposes. The operator holds only its tables (pytree leaves) and small static sizes, so
operators of equal topology share compiled code.
"""

import equinox as eqx
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float

from .._errors import InputError
from .._refinement.hierarchy import Hierarchy, check_levels
from .._refinement.refine import child_mesh
from .._topology.mesh import Mesh
from .levels import level_tables
from .stencil import StencilOperator, default_dtype

__all__ = ["SubdivisionOperator", "subdivision_operator"]


class SubdivisionOperator(eqx.Module):
    """`levels` levels of Catmull-Clark refinement as one linear operator from the control points to level `k`.

    Call it on `(n_vertices, d)` control points (or `(*batch, n_vertices, d)`, or `(n_vertices,)`): it returns
    the level-`k` points. It works under `jit`, `grad`, `vjp`, `jvp`, `vmap`, `jacfwd`/`jacrev`, in float32 and
    float64. The level-`k` topology is `ccjax.hierarchy(mesh, levels).mesh` (host side; pass that hierarchy to
    `subdivision_operator` to refine only once).

    **Attributes:** `composite` (the `StencilOperator` applying all levels), `levels` (int). `op.T`, `op.shape`,
    `op.nnz`, `op.to_scipy()`, `op.as_dense()` refer to the composite matrix from level 0 to level `k`.
    """

    composite: StencilOperator
    levels: int = eqx.field(static=True)

    def __call__(self, x: Float[Array, "*batch n_vertices d"]) -> Float[Array, "*batch n_fine d"]:
        return self.composite(x)

    @property
    def T(self) -> StencilOperator:
        """The transposed operator `(n_vertices, n_fine)` (tables swap roles; nothing is recomputed)."""
        return self.composite.T

    @property
    def shape(self) -> tuple[int, int]:
        """`(n_fine, n_vertices)`."""
        return self.composite.shape

    @property
    def nnz(self) -> int:
        """Number of nonzeros of the composite matrix (host side: multiplies the levels out on each call; the
        device tables hold `op.composite.nnz` entries)."""
        return self.to_scipy().nnz

    @property
    def dtype(self):
        return self.composite.dtype

    def to_scipy(self) -> sp.csr_array:
        """The composite matrix as a scipy CSR array (float64), rebuilt from the device tables."""
        return self.composite.to_scipy()

    def as_dense(self) -> np.ndarray:
        """The composite matrix as a dense numpy array (tests and small meshes only)."""
        return self.composite.as_dense()


def subdivision_operator(mesh: Mesh | Hierarchy, levels: int | None = None, *, dtype=None) -> SubdivisionOperator:
    """Builds the operator of `levels` uniform Catmull-Clark refinements of `mesh`.

    **Arguments:**

    - `mesh`: the control cage's `Mesh`, or a `Hierarchy` from `ccjax.hierarchy(mesh, levels)` (then `levels`
      may be omitted; the hierarchy's meshes give the refined topology without refining twice).
    - `levels`: number of refinement levels `k >= 0`.
    - `dtype`: weight dtype on device; defaults to JAX's default float (float64 under `jax_enable_x64`).

    **Returns:** a `SubdivisionOperator` mapping `(n_vertices, d)` control points to the level-`k` points.

    !!! Example
        ```python
        mesh, points = ccjax.load_obj("cage.obj")
        h = ccjax.hierarchy(mesh, levels=2)   # host: the meshes and matrices of levels 0..2
        op = ccjax.subdivision_operator(h)    # device: one jit-friendly operator
        ccjax.save_obj("refined.obj", h.mesh, op(points))
        ```
    """
    if isinstance(mesh, Hierarchy):
        if levels is not None and levels != mesh.levels:
            raise InputError(f"levels={levels!r} disagrees with the hierarchy's {mesh.levels} levels")
        meshes, levels = [(m, None) for m in mesh.meshes[:-1]], mesh.levels
    elif isinstance(mesh, Mesh):
        if levels is None:
            raise TypeError("subdivision_operator(mesh, levels): levels is required with a Mesh")
        levels = check_levels(mesh, levels)
        meshes = _refined(mesh, levels - 1)
    else:
        raise TypeError(f"subdivision_operator takes a ccjax.Mesh or ccjax.Hierarchy, got {type(mesh).__name__}")
    dtype = np.dtype(dtype or default_dtype())
    if levels == 0:
        identity = sp.identity(mesh.n_vertices if isinstance(mesh, Mesh) else mesh.mesh.n_vertices, format="csr")
        return SubdivisionOperator(StencilOperator.from_scipy(identity, dtype=dtype), 0)
    tables, t_tables, nnz, t_nnz = [], [], 0, 0
    for level_mesh, sharp in meshes:  # (for a Mesh, a generator: each level is dropped once its child is built)
        forward, transpose, n, t_n = level_tables(level_mesh, dtype=dtype, sharp=sharp)
        del level_mesh
        tables.append(forward)
        t_tables.append(transpose)
        nnz, t_nnz = nnz + n, t_nnz + t_n
    operator = StencilOperator.from_tables(tables, t_tables[::-1], nnz, t_nnz)
    return SubdivisionOperator(operator, int(levels))


def _refined(mesh: Mesh, levels: int):
    """Yields `(mesh, sharp)` for `mesh` and its first `levels` refinements (none kept once its child is built),
    `sharp=False` for the refinements of a mesh without sharpness (they have none either)."""
    sharp = None
    for level in range(levels + 1):
        yield mesh, sharp
        if level < levels:
            if sharp is None:
                sharp = None if (mesh.edge_sharpness.any() or mesh.vertex_sharpness.any()) else False
            mesh = child_mesh(mesh)
