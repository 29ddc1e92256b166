"""Sparse stencil application kernels: width-bucketed row gathers, as one JAX primitive.

A stencil table is stored per *bucket* of rows of equal width `K`: `cols (K, rows)` int32 and
`weights (K, rows)` float, so that `out[rows] = sum_k weights[k, :, None] * x[cols[k]]` is `K` contiguous
row gathers (measured 2-4x faster than scipy CSR and than gathering a `(rows, K, d)` block).
Bucket outputs are concatenated and, when the rows were reordered, put back in order with one gather by
`perm (n_out,)`.

The primitive `stencil_apply_p` carries the forward and the transposed table. Its JVP applies the same
table to the tangent; its transpose applies the transposed table (a gather, never a scatter); its batching
rule folds the batch axis into the trailing feature axes. So it works under jit, jvp, vjp/grad, vmap,
jacfwd, jacrev and inside optimistix solves.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

__all__ = ["TableLayout", "ChainLayout", "bucket_rows", "stencil_apply", "stencil_apply_p"]


@dataclasses.dataclass(frozen=True)
class TableLayout:
    """Static description of one bucketed table: `n_out` rows, bucket `widths`, whether a `perm` is used."""

    n_out: int
    widths: tuple[int, ...]
    has_perm: bool

    @property
    def n_arrays(self) -> int:
        return int(self.has_perm) + 2 * len(self.widths)


def bucket_rows(
    matrix: sp.csr_array, *, min_bucket_rows: int = 2048, dtype=np.float32
) -> tuple[TableLayout, list[np.ndarray]]:
    """Splits a CSR matrix into buckets of rows of equal width.

    Widths whose bucket would hold fewer than `min_bucket_rows` rows are padded up into the next wider
    bucket (padding has weight 0 and column 0), so a mesh produces a handful of kernels, not dozens.

    **Returns:** `(layout, arrays)`, `arrays = [perm] + cols_per_bucket + weights_per_bucket`, with
    `cols (K, rows)` int32 and `weights (K, rows)` of `dtype`.
    """
    matrix = sp.csr_array(matrix)
    n_out = matrix.shape[0]
    row_width = np.diff(matrix.indptr)
    widths = _merged_widths(row_width, min_bucket_rows)
    bucket_of_row = np.searchsorted(widths, row_width)
    order = np.argsort(bucket_of_row, kind="stable")
    bounds = np.searchsorted(bucket_of_row[order], np.arange(len(widths) + 1))
    indices, data = (matrix.indices, matrix.data) if matrix.nnz else (np.zeros(1, np.int32), np.zeros(1))
    cols, weights = [], []
    for b, width in enumerate(widths):
        rows = order[bounds[b] : bounds[b + 1]]
        start, row_nnz = matrix.indptr[rows], row_width[rows]
        bucket_cols = np.empty((int(width), len(rows)), dtype=np.int32)
        bucket_weights = np.empty((int(width), len(rows)), dtype=dtype)
        k = np.arange(int(width))
        for lo in range(0, len(rows), _CHUNK_ROWS):  # row chunks keep each gather inside the cache
            hi = min(lo + _CHUNK_ROWS, len(rows))
            at = start[lo:hi, None] + k
            padding = k >= row_nnz[lo:hi, None]
            if padding.any():
                at[padding] = 0
            chunk_cols, chunk_weights = indices[at], data[at]
            if padding.any():
                chunk_cols[padding] = 0
                chunk_weights[padding] = 0
            bucket_cols[:, lo:hi] = chunk_cols.T
            bucket_weights[:, lo:hi] = chunk_weights.T
        cols.append(bucket_cols)
        weights.append(bucket_weights)
    has_perm = not np.array_equal(order, np.arange(n_out))
    arrays = cols + weights
    if has_perm:
        perm = np.empty(n_out, dtype=np.int32)
        perm[order] = np.arange(n_out, dtype=np.int32)
        arrays = [perm] + arrays
    return TableLayout(n_out, tuple(int(w) for w in widths), has_perm), arrays


_CHUNK_ROWS = 16384


def _merged_widths(row_width: np.ndarray, min_bucket_rows: int) -> np.ndarray:
    values, counts = np.unique(row_width, return_counts=True)
    keep = []
    pending = 0
    for value, count in zip(values[::-1], counts[::-1]):  # widest first: a bucket absorbs narrower stragglers
        pending += count
        if not keep or pending >= min_bucket_rows:
            keep.append(value)
            pending = 0
    return np.asarray(sorted(keep), dtype=np.int64)


@dataclasses.dataclass(frozen=True)
class ChainLayout:
    """Static description of a product of tables applied in order (`tables[0]` first): `x -> T_k ... T_1 x`."""

    tables: tuple[TableLayout, ...]

    @property
    def n_out(self) -> int:
        return self.tables[-1].n_out

    @property
    def n_arrays(self) -> int:
        return sum(table.n_arrays for table in self.tables)

    def split(self, arrays) -> list[tuple]:
        """The flat array list cut into one group per table."""
        groups, start = [], 0
        for table in self.tables:
            groups.append(tuple(arrays[start : start + table.n_arrays]))
            start += table.n_arrays
        return groups


# ------------------------------------------------------------------------------------------- the primitive

stencil_apply_p = Primitive("ccjax_stencil_apply")


def stencil_apply(x: jax.Array, arrays: tuple, layout: ChainLayout, t_arrays: tuple, t_layout: ChainLayout):
    """`(layout.n_out, *rest)` = tables @ `x (n_in, *rest)`; the transposed chain serves reverse mode."""
    return stencil_apply_p.bind(x, *arrays, *t_arrays, layout=layout, t_layout=t_layout)


def _split(arrays, layout: TableLayout):
    perm = arrays[0] if layout.has_perm else None
    rest = arrays[int(layout.has_perm) :]
    n = len(layout.widths)
    return perm, rest[:n], rest[n : 2 * n]


def _apply_table(x, arrays, layout: TableLayout):
    perm, cols, weights = _split(arrays, layout)
    flat = x.reshape(x.shape[0], -1)
    parts = []
    for c, w in zip(cols, weights):
        w = w.astype(x.dtype)
        acc = jnp.zeros((c.shape[1], flat.shape[1]), x.dtype)
        for k in range(c.shape[0]):
            term = w[k][:, None] * flat.at[c[k]].get(mode="promise_in_bounds")
            acc = term if k == 0 else acc + term
        parts.append(acc)
    out = parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=0)
    if perm is not None:
        out = out.at[perm].get(mode="promise_in_bounds")
    return out.reshape((layout.n_out,) + x.shape[1:])


def _apply_chain(x, arrays, chain: ChainLayout):
    for group, table in zip(chain.split(arrays), chain.tables):
        x = _apply_table(x, group, table)
    return x


def _impl(x, *arrays, layout, t_layout):
    return _apply_chain(x, arrays[: layout.n_arrays], layout)


def _abstract_eval(x, *arrays, layout, t_layout):
    return jax.core.ShapedArray((layout.n_out,) + tuple(x.shape[1:]), x.dtype)


def _jvp(primals, tangents, *, layout, t_layout):
    x, *arrays = primals
    out = stencil_apply_p.bind(x, *arrays, layout=layout, t_layout=t_layout)
    dx = tangents[0]
    if type(dx) is ad.Zero:
        return out, ad.Zero.from_primal_value(out)
    return out, stencil_apply_p.bind(dx, *arrays, layout=layout, t_layout=t_layout)


def _transpose(ct, x, *arrays, layout, t_layout):
    if any(ad.is_undefined_primal(a) for a in arrays):
        raise NotImplementedError("ccjax stencil operators are not differentiable with respect to their weights")
    nones = [None] * len(arrays)
    if type(ct) is ad.Zero:
        return [ad.Zero(x.aval)] + nones
    table, t_table = arrays[: layout.n_arrays], arrays[layout.n_arrays :]
    return [stencil_apply_p.bind(ct, *t_table, *table, layout=t_layout, t_layout=layout)] + nones


def _batch(batched_args, batch_dims, *, layout, t_layout):
    x, *arrays = batched_args
    bx, *b_arrays = batch_dims
    if any(b is not None for b in b_arrays):
        raise NotImplementedError("vmap over ccjax operators themselves is not supported; vmap over the points")
    x = jnp.moveaxis(x, bx, 1)
    return stencil_apply_p.bind(x, *arrays, layout=layout, t_layout=t_layout), 1


stencil_apply_p.def_impl(_impl)
stencil_apply_p.def_abstract_eval(_abstract_eval)
mlir.register_lowering(stencil_apply_p, mlir.lower_fun(_impl, multiple_results=False))
ad.primitive_jvps[stencil_apply_p] = _jvp
ad.primitive_transposes[stencil_apply_p] = _transpose
batching.primitive_batchers[stencil_apply_p] = _batch
