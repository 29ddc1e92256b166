"""Per-point patch evaluation as one JAX primitive with hand-written JVP, transpose and batching rules.

`patch_eval(channels, t0, regular_rows, regular_sides, patch_info, groups, patch, rot, a, b, c)` is linear in
`t0` (the per-call table of control rows, `PatchTables.t0_forward` applied to the control points) and
piecewise polynomial in the cell coordinates `(a, b)`. Per point:

- a regular patch (`patch < n_regular`) gathers its 16 rows of `t0` (`regular_rows[patch]`, in the cell's
  orientation) and contracts them with the B-spline weights at `(a, b)`, the weights of phantom points
  folded into the rows they are made of (`regular_sides`). When the table of all regular grids is small
  beside the number of points it is gathered once per call (one gather of 16 contiguous rows per point),
  else each point gathers its rows from `t0` directly (no per-call cost, for meshes with many patches).
- an irregular patch of group `g` (`patch` in the group's range) turns `(a, b)` into the frame of its
  irregular corner (`rot`), picks the sub-patch there (`patch_math.sub_patch`, level `n_max` from
  `patch_info`), gathers its configuration's `W` rows and the `(17, W)` table of that sub-patch, forms the
  sub-patch's 17 rows (16 control points in the frame and the limit point), turns them into the cell's
  orientation and contracts them like a regular patch. Irregular points are few (irregular patches are
  isolated by refinement), so they are first compacted (an O(n) prefix sum) and evaluated in chunks of
  `_CHUNK` points in a loop whose trip count depends on their number: the cost follows the irregular
  points, not all points.

As a primitive, its JVP in `(a, b)` evaluates shifted channels, its transpose w.r.t. `t0` scatters the
weighted cotangents back (one wide scatter per point, or per patch then per row), and batching folds a
batch of tables into the feature axis and a batch of queries into the point axis.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir
from jaxtyping import Array, Float, Int

from .patch_math import SLOT_PERMUTATIONS, bspline_weights, channel_scale, fold_phantoms, from_frame, sub_patch
from .patch_math import to_frame

__all__ = ["patch_eval"]

patch_eval_p = Primitive("ccjax_patch_eval")

_CHUNK = 2048  # irregular points evaluated per loop iteration
_INVERSE_PERMUTATIONS = np.argsort(SLOT_PERMUTATIONS, axis=1).astype(np.int32)
_N_TABLES = 4  # t0, regular_rows, regular_sides, patch_info precede the groups


def patch_eval(
    channels: tuple[tuple[int, int], ...],
    t0: Float[Array, "n_rows d"],
    regular_rows: Int[Array, "n_regular 16"],
    regular_sides: Int[Array, " n_regular"],
    patch_info: Int[Array, " n_patches"],
    groups: tuple[tuple[Int[Array, "p w"], Float[Array, "n_slices 17 w"]], ...],
    patch: Int[Array, " n"],
    rot: Int[Array, " n"],
    a: Float[Array, " n"],
    b: Float[Array, " n"],
    c: Float[Array, " n"],
    *,
    phantoms: bool = True,
) -> Float[Array, "n channels d"]:
    """Partial derivatives of the patches at one point each.

    **Arguments:**

    - `channels`: the derivative orders `(i, j)` to compute (static).
    - `t0`: `(n_rows, d)` control rows.
    - `regular_rows`, `regular_sides`: `(n_regular, 16)` rows of `t0` of each regular patch and its missing
      sides (bits 0-3: left, right, bottom, top), in the cell's orientation.
    - `patch_info`: `(n_patches,)` `64 first_slice + n_max` of irregular patches (0 for regular ones).
    - `groups`: per group of irregular patches, `(rows (p, W), tables (n_slices, 17, W))`; irregular patch ids
      follow the regular ones, group after group.
    - `patch`: `(n,)` the patch of each point; `rot`: `(n,)` the quarter turns of its frame in its cell.
    - `a`, `b`: `(n,)` the point in its cell, `[0, 1]^2`.
    - `c`: `(n,)` the number of cells per unit of the parameters the derivatives refer to.
    - `phantoms`: whether some regular patch has a missing side (static; `False` skips the folding).

    **Returns:** `(n, len(channels), d)`. Channel `(i, j)` is `c^o d^o S / da^i db^j` (`o = i + j`): the
    derivative in the outer parameters. So the derivative of channel `(i, j)` in `a` is `1 / c` times
    channel `(i + 1, j)`.
    """
    flat = [x for group in groups for x in group]
    return patch_eval_p.bind(
        t0, regular_rows, regular_sides, patch_info, *flat, patch, rot, a, b, c,
        channels=tuple(channels), n_groups=len(groups), phantoms=bool(phantoms),
    )


def _split(args, n_groups):
    t0, regular_rows, regular_sides, patch_info = args[:_N_TABLES]
    flat = args[_N_TABLES : _N_TABLES + 2 * n_groups]
    groups = [(flat[2 * g], flat[2 * g + 1]) for g in range(n_groups)]
    return t0, regular_rows, regular_sides, patch_info, groups, args[_N_TABLES + 2 * n_groups :]


def _regular_weights(a, b, c, bits, order, phantoms):
    """The 16 weights of channel `order` on a regular grid (phantoms folded), each `(n,)`."""
    ws, wt = bspline_weights(jnp, a, order[0]), bspline_weights(jnp, b, order[1])
    if phantoms:
        missing = [((bits >> k) & 1).astype(a.dtype) for k in range(4)]
        ws = fold_phantoms(jnp, ws, missing[0], missing[1])
        wt = fold_phantoms(jnp, wt, missing[2], missing[3])
    scale = channel_scale(1.0, c, order)
    return [ws[k // 4] * wt[k % 4] * scale for k in range(16)]


def _channel_weights(a, b, h, c, channels):
    """`(B, C, 16)`: the weights of every channel on a grid in the cell's orientation (one array, so that all
    channels contract in one product)."""
    rows = []
    for order in channels:
        ws = jnp.stack(bspline_weights(jnp, a, order[0]), axis=-1)
        wt = jnp.stack(bspline_weights(jnp, b, order[1]), axis=-1)
        rows.append((ws[:, :, None] * wt[:, None, :]).reshape(-1, 16) * channel_scale(h, c, order)[:, None])
    return jnp.stack(rows, axis=1)


def _binary_exponent(x):
    """`floor(log2 x)` of positive normal floats, exactly (from the exponent bits; subnormals give the
    smallest exponent, deep enough for any table)."""
    if x.dtype == jnp.float64:
        bits = jax.lax.bitcast_convert_type(x, jnp.int64)
        return (jnp.right_shift(bits, 52) & 0x7FF).astype(jnp.int32) - 1023
    bits = jax.lax.bitcast_convert_type(x.astype(jnp.float32), jnp.int32)
    return (jnp.right_shift(bits, 23) & 0xFF) - 127


def _materialise(n_regular: int, n: int) -> bool:
    """Whether to gather the table of regular grids once per call (small beside the number of points)."""
    return 16 * n_regular <= 4 * n


def _group_ranges(regular_rows, groups):
    start = regular_rows.shape[0]
    for rows, _ in groups:
        yield start, start + rows.shape[0]
        start += rows.shape[0]


def _compact(mask):
    """`(order (n + _CHUNK,), count)`: the indices where `mask` holds, first, then padding."""
    n = mask.shape[0]
    position = jnp.cumsum(mask.astype(jnp.int32)) - 1
    target = jnp.where(mask, position, n + _CHUNK)
    order = jnp.zeros(n + _CHUNK, jnp.int32).at[target].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    return order, jnp.sum(mask.astype(jnp.int32))


def _chunks(mask, body, init):
    """Runs `body(selection (B,), valid (B,), carry) -> carry` over the points of `mask`, `_CHUNK` at a time."""
    order, count = _compact(mask)
    n_chunks = (count + _CHUNK - 1) // _CHUNK

    def step(k, carry):
        selection = jax.lax.dynamic_slice(order, (k * _CHUNK,), (_CHUNK,))
        valid = k * _CHUNK + jnp.arange(_CHUNK) < count
        return body(jnp.where(valid, selection, 0), valid, carry)

    return jax.lax.fori_loop(0, n_chunks, step, init)


def _irregular_selection(patch_info, rows, tables, start, patch, rot, a, b, c, channels, selection):
    """For the irregular points `selection` of the group whose patches start at `start`: `(e (B,), rot (B,),
    slice (B,), weights (B, C, 16))`: each point's patch in the group, its rotation, its sub-patch table slice
    and the B-spline weights of every channel there (shared by the kernel and its transpose)."""
    e = jnp.clip(patch[selection] - start, 0, rows.shape[0] - 1)
    rr = rot[selection]
    slice_, aa, bb, hh = _irregular_point(patch_info, tables, patch[selection], rr, a[selection], b[selection])
    return e, rr, slice_, _channel_weights(aa, bb, hh, c[selection], channels)


def _irregular_point(patch_info, tables, patch, rot, a, b):
    """Sub-patch of irregular points: `(slice (B,), a_local, b_local, h)` (`patch_math.sub_patch`)."""
    info = patch_info[patch]
    s, t = to_frame(jnp, a, b, rot)
    sub, h, s_shift, t_shift = sub_patch(jnp, jax.lax.stop_gradient(s), jax.lax.stop_gradient(t), info & 63,
                                         _binary_exponent)
    a_local, b_local = from_frame(jnp, s / h - s_shift, t / h - t_shift, rot)
    slice_ = jnp.clip(jnp.right_shift(info, 6) + sub, 0, tables.shape[0] - 1)
    return slice_, a_local, b_local, h.astype(a.dtype)


def _irregular_rows(t0, rows, tables, e, slice_, rot):
    """`(B, 16, d)` control points in the cell's orientation and `(B, d)` limit points of irregular points."""
    config = t0[rows[e]]  # (B, W, d)
    table = tables[slice_]  # (B, 17, W)
    grid = jnp.einsum("bkw,bwd->bkd", table.astype(t0.dtype), config)
    perm = jnp.asarray(SLOT_PERMUTATIONS)[rot]  # (B, 16)
    return jnp.take_along_axis(grid[:, :16], perm[:, :, None], axis=1), grid[:, 16]


