"""Stencil tables in their device layout, built on the host (numpy only).

A *table* maps `(n_in, d)` points to `(n_out, d)` points. It runs as one or more *stages*: stage `j` reads
the *sources* `(input, output of stage 0, ..., output of stage j - 1)`, and the table's output is its last
stage's. (A level of Catmull-Clark refinement is two stages: the face points, then the vertex and edge
points from the parent points and the face points.) A stage's output rows are its *parts*, in order:

- `Gather(rows, counts, weights)`: `rows` consecutive output rows, `out[i] = sum_k w[k, i] * src_k[cols[k, i]]`,
  which the device kernel runs as `K = sum(counts)` contiguous row gathers: the first `counts[0]` slots read
  source 0, the next `counts[1]` source 1, and so on. `cols (K, rows)` are uint32. The weights are stored as
  `"uniform"` (one `(K,)` pattern shared by every row: the table is indices only), `"coded"` (`codes (rows,)`
  uint8 into `lut (K, P)`, `P <= 256` patterns) or `"full"` (`(K, rows)`).
- `Copy(source, start, stop)`: rows `start:stop` of a source, unchanged.

Tables built from a scipy matrix (`bucket_rows`) put rows of equal width together and undo the reordering with
one gather by `perm (n_out,)`. Tables built from blocks of rows (`stage_from_blocks`, used by the refinement
levels) keep the rows in order instead: long runs of rows of one kind become their own parts, short runs
between them one padded part, so that no permutation is needed.
"""

import dataclasses

import numpy as np
import scipy.sparse as sp

__all__ = [
    "Block",
    "ChainLayout",
    "Copy",
    "Gather",
    "Stage",
    "TableLayout",
    "bucket_rows",
    "chain_to_scipy",
    "stage_from_blocks",
    "table_to_scipy",
]

INDEX_DTYPE = np.uint32
MAX_PATTERNS = 256
COMPACT_ENTRIES = 1 << 16
USE_RANGES = True


@dataclasses.dataclass(frozen=True)
class Gather:
    """Static description of one gather part: `rows` output rows, `counts[s]` slots per source `s`, the weight
    storage, and the slots that read consecutive rows `start:start + rows` of their source (`ranges`, one
    `start` or -1 per slot; such a slot has no row in `cols` and reads a slice, not a gather)."""

    rows: int
    counts: tuple[int, ...]
    weights: str  # "uniform", "coded" or "full"
    ranges: tuple[int, ...] = ()

    @property
    def width(self) -> int:
        return sum(self.counts)

    @property
    def compact(self) -> bool:
        """Small parts run as one gather from the sources side by side (much less to compile)."""
        return self.rows * self.width <= COMPACT_ENTRIES

    @property
    def n_arrays(self) -> int:
        return 3 if self.weights == "coded" else 2


@dataclasses.dataclass(frozen=True)
class Copy:
    """Static description of a copied range `start:stop` of source `source`."""

    source: int
    start: int
    stop: int

    @property
    def rows(self) -> int:
        return self.stop - self.start

    n_arrays = 0


@dataclasses.dataclass(frozen=True)
class Stage:
    """Static description of one stage: its `parts` in output order, and whether a `perm` reorders them."""

    n_out: int
    parts: tuple
    has_perm: bool = False

    @property
    def n_arrays(self) -> int:
        return int(self.has_perm) + sum(part.n_arrays for part in self.parts)

    def split(self, arrays) -> tuple:
        """`(perm or None, [arrays of each part])` of this stage's flat array list."""
        perm = arrays[0] if self.has_perm else None
        start, groups = int(self.has_perm), []
        for part in self.parts:
            groups.append(tuple(arrays[start : start + part.n_arrays]))
            start += part.n_arrays
        return perm, groups


@dataclasses.dataclass(frozen=True)
class TableLayout:
    """Static description of one table: `n_in -> n_out` through its `stages` (see the module docstring)."""

    n_in: int
    n_out: int
    stages: tuple[Stage, ...]

    @property
    def n_arrays(self) -> int:
        return sum(stage.n_arrays for stage in self.stages)

    @property
    def widths(self) -> tuple[int, ...]:
        """The width of every gather part, stage by stage."""
        return tuple(part.width for stage in self.stages for part in stage.parts if isinstance(part, Gather))

    def split(self, arrays) -> list[tuple]:
        """The flat array list cut into one group per stage."""
        groups, start = [], 0
        for stage in self.stages:
            groups.append(tuple(arrays[start : start + stage.n_arrays]))
            start += stage.n_arrays
        return groups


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


