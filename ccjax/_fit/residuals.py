"""Residuals of cage fits and robust (IRLS) weights.

Surface points are evaluated with the exact limit evaluator at `uv` clamped to the chart, extended to the
first order outside it: `S(uv) ~ S(uv0) + S_u(uv0) (u - u0) + S_v(uv0) (v - v0)`, `uv0 = clamp(uv)` held
constant. Inside the chart that is the exact value with exact first derivatives in `(u, v)`; outside it is
the tangent-plane extension, defined everywhere (the solver may step past a chart edge before the points
are walked into the neighbouring chart). Holding `uv0` constant (a stop-gradient) keeps forward mode first
order: no second derivatives of the evaluator are traced.
"""

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["ROBUST_LOSSES", "robust_objective", "robust_scale", "robust_weights", "surface_points"]

ROBUST_LOSSES = (None, "huber", "cauchy")


def surface_points(evaluator, points, chart, uv):
    """`(n, 3)` limit positions at `(chart, uv)`, differentiable in `points` and `uv` (see the module docs).

    **Arguments:** `evaluator` (a `ccjax.LimitEvaluator`), control `points (V, 3)`, `chart (n,)` int,
    `uv (n, 2)` (may leave `[0, 1]^2`).

    The derivative in `points` is exact inside the chart (outside it omits the change of the tangents, a
    Gauss-Newton-sized approximation); the derivative in `uv` is the exact tangent frame at the clamped point.
    Only the position is differentiated through the evaluator, which keeps compiled solves small.
    """
    anchor = jax.lax.stop_gradient(jnp.clip(uv, 0.0, 1.0))
    position = evaluator(points, chart, anchor[:, 0], anchor[:, 1])
    _, du, dv = evaluator.evaluate(jax.lax.stop_gradient(points), chart, anchor[:, 0], anchor[:, 1], derivatives=1)
    offset = uv - anchor
    return position + du * offset[:, :1] + dv * offset[:, 1:]


def robust_weights(distances: np.ndarray, loss: str | None, scale: float) -> np.ndarray:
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
    raise ValueError(f"robust must be one of {ROBUST_LOSSES}, got {loss!r}")


def robust_scale(distances: np.ndarray, floor: float) -> float:
    """Scale of the robust loss: `2.5 x 1.4826 x median distance` (a MAD-style inlier bound), at least `floor`."""
    return float(max(2.5 * 1.4826 * np.median(distances), floor))


def robust_objective(distances: np.ndarray, loss: str | None, scale: float) -> np.ndarray:
    """Per-point robust energy `rho(e)` with `rho(e) = e^2 / 2` near 0 (the value IRLS decreases)."""
    e = np.asarray(distances, dtype=np.float64)
    if loss is None:
        return 0.5 * e**2
    if loss == "huber":
        return np.where(e <= scale, 0.5 * e**2, scale * (e - 0.5 * scale))
    return 0.5 * scale**2 * np.log1p((e / scale) ** 2)