def _impl(*args, channels, n_groups, phantoms):
    t0, regular_rows, regular_sides, patch_info, groups, (patch, rot, a, b, c) = _split(args, n_groups)
    n, d = patch.shape[0], t0.shape[1]
    n_regular = regular_rows.shape[0]
    out = []
    if n_regular:
        index = jnp.where(patch < n_regular, patch, 0)
        bits = regular_sides[index] if phantoms else None
        if _materialise(n_regular, n):
            grids = t0[regular_rows]
            for r, order in enumerate(channels):
                w = _regular_weights(a, b, c, bits, order, phantoms)
                # Each channel gathers its own rows (the table is small and stays in cache), so that XLA
                # fuses gather and sum into one loop per channel (identical gathers would be merged and
                # materialised, 2-3x slower): the clamp bound, never reached, differs per channel.
                p = jnp.minimum(index, n_regular - 1 + r)
                out.append(sum(w[k][:, None] * grids[:, k, :][p] for k in range(16)))
            result = jnp.stack(out, axis=1)
        else:
            # Large tables: every row is read once per point for all channels (one fused loop over
            # (point, channel, coordinate)), the weights computed inline.
            w = [_regular_weights(a, b, c, bits, order, phantoms) for order in channels]
            result = sum(jnp.stack([wc[k] for wc in w], axis=1)[:, :, None] * t0[regular_rows[:, k][index]][:, None, :]
                         for k in range(16))
    else:
        result = jnp.zeros((n, len(channels), d), t0.dtype)
    for (start, stop), (rows, tables) in zip(_group_ranges(regular_rows, groups), groups):

        def body(selection, valid, result, rows=rows, tables=tables, start=start):
            e, rr, slice_, weights = _irregular_selection(patch_info, rows, tables, start, patch, rot, a, b, c,
                                                          channels, selection)
            grid, limit = _irregular_rows(t0, rows, tables, e, slice_, rr)
            values = jnp.einsum("bck,bkd->bcd", weights, grid)
            position = jnp.asarray([order == (0, 0) for order in channels], values.dtype)
            values = values + position[None, :, None] * limit[:, None, :]
            target = jnp.where(valid, selection, n)
            return result.at[target].set(values, mode="drop")

        result = _chunks((patch >= start) & (patch < stop), body, result)
    return result


