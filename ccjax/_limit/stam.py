"""Exact evaluation tables for patches with one extraordinary corner (Stam 1998, by tabulated powers).

Method. A quad whose corner 0 is extraordinary (interior of valence `N`, or a smooth boundary vertex with
`k` faces) and whose other corners are regular is determined by the `W` vertices of its one-ring
neighbourhood (`W = 2N + 8` in the interior case). One refinement maps them linearly to the neighbourhood
of the child quad at the same corner, `C' = A C` (`A`: `W x W`), and the three other children are regular
B-spline patches whose 16 control points are `G_k C` (`k = 1, 2, 3`, phantom points at smooth
boundaries). So at level `n >= 1` (`2^-n <= max(s, t) < 2^-(n-1)`) the patch is the B-spline patch with
control points `G_k A^(n-1) C`.

Instead of Stam's eigen-decomposition (whose eigenvectors are ill-conditioned where eigenvalues repeat,
e.g. 1/8 at N = 4 and 8, or vanish at N = 3), ccjax tabulates `G_k A^(n-1)` for `n = 1..n_max` by repeated
multiplication in float64 on the host: no eigenvectors, no cancellation (A's spectral radius is 1). The
deepest level is chosen per configuration as `n_max = ceil(log(1e-10) / log(lambda))` (`lambda` the
subdominant eigenvalue of `A`, used for this choice only), clipped to 8..64 (26 for N = 3, 39 for
N = 5, 47 for N = 8, 55 for N = 64). Sub-patches are stored as offsets from the limit point scaled by
`2^n` (computed without cancellation), so that neither float32 nor float64 loses relative precision
near the vertex, in positions or derivatives. Inside the remaining square `max(s, t) < 2^-n_max` the
surface is replaced by the bilinear interpolation of four corner values: the limit point of the
extraordinary vertex and the limit points of the three other corners of the level-`n_max` sub-patch,
the latter moved (by a relative `(mu / lambda)^n_max`) into the exact tangent plane.
The square's size is about `lambda^n_max <= 1e-10` of the patch, which bounds the position error there;
the value at `(0, 0)` is exactly the limit point, the normal there is exactly the limit normal, and
derivatives stay finite (the true ones are 0 or infinite at an extraordinary vertex of
valence other than 4; the bilinear patch gives secant slopes, and `duu`, `dvv` zero up to rounding).

The matrices `A` and `G_k` are not derived by hand: they are read off `ccjax.refine` applied to a canonical
mesh (a disk, or a half-disk at a boundary, of three rings of quads around the extraordinary vertex), so
they follow the same rules as the refinement (asserted: their stencils stay inside the neighbourhood).
"""

import dataclasses
import functools

import numpy as np
import scipy.sparse as sp
from jaxtyping import Bool, Float, Int

from .._refinement.refine import refine
from .._topology.mesh import Mesh
from .masks import limit_masks
from .patches import REGULAR, Walker, corner_rank, ev_slots, phantom_matrix, regular_grid, vertex_kinds

__all__ = ["EVTable", "ev_table"]

_TOLERANCE = 1e-10
_MIN_LEVELS, _MAX_LEVELS = 8, 64


@dataclasses.dataclass(frozen=True)
class EVTable:
    """Evaluation table of one extraordinary configuration.

    **Attributes:**

    - `selection (W,)`: slots of `ev_slots` that make the configuration (first occurrence of each vertex).
    - `equal (S,)`: for every slot, the configuration index of its vertex (-1 for an empty slot).
    - `table (3 n_max + 1, 17, W)` float64: sub-patch `3 (n - 1) + k - 1` (level `n`, child `k`), and
      last the bilinear patch of the deepest square. Row 16 is the limit point `l` of the extraordinary
      vertex, rows 0..15 the B-spline control points minus `l`, times `2^n` (`n = n_max` for the last):
      the patch is `l + 2^-n B(s', t')`. Offsets are computed without cancellation, so positions close to
      the vertex and derivatives at any depth keep full relative precision.
    - `n_max`, `subdominant` (the eigenvalue used to choose `n_max`).
    """

    selection: Int[np.ndarray, " w"]
    equal: Int[np.ndarray, " slots"]
    table: Float[np.ndarray, "n_sub 17 w"]
    n_max: int
    subdominant: float

    @property
    def width(self) -> int:
        """`W`, the number of vertices of the configuration."""
        return len(self.selection)

    def check(self, slots: Int[np.ndarray, "p slots"]) -> Bool[np.ndarray, " p"]:
        """Whether each row of real slots (of `ev_slots`) has this configuration's topology and distinct vertices.

        **Arguments:** `slots`, `(p, S)` vertex ids (-1 for empty slots).

        **Returns:** `(p,)` bool.
        """
        config = slots[:, self.selection]
        present = self.equal >= 0
        ok = ((slots >= 0) == present[None]).all(axis=1)
        same = np.where(present[None], slots == config[:, np.maximum(self.equal, 0)], True)
        ok &= same.all(axis=1)
        s = np.sort(config, axis=1)
        ok &= (np.diff(s, axis=1) != 0).all(axis=1)
        return ok


