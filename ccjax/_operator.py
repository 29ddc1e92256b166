"""Subdivision as sparse linear operators in JAX: `refined = op(control_points)`.

`StencilOperator` holds a stencil table (and its transpose) as width-bucketed device arrays; it is an
equinox Module, so the tables are pytree leaves (never closed-over constants) and the sizes are static.
`subdivision_operator(mesh, levels=k)` builds the composite level-`k` table on the host with scipy (as
OpenSubdiv's factorized `StencilTable`) and keeps the per-level operators and the level-`k` mesh beside it.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from ._errors import InputError, list_some
from ._kernels import ChainLayout, _split, bucket_rows, stencil_apply
from ._mesh import Mesh
from ._refine import refine

__all__ = ["StencilOperator", "SubdivisionOperator", "subdivision_operator", "subdivide", "check_positions"]


def _default_dtype():
    return jnp.zeros((), dtype=float).dtype


class StencilOperator(eqx.Module):
    """A sparse linear map `(..., n_in, d) -> (..., n_out, d)` applied with row gathers.

    Build it with `StencilOperator.from_scipy(matrix)`. Calling it works under `jit`, `grad`, `vjp`, `jvp`,
    `vmap`, `jacfwd`/`jacrev`, in float32 and float64. Reverse mode applies the transposed table (a gather,
    not a scatter). The stencil weights are constants of the topology: gradients never flow into them.
    """

    arrays: tuple[jax.Array, ...]
    t_arrays: tuple[jax.Array, ...]
    layout: ChainLayout = eqx.field(static=True)
    t_layout: ChainLayout = eqx.field(static=True)
    nnz: int = eqx.field(static=True)
    t_nnz: int = eqx.field(static=True)

    @classmethod
    def from_scipy(cls, matrix, *, dtype=None, min_bucket_rows: int = 2048) -> "StencilOperator":
        """Builds the operator of a scipy sparse `(n_out, n_in)` matrix (duplicates summed)."""
        matrix = _as_csr(matrix)
        return cls.from_factors([matrix], [matrix.T], dtype=dtype, min_bucket_rows=min_bucket_rows)

    @classmethod
    def from_factors(
        cls, forward: list, transpose: list, *, dtype=None, min_bucket_rows: int = 2048
    ) -> "StencilOperator":
        """An operator applying `forward[-1] @ ... @ forward[0]`, whose reverse mode applies the matrices
        `transpose` in order (their product must be the transpose; e.g. per-level transposes of a composite).
        """
        dtype = np.dtype(dtype or _default_dtype())
        forward, transpose = [_as_csr(m) for m in forward], [_as_csr(m) for m in transpose]
        layouts, arrays = _bucket_chain(forward, dtype, min_bucket_rows)
        t_layouts, t_arrays = _bucket_chain(transpose, dtype, min_bucket_rows)
        nnz, t_nnz = sum(m.nnz for m in forward), sum(m.nnz for m in transpose)
        return cls(arrays, t_arrays, layouts, t_layouts, nnz, t_nnz)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.layout.n_out, self.t_layout.n_out)

    @property
    def T(self) -> "StencilOperator":
        """The transposed operator (the tables swap roles; nothing is recomputed)."""
        return StencilOperator(self.t_arrays, self.arrays, self.t_layout, self.layout, self.t_nnz, self.nnz)

    @property
    def dtype(self):
        return self.arrays[-1].dtype

    def __call__(self, x: jax.Array) -> jax.Array:
        """Applies the operator along the vertex axis: `(n_in,)`, `(n_in, d)` or `(*batch, n_in, d)`."""
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise InputError(f"operator input must be floating point, got dtype {x.dtype}")
        axis = 0 if x.ndim == 1 else x.ndim - 2
        if x.ndim == 0 or x.shape[axis] != self.shape[1]:
            raise InputError(
                f"operator of shape {self.shape} expects {self.shape[1]} vertices along axis -2 "
                f"(or a 1-D array of that length), got an array of shape {x.shape}"
            )
        arrays = jax.lax.stop_gradient(self.arrays)
        t_arrays = jax.lax.stop_gradient(self.t_arrays)
        moved = jnp.moveaxis(x, axis, 0)
        out = stencil_apply(moved, arrays, self.layout, t_arrays, self.t_layout)
        return jnp.moveaxis(out, 0, axis)

    def to_scipy(self) -> sp.csr_array:
        """The matrix as a scipy CSR array (float64), rebuilt from the device tables."""
        groups = self.layout.split([np.asarray(a) for a in self.arrays])
        product = None
        for group, table in zip(groups, self.layout.tables):
            factor = _table_to_scipy(group, table, product.shape[0] if product is not None else self.shape[1])
            product = factor if product is None else factor @ product
        return sp.csr_array(product)

    def as_dense(self) -> np.ndarray:
        """The matrix as a dense numpy array (for tests and small meshes only)."""
        return self.to_scipy().toarray()


def _as_csr(matrix) -> sp.csr_array:
    """A canonical float64 CSR array (duplicates summed), without copying one that already is."""
    if not (isinstance(matrix, sp.csr_array) and matrix.dtype == np.float64):
        matrix = sp.csr_array(matrix, dtype=np.float64)
    if not matrix.has_canonical_format:
        matrix.sum_duplicates()
    return matrix


def _bucket_chain(matrices: list[sp.csr_array], dtype, min_bucket_rows: int) -> tuple[ChainLayout, tuple]:
    layouts, arrays = [], []
    for matrix in matrices:
        layout, table = bucket_rows(matrix, min_bucket_rows=min_bucket_rows, dtype=dtype)
        layouts.append(layout)
        arrays += [jnp.asarray(a) for a in table]
    return ChainLayout(tuple(layouts)), tuple(arrays)


def _table_to_scipy(arrays, table, n_in: int) -> sp.csr_array:
    perm, cols, weights = _split(list(arrays), table)
    rows = np.arange(table.n_out)
    order = np.argsort(perm, kind="stable") if perm is not None else rows
    row_parts = np.split(order, np.cumsum([c.shape[1] for c in cols])[:-1])
    r = np.concatenate([np.broadcast_to(part, c.shape).ravel() for part, c in zip(row_parts, cols)])
    c = np.concatenate([c.ravel() for c in cols])
    w = np.concatenate([w.ravel() for w in weights]).astype(np.float64)
    keep = w != 0
    return sp.csr_array((w[keep], (r[keep], c[keep])), shape=(table.n_out, n_in))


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


def refinement_matrices(mesh: Mesh, levels: int) -> tuple[list[Mesh], list[sp.csr_array]]:
    """The meshes of levels `0..levels` and the per-level scipy stencil matrices (host only)."""
    if int(levels) != levels or levels < 0:
        raise ValueError(f"levels must be a non-negative integer, got {levels!r}")
    meshes, matrices = [mesh], []
    for _ in range(int(levels)):
        child, matrix = refine(meshes[-1])
        meshes.append(child)
        matrices.append(matrix)
    return meshes, matrices


def compose(matrices: list[sp.csr_array], n_in: int) -> sp.csr_array:
    """The product `matrices[-1] @ ... @ matrices[0]` (identity for an empty list)."""
    composite = sp.identity(n_in, format="csr")
    for matrix in matrices:
        composite = matrix @ composite
    return sp.csr_array(composite)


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
    meshes, matrices = refinement_matrices(mesh, levels)
    composite = compose(matrices, mesh.n_vertices)
    # Forward: the composite table (one gather pass, as OpenSubdiv's factorized stencils). Reverse: the
    # per-level transposes, fewer weights in all than the composite's transpose and cheaper to build.
    transposes = [m.T for m in reversed(matrices)] if matrices else [composite.T]
    operator = StencilOperator.from_factors([composite], transposes, dtype=dtype)
    return SubdivisionOperator(operator, _Hierarchy(meshes, matrices, dtype))


def check_positions(mesh: Mesh, positions) -> np.ndarray:
    """Validates control points for `mesh`: shape `(n_vertices, d)` and all finite.

    **Returns:** the positions as a float64 numpy array. Raises `InputError` naming the bad vertices.
    """
    points = np.asarray(positions, dtype=np.float64)
    if points.ndim != 2 or points.shape[0] != mesh.n_vertices:
        raise InputError(f"positions must have shape (n_vertices, d) = ({mesh.n_vertices}, d), got {points.shape}")
    bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if bad.size:
        raise InputError(f"positions contain NaN or Inf at {bad.size} vertex/vertices: " + list_some(bad))
    return points


def subdivide(mesh: Mesh, positions, levels: int = 1) -> tuple[Mesh, np.ndarray]:
    """Refines `levels` times on the host (numpy/scipy): returns the level-`k` mesh and its points."""
    points = check_positions(mesh, positions)
    meshes, matrices = refinement_matrices(mesh, levels)
    for matrix in matrices:
        points = matrix @ points
    return meshes[-1], points
