"""Host-side patch topology: half-edge walks and the classification of quads into patches that can be
evaluated exactly (regular B-spline patches, with phantom points at smooth boundaries, and patches with a
single extraordinary corner). Where faces lie in their Ptex charts is `ccjax._ptex`.

Conventions used throughout:

- A *frame* is a corner `c` of a quad: the origin of the quad's local `(s, t)` is `c`'s vertex, `s` runs
  toward the next corner's vertex, `t` toward the previous corner's vertex.
- The B-spline control grid of a regular patch is indexed `(a, b)` with `a, b` in `-1..2` (grid position of
  the vertex in units of the quad, `(0, 0)` the frame origin), flattened as `4 (a + 1) + (b + 1)`.
- A patch's frame is turned by `r` quarter turns in its chart cell (`ROTATIONS`, `INVERSE_ROTATIONS`).
"""

import numpy as np
from jaxtyping import Bool, Float, Int

from .._ptex import CORNERS
from .._topology.mesh import Mesh

__all__ = [
    "EXTRAORDINARY",
    "INVALID",
    "INVERSE_ROTATIONS",
    "REGULAR",
    "ROTATIONS",
    "Walker",
    "corner_rank",
    "ev_slots",
    "grid_permutations",
    "phantom_matrix",
    "regular_grid",
    "vertex_kinds",
]

# Vertex kinds.
REGULAR, EXTRAORDINARY, INVALID = 0, 1, 2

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


