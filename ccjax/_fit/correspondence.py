"""`SurfaceSamples`: fixed sample sites on the refined level-`k` surface of a fit.

The sites (`per_side^2` cell centres of every level-`k` quad, as chart points) serve the fit twice: the
KD-tree over their surface positions gives every target a start `(chart, u, v)` within about half a level-`k`
quad of its closest point, from which `ccjax.project` finds the foot point on the exact limit surface
(`FitProblem.closest_points`, `FitProblem.nearest_samples`); and the centres of the level-1 quads carry the
coverage term (`problem.COVERAGE_LEVEL`), with the midpoints of the level-2 quads' sides on the surface's
boundary (`SurfaceSamples.on_boundary`).
"""

import numpy as np
from jaxtyping import Float, Int

from .._ptex import PtexCharts

__all__ = ["SurfaceSamples"]


class SurfaceSamples:
    """Fixed sample sites on the level-`levels` quads: `per_side^2` cell centres per quad.

    **Arguments:** `atlas` (the cage's `PtexCharts`), `levels` (`>= 1`), `per_side`, and optionally
    `holes`, `(n_charts,)` bool: charts without surface (hole faces), which get no sites.

    **Attributes:** `chart (m,)` int and `uv (m, 2)` of the sites, quad by quad in the order of the
    level-`levels` mesh.
    """

    chart: Int[np.ndarray, " m"]
    uv: Float[np.ndarray, "m 2"]

    def __init__(self, atlas: PtexCharts, levels: int, per_side: int = 2, holes: np.ndarray | None = None):
        frames = atlas.frames(levels)
        g = (np.arange(per_side) + 0.5) / per_side
        s, t = np.meshgrid(g, g, indexing="ij")
        local = np.stack([s.ravel(), t.ravel()], axis=1)  # (per_side^2, 2)
        n_quads = len(frames.chart)
        quad = np.repeat(np.arange(n_quads), len(local))
        st = np.tile(local, (n_quads, 1))
        self.chart, self.uv = _without_holes(frames.chart[quad], frames.to_chart(quad, st), holes)

    @classmethod
    def on_boundary(cls, atlas: PtexCharts, levels: int, holes: np.ndarray | None = None) -> "SurfaceSamples":
        """Sites on the surface's boundary curve instead: the midpoint of every side of a level-`levels` quad
        that lies on a boundary edge of the level-`levels` mesh (none for a closed cage)."""
        mesh = atlas.refined_mesh(levels)
        frames = atlas.frames(levels)
        corner = np.flatnonzero(mesh.is_boundary_edge[mesh.corner_edge])
        quad, local = mesh.corner_face[corner], mesh.corner_local[corner]
        ends = frames.corners()[quad]  # (b, 4, 2)
        uv = 0.5 * (ends[np.arange(len(quad)), local] + ends[np.arange(len(quad)), (local + 1) % 4])
        return cls._of(*_without_holes(frames.chart[quad], uv, holes))

    def joined(self, other: "SurfaceSamples") -> "SurfaceSamples":
        """These sites followed by `other`'s."""
        return self._of(np.concatenate([self.chart, other.chart]), np.concatenate([self.uv, other.uv]))

    @classmethod
    def _of(cls, chart: Int[np.ndarray, " m"], uv: Float[np.ndarray, "m 2"]) -> "SurfaceSamples":
        sites = cls.__new__(cls)
        sites.chart, sites.uv = chart, uv
        return sites

    def __len__(self) -> int:
        return len(self.chart)


def _without_holes(chart, uv, holes):
    """`(chart, uv)` without the sites on hole charts (`holes (n_charts,)` bool, or `None`)."""
    if holes is None:
        return chart, uv
    keep = ~np.asarray(holes, bool)[chart]
    return chart[keep], uv[keep]
