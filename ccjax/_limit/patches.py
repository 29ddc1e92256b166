"""Host-side patch topology: corner classification, half-edge walks that stop at sharp edges, the control
grids of regular patches and the neighbourhoods of patches with one irregular corner. Where faces lie in
their Ptex charts is `ccjax._ptex`.

**Sharp features as boundaries.** An infinitely sharp edge (a boundary edge, or sharpness `>= 10`) splits the
surface: its edge point is the midpoint, and a vertex with two or more sharp edges (a `CREASE` or `CORNER`,
OpenSubdiv's `Sdc::Crease` rules) moves using only the vertices along its sharp edges, or not at all. So the
faces between two consecutive sharp edges of such a vertex (a *sector*) refine exactly as the faces of a
boundary vertex: the walks below never cross a sharp edge (`Walker(mesh, cut=...)`), regular patches get
phantom points `2 P0 - P1` beyond sharp edges as beyond boundaries, and irregular neighbourhoods list the
sector's faces only. A vertex with fewer than two sharp edges (`SMOOTH`, `DART`, or a `CORNER` set by its
own sharpness) couples all its faces: its neighbourhood is its whole ring.

**Regular corners.** A corner of a quad is *regular* when its vertex is stationary (its own sharpness and
that of its edges is 0 or infinite, so the rules never change under refinement) and it is a smooth vertex
with four faces and no sharp edge, a `CREASE` whose sector holding the quad has two faces, or a `CORNER` with
two or more sharp edges whose sector holding the quad is that quad alone. A quad whose corners are all regular
is a bicubic B-spline patch (with phantom points); everything else is irregular (other valences, darts,
valence-2 vertices, creases and corners with other sector sizes, semi-sharp features).

Conventions used throughout:

- A *frame* is a corner `c` of a quad: the origin of the quad's local `(s, t)` is `c`'s vertex, `s` runs
  toward the next corner's vertex, `t` toward the previous corner's vertex.
- The B-spline control grid of a regular patch is indexed `(a, b)` with `a, b` in `-1..2` (grid position of
  the vertex in units of the quad, `(0, 0)` the frame origin), flattened as `4 (a + 1) + (b + 1)`.
- A patch's frame is turned by `r` quarter turns in its chart cell (`ROTATIONS`, `INVERSE_ROTATIONS`).
"""

import dataclasses

import numpy as np
from jaxtyping import Bool, Float, Int, UInt8

from .._ptex import CORNERS
from .._refinement.refine import vertex_rules_of
from .._refinement.rules import INFINITE_SHARPNESS, Rule
from .._topology.mesh import Mesh
from .regions import scatter_min

__all__ = [
    "INVERSE_ROTATIONS",
    "ROTATIONS",
    "CornerClasses",
    "Walker",
    "classify_corners",
    "corner_rank",
    "fan_corners",
    "first_occurrences",
    "grid_permutations",
    "irregular_slots",
    "missing_slots",
    "phantom_matrix",
    "regular_grid",
    "sharp_edges",
    "slot_signatures",
]

# (s, t) of a quad frame rotated by r quarter turns, from the coordinates (a, b) in its cell:
# s = c_s + A_sa a + A_sb b, t = c_t + A_ta a + A_tb b.
ROTATIONS = np.array(
    [
        [0, 1, 0, 0, 0, 1],
        [0, 0, 1, 1, -1, 0],
        [1, -1, 0, 1, 0, -1],
        [1, 0, -1, 0, 1, 0],
    ],
    dtype=np.float64,
)


# The inverse maps: (a, b) in the cell from (s, t) in the frame: a = c_a + A_as s + A_at t, b = ...
INVERSE_ROTATIONS = np.array(
    [
        [0, 1, 0, 0, 0, 1],
        [1, 0, -1, 0, 1, 0],
        [1, -1, 0, 1, 0, -1],
        [0, 0, 1, 1, -1, 0],
    ],
    dtype=np.float64,
)


