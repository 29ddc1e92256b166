"""Ptex charts of a cage: where every refined face lies in its chart, chart lookups and walking across charts.

Every Ptex chart (`Mesh.ptex_faces()`, OpenSubdiv's `Far::PtexIndices`) is a unit square `(u, v)`. A quad face
is one chart, `u` along its first edge (corner 0 to 1), `v` along its last edge (corner 0 to 3). An `n`-gon
(`n != 4`) has `n` charts, one per corner `j`: the child quad `(corner j, midpoint of edge j, face centre,
midpoint of edge j - 1)` of the first refinement, `u` toward the midpoint of edge `j`, `v` toward the midpoint
of edge `j - 1` (as `Bfr::Parameterization`'s normalised sub-face coordinates).

Refinement (child quad `c` of a level-`l` mesh belongs to its parent corner `c`, see `refine`) tiles the
charts: from level 1 on every face is a quad in exactly one chart, the quads of a quad chart form a
`2^l x 2^l` grid, those of an `n`-gon's chart a `2^(l-1) x 2^(l-1)` grid. Each face carries a *frame*: its own
coordinates `(s, t) in [0, 1]^2` (`s` along its first edge, `t` along its last edge) map to chart coordinates

    uv = origin + 2^-depth R_rot (s, t),

`R_r` the rotation by `r` quarter turns counter-clockwise. The child quad of parent corner `k` (in a face whose
frame is at corner 0) has its origin at the parent's corner `k` and its frame turned by `k` quarter turns.

A point whose `(u, v)` leaves `[0, 1]^2` is walked across the level-1 quads (all quads, manifold): it crosses
the side it left by into the neighbouring quad, at the same depth and the mirrored position along the shared
side, until it lies inside a quad; at a boundary edge it is clamped. The map is continuous across every shared
side, so a point on a chart boundary keeps its surface position.
"""

import dataclasses
from collections.abc import Sequence

import numpy as np
from jaxtyping import Bool, Float, Int

from ._refinement.refine import refine
from ._refinement.rules import INFINITE_SHARPNESS
from ._topology.mesh import Mesh

__all__ = ["CORNERS", "Frames", "PtexCharts", "WalkTables", "rotate", "walk_hop"]

# Corner k of the unit square (a chart's or a quad's corner order).
CORNERS = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.int64)


_COS = np.array([1, 0, -1, 0], dtype=np.int64)
_SIN = np.array([0, 1, 0, -1], dtype=np.int64)


def rotate(xp, vec, r):
    """Rotates 2-vectors `vec (..., 2)` by `r` (broadcastable) quarter turns counter-clockwise, exactly.

    `xp` is the array namespace (`numpy` or `jax.numpy`)."""
    x, y = vec[..., 0], vec[..., 1]
    r = r % 4
    c, s = xp.asarray(_COS)[r].astype(x.dtype), xp.asarray(_SIN)[r].astype(x.dtype)
    return xp.stack([c * x - s * y, s * x + c * y], axis=-1)


def _rotate(vec, r):
    return rotate(np, np.asarray(vec), np.asarray(r))


