"""Closest points on the limit surface: a KD-tree over the refined level-`k` surface, then Newton in `(u, v)`.

Stage 1 samples the limit surface on a regular grid of every level-`k` quad (`per_side^2` cell centres per
quad, evaluated exactly) and finds each target's nearest sample with `scipy.spatial.cKDTree`: a start
`(chart, u, v)` within about half a level-`k` quad of the closest point.

Stage 2 refines every start by damped Gauss-Newton steps on `|S(chart, u, v) - x|^2` with the exact
evaluator (steps accepted only where they bring the point closer; points leaving their chart are walked into
the neighbouring chart), so the result is the foot point on the limit surface itself, not on a tessellation.
"""

from collections.abc import Callable

import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

from .._ptex import PtexCharts

__all__ = ["SurfaceSamples", "closest_points", "project_points"]


Evaluate = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class SurfaceSamples:
    """Fixed sample sites on the level-`levels` quads: `per_side^2` cell centres per quad.

    **Arguments:** `atlas` (the cage's `PtexCharts`), `levels` (`>= 1`), `per_side`.

    **Attributes:** `chart (m,)` int and `uv (m, 2)` of the sites, quad by quad in the order of the
    level-`levels` mesh.
    """

    chart: Int[np.ndarray, " m"]
    uv: Float[np.ndarray, "m 2"]

    def __init__(self, atlas: PtexCharts, levels: int, per_side: int = 2):
        frames = atlas.frames(levels)
        g = (np.arange(per_side) + 0.5) / per_side
        s, t = np.meshgrid(g, g, indexing="ij")
        local = np.stack([s.ravel(), t.ravel()], axis=1)  # (per_side^2, 2)
        n_quads = len(frames.chart)
        quad = np.repeat(np.arange(n_quads), len(local))
        st = np.tile(local, (n_quads, 1))
        self.chart = frames.chart[quad]
        self.uv = frames.to_chart(quad, st)

    def __len__(self) -> int:
        return len(self.chart)


def closest_points(
    evaluate: Evaluate, targets: Float[np.ndarray, "n 3"], samples: SurfaceSamples, atlas: PtexCharts, *,
    newton_steps: int = 5,
):
    """Foot points on the limit surface of `targets (n, 3)` (see the module docs).

    **Arguments:**

    - `evaluate`: `evaluate(chart, uv) -> (position, du, dv)` (numpy, `(m, 3)` each), the current surface.
    - `targets`: `(n, 3)` points.
    - `samples`: the KD-tree's sample sites; `atlas`: the charts (for the walk).
    - `newton_steps`: Newton steps after the nearest sample.

    **Returns:** `(chart (n,), uv (n, 2), position (n, 3), du (n, 3), dv (n, 3))`.
    """
    site_position = evaluate(samples.chart, samples.uv)[0]
    _, nearest = cKDTree(site_position).query(targets, workers=-1)
    chart, uv = samples.chart[nearest].copy(), samples.uv[nearest].copy()
    return project_points(evaluate, targets, chart, uv, atlas, steps=newton_steps)


def project_points(
    evaluate: Evaluate, targets: Float[np.ndarray, "n 3"], chart: Int[np.ndarray, " n"], uv: Float[np.ndarray, "n 2"],
    atlas: PtexCharts, *, steps: int = 5, max_step: float = 0.5,
):
    """Damped Gauss-Newton refinement of foot points `(chart, uv)` of `targets` (see the module docs).

    **Arguments:** `evaluate` (as `closest_points`), `targets (n, 3)`, the starts `chart (n,)`, `uv (n, 2)`,
    `atlas`, the number of `steps` and the largest step in `(u, v)` (`max_step`).

    **Returns:** `(chart (n,), uv (n, 2), position (n, 3), du (n, 3), dv (n, 3))`; each point's distance
    never grows.
    """
    position, du, dv = evaluate(chart, uv)
    error = np.linalg.norm(position - targets, axis=1)
    damping = np.full(len(targets), 1e-3)
    for _ in range(steps):
        r = position - targets
        gu, gv = np.sum(du * r, axis=1), np.sum(dv * r, axis=1)
        a, b, c = np.sum(du * du, axis=1), np.sum(du * dv, axis=1), np.sum(dv * dv, axis=1)
        shift = damping * (a + c) + 1e-30
        a, c = a + shift, c + shift
        det = a * c - b * b
        step = -np.stack([c * gu - b * gv, a * gv - b * gu], axis=1) / det[:, None]
        step *= np.minimum(1.0, max_step / np.maximum(np.abs(step).max(axis=1), 1e-30))[:, None]
        cand_chart, cand_uv = atlas.walk(chart, uv + step)
        cand_position, cand_du, cand_dv = evaluate(cand_chart, cand_uv)
        cand_error = np.linalg.norm(cand_position - targets, axis=1)
        better = cand_error < error
        chart = np.where(better, cand_chart, chart)
        uv = np.where(better[:, None], cand_uv, uv)
        position = np.where(better[:, None], cand_position, position)
        du = np.where(better[:, None], cand_du, du)
        dv = np.where(better[:, None], cand_dv, dv)
        error = np.where(better, cand_error, error)
        damping = np.where(better, np.maximum(damping * 0.1, 1e-9), damping * 10.0)
    return chart, uv, position, du, dv