class Walker:
    """Half-edge steps on a mesh, vectorised, with -1 propagation (a step off the boundary gives -1).

    **Arguments:** `mesh`.

    Every method takes corners `c: Int[np.ndarray, "*batch"]` (-1 allowed) and returns an array of the same
    shape (corners, vertices or face sizes; -1, -1 or 0 where `c` is -1). A corner is also the *frame* of its
    quad (the origin of the quad's `(s, t)`, see the module docstring); `right`, `left`, `up` and `down`
    translate a frame to the neighbouring quads, valid across regular vertices.
    """

    def __init__(self, mesh: Mesh):
        self.mesh = mesh
        self._next = np.append(mesh.corner_next, -1)
        self._prev = np.append(mesh.corner_prev, -1)
        self._twin = np.append(mesh.corner_twin, -1)
        self._vert = np.append(mesh.face_verts, -1)
        self._size = np.append(mesh.face_sizes[mesh.corner_face], 0)

    def next(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The next corner of the face."""
        return self._next[c]

    def prev(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The previous corner of the face."""
        return self._prev[c]

    def twin(self, c: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
        """The corner across the outgoing half-edge (`mesh.corner_twin`)."""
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


# ----------------------------------------------------------------------------------------- vertex kinds


def vertex_kinds(mesh: Mesh) -> tuple[Int[np.ndarray, " n_vertices"], Bool[np.ndarray, " n_vertices"]]:
    """Classifies vertices for patch building.

    **Arguments:** `mesh`.

    **Returns:** `(kind, ring_quads)`: `kind (n_vertices,)` is `REGULAR` (interior with 4 faces, smooth
    boundary with 2 faces, or a corner with 1 face under `boundary="edge_and_corner"`), `EXTRAORDINARY`
    (interior with 3 or more faces other than 4, or a smooth boundary vertex with another number of faces)
    or `INVALID` (isolated, or interior with 2 faces); `ring_quads (n_vertices,)` whether every face around
    the vertex is a quad.
    """
    n = mesh.vertex_n_faces
    boundary = mesh.is_boundary_vertex
    corner_mode = mesh.boundary == "edge_and_corner"
    regular = np.where(boundary, (n == 2) | (corner_mode & (n == 1)), n == 4)
    invalid = (n == 0) | (~boundary & (n <= 2))
    kind = np.where(invalid, INVALID, np.where(regular, REGULAR, EXTRAORDINARY))
    non_quad = mesh.face_sizes[mesh.corner_face] != 4
    ring_quads = np.bincount(mesh.face_verts[non_quad], minlength=mesh.n_vertices) == 0
    return kind, ring_quads


# ------------------------------------------------------------------------------------- regular patches

_GRID_FACES = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]


def regular_grid(
    walker: Walker, frames: Int[np.ndarray, " p"]
) -> tuple[Int[np.ndarray, "p 16"], Bool[np.ndarray, "p 4"], Bool[np.ndarray, " p"]]:
    """The 4x4 B-spline control grid of quads.

    **Arguments:** `walker` on the mesh; `frames (p,)`, the quads' frame corners.

    **Returns:** `(grid, sides, ok)`: `grid (p, 16)` vertex ids (-1 where a boundary leaves a slot empty),
    `sides (p, 4)` bool whether the quad on the left, right, bottom, top exists, and `ok (p,)` whether the
    grid is consistent (every slot seen from two quads agrees, empty slots are exactly the rows and columns
    beyond missing sides, and the vertices are distinct).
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
    a = np.repeat(np.arange(-1, 3), 4)
    b = np.tile(np.arange(-1, 3), 4)
    expected_missing = (
        ((a == -1)[None] & ~sides[:, [0]])
        | ((a == 2)[None] & ~sides[:, [1]])
        | ((b == -1)[None] & ~sides[:, [2]])
        | ((b == 2)[None] & ~sides[:, [3]])
    )
    ok &= ((grid < 0) == expected_missing).all(axis=1)
    ok &= _distinct(grid)
    return grid, sides, ok


def _distinct(ids: np.ndarray) -> np.ndarray:
    """`(p,)`: whether the non-negative entries of each row of `ids (p, k)` are distinct."""
    if ids.shape[1] < 2:
        return np.ones(len(ids), dtype=bool)
    s = np.sort(ids, axis=1)
    return ~((np.diff(s, axis=1) == 0) & (s[:, 1:] >= 0)).any(axis=1)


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

    Linear extrapolation `2 P0 - P1` across a smooth boundary reproduces Catmull-Clark's boundary rules
    exactly (the boundary curve is the cubic B-spline of the boundary points, and corners with one face
    under `"edge_and_corner"` interpolate), as in OpenSubdiv's regular boundary patches.
    """
    left, right, bottom, top = sides
    return np.kron(_extrapolation_1d(not left, not right), _extrapolation_1d(not bottom, not top))


# ------------------------------------------------------------------------------ extraordinary patches

_EV_EXTRA_FACES = [(1, -1), (1, 0), (1, 1), (0, 1), (-1, 1)]


def ev_slots(
    walker: Walker, frames: Int[np.ndarray, " p"], ring_start: Int[np.ndarray, " p"], n_faces: int
) -> Int[np.ndarray, "p slots"]:
    """Vertex slots of the neighbourhood of quads whose frame corner is an extraordinary vertex.

    The slots list, for each of the `n_faces` faces around the frame's vertex (in `vertex_corners` order
    from `ring_start`), the face's four vertices from that corner, then the four vertices of each of the
    quads at offsets (1,-1), (1,0), (1,1), (0,1), (-1,1) (-1 where a boundary removes them). The union is
    the patch's one-ring neighbourhood (Stam's 2N + 8 points in the interior case); which slots are the
    same vertex is fixed by the local topology and read off a canonical mesh (see `stam`).

    **Arguments:** `walker` on the mesh; `frames (p,)`, frame corners at the extraordinary vertex;
    `ring_start (p,)`, the rank in `vertex_corners` of the ring's first face; `n_faces`, the vertex's faces.

    **Returns:** `(p, 4 n_faces + 20)` int64 vertex ids (-1 for empty slots).
    """
    mesh = walker.mesh
    v = mesh.face_verts[frames]
    off = mesh.vertex_corner_offsets[v]
    ring = mesh.vertex_corners[off[:, None] + (ring_start[:, None] + np.arange(n_faces)[None]) % n_faces]
    fan = walker.quad_verts(ring).reshape(len(frames), 4 * n_faces)
    extra = walker.neighbour_frames(frames, _EV_EXTRA_FACES)
    parts = [fan]
    for o in _EV_EXTRA_FACES:
        fr = extra[o]
        ok = (fr >= 0) & (walker.face_size(fr) == 4)
        parts.append(np.where(ok[:, None], walker.quad_verts(fr), -1))
    return np.concatenate(parts, axis=1)


def corner_rank(mesh: Mesh, corners: Int[np.ndarray, "*batch"]) -> Int[np.ndarray, "*batch"]:
    """Position of each corner in its vertex's `vertex_corners` ring.

    **Arguments:** `mesh`; `corners`, corner ids.

    **Returns:** ranks, shaped like `corners`.
    """
    pos = np.empty(mesh.n_corners, dtype=np.int64)
    pos[mesh.vertex_corners] = np.arange(mesh.n_corners)
    return pos[corners] - mesh.vertex_corner_offsets[mesh.face_verts[corners]]