def _abstract_eval(*args, channels, n_groups, phantoms):
    t0 = args[0]
    patch = args[_N_TABLES + 2 * n_groups]
    return jax.core.ShapedArray((patch.shape[0], len(channels), t0.shape[1]), t0.dtype)


def _jvp(primals, tangents, *, channels, n_groups, phantoms):
    params = dict(n_groups=n_groups, phantoms=phantoms)
    c = primals[-1]
    d_t0 = tangents[0]
    d_a, d_b = tangents[-3], tangents[-2]
    out = patch_eval_p.bind(*primals, channels=channels, **params)
    d_out = None
    if type(d_t0) is not ad.Zero:
        d_out = _add(d_out, patch_eval_p.bind(d_t0, *primals[1:], channels=channels, **params))
    for shift, d in (((1, 0), d_a), ((0, 1), d_b)):
        if type(d) is not ad.Zero:
            shifted = tuple((i + shift[0], j + shift[1]) for i, j in channels)
            term = patch_eval_p.bind(*primals, channels=shifted, **params) * (d / c)[:, None, None]
            d_out = _add(d_out, term)
    return out, jnp.zeros_like(out) if d_out is None else d_out


def _add(x, y):
    return y if x is None else x + y


def _transpose(ct, *args, channels, n_groups, phantoms):
    t0, regular_rows, regular_sides, patch_info, groups, (patch, rot, a, b, c) = _split(args, n_groups)
    assert ad.is_undefined_primal(t0) and not ad.is_undefined_primal(a)
    n_rows, d = t0.aval.shape
    nones = (None,) * (len(args) - 1)
    if type(ct) is ad.Zero:
        return (ad.Zero(t0.aval),) + nones
    n = patch.shape[0]
    n_regular = regular_rows.shape[0]
    t0_ct = jnp.zeros((n_rows, d), ct.dtype)
    if n_regular:
        is_regular = patch < n_regular
        index = jnp.where(is_regular, patch, 0)
        bits = regular_sides[index] if phantoms else None
        ct_regular = jnp.where(is_regular[:, None, None], ct, 0.0)
        weights = sum(
            jnp.stack(_regular_weights(a, b, c, bits, order, phantoms), axis=1)[:, :, None] * ct_regular[:, r, None, :]
            for r, order in enumerate(channels)
        )  # (n, 16, d)
        if _materialise(n_regular, n):
            # One scatter of (16 d)-wide rows per point into the grid table, then the grids into the rows.
            grids_ct = jnp.zeros((n_regular, 16 * d), ct.dtype).at[index].add(
                weights.reshape(n, 16 * d), mode="promise_in_bounds")
            t0_ct = t0_ct.at[regular_rows.reshape(-1)].add(grids_ct.reshape(-1, d), mode="promise_in_bounds")
        else:
            t0_ct = t0_ct.at[regular_rows[index].reshape(-1)].add(weights.reshape(-1, d), mode="promise_in_bounds")
    inverse = jnp.asarray(_INVERSE_PERMUTATIONS)
    for (start, stop), (rows, tables) in zip(_group_ranges(regular_rows, groups), groups):

        def body(selection, valid, t0_ct, rows=rows, tables=tables, start=start):
            e, rr, slice_, weights = _irregular_selection(patch_info, rows, tables, start, patch, rot, a, b, c,
                                                          channels, selection)
            g = jnp.where(valid[:, None, None], ct[selection], 0.0)  # (B, C, d)
            grid_ct = jnp.einsum("bck,bcd->bkd", weights, g)  # in the cell's orientation
            frame_ct = jnp.take_along_axis(grid_ct, inverse[rr][:, :, None], axis=1)
            position = jnp.asarray([order == (0, 0) for order in channels], g.dtype)
            limit_ct = jnp.einsum("c,bcd->bd", position, g)[:, None]
            full = jnp.concatenate([frame_ct, limit_ct], axis=1)
            config_ct = jnp.einsum("bkw,bkd->bwd", tables[slice_].astype(ct.dtype), full)
            return t0_ct.at[rows[e].reshape(-1)].add(config_ct.reshape(-1, d), mode="promise_in_bounds")

        t0_ct = _chunks((patch >= start) & (patch < stop), body, t0_ct)
    return (t0_ct,) + nones


