"""Stencil tables in their device layout, built on the host (numpy only).

A table is stored per *bucket* of rows of equal width `K`: `cols (K, rows)` int32 and `weights (K, rows)`,
so that the device kernel (`kernels`) applies it as `K` contiguous row gathers. Narrow buckets with few rows
are padded into the next wider one (weight 0, column 0), so a mesh produces a handful of kernels. When the
buckets reorder the rows, `perm (n_out,)` puts them back in order with one more gather.
"""

import dataclasses

import numpy as np
import scipy.sparse as sp

__all__ = ["TableLayout", "ChainLayout", "bucket_rows", "table_to_scipy"]


@dataclasses.dataclass(frozen=True)
class TableLayout:
    """Static description of one bucketed table: `n_out` rows, bucket `widths`, whether a `perm` is used."""

    n_out: int
    widths: tuple[int, ...]
    has_perm: bool

    @property
    def n_arrays(self) -> int:
        return int(self.has_perm) + 2 * len(self.widths)

    def split(self, arrays) -> tuple:
        """`(perm or None, cols per bucket, weights per bucket)` of this table's flat array list."""
        perm = arrays[0] if self.has_perm else None
        rest = arrays[int(self.has_perm) :]
        n = len(self.widths)
        return perm, tuple(rest[:n]), tuple(rest[n : 2 * n])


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


def table_to_scipy(arrays, table: TableLayout, n_in: int) -> sp.csr_array:
    """The `(table.n_out, n_in)` scipy CSR matrix of one bucketed table (padding dropped)."""
    perm, cols, weights = table.split(list(arrays))
    rows = np.arange(table.n_out)
    order = np.argsort(perm, kind="stable") if perm is not None else rows
    row_parts = np.split(order, np.cumsum([c.shape[1] for c in cols])[:-1])
    r = np.concatenate([np.broadcast_to(part, c.shape).ravel() for part, c in zip(row_parts, cols)])
    c = np.concatenate([c.ravel() for c in cols])
    w = np.concatenate([w.ravel() for w in weights]).astype(np.float64)
    keep = w != 0
    return sp.csr_array((w[keep], (r[keep], c[keep])), shape=(table.n_out, n_in))