def walk_hop(xp, twin, quad, st):
    """One step of the walk across level-1 quads (see the module docstring), for every point at once.

    **Arguments:** `xp` (`numpy` or `jax.numpy`); `twin (4 n_quads,)`, the level-1 corner twins (-1 where a
    side may not be crossed); `quad (n,)`, the level-1 quads; `st (n, 2)`, the points in their local
    coordinates.

    **Returns:** `(quad, st, moving)`: the points moved across the side they left by (by the same depth,
    mirrored along the side) or clamped at a side that may not be crossed; `moving`, which had left.
    """
    s, t = st[..., 0], st[..., 1]
    excess = xp.stack([-t, s - 1.0, t - 1.0, -s], axis=-1)  # outward depth past sides 0..3
    side = xp.argmax(excess, axis=-1)
    depth = xp.max(excess, axis=-1)
    moving = depth > 0
    across = twin[4 * quad + side]
    blocked = moving & (across < 0)
    go = moving & (across >= 0)
    along = xp.take_along_axis(xp.stack([s, t, 1.0 - s, 1.0 - t], axis=-1), side[..., None], axis=-1)[..., 0]
    entered = _enter_side(xp, 1.0 - along, depth, across % 4)
    st = xp.where(go[..., None], entered, xp.where(blocked[..., None], xp.clip(st, 0.0, 1.0), st))
    quad = xp.where(go, across // 4, quad)
    return quad, st, moving


@dataclasses.dataclass(frozen=True)
class Frames:
    """Where each face of one refinement level lies in its Ptex chart: `uv = origin + 2^-depth R_rot (s, t)`.

    **Attributes:**

    - `chart`: `Int[np.ndarray, "n_faces"]`, the face's chart; -1 for level-0 faces that are not quads (their
      charts start at level 1).
    - `origin`: `Float[np.ndarray, "n_faces 2"]`, chart coordinates of the face's corner 0.
    - `rot`: `Int[np.ndarray, "n_faces"]` in `0..3`, quarter turns from the chart's axes to the face's.
    - `depth`: `Int[np.ndarray, "n_faces"]`, the face spans `2^-depth` of its chart's side.
    """

    chart: Int[np.ndarray, " n_faces"]
    origin: Float[np.ndarray, "n_faces 2"]
    rot: Int[np.ndarray, " n_faces"]
    depth: Int[np.ndarray, " n_faces"]

    def to_chart(self, quad: Int[np.ndarray, " n"], st: Float[np.ndarray, "n 2"]) -> Float[np.ndarray, "n 2"]:
        """Chart coordinates of local coordinates `st (n, 2)` in faces `quad (n,)`."""
        h = 0.5 ** self.depth[quad]
        return self.origin[quad] + h[:, None] * _rotate(st, self.rot[quad])

    def to_local(self, quad: Int[np.ndarray, " n"], uv: Float[np.ndarray, "n 2"]) -> Float[np.ndarray, "n 2"]:
        """Local coordinates in faces `quad (n,)` of chart coordinates `uv (n, 2)` (the inverse of `to_chart`)."""
        scale = 2.0 ** self.depth[quad]
        return scale[:, None] * _rotate(uv - self.origin[quad], -self.rot[quad])

    def corners(self) -> Float[np.ndarray, "n_faces 4 2"]:
        """Chart coordinates of each face's four corners (in the face's corner order)."""
        h = 0.5**self.depth
        corners = _rotate(CORNERS[None, :, :].astype(np.float64), self.rot[:, None])
        return self.origin[:, None, :] + h[:, None, None] * corners

    def cells(self) -> Int[np.ndarray, "n_faces 2"]:
        """Each face's cell `(i, j)` in its chart's `2^depth x 2^depth` grid (`i` along `u`)."""
        h = 0.5**self.depth
        centre = self.origin + h[:, None] * _rotate(np.full((len(h), 2), 0.5), self.rot)
        return np.floor(centre / h[:, None]).astype(np.int64)

    def take(self, faces: Int[np.ndarray, " k"]) -> "Frames":
        """The frames of some faces (`faces`, indices), in that order."""
        return Frames(self.chart[faces], self.origin[faces], self.rot[faces], self.depth[faces])

    def children(self) -> "Frames":
        """The frames of the child quads of these faces when they are all quads in charts (refinement levels
        from 1 on, or any subset of their faces): child `c` is the quad of face `c // 4` at its corner `c % 4`."""
        n = 4 * len(self.chart)
        face, local = np.arange(n) // 4, np.arange(n) % 4
        return _child_frames(self, face, local, np.ones(n, dtype=bool), 0)


def _base_frames(mesh: Mesh) -> Frames:
    """Level 0: quads are their own charts (frame at corner 0); other faces get chart -1."""
    n = mesh.n_faces
    chart = np.where(mesh.face_sizes == 4, mesh.ptex_offsets[:-1], -1)
    return Frames(chart, np.zeros((n, 2)), np.zeros(n, np.int64), np.zeros(n, np.int64))


def _child_frames(frames: Frames, face, local, quad_parent, ptex_first) -> Frames:
    """Frames of the child quads of parent corners (of faces `face`, local index `local`)."""
    h = 0.5 ** frames.depth[face]
    offset = _rotate(CORNERS[np.minimum(local, 3)].astype(np.float64), frames.rot[face])
    origin = frames.origin[face] + h[:, None] * offset
    chart = np.where(quad_parent, frames.chart[face], ptex_first + local)
    origin = np.where(quad_parent[:, None], origin, 0.0)
    rot = np.where(quad_parent, (frames.rot[face] + local) % 4, 0)
    depth = np.where(quad_parent, frames.depth[face] + 1, 0)
    return Frames(chart, origin, rot, depth)


class PtexCharts:
    """The Ptex charts of a cage: frames of its refined faces, point lookups and the chart walk (host, numpy).

    **Arguments:**

    - `mesh`: the cage.
    - `refined`: the meshes of levels `1, 2, ...` of `mesh` when already built (`hierarchy(mesh, k).meshes[1:]`);
      they are reused, and further levels are refined when a method needs them.

    **Attributes:** `mesh`; `n_charts`; `chart_face`, `chart_corner`: `Int[np.ndarray, "n_charts"]`, the base
    face of each chart and its corner in that face (0 for quads), as `mesh.ptex_faces()`.

    Every method takes chart points as `chart: Int[np.ndarray, "n"]` and `uv: Float[np.ndarray, "n 2"]`.
    """

    def __init__(self, mesh: Mesh, *, refined: Sequence[Mesh] = ()):
        self.mesh = mesh
        self.chart_face, self.chart_corner = mesh.ptex_faces()
        self._meshes = [mesh, *refined]
        self._frames = {0: _base_frames(mesh)}
        self._lookups = {}

    @property
    def n_charts(self) -> int:
        return int(self.mesh.n_ptex_faces)

    def refined_mesh(self, level: int) -> Mesh:
        """The level-`level` mesh of the cage (built on first use and kept), whose faces `frames(level)` place."""
        return self._mesh(level)

    def frames(self, level: int) -> Frames:
        """Frames of the faces of the level-`level` mesh (`level >= 0`), in the order of `hierarchy`'s meshes."""
        if isinstance(level, bool) or int(level) != level or level < 0:
            raise ValueError(f"level must be a non-negative integer, got {level!r}")
        level = int(level)
        if level not in self._frames:
            parent = self.frames(level - 1)
            if level == 1:
                m = self.mesh
                face, local = m.corner_face, m.corner_local
                quad_parent, ptex_first = m.face_sizes[face] == 4, m.ptex_offsets[face]
            else:  # an all-quad level: corner c is corner c % 4 of face c // 4
                n = 4 * len(parent.chart)
                face, local = np.arange(n) // 4, np.arange(n) % 4
                quad_parent, ptex_first = np.ones(n, bool), 0
            self._frames[level] = _child_frames(parent, face, local, quad_parent, ptex_first)
        return self._frames[level]

    def quad_at(
        self, chart: Int[np.ndarray, " n"], uv: Float[np.ndarray, "n 2"], level: int
    ) -> Int[np.ndarray, " n"]:
        """The face of the level-`level` mesh (`level >= 1`) that contains each chart point.

        `uv` is clamped to `[0, 1]^2`; a point on a side between two quads belongs to the one with larger `(u, v)`.
        """
        cells_of_chart, offsets, table = self._lookup(level)
        chart = np.asarray(chart, dtype=np.int64)
        cells = cells_of_chart[chart]
        ij = np.clip(np.floor(np.asarray(uv) * cells[:, None]).astype(np.int64), 0, cells[:, None] - 1)
        return table[offsets[chart] + ij[:, 0] * cells + ij[:, 1]]

    def nearest_vertex(
        self, chart: Int[np.ndarray, " n"], uv: Float[np.ndarray, "n 2"], level: int
    ) -> Int[np.ndarray, " n"]:
        """The vertex of the level-`level` mesh (`level >= 1`) nearest to each chart point in its quad."""
        quad = self.quad_at(chart, uv, level)
        st = self.frames(level).to_local(quad, np.asarray(uv))
        corner = np.where(st[:, 1] < 0.5, np.where(st[:, 0] < 0.5, 0, 1), np.where(st[:, 0] < 0.5, 3, 2))
        return self._mesh(level).face_verts.reshape(-1, 4)[quad, corner]

    def vertex_charts(
        self, level: int
    ) -> tuple[Int[np.ndarray, " k"], Int[np.ndarray, " k"], Float[np.ndarray, " k"], Float[np.ndarray, " k"]]:
        """Where the vertices of the level-`level` mesh lie in the charts.

        Every incidence is listed (a vertex lies in every chart around it), so a vertex appears several times
        with different `(chart, u, v)`; all are dyadic parameters of level `level` (quad charts) or `level - 1`
        (charts of other faces).

        **Returns:** `(vertex, chart, u, v)`, all `(k,)`: vertex ids of the level-`level` mesh, chart indices and
        parameters in `[0, 1]`.
        """
        coords = self.frames(level + 1).corners()  # every level-(level + 1) face is a quad in a chart
        verts = self._mesh(level + 1).face_verts.reshape(-1, 4)
        keep = verts < self._mesh(level).n_vertices
        chart = np.broadcast_to(self.frames(level + 1).chart[:, None], verts.shape)
        return verts[keep], chart[keep], coords[..., 0][keep], coords[..., 1][keep]

    def walk(
        self, chart: Int[np.ndarray, " n"], uv: Float[np.ndarray, "n 2"], max_hops: int = 16
    ) -> tuple[Int[np.ndarray, " n"], Float[np.ndarray, "n 2"]]:
        """Moves chart points with `uv` outside `[0, 1]^2` into the chart they have walked into (see the module).

        **Returns:** `(chart (n,), uv (n, 2))`, every `uv` in `[0, 1]^2`. Points inside their chart are returned
        unchanged; points stopped by a boundary edge (or by `max_hops` crossings) are clamped.
        """
        chart = np.asarray(chart, dtype=np.int64).copy()
        uv = np.asarray(uv, dtype=np.float64).copy()
        outside = np.flatnonzero(~np.all((uv >= 0.0) & (uv <= 1.0), axis=1))
        if outside.size == 0:
            return chart, uv
        frames = self.frames(1)
        quad = self.quad_at(chart[outside], uv[outside], 1)
        st = frames.to_local(quad, uv[outside])
        quad, st = self._walk_level1(quad, st, max_hops)
        chart[outside] = frames.chart[quad]
        uv[outside] = np.clip(frames.to_chart(quad, st), 0.0, 1.0)
        return chart, uv

    # ----------------------------------------------------------------------------------------------- private

    def _mesh(self, level: int) -> Mesh:
        while len(self._meshes) <= level:
            self._meshes.append(refine(self._meshes[-1])[0])
        return self._meshes[level]

    def _lookup(self, level: int):
        """`(cells_of_chart (n_charts,), offsets (n_charts + 1,), table)`: level-`level` quad of each chart cell."""
        if isinstance(level, bool) or int(level) != level or level < 1:
            raise ValueError(f"refined quads tile every chart from level 1 on, got level {level!r}")
        if level not in self._lookups:
            frames = self.frames(level)
            cells = 2 ** frames.depth
            cells_of_chart = np.zeros(self.n_charts, dtype=np.int64)
            cells_of_chart[frames.chart] = cells
            offsets = np.zeros(self.n_charts + 1, dtype=np.int64)
            np.cumsum(cells_of_chart**2, out=offsets[1:])
            ij = frames.cells()
            table = np.empty(offsets[-1], dtype=np.int64)
            table[offsets[frames.chart] + ij[:, 0] * cells + ij[:, 1]] = np.arange(len(frames.chart))
            self._lookups[level] = (cells_of_chart, offsets, table)
        return self._lookups[level]

    def _walk_level1(self, quad, st, max_hops):
        twin = self._mesh(1).corner_twin
        for _ in range(max_hops):
            quad, st, moving = walk_hop(np, twin, quad, st)
            if not moving.any():
                break
        return quad, np.clip(st, 0.0, 1.0)

    def walk_tables(self, blocked_charts: Bool[np.ndarray, " n_charts"] | None = None) -> "WalkTables":
        """The arrays of the walk across level-1 quads, for walking on the device (`walk_hop`).

        **Arguments:** `blocked_charts`, optional `(n_charts,)` bool: charts never entered (holes).
        """
        frames = self.frames(1)
        fine = self._mesh(1)
        twin = fine.corner_twin.copy()
        if blocked_charts is not None:
            twin = np.where((twin >= 0) & blocked_charts[frames.chart[np.maximum(twin, 0) // 4]], -1, twin)
        crease = (fine.edge_sharpness >= INFINITE_SHARPNESS)[fine.corner_edge] & (fine.corner_twin >= 0)
        cells, offsets, table = self._lookup(1)
        return WalkTables(frames.chart, frames.origin, frames.rot, frames.depth, twin, crease, cells, offsets[:-1],
                          table)


@dataclasses.dataclass(frozen=True)
class WalkTables:
    """Level-1 quads as arrays (`PtexCharts.walk_tables`).

    **Attributes:** the frames of the level-1 quads (`chart`, `origin (n, 2)`, `rot`, `depth`); `twin (4 n,)`,
    their corner twins (-1 at boundaries and into blocked charts); `crease (4 n,)`, sides on infinitely sharp
    edges; `cells`, `first (n_charts,)` and `table`: the quad of cell `(i, j)` of chart `c` is
    `table[first[c] + i cells[c] + j]`.
    """

    chart: Int[np.ndarray, " n"]
    origin: Float[np.ndarray, "n 2"]
    rot: Int[np.ndarray, " n"]
    depth: Int[np.ndarray, " n"]
    twin: Int[np.ndarray, " c"]
    crease: Bool[np.ndarray, " c"]
    cells: Int[np.ndarray, " n_charts"]
    first: Int[np.ndarray, " n_charts"]
    table: Int[np.ndarray, " n"]


def _enter_side(xp, along, depth, side):
    """Local coordinates at `along` on side `side`, `depth` inward (the inverse of the position along a side)."""
    choices_s = xp.stack([along, 1.0 - depth, 1.0 - along, depth], axis=-1)
    choices_t = xp.stack([depth, along, 1.0 - depth, 1.0 - along], axis=-1)
    s = xp.take_along_axis(choices_s, side[..., None], axis=-1)[..., 0]
    t = xp.take_along_axis(choices_t, side[..., None], axis=-1)[..., 0]
    return xp.stack([s, t], axis=-1)