def _batch(args, dims, *, channels, n_groups, phantoms):
    params = dict(channels=channels, n_groups=n_groups, phantoms=phantoms)
    n_tables = _N_TABLES + 2 * n_groups
    t0_dim = dims[0]
    tables_batched = any(dim is not None for dim in dims[1:n_tables])
    queries_batched = any(dim is not None for dim in dims[n_tables:])
    if not tables_batched and not queries_batched:
        # A batch of control rows: fold it into the feature axis.
        t0 = jnp.moveaxis(args[0], t0_dim, -1)
        n_rows, d, size = t0.shape
        out = patch_eval_p.bind(t0.reshape(n_rows, d * size), *args[1:], **params)
        return out.reshape(out.shape[0], len(channels), d, size), 3
    if not tables_batched and t0_dim is None:
        # A batch of queries: fold it into the point axis.
        size = next(x.shape[dim] for x, dim in zip(args[n_tables:], dims[n_tables:]) if dim is not None)
        queries = [
            jnp.broadcast_to(x, (size,) + x.shape) if dim is None else jnp.moveaxis(x, dim, 0)
            for x, dim in zip(args[n_tables:], dims[n_tables:])
        ]
        n = queries[0].shape[1]
        out = patch_eval_p.bind(*args[:n_tables], *(q.reshape(-1) for q in queries), **params)
        return out.reshape(size, n, len(channels), out.shape[-1]), 0
    # Anything else (several control row sets with several query sets, batched topology): one at a time.
    moved = [None if dim is None else jnp.moveaxis(x, dim, 0) for x, dim in zip(args, dims)]

    def one(batched):
        it = iter(batched)
        call = [next(it) if m is not None else x for x, m in zip(args, moved)]
        return patch_eval_p.bind(*call, **params)

    return jax.lax.map(one, [m for m in moved if m is not None]), 0


patch_eval_p.def_impl(functools.partial(jax.jit, static_argnames=("channels", "n_groups", "phantoms"))(_impl))
patch_eval_p.def_abstract_eval(_abstract_eval)
mlir.register_lowering(patch_eval_p, mlir.lower_fun(_impl, multiple_results=False))
ad.primitive_jvps[patch_eval_p] = _jvp
ad.primitive_transposes[patch_eval_p] = _transpose
batching.primitive_batchers[patch_eval_p] = _batch
