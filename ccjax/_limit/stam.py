"""Exact evaluation tables for patches with one irregular corner (Stam 1998, by tabulated powers).

Method. A quad whose corner 0 is irregular (a smooth vertex of valence `N != 4`, valence 2 included, a dart,
a crease or corner whose sector has another number of faces than a regular one, a boundary vertex, a cone
made by vertex sharpness) and whose other corners are regular is determined by the `W` vertices of its
neighbourhood (`patches.irregular_slots`; `W = 2N + 8` in the smooth interior case). When the rules there are
stationary (no semi-sharp tag at the four corners), one refinement maps them linearly to the neighbourhood of
the child quad at the same corner, `C' = A C` (`A`: `W x W`), and the three other children are regular
B-spline patches whose 16 control points are `G_k C` (`k = 1, 2, 3`, phantom points beyond boundaries and
sharp edges). So at level `n >= 1` (`2^-n <= max(s, t) < 2^-(n-1)`) the patch is the B-spline patch with
control points `G_k A^(n-1) C`.

Instead of Stam's eigen-decomposition (whose eigenvectors are ill-conditioned where eigenvalues repeat,
e.g. 1/8 at N = 4 and 8, or vanish at N = 3, or form Jordan blocks at creases), ccjax tabulates
`G_k A^(n-1)` for `n = 1..n_max` by repeated multiplication in float64 on the host: no eigenvectors, no
cancellation (A's spectral radius is 1). The deepest level is chosen per configuration as
`n_max = ceil(log(1e-10) / log(lambda))` (`lambda` the largest eigenvalue of `A` below 1, used for this choice
only), clipped to 8..64 (26 for N = 3, 39 for N = 5, 47 for N = 8, 34 at creases and corners). Sub-patches are
stored as offsets from the limit point scaled by `2^n` (computed without cancellation), so that neither
float32 nor float64 loses relative precision near the vertex, in positions or derivatives. Inside the
remaining square `max(s, t) < 2^-n_max` the surface is replaced by the bilinear interpolation of four corner
values: the limit point of the irregular vertex and the limit points of the three other corners of the
level-`n_max` sub-patch, the latter moved (by a relative `(mu / lambda)^n_max`) into the exact tangent plane
where the surface has one. The square's size is about `lambda^n_max <= 1e-10` of the patch, which bounds the
position error there; the value at `(0, 0)` is exactly the limit point, the normal there is exactly the limit
normal, and derivatives stay finite (the true ones are 0 or infinite at an irregular vertex; the bilinear
patch gives secant slopes, and `duu`, `dvv` zero up to rounding).

Nothing is derived by hand: `A`, the picks `G_k` and the limit point (the left eigenvector of `A` for the
eigenvalue 1) are read off `ccjax.refine` applied to the faces around the quad's corners, cut out of the mesh
being evaluated (`regions.submesh`), so they follow exactly the rules of the refinement: asserted, their
stencils stay inside the neighbourhood, the child neighbourhood repeats the parent's topology and tags, and the
three sub-patches are regular. Tables are cached per configuration (`patches.slot_signatures`).
"""

import dataclasses

import numpy as np
import scipy.sparse as sp
from jaxtyping import Bool, Float, Int

from .._refinement.refine import refine
from .._refinement.rules import Rule
from .._topology.mesh import Mesh
from .patches import (
    Walker,
    classify_corners,
    fan_corners,
    first_occurrences,
    irregular_slots,
    phantom_matrix,
    regular_grid,
    slot_signatures,
)
from .regions import face_corners, faces_touching, submesh

__all__ = ["IrregularTable", "invariant_pair", "irregular_table"]

_TOLERANCE = 1e-10
_MIN_LEVELS, _MAX_LEVELS = 8, 64
_CACHE: dict = {}


