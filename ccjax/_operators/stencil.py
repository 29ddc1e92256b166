"""Subdivision as sparse linear operators in JAX: `refined = op(control_points)`.

`StencilOperator` holds a stencil table (and its transpose) as width-bucketed device arrays; it is an
equinox Module, so the tables are pytree leaves (never closed-over constants) and the sizes are static.
`subdivision_operator(mesh, levels=k)` builds the composite level-`k` table on the host with scipy (as
OpenSubdiv's factorized `StencilTable`) and keeps the per-level operators and the level-`k` mesh beside it.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float

from .._errors import InputError, list_some
from .kernels import stencil_apply
from .tables import ChainLayout, TableLayout, bucket_rows, chain_to_scipy

__all__ = ["StencilOperator", "default_dtype", "weight_dtype"]


def default_dtype() -> np.dtype:
    """JAX's default float dtype (float32, or float64 under `jax_enable_x64`)."""
    return np.dtype(jax.dtypes.canonicalize_dtype(np.float64))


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
        dtype = weight_dtype(dtype)
        forward, transpose = [_as_csr(m) for m in forward], [_as_csr(m) for m in transpose]
        tables = [bucket_rows(m, min_bucket_rows=min_bucket_rows, dtype=dtype) for m in forward]
        t_tables = [bucket_rows(m, min_bucket_rows=min_bucket_rows, dtype=dtype) for m in transpose]
        return cls.from_tables(tables, t_tables, sum(m.nnz for m in forward), sum(m.nnz for m in transpose))

    @classmethod
    def from_tables(cls, tables: list, t_tables: list, nnz: int, t_nnz: int) -> "StencilOperator":
        """An operator from host tables `[(TableLayout, arrays), ...]` (see `tables`), applied in order, and
        the tables of its transpose; `nnz`, `t_nnz` count their stencil entries."""
        layouts, arrays = _chain(tables)
        t_layouts, t_arrays = _chain(t_tables)
        return cls(arrays, t_arrays, layouts, t_layouts, int(nnz), int(t_nnz))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.layout.n_out, self.t_layout.n_out)

    @property
    def T(self) -> "StencilOperator":
        """The transposed operator (the tables swap roles; nothing is recomputed)."""
        return StencilOperator(self.t_arrays, self.arrays, self.t_layout, self.layout, self.t_nnz, self.nnz)

    @property
    def dtype(self):
        """The dtype of the stored weights."""
        return next(a.dtype for a in reversed(self.arrays) if jnp.issubdtype(a.dtype, jnp.floating))

    def __call__(self, x: Float[Array, "*batch n_in d"]) -> Float[Array, "*batch n_out d"]:
        """Applies the operator along the vertex axis: `(n_in,)`, `(n_in, d)` or `(*batch, n_in, d)`.

        Raises `InputError` for input that is not floating point or of the wrong shape and, when `x` is
        concrete (not traced), for NaN or Inf in it or values that overflow the dtype JAX converts them to
        (float32 without `jax_enable_x64`); inside `jit` values are not checked.
        """
        x = _as_input(x)
        axis = 0 if x.ndim == 1 else x.ndim - 2
        if x.ndim == 0 or x.shape[axis] != self.shape[1]:
            raise InputError(
                f"operator of shape {self.shape} expects {self.shape[1]} vertices along axis -2 "
                f"(or a 1-D array of that length), got an array of shape {x.shape}"
            )
        if isinstance(x, jax.core.Tracer):
            return _apply(x, self.arrays, self.t_arrays, self.layout, self.t_layout, axis)
        out, finite = _checked_apply(x, self.arrays, self.t_arrays, self.layout, self.t_layout, axis)
        if isinstance(finite, jax.core.Tracer):  # a concrete array closed over inside a `jit` trace: no value yet
            return out
        if not bool(finite):
            _raise_not_finite(np.asarray(x), axis, "")
        return out

    def to_scipy(self) -> sp.csr_array:
        """The matrix as a scipy CSR array (float64), rebuilt from the device tables."""
        return chain_to_scipy([np.asarray(a) for a in self.arrays], self.layout)

    def as_dense(self) -> np.ndarray:
        """The matrix as a dense numpy array (for tests and small meshes only)."""
        return self.to_scipy().toarray()


