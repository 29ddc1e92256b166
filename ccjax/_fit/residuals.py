"""Residuals of cage fits (device) and robust (IRLS) weights (host).

Surface points are evaluated with the exact limit evaluator at `uv` clamped to the chart, `TANGENT_INSET` inside
its sides, extended to first order from there: `S(uv) ~ S(uv0) + S_u(uv0) (u - u0) + S_v(uv0) (v - v0)`,
`uv0 = clamp(uv)` held constant. Inside the chart (but for a band of `TANGENT_INSET` along its sides) that is the
exact value with exact first derivatives in `(u, v)`; beyond, it is the tangent-plane extension, defined everywhere
(the solver may step past a chart edge before the points are walked into the neighbouring chart), along tangents
that stay bounded at extraordinary corners. Holding `uv0` constant (a stop-gradient) keeps forward mode first
order: no second derivatives of the evaluator are traced.

Both methods share the cage-only residuals of one outer iteration (`cage_residuals`): the smoothness term, the
pull toward the start and the optional coverage term, from a `Round` (the device data of that iteration) and
the fit's `FitConstants`.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._errors import InputError
from .._limit.evaluator import LimitEvaluator
from .padded_rows import PaddedRows

__all__ = [
    "ROBUST_LOSSES",
    "TANGENT_INSET",
    "TANGENT_WEIGHT",
    "Coverage",
    "FitConstants",
    "Round",
    "cage_residuals",
    "inset_anchor",
    "plane",
    "robust_objective",
    "robust_scale",
    "robust_weights",
    "surface_points",
]

ROBUST_LOSSES = (None, "huber", "cauchy")
TANGENT_WEIGHT = 0.05  # point-to-plane keeps 5% of the tangential error, so the cage cannot slide freely


class FitConstants(eqx.Module):
    """The device data that stay fixed during a fit (a pytree: passed to the jitted solves as an argument).

    **Arguments:**

    - `evaluator`: the cage's `LimitEvaluator` (or a Module with the same `__call__` / `evaluate`).
    - `thin_plate`: the smoothness residual map of the cage, `(n_refined, V)` (`regularizers.py`).
    - `targets`: `(n, 3)` normalised target points.
    - `cage`: `(V, 3)` normalised starting cage (the pull's anchor).
    """

    evaluator: LimitEvaluator
    thin_plate: PaddedRows
    targets: Float[Array, "n 3"]
    cage: Float[Array, "V 3"]


class Coverage(NamedTuple):
    """Surface -> scan residual data at `m` fixed sites: `rows`, the sites' limit positions as sparse rows
    over the cage (`(m, V)`: the surface at a fixed `(chart, uv)` is linear in the cage, so the term needs no
    evaluator inside the solves), the point each site is pulled to along its normal (its nearest target, corrected
    for the surface's curvature: `FitProblem.coverage`), the surface normal there and the square root of each
    site's weight. The residual is point-to-plane: `sqrt_weight (normal . (S - nearest))`, `(m,)`."""

    rows: PaddedRows
    nearest: Float[Array, "m 3"]
    normal: Float[Array, "m 3"]
    sqrt_weight: Float[Array, " m"]


class Round(NamedTuple):
    """The device data of one outer iteration, shared by both methods.

    `positions (V, 3)` is the cage at the start of the iteration (the solves step from it, in variables scaled
    by `scales (V,)`), `chart (n,)` and `uv (n, 2)` the current foot points, `sqrt_weight (n,)` the square
    roots of the robust weights, `sqrt_smoothness` and `sqrt_pull` those of the regularisation weights, and
    `coverage` the surface -> scan term (`None` without one).
    """

    positions: Float[Array, "V 3"]
    chart: Int[Array, " n"]
    uv: Float[Array, "n 2"]
    sqrt_weight: Float[Array, " n"]
    sqrt_smoothness: Float[Array, ""]
    sqrt_pull: Float[Array, ""]
    scales: Float[Array, " V"]
    coverage: Coverage | None


TANGENT_INSET = 1e-3
"""The fit's surface model evaluates the limit surface at `(u, v)` clamped at least this far inside the chart and
extends it to first order from there (`surface_points`, `jacobian.probed_surface_points`). At a chart corner on an
extraordinary vertex of valence 5 or more, Catmull-Clark's derivatives in the chart's `(u, v)` are unbounded (they
grow like `(2 lambda)^level`, `lambda > 1/2` the subdominant eigenvalue): on the bunny a step that left a chart by
0.017 past such a corner was extended along a tangent 25,000 times longer than at its start, raised the objective
70,000-fold and was rejected, and each rejection shrank the trust region. Inset by 1e-3, the tangents stay within a
few times their size elsewhere, and the model leaves the surface by about `1e-3` of a face's size where it is
smooth (more at such a corner, but over `1e-6` of a face's area). The bunny's fit at 500 faces (`fit_cage` from the
same cage) took 18 rounds instead of 37, to 0.109% RMS instead of 0.124% (`benchmarks/RESULTS.md`, section
Scans)."""


def inset_anchor(uv: Float[Array, "n 2"]) -> Float[Array, "n 2"]:
    """`uv` clamped to `[TANGENT_INSET, 1 - TANGENT_INSET]^2`, without gradient: where the fit's surface model
    evaluates the surface and its tangents, and extends them to first order from (`surface_points`,
    `jacobian.probed_surface_points`)."""
    return jax.lax.stop_gradient(jnp.clip(uv, TANGENT_INSET, 1.0 - TANGENT_INSET))


def surface_points(
    evaluator: LimitEvaluator,
    points: Float[Array, "V 3"],
    chart: Int[Array, " n"],
    uv: Float[Array, "n 2"],
    *,
    tangents: bool = False,
) -> Float[Array, "n 3"] | tuple[Float[Array, "n 3"], Float[Array, "n 3"], Float[Array, "n 3"]]:
    """`(n, 3)` limit positions at `(chart, uv)`, differentiable in `points` and `uv` (see the module docs).

    **Arguments:** `evaluator` (a `ccjax.LimitEvaluator`), control `points (V, 3)`, `chart (n,)` int,
    `uv (n, 2)` (may leave `[0, 1]^2`); `tangents`: also return the tangents `(du, dv)` at the clamped
    point, the exact derivatives of the positions in `uv` (constants: no gradient flows through them).

    `uv` is clamped to `[TANGENT_INSET, 1 - TANGENT_INSET]^2` and the surface extended to first order from there.
    The derivative in `points` is exact at the clamped point (away from it, it omits the change of the tangents, a
    Gauss-Newton-sized approximation); the derivative in `uv` is the exact tangent frame at the clamped point.
    Only the position is differentiated through the evaluator, which keeps compiled solves small.
    """
    anchor = inset_anchor(uv)
    position = evaluator(points, chart, anchor[:, 0], anchor[:, 1])
    _, du, dv = evaluator.evaluate(jax.lax.stop_gradient(points), chart, anchor[:, 0], anchor[:, 1], derivatives=1)
    offset = uv - anchor
    position = position + du * offset[:, :1] + dv * offset[:, 1:]
    return (position, du, dv) if tangents else position


def plane(
    d: Float[Array, "n 3"], normal: Float[Array, "n 3"], sqrt_tangent: Float[Array, ""]
) -> Float[Array, "n 3"]:
    """Point-to-plane residual of offsets `d` with a share `sqrt_tangent^2` of the tangential error kept."""
    along = jnp.sum(d * normal, axis=1, keepdims=True) * normal
    return along + sqrt_tangent * (d - along)


def cage_residuals(
    constants: FitConstants, data: Round, positions: Float[Array, "V 3"]
) -> tuple[Float[Array, "n_refined 3"], Float[Array, "V 3"], Float[Array, " m"] | None]:
    """The cage-only residuals `(smoothness, pull, coverage)` of `positions` (`coverage`, `(m,)`, is `None`
    when the round has none), each weighted by the square root of its weight."""
    smooth = data.sqrt_smoothness * constants.thin_plate(positions)
    pull = data.sqrt_pull * (positions - constants.cage)
    coverage = data.coverage
    if coverage is None:
        return smooth, pull, None
    along = jnp.sum((coverage.rows(positions) - coverage.nearest) * coverage.normal, axis=1)
    return smooth, pull, coverage.sqrt_weight * along


def robust_weights(distances: Float[np.ndarray, " n"], loss: str | None, scale: float) -> Float[np.ndarray, " n"]:
    """IRLS weights `rho'(e) / e` normalised so inliers weigh 1.

    `huber`: 1 up to `scale`, then `scale / e`; `cauchy`: `1 / (1 + (e / scale)^2)`; `None`: all 1.
    """
    e = np.asarray(distances, dtype=np.float64)
    if loss is None:
        return np.ones_like(e)
    if loss == "huber":
        return np.where(e <= scale, 1.0, scale / np.maximum(e, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (e / scale) ** 2)
    raise InputError(f"robust must be one of {ROBUST_LOSSES}, got {loss!r}")


def robust_scale(distances: Float[np.ndarray, " n"], floor: float) -> float:
    """Scale of the robust loss: `2.5 x 1.4826 x median distance` (a MAD-style inlier bound), at least `floor`."""
    return float(max(2.5 * 1.4826 * np.median(distances), floor))


def robust_objective(distances: Float[np.ndarray, " n"], loss: str | None, scale: float) -> Float[np.ndarray, " n"]:
    """Per-point robust energy `rho(e)` with `rho(e) = e^2 / 2` near 0 (the value IRLS decreases)."""
    e = np.asarray(distances, dtype=np.float64)
    if loss is None:
        return 0.5 * e**2
    if loss == "huber":
        return np.where(e <= scale, 0.5 * e**2, scale * (e - 0.5 * scale))
    return 0.5 * scale**2 * np.log1p((e / scale) ** 2)