def grid_permutations() -> Int[np.ndarray, "4 16"]:
    """Control grid permutations: `grid_cell[k] = grid_frame[perm[r, k]]` for a frame turned by `r` in its cell.

    The uniform bicubic B-spline is symmetric, so the patch of a frame's control grid equals the patch of
    the permuted grid parameterised by the cell's `(a, b)`.

    **Returns:** `perm`, `(4, 16)` int64.
    """
    a, b = np.meshgrid(np.arange(-1, 3), np.arange(-1, 3), indexing="ij")
    a, b = a.ravel().astype(np.float64), b.ravel().astype(np.float64)
    perms = []
    for r in range(4):
        c_s, a_sa, a_sb, c_t, a_ta, a_tb = ROTATIONS[r]
        gs = np.rint(c_s + a_sa * a + a_sb * b).astype(np.int64)
        gt = np.rint(c_t + a_ta * a + a_tb * b).astype(np.int64)
        perms.append(4 * (gs + 1) + (gt + 1))
    return np.stack(perms)


def sharp_edges(mesh: Mesh) -> Bool[np.ndarray, " n_edges"]:
    """`(n_edges,)` bool: the infinitely sharp edges (boundary edges and sharpness `>= 10`)."""
    return mesh.is_boundary_edge | (mesh.edge_sharpness >= INFINITE_SHARPNESS)