# ------------------------------------------------------------------------------------------ from scipy


def bucket_rows(
    matrix: sp.csr_array, *, min_bucket_rows: int = 2048, dtype=np.float32
) -> tuple[TableLayout, list[np.ndarray]]:
    """The one-stage table of a CSR matrix, its rows bucketed by width.

    Widths whose bucket would hold fewer than `min_bucket_rows` rows are padded up into the next wider
    bucket (padding has weight 0 and column 0), so a matrix produces a handful of kernels, not dozens. The
    weights are stored in full.

    **Returns:** `(layout, arrays)`: `arrays = [perm] + [cols, weights] per bucket` (no `perm` when the
    buckets keep the rows in order).
    """
    matrix = sp.csr_array(matrix)
    n_out, n_in = matrix.shape
    row_width = np.diff(matrix.indptr)
    widths = _merged_widths(row_width, min_bucket_rows)
    bucket_of_row = np.searchsorted(widths, row_width)
    order = np.argsort(bucket_of_row, kind="stable")
    bounds = np.searchsorted(bucket_of_row[order], np.arange(len(widths) + 1))
    indices, data = (matrix.indices, matrix.data) if matrix.nnz else (np.zeros(1, np.int32), np.zeros(1))
    parts, arrays = [], []
    for b, width in enumerate(widths):
        rows = order[bounds[b] : bounds[b + 1]]
        start, row_nnz = matrix.indptr[rows], row_width[rows]
        bucket_cols = aligned_empty((int(width), len(rows)), INDEX_DTYPE)
        bucket_weights = aligned_empty((int(width), len(rows)), dtype)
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
        parts.append(Gather(len(rows), (int(width),), "full"))
        arrays += [bucket_cols, bucket_weights]
    has_perm = not np.array_equal(order, np.arange(n_out))
    if has_perm:
        perm = aligned_empty(n_out, INDEX_DTYPE)
        perm[order] = np.arange(n_out, dtype=INDEX_DTYPE)
        arrays = [perm] + arrays
    return TableLayout(n_in, n_out, (Stage(n_out, tuple(parts), has_perm),)), arrays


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


# ------------------------------------------------------------------------------------------ from blocks


@dataclasses.dataclass
class Block:
    """Rows of one kind for `stage_from_blocks`.

    `rows (r,)`: the output rows (increasing); `counts`: slots per source; `cols (K, r)`: their columns;
    `weights`: float64 `(K, r)`, or a list of `(count, value)` groups of `count` consecutive slots whose value
    is a scalar, `(r,)` (one per row) or `(count, r)`; groups tell uniform rows apart without building `(K, r)`
    weights. A block made by `Block.copy_of` copies a range of one source (its columns are built only if its
    rows end up in a padded part).
    """

    rows: np.ndarray
    counts: tuple[int, ...]
    cols: np.ndarray | None = None
    weights: "np.ndarray | list | None" = None
    copy: tuple[int, int] | None = None

    @classmethod
    def copy_of(cls, rows: np.ndarray, source: int, start: int, n_sources: int) -> "Block":
        """Rows `rows` copying `source[start:start + len(rows)]`."""
        counts = tuple(int(s == source) for s in range(n_sources))
        return cls(rows, counts, copy=(source, start))

    def counts_for(self, n_sources: int) -> np.ndarray:
        return np.asarray(tuple(self.counts) + (0,) * (n_sources - len(self.counts)), dtype=np.int64)

    def take(self, at: slice) -> tuple[np.ndarray, "np.ndarray | list"]:
        """`(cols, weights)` of the block's rows `at`."""
        if self.cols is None:  # a copy as a width-1 gather
            start = self.copy[1]
            self.cols = (start + np.arange(len(self.rows))).astype(INDEX_DTYPE)[None]
            self.weights = [(1, 1.0)]
        weights = self.weights
        if isinstance(weights, list):
            weights = [(count, value if np.ndim(value) == 0 else value[..., at]) for count, value in weights]
        else:
            weights = weights[:, at]
        return self.cols[:, at], weights


