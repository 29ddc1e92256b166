"""Ptex charts of a cage, their tiling by refined quads, and walking points across chart boundaries.

Every Ptex chart (`mesh.ptex_faces()`) is a unit square `(u, v)`: a quad face is one chart, an `n`-gon
(`n != 4`) has `n` charts, one per corner. After one refinement every chart is tiled by level-1 quads: the 4
children of a quad face (each a quarter of its chart) or the one child quad of an `n`-gon corner (its whole
chart). Level-`k` quads tile the charts the same way, `2^(k-1)` times finer in each direction.

Each refined quad carries an affine *frame* `(origin, ex, ey)` with `chart (u, v) = origin + s ex + t ey` for
its own coordinates `(s, t) in [0, 1]^2` (`s` along its first edge, `t` along its last edge, as the charts).

A point whose `(u, v)` leaves `[0, 1]^2` is walked across the level-1 quad mesh (all quads, manifold): it
crosses the side it left by, into the neighbouring quad at the same depth and mirrored position along the
shared side, until it lies inside a quad; on a boundary edge it is clamped. That quad's chart and frame give
its new `(chart, u, v)`. The map is continuous across every shared side, so a point on a chart boundary keeps
its surface position.
"""

import dataclasses

import numpy as np

from .._refinement.refine import refine
from .._topology.mesh import Mesh

__all__ = ["ChartAtlas"]

