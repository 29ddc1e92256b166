"""The per-point patch contraction as one JAX primitive with hand-written JVP, transpose and batching rules.

`patch_sum(channels, table, grid, s, t, h)` is linear in `table` and polynomial in `(s, t)`. As a primitive,
its forward pass is the fast fused form (each channel gathers its 17 rows), its JVP adds channels for the
`(s, t)` derivatives, and its transpose w.r.t. `table` is one scatter-add of 17 d-wide rows per point (what
JAX would derive from the forward form is 17 scatters of narrow rows, or pads of the gathered block, both
several times slower). Batching folds a batch of tables into the trailing feature axis, and a batch of
queries into the point axis.
"""

import functools

import jax
import jax.numpy as jnp
from jax.extend.core import Primitive
from jaxtyping import Array, Float, Int
from jax.interpreters import ad, batching, mlir

__all__ = ["patch_sum"]

patch_sum_p = Primitive("ccjax_patch_sum")


def _bspline_weights(t: jax.Array, order: int) -> list:
    """The `order`-th derivative of the four uniform cubic B-spline basis functions (`[1, t, t^2, t^3] B`).

    **Returns:** four arrays shaped like `t` (zeros for `order > 3`).
    """
    if order == 0:
        t2 = t * t
        t3 = t2 * t
        s = 1.0 - t
        sixth = 1.0 / 6.0
        return [s * s * s * sixth, (3.0 * t3 - 6.0 * t2 + 4.0) * sixth,
                (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) * sixth, t3 * sixth]
    if order == 1:
        t2 = t * t
        s = 1.0 - t
        return [-0.5 * s * s, 1.5 * t2 - 2.0 * t, -1.5 * t2 + t + 0.5, 0.5 * t2]
    if order == 2:
        return [1.0 - t, 3.0 * t - 2.0, -3.0 * t + 1.0, t]
    one = jnp.ones_like(t)
    if order == 3:
        return [-one, 3.0 * one, -3.0 * one, one]
    return [0.0 * one] * 4