class Walker:
    """Half-edge steps on a mesh, vectorised, with -1 propagation (a step off the boundary gives -1).

    **Arguments:** `mesh`; `cut`, optional `(n_edges,)` bool: edges never crossed (treated as boundaries).

    Every method takes corners `c: Int[np.ndarray, "*batch"]` (-1 allowed) and returns an array of the same
    shape (corners, vertices or face sizes; -1, -1 or 0 where `c` is -1). A corner is also the *frame* of its
    quad (the origin of the quad's `(s, t)`, see the module docstring); `right`, `left`, `up` and `down`
    translate a frame to the neighbouring quads, valid across regular vertices.
    """

    def __init__(self, mesh: Mesh, cut: Bool[np.ndarray, " n_edges"] | None = None):
        self.mesh = mesh
        twin = mesh.corner_twin
        if cut is not None:
            twin = np.where(cut[mesh.corner_edge], -1, twin)
        self._next = np.append(mesh.corner_next, -1)
        self._prev = np.append(mesh.corner_prev, -1)
        self._twin = np.append(twin, -1)
        self._vert = np.append(mesh.face_verts, -1)
        self._size = np.append(mesh.face_sizes[mesh.corner_face], 0)

    def next(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The next corner of the face."""
        return self._next[c]

    def prev(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The previous corner of the face."""
        return self._prev[c]

    def twin(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The corner across the outgoing half-edge (-1 at boundaries and cut edges)."""
        return self._twin[c]

    def vert(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The corner's vertex."""
        return self._vert[c]

    def face_size(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The size of the corner's face (0 for -1)."""
        return self._size[c]

    def right(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The frame of the quad at grid offset `(1, 0)`."""
        return self.next(self.twin(self.next(c)))

    def left(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The frame of the quad at grid offset `(-1, 0)`."""
        return self.prev(self.twin(self.prev(c)))

    def up(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The frame of the quad at grid offset `(0, 1)`."""
        return self.twin(self.next(self.next(c)))

    def down(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The frame of the quad at grid offset `(0, -1)`."""
        return self.next(self.next(self.twin(c)))

    def quad_verts(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch 4"]:
        """The vertices of the frame's quad at grid offsets (0,0), (1,0), (1,1), (0,1)."""
        n = self.next(c)
        return np.stack([self.vert(c), self.vert(n), self.vert(self.next(n)), self.vert(self.prev(c))], -1)

    def neighbour_frames(
        self, c: Int[np.ndarray, "*batch"], offsets: list[tuple[int, int]]
    ) -> dict[tuple[int, int], Int[np.ndarray, "*batch"]]:
        """The frames of the quads at the given grid offsets (each in `-1..1`) from frame `c` (-1 where absent)."""
        paths = {
            (0, 0): lambda x: x,
            (1, 0): self.right,
            (-1, 0): self.left,
            (0, 1): self.up,
            (0, -1): self.down,
            (1, 1): lambda x: self.up(self.right(x)),
            (1, -1): lambda x: self.down(self.right(x)),
            (-1, 1): lambda x: self.left(self.up(x)),
            (-1, -1): lambda x: self.left(self.down(x)),
        }
        return {o: paths[o](c) for o in offsets}


# ------------------------------------------------------------------------------------------- corner classes


@dataclasses.dataclass(frozen=True)
class CornerClasses:
    """How the corners of a mesh enter patches (see the module docstring).

    **Attributes:**

    - `rule`: `UInt8[np.ndarray, "n_vertices"]`, OpenSubdiv's vertex `Rule` (`vertex_rules_of`).
    - `stationary`: `Bool[np.ndarray, "n_vertices"]`, the vertex's sharpness and its edges' are 0 or infinite.
    - `ring_quads`: `Bool[np.ndarray, "n_vertices"]`, every face around the vertex is a quad.
    - `sharp`: `Bool[np.ndarray, "n_edges"]`, the infinitely sharp edges (never crossed by walks).
    - `regular`: `Bool[np.ndarray, "n_corners"]`, the corner is a regular corner of its quad.
    - `fan_start`, `fan_size`, `fan_rank`: `Int[np.ndarray, "n_corners"]`, the first corner of the corner's
      fan (its sector; at a vertex with fewer than two sharp edges the whole ring, starting at the corner
      itself), the fan's number of faces, and the corner's position in it.
    - `open_fan`: `Bool[np.ndarray, "n_corners"]`, the fan is a sector bounded by sharp edges.
    - `ring_rank`: `Int[np.ndarray, "n_corners"]`, the corner's position in its vertex's `vertex_corners` ring.
    """

    rule: UInt8[np.ndarray, " n_vertices"]
    stationary: Bool[np.ndarray, " n_vertices"]
    ring_quads: Bool[np.ndarray, " n_vertices"]
    sharp: Bool[np.ndarray, " n_edges"]
    regular: Bool[np.ndarray, " n_corners"]
    fan_start: Int[np.ndarray, " n_corners"]
    fan_size: Int[np.ndarray, " n_corners"]
    fan_rank: Int[np.ndarray, " n_corners"]
    open_fan: Bool[np.ndarray, " n_corners"]
    ring_rank: Int[np.ndarray, " n_corners"]


def classify_corners(mesh: Mesh) -> CornerClasses:
    """The `CornerClasses` of `mesh` (vectorised; any polygons, tags and boundary mode)."""
    nv = mesh.n_vertices
    sharp = sharp_edges(mesh)
    semi_edge = ~sharp & (mesh.edge_sharpness > 0.0)
    vs = mesh.vertex_sharpness
    semi_vertex = (vs > 0.0) & (vs < INFINITE_SHARPNESS)
    stationary = ~semi_vertex & (np.bincount(mesh.edges[semi_edge].ravel(), minlength=nv) == 0)
    rule = vertex_rules_of(mesh)
    n_sharp = np.bincount(mesh.edges[sharp].ravel(), minlength=nv)
    non_quad = mesh.face_sizes[mesh.corner_face] != 4
    ring_quads = np.bincount(mesh.face_verts[non_quad], minlength=nv) == 0

    split = n_sharp >= 2
    n_faces = mesh.vertex_n_faces
    corners = np.arange(mesh.n_corners)
    if not split.any():  # no vertex is split into sectors: every fan is the whole ring from the corner
        whole = np.ones(mesh.n_corners, dtype=bool)
        fan_start, fan_size = corners, n_faces[mesh.face_verts].astype(np.int64)
        fan_rank = np.zeros(mesh.n_corners, dtype=np.int64)
    else:
        fan_start, fan_size, fan_rank, whole = _fans(mesh, sharp, split)

    r = rule[mesh.face_verts]
    v = mesh.face_verts
    regular = stationary[v] & ring_quads[v] & (
        ((r == Rule.SMOOTH) & (n_faces[v] == 4) & ~mesh.is_boundary_vertex[v])
        | ((r == Rule.CREASE) & split[v] & (fan_size == 2))
        | ((r == Rule.CORNER) & split[v] & (fan_size == 1))
    )
    return CornerClasses(rule, stationary, ring_quads, sharp, regular, fan_start, fan_size, fan_rank, ~whole,
                         corner_rank(mesh, corners))


def _fans(mesh: Mesh, sharp, split):
    """`(fan_start, fan_size, fan_rank, whole)` per corner (see `CornerClasses`) where some vertices (`split`,
    two or more sharp edges) are split into sectors; only the rings of those vertices are walked."""
    offsets = mesh.vertex_corner_offsets
    split_vertex = np.flatnonzero(split)
    counts = np.diff(offsets)[split_vertex]
    local = np.repeat(np.arange(len(split_vertex)), counts)  # entry -> split vertex (local id)
    local_start = (np.cumsum(counts) - counts)[local]
    entries = np.arange(len(local))
    rank = entries - local_start
    # Sectors along each split vertex's ring (vertex_corners order; consecutive corners share an edge, the
    # outgoing edge of one being the incoming edge of the next). A sector starts where the incoming edge of a
    # corner is sharp.
    order = mesh.vertex_corners[offsets[split_vertex][local] + rank]
    starts = sharp[mesh.corner_edge[mesh.corner_prev[order]]]
    # Rotate each ring so that it begins with a sector start (every split ring has one).
    first = scatter_min(len(split_vertex), local[starts], rank[starts], np.iinfo(np.int64).max)
    position = local_start + (rank - first[local]) % counts[local]  # entry of the rotated ring
    rotated_corner = np.empty(len(local), dtype=np.int64)
    rotated_corner[position] = order
    rotated_start = np.zeros(len(local), dtype=bool)
    rotated_start[position] = starts
    flag = rotated_start | (entries == local_start)  # rotation keeps each ring in its entries
    head = np.maximum.accumulate(np.where(flag, entries, 0))
    sector = np.cumsum(flag) - 1
    # Back to corners; corners of unsplit vertices keep their whole ring.
    fan_start = np.arange(mesh.n_corners)
    fan_size = mesh.vertex_n_faces[mesh.face_verts].astype(np.int64)
    fan_rank = np.zeros(mesh.n_corners, dtype=np.int64)
    fan_start[rotated_corner] = rotated_corner[head]
    fan_size[rotated_corner] = np.bincount(sector)[sector]
    fan_rank[rotated_corner] = entries - head
    return fan_start, fan_size, fan_rank, ~split[mesh.face_verts]


def corner_rank(mesh: Mesh, corners: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
    """Position of each corner in its vertex's `vertex_corners` ring.

    **Arguments:** `mesh`; `corners`, corner ids.

    **Returns:** ranks, shaped like `corners`.
    """
    pos = np.empty(mesh.n_corners, dtype=np.int64)
    pos[mesh.vertex_corners] = np.arange(mesh.n_corners)
    return pos[corners] - mesh.vertex_corner_offsets[mesh.face_verts[corners]]


def fan_corners(
    mesh: Mesh, classes: CornerClasses, start: Int[np.ndarray, " p"], size: int
) -> Int[np.ndarray, "p size"]:
    """The `size` corners of fans starting at corners `start (p,)`, in ring order (wrapping around the vertex)."""
    v = mesh.face_verts[start]
    off = mesh.vertex_corner_offsets[v]
    n = mesh.vertex_n_faces[v]
    rank = classes.ring_rank[start]
    return mesh.vertex_corners[off[:, None] + (rank[:, None] + np.arange(size)[None]) % n[:, None]]


# ------------------------------------------------------------------------------------- regular patches

_GRID_FACES = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]


def regular_grid(
    walker: Walker, frames: Int[np.ndarray, " p"]
) -> tuple[Int[np.ndarray, "p 16"], Bool[np.ndarray, "p 4"], Bool[np.ndarray, " p"]]:
    """The 4x4 B-spline control grid of quads.

    **Arguments:** `walker` on the mesh (cut at sharp edges); `frames (p,)`, the quads' frame corners.

    **Returns:** `(grid, sides, ok)`: `grid (p, 16)` vertex ids (-1 where a boundary leaves a slot empty),
    `sides (p, 4)` bool whether the quad on the left, right, bottom, top exists, and `ok (p,)` whether the
    grid is consistent (every slot seen from two quads agrees, and empty slots are exactly the rows and
    columns beyond missing sides). A vertex may fill two slots (around a valence-2 vertex, or on a tiny
    closed mesh): the B-spline of the grid is still the limit surface when the four corners are regular,
    since refinement only applies the regular rules of those corners and of their edges and faces.
    """
    p = len(frames)
    neighbour = walker.neighbour_frames(frames, _GRID_FACES)
    grid = np.full((p, 16), -1, dtype=np.int64)
    ok = np.ones(p, dtype=bool)
    for (da, db), fr in neighbour.items():
        verts = walker.quad_verts(fr)
        present = (fr >= 0) & (walker.face_size(fr) == 4)
        ok &= (fr < 0) | present
        for q, (ca, cb) in enumerate(CORNERS):
            slot = 4 * (da + ca + 1) + (db + cb + 1)
            v = np.where(present, verts[:, q], -1)
            seen = grid[:, slot]
            ok &= (seen < 0) | (v < 0) | (seen == v)
            grid[:, slot] = np.where(seen >= 0, seen, v)
    sides = np.stack([neighbour[o] >= 0 for o in [(-1, 0), (1, 0), (0, -1), (0, 1)]], axis=1)
    ok &= ((grid < 0) == missing_slots(sides)).all(axis=1)
    return grid, sides, ok


def missing_slots(sides: Bool[np.ndarray, "p 4"]) -> Bool[np.ndarray, "p 16"]:
    """`(p, 16)` bool: the grid slots beyond missing sides (left, right, bottom, top), filled by phantoms."""
    a = np.repeat(np.arange(-1, 3), 4)
    b = np.tile(np.arange(-1, 3), 4)
    return (
        ((a == -1)[None] & ~sides[:, [0]])
        | ((a == 2)[None] & ~sides[:, [1]])
        | ((b == -1)[None] & ~sides[:, [2]])
        | ((b == 2)[None] & ~sides[:, [3]])
    )


def _extrapolation_1d(low_missing: bool, high_missing: bool) -> np.ndarray:
    """`(4, 4)`: B-spline control points `-1..2` from themselves, phantoms `2 P0 - P1` / `2 P1 - P0`."""
    e = np.eye(4)
    if low_missing:
        e[0] = [0, 2, -1, 0]
    if high_missing:
        e[3] = [0, -1, 2, 0]
    return e


def phantom_matrix(sides: tuple[bool, bool, bool, bool]) -> Float[np.ndarray, "16 16"]:
    """The control grid from its present slots, phantom points where sides are missing.

    **Arguments:** `sides`: whether the quad on the left, right, bottom and top exists (as `regular_grid`).

    **Returns:** `(16, 16)` float64, applied to the grid with zeros in its empty slots.

    Linear extrapolation `2 P0 - P1` across a boundary or an infinitely sharp edge reproduces Catmull-Clark's
    crease rules exactly (the crease curve is the cubic B-spline of its points, and corners interpolate), as
    in OpenSubdiv's regular boundary patches.
    """
    left, right, bottom, top = sides
    return np.kron(_extrapolation_1d(not left, not right), _extrapolation_1d(not bottom, not top))


# ------------------------------------------------------------------------------ irregular neighbourhoods

EXTRA_FACES = [(1, -1), (1, 0), (1, 1), (0, 1), (-1, 1)]


def irregular_slots(
    walker: Walker, frames: Int[np.ndarray, " p"], fan: Int[np.ndarray, "p n_fan"]
) -> Int[np.ndarray, "p slots"]:
    """Vertex slots of the neighbourhood of quads with one irregular corner, at the frame corner.

    The slots list, for each face of the irregular vertex's fan (`fan`, corners at that vertex in ring order:
    its sector, or its whole ring), the face's four vertices from that corner, then the four vertices of each
    of the quads at offsets (1,-1), (1,0), (1,1), (0,1), (-1,1) of the frame (-1 where a boundary or a sharp
    edge removes them). The union is the patch's neighbourhood (Stam's `2N + 8` points in the smooth interior
    case); which slots are the same vertex is fixed by the local topology (`slot_signatures`).

    **Arguments:** `walker` on the mesh (cut at sharp edges); `frames (p,)`, frame corners at the irregular
    vertex; `fan (p, n_fan)`, the fans.

    **Returns:** `(p, 4 n_fan + 20)` int64 vertex ids (-1 for empty slots).
    """
    parts = [walker.quad_verts(fan).reshape(len(frames), -1)]
    extra = walker.neighbour_frames(frames, EXTRA_FACES)
    for o in EXTRA_FACES:
        fr = extra[o]
        ok = (fr >= 0) & (walker.face_size(fr) == 4)
        parts.append(np.where(ok[:, None], walker.quad_verts(fr), -1))
    return np.concatenate(parts, axis=1)


def first_occurrences(slots: Int[np.ndarray, "p s"]) -> Int[np.ndarray, "p s"]:
    """`(p, s)`: for every slot, the first slot of its row holding the same vertex (-1 for empty slots)."""
    p, s = slots.shape
    order = np.argsort(slots, axis=1, kind="stable")
    sorted_ = np.take_along_axis(slots, order, axis=1)
    run_start = np.ones((p, s), dtype=bool)
    run_start[:, 1:] = sorted_[:, 1:] != sorted_[:, :-1]
    index = np.where(run_start, np.arange(s)[None], 0)
    index = np.maximum.accumulate(index, axis=1)
    first_sorted = np.take_along_axis(order, index, axis=1)
    out = np.empty_like(slots)
    np.put_along_axis(out, order, first_sorted, axis=1)
    return np.where(slots >= 0, out, -1)


def slot_signatures(
    mesh: Mesh,
    classes: CornerClasses,
    frames: Int[np.ndarray, " p"],
    slots: Int[np.ndarray, "p s"],
    fan_rank: Int[np.ndarray, " p"],
) -> Int[np.ndarray, "p k"]:
    """Rows that determine the local subdivision rules of irregular neighbourhoods (equal rows, equal tables).

    A row holds the patch's position in its fan, whether the fan is open, which slots are the same vertex,
    the vertex rules of the quad's four corners, and which slot edges at those corners are infinitely sharp:
    all that the refinement of the neighbourhood depends on.

    **Arguments:** `mesh`, `classes`; `frames (p,)` frame corners; `slots (p, s)` from `irregular_slots`;
    `fan_rank (p,)` the quad's position in its fan.

    **Returns:** `(p, k)` int64.
    """
    p, s = slots.shape
    n_faces_in_slots = s // 4
    corner_slots = 4 * fan_rank[:, None] + np.arange(4)[None]
    corners = np.take_along_axis(slots, corner_slots, axis=1)  # (p, 4) the quad's vertices
    faces = slots.reshape(p, n_faces_in_slots, 4)
    a, b = faces, np.roll(faces, -1, axis=2)
    present = (a >= 0) & (b >= 0)
    at_corner = (a[..., None] == corners[:, None, None, :]).any(-1) | (b[..., None] == corners[:, None, None, :]).any(-1)
    asked = present & at_corner  # only slot edges at the quad's corners are looked up
    sharp = np.zeros(asked.shape, dtype=bool)
    if classes.sharp.any():
        edge = mesh.edge_index(np.stack([a[asked], b[asked]], axis=-1))
        sharp[asked] = (edge >= 0) & classes.sharp[np.maximum(edge, 0)]
    rules = classes.rule[corners].astype(np.int64)
    return np.concatenate(
        [fan_rank[:, None], classes.open_fan[frames][:, None].astype(np.int64), first_occurrences(slots), rules,
         sharp.reshape(p, -1).astype(np.int64)],
        axis=1,
    )