def _canonical_mesh(boundary: bool, n_faces: int, mode: str, radius: int = 3) -> Mesh:
    """Quads around vertex 0: `n_faces` sectors of `radius x radius` quads, closed (a disk) or open."""
    r = radius
    ids = np.zeros((n_faces, r + 1, r + 1), dtype=np.int64)
    count = 1
    for s in range(n_faces):
        ids[s, 1:, :] = np.arange(count, count + r * (r + 1)).reshape(r, r + 1)
        count += r * (r + 1)
    for s in range(n_faces):
        if boundary and s == n_faces - 1:
            ids[s, 0, 1:] = np.arange(count, count + r)
            count += r
        else:
            ids[s, 0, 1:] = ids[(s + 1) % n_faces, 1:, 0]
    i, j = np.meshgrid(np.arange(r), np.arange(r), indexing="ij")
    faces = np.stack([ids[:, i, j], ids[:, i + 1, j], ids[:, i + 1, j + 1], ids[:, i, j + 1]], axis=-1)
    return Mesh(faces.reshape(-1, 4), count, boundary=mode)


def _bilinear_control_points() -> np.ndarray:
    """`(16, 4)`: B-spline control grid reproducing the bilinear interpolation of corners 0..3."""
    a = np.repeat(np.arange(-1, 3), 4).astype(np.float64)
    b = np.tile(np.arange(-1, 3), 4).astype(np.float64)
    return np.stack([(1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b], axis=1)


def _dedupe(slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First-occurrence selection and per-slot configuration index of one slot row."""
    first: dict[int, int] = {}
    selection, equal = [], np.full(len(slots), -1, dtype=np.int64)
    for s, v in enumerate(slots.tolist()):
        if v < 0:
            continue
        if v not in first:
            first[v] = len(selection)
            selection.append(s)
        equal[s] = first[v]
    return np.asarray(selection, dtype=np.int64), equal


def _restrict(matrix: sp.csr_array, rows: np.ndarray, cols: np.ndarray, what: str) -> np.ndarray:
    """Dense `matrix[rows][:, cols]`, asserting the rows have no weight outside `cols`."""
    block = matrix[rows].toarray()
    inside = block[:, cols]
    if not np.allclose(block.sum(axis=1), inside.sum(axis=1)) or np.abs(block).sum() - np.abs(inside).sum() > 1e-12:
        raise AssertionError(f"{what}: stencils reach outside the patch neighbourhood")
    return inside


@functools.lru_cache(maxsize=None)
def ev_table(boundary: bool, n_faces: int, position: int, mode: str) -> EVTable:
    """The table of a quad at an extraordinary vertex (cached per configuration).

    **Arguments:**

    - `boundary`: whether the vertex is on a smooth boundary.
    - `n_faces`: the number of faces around the vertex.
    - `position`: the quad's rank in the vertex's `vertex_corners` ring (boundary only; 0 for interior vertices).
    - `mode`: the mesh's boundary rule (`Mesh.boundary`).

    **Returns:** an `EVTable`.
    """
    mesh = _canonical_mesh(boundary, n_faces, mode)
    walker = Walker(mesh)
    ring0 = mesh.vertex_corners[mesh.vertex_corner_offsets[0] : mesh.vertex_corner_offsets[1]]
    c0 = np.array([ring0[position]])
    start = np.zeros(1, np.int64) if boundary else corner_rank(mesh, c0)
    slots = ev_slots(walker, c0, start, n_faces)
    selection, equal = _dedupe(slots[0])
    config = slots[0, selection]

    child, stencils = refine(mesh)
    cwalker = Walker(child)
    cc0 = 4 * c0
    cstart = np.zeros(1, np.int64) if boundary else corner_rank(child, cc0)
    cslots = ev_slots(cwalker, cc0, cstart, n_faces)
    table_check = EVTable(selection, equal, np.zeros((0, 16, len(selection))), 0, 0.0)
    if not table_check.check(cslots)[0]:
        raise AssertionError("child neighbourhood does not repeat the parent's topology")
    a = _restrict(stencils, cslots[0, selection], config, "local subdivision matrix")

    kind, ring_quads = vertex_kinds(child)
    first, nxt = c0[0], mesh.corner_next
    parent_corners = [first, nxt[first], nxt[nxt[first]], mesh.corner_prev[first]]
    picks = []
    for k in (1, 2, 3):
        frame = np.array([4 * parent_corners[k] + (4 - k) % 4])
        grid, sides, ok = regular_grid(cwalker, frame)
        corners = child.face_verts[child.face_offsets[frame[0] // 4] + np.arange(4)]
        if not (ok[0] and (kind[corners] == REGULAR).all() and ring_quads[corners].all()):
            raise AssertionError(f"sub-patch {k} is not a regular patch")
        rows = np.zeros((16, len(config)))
        present = grid[0] >= 0
        rows[present] = _restrict(stencils, grid[0][present], config, f"sub-patch {k}")
        picks.append(phantom_matrix(tuple(sides[0])) @ rows)

    position_masks = limit_masks(mesh)[0]
    corner_verts = mesh.face_verts[np.array(parent_corners)]
    limits = _restrict(position_masks, corner_verts, config, "limit masks")

    eig = np.sort(np.abs(np.linalg.eigvals(a)))[::-1]
    below = eig[eig < 1.0 - 1e-9]
    subdominant = float(below[0]) if below.size else 0.5
    n_max = int(np.clip(np.ceil(np.log(_TOLERANCE) / np.log(subdominant)), _MIN_LEVELS, _MAX_LEVELS))

    limit_row = limits[0]
    table = np.empty((3 * n_max + 1, 17, len(config)))
    table[:, 16] = limit_row
    # E_n = A^(n-1) - 1 l (the part of the configuration that is not the limit point), kept scaled by
    # 2^n and with its eigenvalue-1 component removed at every step, so rows stay accurate at any depth.
    scaled = np.eye(len(config)) - limit_row[None]
    for n in range(1, n_max + 1):
        scaled = 2.0 * scaled
        for k in range(3):
            table[3 * (n - 1) + k, :16] = picks[k] @ scaled
        scaled = a @ scaled
        scaled -= np.ones((len(config), 1)) * (limit_row @ scaled)[None]
    corners = limits @ scaled  # 2^n_max (corner limit points - limit point); corner 0 is 0
    corners = _onto_tangent_plane(a, corners, boundary)
    table[3 * n_max, :16] = _bilinear_control_points() @ corners
    return EVTable(selection, equal, table, n_max, subdominant)


def _onto_tangent_plane(a: np.ndarray, corners: np.ndarray, boundary: bool) -> np.ndarray:
    """Moves the deep square's corners into the exact tangent plane at the extraordinary vertex.

    `corners (4, W)` are rows of (scaled) offsets of the corners' limit points from the limit point (row 0
    is zero). Each row is replaced by its component along the left eigenvectors of the two largest
    eigenvalues below 1 (the subdominant pair in the interior, the boundary and cross-boundary ones at a
    smooth boundary), whose span applied to the control points is the limit tangent plane. The change is
    of relative size `(mu / lambda)^n_max` (`mu` the next eigenvalue), far below the patch's accuracy, and
    makes the normal at `u = v = 0` the exact limit normal.
    """
    values, right = np.linalg.eig(a)
    order = np.argsort(-np.abs(values))
    pair, third = order[1:3], order[3] if len(order) > 3 else None
    if third is not None and np.abs(values[third]) > np.abs(values[pair[1]]) - 1e-6:
        return corners  # no clear gap: leave the corners as they are
    if boundary and not np.isclose(values[pair], 0.5).any():
        # Boundary vertex with 5 or more faces: two cross-boundary eigenvalues exceed the boundary curve's
        # 1/2, so the plane they span does not contain the boundary tangent (Catmull-Clark's boundary
        # rules are not tangent-plane continuous there); keep the secants.
        return corners
    r = right[:, pair]
    values_t, left_t = np.linalg.eig(a.T)
    picks = []
    for lam in values[pair]:
        candidates = [i for i in np.argsort(np.abs(values_t - lam)) if i not in picks]
        picks.append(candidates[0])
    left = left_t[:, picks].T
    # x -> x R (L R)^-1 L keeps the component of the row vector x along the left eigenvectors.
    return np.real(corners @ r @ np.linalg.solve(left @ r, left))