def _weights(s, t, h, c, order: tuple[int, int]) -> list:
    """The 17 row weights of channel `order` (16 control points, then the base point)."""
    ws, wt = _bspline_weights(s, order[0]), _bspline_weights(t, order[1])
    o = order[0] + order[1]
    scale = h if o == 0 else (c if o == 1 else c**o / h ** (o - 1))
    w = [ws[k // 4] * wt[k % 4] * scale for k in range(16)]
    w.append(jnp.ones_like(s) if o == 0 else jnp.zeros_like(s))
    return w


def patch_sum(
    channels: tuple[tuple[int, int], ...],
    table: Float[Array, "n_grids 17 d"],
    grid: Int[Array, " n"],
    s: Float[Array, " n"],
    t: Float[Array, " n"],
    h: Float[Array, " n"],
    c: Float[Array, " n"],
) -> Float[Array, "n channels d"]:
    """Partial derivatives of bicubic patches at one point each.

    **Arguments:**

    - `channels`: the derivative orders `(i, j)` to compute (static).
    - `table`: `(n_grids, 17, d)`, one patch per grid: `x = base + h B(s', t')`, `B` the uniform bicubic
      B-spline of the control points `table[g, :16]`, `base = table[g, 16]`.
    - `grid`: `(n,)`, the patch of each point.
    - `s`, `t`: `(n,)`, its local parameters `(s', t')`.
    - `h`: `(n,)`, the patch's size relative to its cell (1 for regular patches; `2^-n` for level-`n`
      sub-patches, stored as offsets from the limit point scaled by `2^n`).
    - `c`: `(n,)`, the number of cells per unit of the parameters the derivatives refer to.

    **Returns:** `(n, len(channels), d)`. Channel `(i, j)` is `h^(1 - o) c^o d^o B / ds'^i dt'^j` (`o = i + j`;
    plus `base` for `(0, 0)`): the derivative in the outer parameters when `s'` is aligned with them. So the
    derivative of channel `(i, j)` in `s'` is `h / c` times channel `(i + 1, j)`.
    """
    return patch_sum_p.bind(table, grid, s, t, h, c, channels=tuple(channels))


def _impl(table, grid, s, t, h, c, *, channels):
    out = []
    for r, order in enumerate(channels):
        w = _weights(s, t, h, c, order)
        # Each channel gathers its own rows, so that XLA fuses gather and sum into one loop per channel.
        # Identical gathers would be merged and then materialised (shared by the channels), 2-3x slower:
        # the clamp bound, never reached, differs per channel to keep them distinct.
        index = jnp.minimum(grid, table.shape[0] - 1 + r)
        out.append(sum(w[k][:, None] * table[:, k, :][index] for k in range(17) if not (k == 16 and sum(order))))
    return jnp.stack(out, axis=1)


def _abstract_eval(table, grid, s, t, h, c, *, channels):
    return jax.core.ShapedArray((grid.shape[0], len(channels), table.shape[2]), table.dtype)


def _jvp(primals, tangents, *, channels):
    table, grid, s, t, h, c = primals
    d_table, _, d_s, d_t, _, _ = tangents
    out = patch_sum_p.bind(table, grid, s, t, h, c, channels=channels)
    d_out = None
    if type(d_table) is not ad.Zero:
        d_out = _add(d_out, patch_sum_p.bind(d_table, grid, s, t, h, c, channels=channels))
    for shift, d in (((1, 0), d_s), ((0, 1), d_t)):
        if type(d) is not ad.Zero:
            shifted = tuple((i + shift[0], j + shift[1]) for i, j in channels)
            term = patch_sum_p.bind(table, grid, s, t, h, c, channels=shifted) * (h / c * d)[:, None, None]
            d_out = _add(d_out, term)
    return out, jnp.zeros_like(out) if d_out is None else d_out


def _add(a, b):
    return b if a is None else a + b


def _transpose(ct, table, grid, s, t, h, c, *, channels):
    assert ad.is_undefined_primal(table) and not ad.is_undefined_primal(s)
    shape = table.aval.shape
    n_grids, width, d = shape
    if type(ct) is ad.Zero:
        return (ad.Zero(table.aval), None, None, None, None, None)
    # One scatter of (17 d)-wide rows per point (17 narrow scatters would be several times slower).
    contributions = sum(
        jnp.stack(_weights(s, t, h, c, order), axis=1)[:, :, None] * ct[:, r, None, :] for r, order in enumerate(channels)
    ).reshape(grid.shape[0], width * d)
    table_ct = jnp.zeros((n_grids, width * d), ct.dtype).at[grid].add(contributions, mode="promise_in_bounds")
    return (table_ct.reshape(shape), None, None, None, None, None)


def _batch(args, dims, *, channels):
    table, *queries = args
    dt, *query_dims = dims
    queries_batched = any(dim is not None for dim in query_dims)
    if not queries_batched:
        # A batch of tables: fold it into the feature axis.
        table = jnp.moveaxis(table, dt, -1)
        n_grids, width, d, b = table.shape
        out = patch_sum_p.bind(table.reshape(n_grids, width, d * b), *queries, channels=channels)
        return out.reshape(out.shape[0], len(channels), d, b), 3
    size = next(x.shape[dim] for x, dim in zip(queries, query_dims) if dim is not None)
    grid, *rest = (
        jnp.broadcast_to(x, (size,) + x.shape) if dim is None else jnp.moveaxis(x, dim, 0)
        for x, dim in zip(queries, query_dims)
    )
    n = grid.shape[1]
    if dt is not None:
        table = jnp.moveaxis(table, dt, 0)
        grid = grid + (jnp.arange(size, dtype=grid.dtype) * table.shape[1])[:, None]
        table = table.reshape((-1,) + table.shape[2:])
    out = patch_sum_p.bind(table, grid.reshape(-1), *(x.reshape(-1) for x in rest), channels=channels)
    return out.reshape(size, n, len(channels), out.shape[-1]), 0


patch_sum_p.def_impl(functools.partial(jax.jit, static_argnames="channels")(_impl))
patch_sum_p.def_abstract_eval(_abstract_eval)
mlir.register_lowering(patch_sum_p, mlir.lower_fun(_impl, multiple_results=False))
ad.primitive_jvps[patch_sum_p] = _jvp
ad.primitive_transposes[patch_sum_p] = _transpose
batching.primitive_batchers[patch_sum_p] = _batch