# Corners of the unit square in a quad's corner order: corner j of a chart or refined quad.
_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@dataclasses.dataclass(frozen=True)
class Frames:
    """Affine frames of refined quads in chart coordinates: `chart (u, v) = origin + s ex + t ey`."""

    chart: np.ndarray  # (n_quads,) int64
    origin: np.ndarray  # (n_quads, 2)
    ex: np.ndarray  # (n_quads, 2)
    ey: np.ndarray  # (n_quads, 2)

    def to_chart(self, quad: np.ndarray, st: np.ndarray) -> np.ndarray:
        """`(n, 2)` chart coordinates of local coordinates `st (n, 2)` in quads `quad (n,)`."""
        return self.origin[quad] + st[:, :1] * self.ex[quad] + st[:, 1:] * self.ey[quad]

    def to_local(self, quad: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """`(n, 2)` local coordinates in quads `quad (n,)` of chart coordinates `uv (n, 2)` (inverse frame)."""
        ex, ey = self.ex[quad], self.ey[quad]
        det = ex[:, 0] * ey[:, 1] - ex[:, 1] * ey[:, 0]
        d = uv - self.origin[quad]
        s = (d[:, 0] * ey[:, 1] - d[:, 1] * ey[:, 0]) / det
        t = (ex[:, 0] * d[:, 1] - ex[:, 1] * d[:, 0]) / det
        return np.stack([s, t], axis=1)


def level1_frames(mesh: Mesh) -> Frames:
    """Frames of the level-1 quads (one per base corner, in corner order)."""
    face = mesh.corner_face
    local = mesh.corner_local
    is_quad = mesh.face_sizes[face] == 4
    chart = np.where(is_quad, mesh.ptex_offsets[face], mesh.ptex_offsets[face] + local)
    j = np.where(is_quad, local, 0)
    corner = _SQUARE[j]
    quad_origin = corner
    quad_ex = 0.5 * (_SQUARE[(j + 1) % 4] - corner)
    quad_ey = 0.5 * (_SQUARE[(j + 3) % 4] - corner)
    q = is_quad[:, None]
    origin = np.where(q, quad_origin, 0.0)
    ex = np.where(q, quad_ex, np.array([1.0, 0.0]))
    ey = np.where(q, quad_ey, np.array([0.0, 1.0]))
    return Frames(chart.astype(np.int64), origin, ex, ey)


def refine_frames(frames: Frames) -> Frames:
    """Frames of the 4 children (`4 q + j`) of every quad of an all-quad level."""
    j = np.tile(np.arange(4), len(frames.chart))
    parent = np.repeat(np.arange(len(frames.chart)), 4)
    corner = _SQUARE[j]
    e1 = 0.5 * (_SQUARE[(j + 1) % 4] - corner)
    e2 = 0.5 * (_SQUARE[(j + 3) % 4] - corner)
    pex, pey = frames.ex[parent], frames.ey[parent]
    origin = frames.origin[parent] + corner[:, :1] * pex + corner[:, 1:] * pey
    ex = e1[:, :1] * pex + e1[:, 1:] * pey
    ey = e2[:, :1] * pex + e2[:, 1:] * pey
    return Frames(frames.chart[parent], origin, ex, ey)


class ChartAtlas:
    """The charts of `mesh`, the frames of its refined quads and the chart walk.

    **Attributes:** `mesh` (base cage), `level1` (the level-1 `Mesh`), `frames1` (level-1 `Frames`),
    `chart_face`, `chart_corner` (`mesh.ptex_faces()`), `chart_size` (base face size of each chart).
    """

    def __init__(self, mesh: Mesh, level1: Mesh | None = None):
        self.mesh = mesh
        self.level1 = level1 if level1 is not None else refine(mesh)[0]
        self.frames1 = level1_frames(mesh)
        self.chart_face, self.chart_corner = mesh.ptex_faces()
        self.chart_size = mesh.face_sizes[self.chart_face]
        self._twin = self.level1.corner_twin
        self._frames_cache = {1: self.frames1}

    @property
    def n_charts(self) -> int:
        return int(self.mesh.n_ptex_faces)

    def frames(self, level: int) -> Frames:
        """Frames of the level-`level` quads (`level >= 1`), in the order of `subdivision_operator`'s mesh."""
        if level < 1:
            raise ValueError(f"refined quads exist from level 1 on, got level {level}")
        if level not in self._frames_cache:
            self._frames_cache[level] = refine_frames(self.frames(level - 1))
        return self._frames_cache[level]

    def level1_quad(self, chart: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """`(n,)` the level-1 quad of each chart point (the quarter containing `uv` clamped to `[0, 1]^2`)."""
        face = self.chart_face[chart]
        base = self.mesh.face_offsets[face]
        c = np.clip(uv, 0.0, 1.0)
        right, top = c[:, 0] >= 0.5, c[:, 1] >= 0.5
        quarter = np.where(top, np.where(right, 2, 3), np.where(right, 1, 0))
        return np.where(self.chart_size[chart] == 4, base + quarter, base + self.chart_corner[chart])

    def walk(self, chart: np.ndarray, uv: np.ndarray, max_hops: int = 16) -> tuple[np.ndarray, np.ndarray]:
        """Moves chart points with `uv` outside `[0, 1]^2` to the chart they have walked into.

        **Arguments:** `chart (n,)` int, `uv (n, 2)` float.

        **Returns:** `(chart (n,), uv (n, 2))`, every `uv` in `[0, 1]^2`. Points inside their chart are
        returned unchanged; points stopped by a boundary edge (or by `max_hops`) are clamped.
        """
        chart = np.asarray(chart, dtype=np.int64).copy()
        uv = np.asarray(uv, dtype=np.float64).copy()
        outside = np.flatnonzero(~_inside(uv))
        if outside.size == 0:
            return chart, uv
        quad = self.level1_quad(chart[outside], uv[outside])
        st = self.frames1.to_local(quad, uv[outside])
        quad, st = self._walk_level1(quad, st, max_hops)
        chart[outside] = self.frames1.chart[quad]
        uv[outside] = np.clip(self.frames1.to_chart(quad, st), 0.0, 1.0)
        return chart, uv

    def _walk_level1(self, quad: np.ndarray, st: np.ndarray, max_hops: int) -> tuple[np.ndarray, np.ndarray]:
        for _ in range(max_hops):
            s, t = st[:, 0], st[:, 1]
            excess = np.stack([-t, s - 1.0, t - 1.0, -s], axis=1)  # outward depth past sides 0..3
            side = np.argmax(excess, axis=1)
            depth = excess[np.arange(len(side)), side]
            moving = depth > 0
            if not moving.any():
                break
            twin = self._twin[4 * quad + side]
            blocked = moving & (twin < 0)
            st[blocked] = np.clip(st[blocked], 0.0, 1.0)
            go = np.flatnonzero(moving & (twin >= 0))
            along = _along_side(st[go], side[go])
            quad[go] = twin[go] // 4
            st[go] = _enter_side(1.0 - along, depth[go], twin[go] % 4)
        return quad, np.clip(st, 0.0, 1.0)


def _inside(uv: np.ndarray) -> np.ndarray:
    return np.all((uv >= 0.0) & (uv <= 1.0), axis=1)


def _along_side(st: np.ndarray, side: np.ndarray) -> np.ndarray:
    """Position along side `side` (0..3) of the quad, in the side's direction (corner `side` to `side + 1`)."""
    s, t = st[:, 0], st[:, 1]
    return np.choose(side, [s, t, 1.0 - s, 1.0 - t])


def _enter_side(along: np.ndarray, depth: np.ndarray, side: np.ndarray) -> np.ndarray:
    """Local coordinates at `along` on side `side`, `depth` inward (the inverse of `_along_side`)."""
    s = np.choose(side, [along, 1.0 - depth, 1.0 - along, depth])
    t = np.choose(side, [depth, along, 1.0 - depth, 1.0 - along])
    return np.stack([s, t], axis=1)