def _apply(x, arrays, t_arrays, layout: ChainLayout, t_layout: ChainLayout, axis: int):
    arrays, t_arrays = jax.lax.stop_gradient((arrays, t_arrays))
    out = stencil_apply(jnp.moveaxis(x, axis, 0), arrays, layout, t_arrays, t_layout)
    return jnp.moveaxis(out, 0, axis)


@functools.partial(jax.jit, static_argnums=(3, 4, 5))
def _checked_apply(x, arrays, t_arrays, layout: ChainLayout, t_layout: ChainLayout, axis: int):
    """An eager call as one compiled computation (cached per layout, shape and dtype): the result, and whether
    `x` is finite (one program, not one per step: a fresh process's first call pays a single compile)."""
    return _apply(x, arrays, t_arrays, layout, t_layout, axis), jnp.isfinite(x).all()


def weight_dtype(dtype) -> np.dtype:
    """`dtype` (default: `default_dtype()`) as a floating numpy dtype; `InputError` for anything else."""
    try:
        dtype = np.dtype(dtype or default_dtype())
    except TypeError as error:
        raise InputError(f"dtype must be a floating dtype, got {dtype!r} ({error})") from None
    if not np.issubdtype(dtype, np.floating):
        raise InputError(f"dtype must be a floating dtype (float32, float64), got {dtype}")
    return dtype


def _as_input(x) -> jax.Array:
    """`x` as a floating JAX array; host (numpy) input is checked for values its JAX dtype cannot hold."""
    if isinstance(x, jax.Array):
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise InputError(f"operator input must be floating point, got dtype {x.dtype}")
        return x
    try:
        host = np.asarray(x)
    except (ValueError, TypeError) as error:
        raise InputError(f"operator input must be a floating-point array: {error}") from None
    if not np.issubdtype(host.dtype, np.floating):
        raise InputError(f"operator input must be floating point, got dtype {host.dtype}")
    target = np.dtype(jax.dtypes.canonicalize_dtype(host.dtype))  # float64 is float32 without jax_enable_x64
    axis = 0 if host.ndim <= 1 else host.ndim - 2
    if not np.isfinite(host).all():
        _raise_not_finite(host, axis, "")
    if host.size and target.itemsize < host.dtype.itemsize and np.abs(host).max() > np.finfo(target).max:
        _raise_not_finite(np.where(np.abs(host) > np.finfo(target).max, np.inf, 0.0), axis,
                          f" once converted to {target} (values above {np.finfo(target).max:.3g}; enable "
                          "jax_enable_x64 or rescale the points)")
    return jax.device_put(np.ascontiguousarray(host, dtype=target))  # converted here: jnp.asarray would compile


def _raise_not_finite(x: np.ndarray, axis: int, why: str):
    if x.ndim == 0:
        raise InputError(f"operator input is NaN or Inf{why}")
    other = tuple(a for a in range(x.ndim) if a != axis)
    bad = np.flatnonzero(~np.isfinite(x).all(axis=other) if other else ~np.isfinite(x))
    raise InputError(f"operator input has NaN or Inf{why} at {bad.size} vertex/vertices: " + list_some(bad))


def _as_csr(matrix) -> sp.csr_array:
    """A canonical float64 CSR array (duplicates summed), without copying one that already is."""
    if not (isinstance(matrix, sp.csr_array) and matrix.dtype == np.float64):
        matrix = sp.csr_array(matrix, dtype=np.float64)
    if not matrix.has_canonical_format:
        matrix.sum_duplicates()
    return matrix


def _chain(tables: list[tuple[TableLayout, list]]) -> tuple[ChainLayout, tuple]:
    layouts, arrays = [], []
    for layout, table in tables:
        layouts.append(layout)
        arrays += [jax.device_put(a) for a in table]  # no copy of aligned tables; jnp.asarray would compile
    return ChainLayout(tuple(layouts)), tuple(arrays)
