"""Per-point patch arithmetic shared by the device kernel (`jax.numpy`) and the host stencils (`numpy`).

Every function takes the array namespace `xp` first (`numpy` or `jax.numpy`), so host and device evaluate the
same formulas; none imports JAX. Points are `(s, t)` in a patch frame or `(a, b)` in a chart cell (see
`patches` for the conventions).
"""

import numpy as np

from .patches import INVERSE_ROTATIONS, ROTATIONS, grid_permutations

__all__ = [
    "CHANNELS",
    "SLOT_PERMUTATIONS",
    "bspline_weights",
    "channel_scale",
    "fold_phantoms",
    "from_frame",
    "sub_patch",
    "to_frame",
]

CHANNELS = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))  # derivative orders (u, v) of each output


def bspline_weights(xp, t, order: int) -> list:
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
    one = xp.ones_like(t)
    if order == 3:
        return [-one, 3.0 * one, -3.0 * one, one]
    return [0.0 * one] * 4


def fold_phantoms(xp, w: list, low_missing, high_missing) -> list:
    """Folds the weights of phantom control points into the points they are made of.

    A missing point `-1` is `2 P0 - P1`, a missing point `2` is `2 P1 - P0` (`patches.phantom_matrix`), so its
    weight moves to those points. `low_missing`, `high_missing`: 0/1 float arrays shaped like the weights
    (arithmetic rather than selects: cheaper in fused device loops).
    """
    w0, w1, w2, w3 = w
    return [w0 * (1.0 - low_missing), w1 + low_missing * 2.0 * w0 - high_missing * w3,
            w2 + high_missing * 2.0 * w3 - low_missing * w0, w3 * (1.0 - high_missing)]


def channel_scale(h, c, order: tuple[int, int]):
    """The factor of channel `order` of a patch of relative size `h` in a cell of `c` cells per unit:
    `h` for positions (`x = base + h B`), `c` for first derivatives, `c^o / h^(o - 1)` for order `o`."""
    o = order[0] + order[1]
    return h if o == 0 else (c if o == 1 else c**o / h ** (o - 1))


def to_frame(xp, a, b, rot):
    """`(s, t)` in a patch frame turned by `rot` quarter turns in its cell, from cell coordinates `(a, b)`."""
    r = xp.asarray(ROTATIONS, dtype=a.dtype)[rot]
    return r[..., 0] + r[..., 1] * a + r[..., 2] * b, r[..., 3] + r[..., 4] * a + r[..., 5] * b


def from_frame(xp, s, t, rot):
    """Cell coordinates `(a, b)` of frame coordinates `(s, t)` (the inverse of `to_frame`)."""
    r = xp.asarray(INVERSE_ROTATIONS, dtype=s.dtype)[rot]
    return r[..., 0] + r[..., 1] * s + r[..., 2] * t, r[..., 3] + r[..., 4] * s + r[..., 5] * t


def sub_patch(xp, s, t, n_max, binary_exponent=None):
    """The sub-patch of an irregular patch holding frame point `(s, t)` (irregular corner at the origin).

    Level `n = floor(-log2 max(s, t)) + 1` (`2^-n <= max(s, t) < 2^-(n-1)`), child `k` (1: `s` high, 2: both,
    3: `t` high); below `2^-n_max` the deep square. `s`, `t` must carry no gradient here (selection only).
    `binary_exponent(m)` gives `floor(log2 m)` of positive floats exactly (default: from `xp.frexp`).

    **Returns:** `(sub, h, s_shift, t_shift)`: the slice `3 (n - 1) + k - 1` of the patch's table (`3 n_max` for
    the deep square), the sub-patch size `2^-n`, and the offsets such that the sub-patch's own coordinates
    are `(s / h - s_shift, t / h - t_shift)`.
    """
    m = xp.maximum(s, t)
    positive = m > 0
    safe = xp.where(positive, m, 1.0)
    exponent = binary_exponent(safe) if binary_exponent is not None else xp.frexp(safe)[1] - 1
    level = xp.where(positive, xp.maximum(-exponent, 1), n_max + 1)
    deep = level > n_max
    level = xp.minimum(level, n_max)
    h = xp.ldexp(xp.ones_like(s), -level)
    s_high = s >= h
    t_high = t >= h
    k = xp.where(s_high, xp.where(t_high, 2, 1), 3)
    sub = xp.where(deep, 3 * n_max, 3 * (level - 1) + k - 1)
    s_shift = xp.where(~deep & s_high, 1.0, 0.0).astype(s.dtype)
    t_shift = xp.where(~deep & t_high & (k != 1), 1.0, 0.0).astype(s.dtype)
    return sub, h, s_shift, t_shift


SLOT_PERMUTATIONS = grid_permutations().astype(np.int32)
"""`(4, 16)`: `grid_cell[k] = grid_frame[perm[r, k]]` for a frame turned by `r` in its cell."""