@dataclasses.dataclass(frozen=True)
class IrregularTable:
    """Evaluation table of one irregular configuration.

    **Attributes:**

    - `selection (W,)`: slots of `irregular_slots` that make the configuration (first occurrence of each vertex).
    - `equal (S,)`: for every slot, the configuration index of its vertex (-1 for an empty slot).
    - `table (3 n_max + 1, 17, W)` float64: sub-patch `3 (n - 1) + k - 1` (level `n`, child `k`), and
      last the bilinear patch of the deepest square. Row 16 is the limit point `l` of the irregular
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
        """Whether each row of real slots (of `irregular_slots`) has this configuration's topology and distinct
        vertices.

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


def _bilinear_control_points() -> np.ndarray:
    """`(16, 4)`: B-spline control grid reproducing the bilinear interpolation of corners 0..3."""
    a = np.repeat(np.arange(-1, 3), 4).astype(np.float64)
    b = np.tile(np.arange(-1, 3), 4).astype(np.float64)
    return np.stack([(1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b], axis=1)


_CORNER_VALUE = np.kron([1.0, 4.0, 1.0, 0.0], [1.0, 4.0, 1.0, 0.0]) / 36.0  # B-spline patch at (0, 0)


def _restrict(matrix: sp.csr_array, rows: np.ndarray, cols: np.ndarray, what: str) -> np.ndarray:
    """Dense `matrix[rows][:, cols]`, asserting the rows have no weight outside `cols`."""
    block = matrix[rows].toarray()
    inside = block[:, cols]
    if not np.allclose(block.sum(axis=1), inside.sum(axis=1)) or np.abs(block).sum() - np.abs(inside).sum() > 1e-12:
        raise AssertionError(f"{what}: stencils reach outside the patch neighbourhood")
    return inside


def _neighbourhood(mesh: Mesh, frame: int, fan_size: int):
    """`(classes, walker, slots (1, S), signature (1, k))` of the irregular patch at corner `frame`."""
    classes = classify_corners(mesh)
    walker = Walker(mesh, classes.sharp)
    frames = np.array([frame])
    fan = fan_corners(mesh, classes, classes.fan_start[frames], fan_size)
    slots = irregular_slots(walker, frames, fan)
    signature = slot_signatures(mesh, classes, frames, slots, classes.fan_rank[frames])
    return classes, walker, slots, signature


def irregular_table(
    mesh: Mesh, frame: int, fan_size: int, signature: Int[np.ndarray, " k"]
) -> IrregularTable | None:
    """The table of the irregular patch at frame corner `frame` of `mesh`, cached per configuration.

    **Arguments:** `mesh` (full or partial, exact around the patch); `frame`, the corner of the patch at its
    irregular vertex; `fan_size`, the number of faces of its fan; `signature`, the patch's row of
    `patches.slot_signatures`.

    **Returns:** an `IrregularTable`, or `None` when the configuration is not stationary (its child does not
    repeat it; refine further).
    """
    key = (mesh.boundary, fan_size, signature.tobytes())
    if key not in _CACHE:
        _CACHE[key] = _build(mesh, frame, fan_size, signature)
    return _CACHE[key]


def _build(mesh: Mesh, frame: int, fan_size: int, signature: np.ndarray) -> IrregularTable | None:
    # The faces around the quad's corners: complete rings there, so refinement is exact on the neighbourhood.
    face = mesh.corner_face[frame]
    around = np.zeros(mesh.n_vertices, dtype=bool)
    around[mesh.face_verts[face_corners(mesh, [face])]] = True
    faces = np.flatnonzero(faces_touching(mesh, around))
    local, _ = submesh(mesh, faces)
    corners = face_corners(mesh, faces)
    lookup = np.full(mesh.n_corners, -1, dtype=np.int64)
    lookup[corners] = np.arange(len(corners))
    c0 = int(lookup[frame])
    classes, _, slots, local_signature = _neighbourhood(local, c0, fan_size)
    if not np.array_equal(local_signature[0], signature):
        raise AssertionError("the cut-out neighbourhood does not repeat the patch's configuration")
    first = first_occurrences(slots)[0]
    selection = np.flatnonzero(first == np.arange(len(first)))
    equal = np.where(first >= 0, np.searchsorted(selection, np.maximum(first, 0)), -1)
    config = slots[0, selection]

    child, stencils = refine(local)
    cc0 = 4 * c0  # child quad c0 starts at the vertex point of the irregular vertex
    cclasses, cwalker, cslots, child_signature = _neighbourhood(child, cc0, fan_size)
    if not np.array_equal(child_signature[0], signature):
        return None  # not stationary (cannot happen for stationary rules; refine further if it does)
    a = _restrict(stencils, cslots[0, selection], config, "local subdivision matrix")

    nxt = local.corner_next
    parent_corners = [c0, nxt[c0], nxt[nxt[c0]], local.corner_prev[c0]]
    picks = []
    for k in (1, 2, 3):
        sub = np.array([4 * parent_corners[k] + (4 - k) % 4])
        grid, sides, ok = regular_grid(cwalker, sub)
        quad = 4 * (sub[0] // 4) + np.arange(4)
        if not (ok[0] and cclasses.regular[quad].all()):
            return None
        rows = np.zeros((16, len(config)))
        present = grid[0] >= 0
        rows[present] = _restrict(stencils, grid[0][present], config, f"sub-patch {k}")
        picks.append(phantom_matrix(tuple(sides[0])) @ rows)

    limit_row = _limit_row(a)
    eig = np.sort(np.abs(_leading_eigenvalues(a)))[::-1]
    below = eig[eig < 1.0 - 1e-9]
    subdominant = float(below[0]) if below.size else 0.5
    subdominant = min(max(subdominant, 1e-3), 1.0 - 1e-9)
    n_max = int(np.clip(np.ceil(np.log(_TOLERANCE) / np.log(subdominant)), _MIN_LEVELS, _MAX_LEVELS))

    table = np.empty((3 * n_max + 1, 17, len(config)))
    table[:, 16] = limit_row
    # E_n = A^(n-1) - 1 l (the part of the configuration that is not the limit point) is needed only through
    # the 48 rows G_k E_n, and E_(n+1) = E_n A (A 1 = 1, l A = l), so the rows are carried alone (48 x W
    # times W x W per level, not W x W times W x W), scaled by 2^n and with their eigenvalue-1 component
    # (R 1) l removed at every step, so that they stay accurate at any depth.
    rows = np.concatenate(picks)  # (48, W)
    rows = rows - np.sum(rows, axis=1, keepdims=True) * limit_row[None]
    for n in range(1, n_max + 1):
        rows = 2.0 * rows
        table[3 * (n - 1) : 3 * n, :16] = rows.reshape(3, 16, -1)
        if n < n_max:
            rows = rows @ a
            rows -= np.sum(rows, axis=1, keepdims=True) * limit_row[None]
    # 2^n_max (limit points of the deepest sub-patches' corners at (2^-n, 0), (2^-n, 2^-n), (0, 2^-n) - l).
    deep = np.zeros((4, len(config)))
    for k in range(3):
        deep[k + 1] = _CORNER_VALUE @ table[3 * (n_max - 1) + k, :16]
    rule = classes.rule[local.face_verts[c0]]
    crease = bool(classes.open_fan[c0]) and rule in (Rule.CREASE, Rule.CORNER)
    deep = _onto_tangent_plane(a, deep, crease)
    table[3 * n_max, :16] = _bilinear_control_points() @ deep
    return IrregularTable(selection, equal, table, n_max, subdominant)


DENSE_EIGEN_WIDTH = 200
"""Up to this neighbourhood width (valence ~96) the eigenvalues come from a dense decomposition; wider ones
(poles) only need the few of largest modulus, from ARPACK: the dense O(W^3) decomposition took minutes at
valence 500."""

_LEADING = 6
"""How many eigenvalues of largest modulus the wide case computes (1, the subdominant pair, the next)."""


def _leading_eigenvalues(a: np.ndarray) -> np.ndarray:
    """Eigenvalues of `a`: all of them (narrow `a`), or the `_LEADING` of largest modulus."""
    if len(a) <= DENSE_EIGEN_WIDTH:
        return np.linalg.eigvals(a)
    return _leading_eigenpairs(a)[0]


def _leading_eigenpairs(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(values, right vectors)` of `a`: all of them (narrow `a`), or the `_LEADING` of largest modulus."""
    if len(a) <= DENSE_EIGEN_WIDTH:
        return np.linalg.eig(a)
    import scipy.sparse.linalg as spla

    return spla.eigs(sp.csr_array(a), k=_LEADING, which="LM", tol=1e-13, maxiter=20 * len(a))


def _limit_row(a: np.ndarray) -> np.ndarray:
    """The left eigenvector of `a` for the eigenvalue 1, normalised to sum 1 (the limit position mask)."""
    w = len(a)
    system = np.vstack([a.T - np.eye(w), np.ones((1, w))])
    rhs = np.zeros(w + 1)
    rhs[-1] = 1.0
    row, *_ = np.linalg.lstsq(system, rhs, rcond=None)
    if np.abs(row @ a - row).max() > 1e-10:
        raise AssertionError("the local subdivision matrix has no simple eigenvalue 1")
    return row


def _onto_tangent_plane(a: np.ndarray, corners: np.ndarray, crease: bool) -> np.ndarray:
    """Moves the deep square's corners into the exact tangent plane at the irregular vertex.

    `corners (4, W)` are rows of (scaled) offsets of the corners' limit points from the limit point (row 0
    is zero). Each row is replaced by its component along the left eigenvectors of the two largest
    eigenvalues below 1 (the subdominant pair in the interior, the crease and cross-crease ones in a sector
    bounded by sharp edges), whose span applied to the control points is the limit tangent plane. The change
    is of relative size `(mu / lambda)^n_max` (`mu` the next eigenvalue), far below the patch's accuracy, and
    makes the normal at `u = v = 0` the exact limit normal. Where the surface has no tangent plane (no gap
    after the pair: e.g. valence 2, or a sector of five or more faces at a crease, where two cross eigenvalues
    exceed the crease's 1/2), the secants are kept.
    """
    values, right = _leading_eigenpairs(a)
    order = np.argsort(-np.abs(values))
    pair, third = order[1:3], order[3] if len(order) > 3 else None
    if len(pair) < 2 or (third is not None and np.abs(values[third]) > np.abs(values[pair[1]]) - 1e-6):
        return corners  # no clear gap: leave the corners as they are
    if crease and not np.isclose(values[pair], 0.5).any():
        return corners
    if len(a) <= DENSE_EIGEN_WIDTH:  # invariant subspaces: well defined for a defective pair too
        left, r = invariant_pair(a, values[pair[0]], values[pair[1]])
        return corners @ r.T @ np.linalg.solve(left @ r.T, left)
    r = right[:, pair]
    values_t, left_t = _leading_eigenpairs(a.T)
    picks = []
    for lam in values[pair]:
        candidates = [i for i in np.argsort(np.abs(values_t - lam)) if i not in picks]
        picks.append(candidates[0])
    left = left_t[:, picks].T
    # x -> x R (L R)^-1 L keeps the component of the row vector x along the left eigenvectors.
    return np.real(corners @ r @ np.linalg.solve(left @ r, left))


def invariant_pair(a: np.ndarray, first, second) -> tuple[Float[np.ndarray, "2 W"], Float[np.ndarray, "2 W"]]:
    """`(left (2, W), right (2, W))`: real bases of the left and right invariant subspaces of `a (W, W)` for its
    eigenvalues `first`, `second` (a complex pair, or two real values, possibly equal).

    Both are null spaces of `M = (a - first I)(a - second I)` (real: `a^2 - 2 Re(first) a + |first|^2 I` for
    a pair), read off its SVD. Unlike eigenvectors they stay well defined when the eigenvalue is double and
    defective (a Jordan block: at a valence-4 dart `eig` returns two nearly parallel eigenvectors)."""
    if abs(np.imag(first)) > 1e-12:
        trace, product = 2.0 * np.real(first), abs(first) ** 2
    else:
        trace, product = np.real(first) + np.real(second), np.real(first) * np.real(second)
    m = a @ a - trace * a + product * np.eye(len(a))
    u, _, vt = np.linalg.svd(m)
    return u[:, -2:].T, vt[-2:]