def dense_weights(weights, rows: int) -> np.ndarray:
    """Weights given as `(count, value)` groups (see `Block`) as a float64 `(K, rows)` array."""
    if not isinstance(weights, list):
        return np.asarray(weights, dtype=np.float64)
    out = np.empty((sum(count for count, _ in weights), rows))
    k = 0
    for count, value in weights:
        value = np.asarray(value, dtype=np.float64)
        out[k : k + count] = value if value.ndim < 2 else value.reshape(count, rows)
        k += count
    return out


def stage_from_blocks(
    n_out: int,
    blocks: list[Block],
    n_sources: int,
    *,
    dtype=np.float32,
    min_run: int = 2048,
    max_runs: int = 8,
    small_stage: int = 16384,
) -> tuple[Stage, list[np.ndarray]]:
    """A stage whose output rows are given by `blocks` (which cover `0..n_out - 1` exactly once).

    Rows stay in order (no `perm`): a run of consecutive rows from one block becomes its own part if it is at
    least `min_run` rows long (and among the `max_runs` longest); the rows between such runs make one part,
    padded to the widest of its rows. A stage of fewer than `small_stage` rows is one part (less to compile). Each part stores its weights uniform, coded or in full, whichever is
    exact and smallest.
    """
    starts, stops, owner, first = _runs(blocks)
    lengths = stops - starts
    long = np.flatnonzero(lengths >= min_run) if n_out >= small_stage else np.zeros(0, np.int64)
    long = np.sort(long[np.argsort(-lengths[long], kind="stable")[:max_runs]])
    parts, arrays = [], []
    cursor = 0
    for run in list(long) + [None]:
        lo = n_out if run is None else int(starts[run])
        if lo > cursor:  # the rows between long runs: one padded part
            part, part_arrays = _mixed_part(blocks, cursor, lo, n_sources, dtype)
            parts.append(part)
            arrays += part_arrays
        if run is None:
            break
        hi, block, at = int(stops[run]), blocks[int(owner[run])], int(first[run])
        if block.copy is not None:
            source, start = block.copy
            parts.append(Copy(source, start + at, start + at + hi - lo))
        else:
            cols, weights = block.take(slice(at, at + hi - lo))
            part, part_arrays = _gather_part(cols, weights, block.counts_for(n_sources), dtype)
            parts.append(part)
            arrays += part_arrays
        cursor = hi
    return Stage(n_out, tuple(parts)), arrays


def _runs(blocks: list[Block]):
    """`(start, stop, block, first position in the block)` of every run of consecutive rows of one block."""
    starts, stops, owner, first = [], [], [], []
    for b, block in enumerate(blocks):
        rows = block.rows
        if len(rows) == 0:
            continue
        if int(rows[-1]) - int(rows[0]) + 1 == len(rows):  # contiguous (rows increase)
            breaks = np.zeros(0, dtype=np.int64)
        else:
            breaks = np.flatnonzero(np.diff(rows) != 1) + 1
        begin = np.concatenate([[0], breaks])
        end = np.concatenate([breaks, [len(rows)]])
        starts.append(rows[begin])
        stops.append(rows[end - 1] + 1)
        owner.append(np.full(len(begin), b))
        first.append(begin)
    starts, stops, owner, first = (np.concatenate(a).astype(np.int64) for a in (starts, stops, owner, first))
    order = np.argsort(starts, kind="stable")
    return starts[order], stops[order], owner[order], first[order]


def _mixed_part(blocks, lo, hi, n_sources, dtype):
    """The rows `lo:hi` (from several blocks) as one gather part padded to their widest counts."""
    pieces = []
    counts = np.zeros(n_sources, dtype=np.int64)
    for block in blocks:
        i0, i1 = np.searchsorted(block.rows, [lo, hi])
        if i1 > i0:
            pieces.append((block, slice(int(i0), int(i1))))
            counts = np.maximum(counts, block.counts_for(n_sources))
    offsets = np.concatenate([[0], np.cumsum(counts)])
    cols = np.zeros((int(offsets[-1]), hi - lo), dtype=INDEX_DTYPE)
    weights = np.zeros((int(offsets[-1]), hi - lo))
    for block, at in pieces:
        where = block.rows[at] - lo
        block_cols, block_weights = block.take(at)
        block_weights = dense_weights(block_weights, len(where))
        block_counts = block.counts_for(n_sources)
        block_offsets = np.concatenate([[0], np.cumsum(block_counts)])
        for s in range(n_sources):
            n = int(block_counts[s])
            if n:
                src = slice(int(block_offsets[s]), int(block_offsets[s]) + n)
                dst = slice(int(offsets[s]), int(offsets[s]) + n)
                cols[dst, where] = block_cols[src]
                weights[dst, where] = block_weights[src]
    return _gather_part(cols, weights, counts, dtype)


