"""Limit stencils at arbitrary chart points, on the host: each point's position and derivatives as sparse rows
over the base control points (the numpy twin of `LimitEvaluator`, from the same `PatchTables`).

Used by `limit_operator` where no closed-form mask exists (darts, valence-2 vertices, vertices whose rules are
not yet stationary) and by tests. The arithmetic is `patch_math`'s, shared with the device kernel.
"""

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float, Int

from .patch_math import CHANNELS, SLOT_PERMUTATIONS, bspline_weights, channel_scale, fold_phantoms, from_frame
from .patch_math import sub_patch, to_frame
from .patch_tables import PatchTables

__all__ = ["limit_stencils", "locate"]


def locate(tables: PatchTables, chart: Int[np.ndarray, " n"], u: Float[np.ndarray, " n"], v: Float[np.ndarray, " n"]):
    """The leaf of each chart point: `(patch, rot, a, b, cells)`, the patch, its frame's quarter turns in the
    cell, the point's coordinates `(a, b)` in the cell and the cells per unit of `(u, v)` (`2^depth`)."""
    chart = np.asarray(chart, dtype=np.int64)
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    node = chart.copy()
    depth = np.zeros_like(chart)
    i0 = np.zeros_like(chart)
    j0 = np.zeros_like(chart)
    entry = np.zeros_like(chart)
    open_ = np.ones(len(chart), dtype=bool)
    while open_.any():
        info = tables.node_info[node]
        k, first = info & 31, info >> 5
        size = 1 << k
        i = np.clip(np.floor(np.ldexp(u, depth + k)).astype(np.int64) - i0 * size, 0, size - 1)
        j = np.clip(np.floor(np.ldexp(v, depth + k)).astype(np.int64) - j0 * size, 0, size - 1)
        e = tables.entries[first + i * size + j]
        entry = np.where(open_, e, entry)
        i0 = np.where(open_, i0 * size + i, i0)
        j0 = np.where(open_, j0 * size + j, j0)
        depth = np.where(open_, depth + k, depth)
        inner = open_ & (e & 1 == 1)
        node = np.where(inner, e >> 1, node)
        open_ = inner
    extra = (entry >> 3) & 3  # the leaf spans 2^extra entries along each side
    depth, i0, j0 = depth - extra, i0 >> extra, j0 >> extra
    cells = np.ldexp(1.0, depth)
    return entry >> 5, (entry >> 1) & 3, u * cells - i0, v * cells - j0, cells


def limit_stencils(
    tables: PatchTables,
    chart: Int[np.ndarray, " n"],
    u: Float[np.ndarray, " n"],
    v: Float[np.ndarray, " n"],
    derivatives: int = 0,
) -> list[sp.csr_array]:
    """Stencils of the limit position and its partial derivatives in `(u, v)` at chart points.

    **Arguments:** `tables`; `chart (n,)`, `u (n,)`, `v (n,)`; `derivatives`: 0, 1 or 2, the highest order.

    **Returns:** `[position, du, dv, duu, duv, dvv][: (1, 3, 6)[derivatives]]`, each an `(n, n_vertices)` CSR
    matrix (float64) applied to the base control points.
    """
    channels = CHANNELS[: (1, 3, 6)[derivatives]]
    patch, rot, a, b, cells = locate(tables, chart, u, v)
    n = len(patch)
    out = [([], [], []) for _ in channels]  # per channel: rows, T0 rows, weights

    def add(c, points, rows, weights):
        out[c][0].append(np.broadcast_to(points[:, None], rows.shape).reshape(-1))
        out[c][1].append(rows.reshape(-1))
        out[c][2].append(weights.reshape(-1))

    regular = np.flatnonzero(patch < tables.n_regular)
    if regular.size:
        p = patch[regular]
        bits = tables.regular_sides[p]
        missing = [((bits >> s) & 1).astype(np.float64) for s in range(4)]
        for c, order in enumerate(channels):
            ws = fold_phantoms(np, bspline_weights(np, a[regular], order[0]), missing[0], missing[1])
            wt = fold_phantoms(np, bspline_weights(np, b[regular], order[1]), missing[2], missing[3])
            scale = channel_scale(1.0, cells[regular], order)
            w = np.stack([ws[k // 4] * wt[k % 4] * scale for k in range(16)], axis=1)
            add(c, regular, tables.regular_rows[p], w)
    start = tables.n_regular
    for group in tables.groups:
        local = np.flatnonzero((patch >= start) & (patch < start + len(group.rows)))
        e = patch[local] - start
        start += len(group.rows)
        if not local.size:
            continue
        r = rot[local]
        s, t = to_frame(np, a[local], b[local], r)
        sub, h, s_shift, t_shift = sub_patch(np, s, t, group.n_max[e])
        al, bl = from_frame(np, s / h - s_shift, t / h - t_shift, r)
        table = group.tables[group.slice_base[e] + sub]  # (m, 17, W)
        frame_rows = np.take_along_axis(table[:, :16], SLOT_PERMUTATIONS[r][:, :, None].astype(np.int64), axis=1)
        for c, order in enumerate(channels):
            ws, wt = bspline_weights(np, al, order[0]), bspline_weights(np, bl, order[1])
            scale = channel_scale(h, cells[local], order)
            w16 = np.stack([ws[k // 4] * wt[k % 4] * scale for k in range(16)], axis=1)
            w = np.einsum("mk,mkw->mw", w16, frame_rows)
            if order == (0, 0):
                w = w + table[:, 16]
            add(c, local, group.rows[e], w)
    t0 = tables.t0_matrix()
    result = []
    for rows, cols, weights in out:
        m = sp.csr_array((np.concatenate(weights) if weights else np.zeros(0),
                          (np.concatenate(rows) if rows else np.zeros(0, np.int64),
                           np.concatenate(cols) if cols else np.zeros(0, np.int64))), shape=(n, tables.n_rows))
        result.append(sp.csr_array(m @ t0))
    return result