def _gather_part(cols, weights, counts, dtype) -> tuple[Gather, list[np.ndarray]]:
    kind, weight_arrays = encode_weights(weights, cols.shape[1], dtype)
    rows = int(cols.shape[1])
    part = Gather(rows, tuple(int(c) for c in counts), kind)
    ranges = [-1] * part.width
    if not part.compact and USE_RANGES:  # slots reading consecutive rows become slices
        step = np.arange(rows, dtype=np.int64)
        for k in range(part.width):
            if int(cols[k, -1]) - int(cols[k, 0]) == rows - 1 and np.array_equal(cols[k], cols[k, 0] + step):
                ranges[k] = int(cols[k, 0])
    if max(ranges, default=-1) >= 0:
        part = dataclasses.replace(part, ranges=tuple(ranges))
        prefix = next(k for k, start in enumerate(ranges + [-1]) if start < 0)
        if all(start < 0 for start in ranges[prefix:]):
            cols = cols[prefix:]  # ranged slots first (the row's own point): a view, no copy
        else:
            cols = cols[[k for k in range(part.width) if ranges[k] < 0]]
    return part, [device_ready(cols, INDEX_DTYPE)] + weight_arrays


def encode_weights(weights, rows: int, dtype) -> tuple[str, list[np.ndarray]]:
    """The smallest exact storage of weights (`(K, rows)` float64 or `(count, value)` groups, see `Block`):
    `("uniform", [(K,)])`, `("coded", [codes (rows,) uint8, lut (K, P)])` or `("full", [(K, rows)])`."""
    if isinstance(weights, list):
        if rows == 0 or all(np.ndim(v) == 0 or (v == v.flat[0]).all() for _, v in weights):
            pattern = [np.full(count, float(np.ravel(value)[0]) if rows else 0.0) for count, value in weights]
            return "uniform", [device_ready(np.concatenate(pattern) if pattern else np.zeros(0), dtype)]
        weights = dense_weights(weights, rows)
    width = weights.shape[0]
    if rows == 0 or width == 0:
        return "uniform", [device_ready(np.zeros(width), dtype)]
    first = weights[:, 0]
    other = np.flatnonzero((weights != first[:, None]).any(axis=0))
    if other.size == 0:
        return "uniform", [device_ready(first, dtype)]
    if rows > 4 * width:  # codes cost a byte a row and the table of patterns, full weights K floats a row
        probe = np.random.default_rng(0).uniform(1.0, 2.0, size=width)
        keys, first_row, codes = np.unique(weights[:, other].T @ probe, return_index=True, return_inverse=True)
        n_patterns = len(keys) + 1
        if n_patterns <= MAX_PATTERNS and 4 * (n_patterns * width + rows // 4) < width * rows:
            lut = np.concatenate([first[:, None], weights[:, other[first_row]]], axis=1)
            all_codes = aligned_empty(rows, np.uint8)
            all_codes[:] = 0
            all_codes[other] = codes.reshape(-1) + 1
            if np.array_equal(lut[:, all_codes], weights):  # exact (a probe collision falls back to full)
                return "coded", [device_ready(all_codes, np.uint8), device_ready(lut, dtype)]
    return "full", [device_ready(weights, dtype)]


def aligned_empty(shape, dtype) -> np.ndarray:
    """`np.empty` on a 64-byte boundary: JAX's CPU client then uses the memory as is (no copy to device)."""
    dtype = np.dtype(dtype)
    size = int(np.prod(shape)) * dtype.itemsize
    raw = np.empty(size + 64, dtype=np.uint8)
    offset = (-raw.ctypes.data) % 64
    return raw[offset : offset + size].view(dtype).reshape(shape)


def device_ready(array, dtype) -> np.ndarray:
    """`array` as a C-contiguous, 64-byte aligned, read-only array of `dtype` (copied only if it is not)."""
    array = np.asarray(array)
    if not (array.dtype == dtype and array.flags.c_contiguous and array.ctypes.data % 64 == 0):
        out = aligned_empty(array.shape, dtype)
        out[...] = array
        array = out
    array.setflags(write=False)
    return array


# --------------------------------------------------------------------------------------------- to scipy


def stage_parts_to_scipy(stage: Stage, arrays, n_sources_rows: list[int]) -> list[sp.csr_array]:
    """The stage as one `(stage.n_out, n_rows of source s)` matrix per source."""
    perm, groups = stage.split(list(arrays))
    rows_of, cols_of, weights_of = [[] for _ in n_sources_rows], [[] for _ in n_sources_rows], [
        [] for _ in n_sources_rows
    ]
    start = 0
    for part, group in zip(stage.parts, groups):
        rows = np.arange(start, start + part.rows)
        if isinstance(part, Copy):
            rows_of[part.source].append(rows)
            cols_of[part.source].append(np.arange(part.start, part.stop))
            weights_of[part.source].append(np.ones(part.rows))
        else:
            cols = _all_cols(part, group[0])
            weights = _decode_weights(part, group)
            slot = 0
            for s, count in enumerate(part.counts):
                for _ in range(count):
                    rows_of[s].append(rows)
                    cols_of[s].append(cols[slot])
                    weights_of[s].append(weights[slot])
                    slot += 1
        start += part.rows
    matrices = []
    order = None if perm is None else np.asarray(perm, dtype=np.int64)
    for s, n in enumerate(n_sources_rows):
        r = np.concatenate(rows_of[s]) if rows_of[s] else np.zeros(0, np.int64)
        c = np.concatenate(cols_of[s]) if cols_of[s] else np.zeros(0, np.int64)
        w = np.concatenate(weights_of[s]) if weights_of[s] else np.zeros(0)
        keep = w != 0
        m = sp.csr_array((w[keep], (r[keep], c[keep])), shape=(stage.n_out, n))
        matrices.append(m if order is None else sp.csr_array(m[order]))
    return matrices


def _all_cols(part: Gather, cols) -> np.ndarray:
    """`(K, rows)` columns of a part, its ranged slots included."""
    cols = np.asarray(cols, dtype=np.int64)
    if not part.ranges:
        return cols
    out, g = np.empty((part.width, part.rows), dtype=np.int64), 0
    for k, start in enumerate(part.ranges):
        if start >= 0:
            out[k] = start + np.arange(part.rows)
        else:
            out[k], g = cols[g], g + 1
    return out


def _decode_weights(part: Gather, group) -> np.ndarray:
    if part.weights == "uniform":
        return np.broadcast_to(np.asarray(group[1], np.float64)[:, None], (part.width, part.rows))
    if part.weights == "coded":
        codes, lut = np.asarray(group[1], np.int64), np.asarray(group[2], np.float64)
        return lut[:, codes]
    return np.asarray(group[1], np.float64)


def table_to_scipy(arrays, table: TableLayout) -> sp.csr_array:
    """The `(table.n_out, table.n_in)` scipy CSR matrix of one table (padding dropped)."""
    groups = table.split(list(arrays))
    sources = [sp.identity(table.n_in, format="csr")]
    for stage, group in zip(table.stages, groups):
        factors = stage_parts_to_scipy(stage, group, [m.shape[0] for m in sources])
        out = None
        for factor, source in zip(factors, sources):
            if factor.nnz:
                term = factor @ source
                out = term if out is None else out + term
        sources.append(sp.csr_array(out if out is not None else sp.csr_array((stage.n_out, table.n_in))))
    return sp.csr_array(sources[-1])


def chain_to_scipy(arrays, chain: ChainLayout) -> sp.csr_array:
    """The product of a chain's tables as one scipy CSR matrix (float64)."""
    product = None
    for group, table in zip(chain.split(list(arrays)), chain.tables):
        factor = table_to_scipy(group, table)
        product = factor if product is None else factor @ product
    return sp.csr_array(product)
