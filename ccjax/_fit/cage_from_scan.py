"""Starting cages from scans: a quad cage whose shape, genus and boundaries follow a scan (host only).

The pipeline (measured against the alternatives in `docs/cages.md`, `benchmarks/bench_cages.py`):

1. **Surface.** A scan mesh is cleaned: duplicate vertices merged, degenerate and repeated faces and the faces
   on non-manifold edges (shared by three or more faces) and around non-manifold vertices dropped, connected
   components under 2% of the area dropped, faces oriented consistently (outward when closed). A bare point cloud is first turned into a
   surface: normals by PCA of the 16 nearest neighbours, oriented consistently along a minimum spanning tree
   (Hoppe et al. 1992), screened Poisson reconstruction (Kazhdan and Hoppe 2013, through `gpytoolbox`), and
   the Poisson faces farther than 1.5 point spacings from every point are cut away, so that an open scan
   gives an open surface and missing data gives holes.
2. **Holes.** With `close_holes=True` every boundary loop whose filling is small (its fan from the loop's
   centroid has at most `max_hole` of the area of its connected component) is closed with that fan; larger loops are the
   outline of an open scan (a range image, a bust cut at the neck) and stay open. `close_holes=False` keeps
   every boundary.
3. **Quads.** Field-aligned quad remeshing (Instant Meshes, Jakob et al. 2015, through `pynanoinstantmeshes`):
   a quad-dominant mesh of about `n_faces / 4` faces, split once into pure quads (every `k`-gon into `k`
   quads), so the cage is all quads with few extraordinary vertices; the field is aligned to the surface's
   boundaries when it has some. A surface of more than `REMESH_MAX_TRIANGLES` is read decimated
   (`remesh_input`). Its connectivity is cleaned and checked:
   one component, manifold, consistently oriented (`Mesh` validates it), with the genus and number of
   boundary loops of the surface from step 2; otherwise the remesher is retried at other sizes, and if none
   works an `InputError` names what is wrong.
4. **Limit placement.** Catmull-Clark shrinks a cage, so cage vertices lying on the scan put the limit
   surface inside it. A few Gauss-Newton (ICP) steps move the cage so that its *limit* surface lies on the
   scan: `limit_masks(level-2 mesh) @ refinement @ P` is fitted by sparse least squares to the closest
   points of the scan (surface -> scan) and to area samples of the scan (scan -> surface: each pulls its
   nearest limit vertex), with a small damping toward the previous step.
5. **Choice.** For `"quads"` with the limit placement, steps 3 and 4 run for each Instant Meshes setting of
   `REMESH_VARIANTS` (its defaults, the field aligned to creases, the intrinsic field smoothing), for an adaptive
   cage (`ADAPTIVE_SHARE`: a coarser cage whose worst-placed faces are split) and for the **mixed** cage
   (`mixed_cage`: quadric decimation, whose vertices are dense where the scan has detail, its triangles paired
   into quads by `pair_triangles`: about three quarters of the faces are quads). The cage whose placed limit
   surface is closest to the scan (`placement_error`; the mixed cage's error counted `MIXED_PENALTY` times) among
   those with at most 5% more faces than asked and the scan's topology (else with a warning) is returned, unless
   it bridges a gap: a cage whose placed surface reaches more than `BRIDGE_FACTOR` times farther from the scan than
   another's (`placement_reach`) comes after those that do not. Which
   one wins varies from scan to scan: Instant Meshes quads on smooth scans (the bunny), the mixed cage on detailed
   ones (the armadillo, Nefertiti, Demosthenes). Every candidate is first creased along the scan's sharp features
   (`feature_creases`: cage edges that follow scan edges sharper than `FEATURE_ANGLE`, in chains at least
   `FEATURE_MIN_LENGTH` of the diagonal long), so that a box or a cut plane keeps its edges.
"""

import os
import sys
import warnings
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla
from jaxtyping import Float
from scipy.spatial import cKDTree

from .._errors import InputError, TopologyError, TopologyErrorCode, list_some
from .._inputs import check_points
from .._limit.masks import limit_masks
from .._refinement.hierarchy import hierarchy
from .._topology.mesh import Mesh
from .metrics import closest_points, point_mesh_distance

__all__ = [
    "ADAPTIVE_SHARE",
    "BRIDGE_FACTOR",
    "CAGE_METHODS",
    "CORNER_ANGLE",
    "FEATURE_ANGLE",
    "FEATURE_MIN_LENGTH",
    "MAX_EXTRA_FACES",
    "MIXED_PENALTY",
    "mixed_cage",
    "REMESH_MAX_TRIANGLES",
    "REMESH_VARIANTS",
    "boundary_loops",
    "cage_choices",
    "cage_on_surface",
    "check_cage_options",
    "clean_surface",
    "boundary_corners",
    "cage_topology",
    "clean_cage",
    "dissolve_valence_two",
    "feature_creases",
    "fill_holes",
    "face_errors",
    "fit_limit_to_surface",
    "pair_triangles",
    "placement_error",
    "placement_reach",
    "quad_remesh",
    "split_faces",
    "split_worst_faces",
    "reconstruct_surface",
    "remesh_input",
    "scan_surface",
]

CAGE_METHODS = ("quads", "mixed", "qem-quads", "qem")
"""`"quads"`: the closest placed of the candidates of step 5 of the module docs (default); `"mixed"`: quadric
decimation, its triangles paired into quads (`mixed_cage`), about `n_faces` faces;
`"qem-quads"`: quadric decimation to `n_faces / 3` triangles, then one Catmull-Clark split (every triangle becomes 3
quads); `"qem"`: a triangle cage of `n_faces` triangles from quadric decimation (`fast-simplification`), the common
baseline."""

MIN_FACES = 8
_INSTALL = "pip install 'ccjax[points]'"


def scan_surface(points, surface=None, *, close_holes: bool = True, max_hole: float = 0.25):
    """The surface a cage is built on: steps 1 and 2 of the module docs.

    **Arguments:** `points (n, 3)`, `surface` (a `trimesh.Trimesh`, or `None` to reconstruct one from the
    points), `close_holes`, `max_hole` (as `ccjax.cage_from_scan`).

    **Returns:** `(surface, hole_fill)`: the cleaned surface with its holes closed, and a `trimesh.Trimesh` of
    the patches that close them (`None` when none were closed).
    """
    import trimesh

    points = check_points(points, name="scan")
    if surface is None or len(getattr(surface, "faces", ())) == 0:
        surface = reconstruct_surface(points)
    surface = clean_surface(surface)
    hole_fill = None
    if close_holes:
        filled = fill_holes(surface, max_hole)
        if len(filled.faces) > len(surface.faces):
            hole_fill = trimesh.Trimesh(filled.vertices, np.asarray(filled.faces)[len(surface.faces):], process=False)
            hole_fill.remove_unreferenced_vertices()
        surface = filled
    return surface, hole_fill


REMESH_VARIANTS = ({}, {"creaseAngle": 60.0}, {"extrinsic": False})
"""Instant Meshes settings tried for a `"quads"` cage with `fit_limit` (step 5 of the module docs): its defaults,
the field aligned to creases of more than 60 degrees, and the intrinsic smoothing of the field. Which one gives the
closest placed limit surface varies from scan to scan (`benchmarks/RESULTS.md`, section Scans)."""

REMESH_MAX_TRIANGLES = 100_000
"""Instant Meshes reads a scan of more triangles than this decimated to this many (quadric decimation, when it keeps
the scan's topology): its cost grows with the input (4.7 s a call on 362k triangles, 1.4 s on 100k), while a cage
of a few thousand faces does not need the scan's resolution. The candidates are still placed on, and measured
against, the full scan."""

ADAPTIVE_SHARE = 0.2
"""The adaptive candidate (step 5 of the module docs) starts from a cage of `1 - ADAPTIVE_SHARE` of the faces and
spends the rest of the vertex budget on splitting the faces where its placed limit surface is farthest from the
scan."""

MIXED_PENALTY = 1.1
"""The mixed cage (quadric decimation, triangles paired into quads: step 5 of the module docs) is chosen when its
placement error times this factor is the lowest. On the benchmark scans the mixed cage fits detailed scans far
better (armadillo, Nefertiti, Demosthenes: placement 15-22% closer, fits 1.4-1.8x closer) and the smooth bunny
worse (placement 3% closer, fit 1.6x farther) than the Instant Meshes quads (`benchmarks/RESULTS.md`, Scans)."""

FEATURE_ANGLE = 60.0
"""`feature_creases`: scan edges whose faces' normals differ by more than this many degrees are feature edges."""

CORNER_ANGLE = 60.0
"""`boundary_corners`: cage boundary vertices where the boundary turns by more than this many degrees are corners."""

FEATURE_MIN_LENGTH = 0.25
"""`feature_creases`: a chain of cage edges along the scan's features is tagged only if its length is at least this
fraction of the scan's bounding-box diagonal (isolated sharp edges of an organic scan are noise: tagging them
cost Nefertiti and Demosthenes 4-5% RMS, while the 12 edges of a box are one chain many diagonals long)."""

PAIR_MAX_COS = 0.95
"""`pair_triangles`: the largest |cos| of a corner angle of a merged quad (corners between about 18 and 162 degrees)."""

PAIR_MAX_DIHEDRAL = 70.0
"""`pair_triangles`: the largest angle in degrees between the normals of two triangles merged into a quad."""

MAX_EXTRA_FACES = 0.05
"""A remeshing variant may give at most this share more faces than `n_faces` to be a candidate."""

BRIDGE_FACTOR = 1.5
"""A candidate whose placed limit surface reaches more than this factor farther from the scan than another's
(`placement_reach`) is ranked after it, however close its RMS: its faces bridge a gap, or cut a part, that the
other cage resolves. On the armadillo at 2,000 faces, Instant Meshes' quads span two claws of a foot (placed
reach 0.86-1.11% of the diagonal against the mixed cage's 0.30%; fitted, max 1.10% against 0.62%); at 1,000
faces the adaptive cage reaches 1.76x as far as the mixed cage and fits worse (alone, with the defaults of the
morning of 24 Dec: 0.0875% RMS against 0.0704%; `fit_scan`, which fitted both, always kept the mixed one). At
the other benchmark scans and sizes the cage kept reaches at most 1.19x as far as the shortest-reaching one
(`benchmarks/RESULTS.md`, section Scans)."""


def cage_on_surface(surface, n_faces: int = 1000, *, method: str = "quads", fit_limit: bool = True):
    """Steps 3 to 5 of the module docs on a surface from `scan_surface`: `(mesh, positions (n_vertices, 3))`."""
    expected = cage_topology(Mesh(np.asarray(surface.faces), len(surface.vertices)))
    if method == "mixed":
        mesh, positions = mixed_cage(surface, n_faces, expected)
        return mesh, (fit_limit_to_surface(mesh, positions, surface) if fit_limit else positions)
    if method != "quads":
        mesh, positions = _qem_cage(surface, n_faces, expected, quads=method == "qem-quads")
        return mesh, (fit_limit_to_surface(mesh, positions, surface) if fit_limit else positions)
    if not fit_limit:
        return quad_remesh(surface, n_faces, expected)
    return cage_choices(surface, n_faces, expected)[0]


class _Candidate(NamedTuple):
    """A cage of step 5, placed: ranked by `_rank` (the scan's topology first, then no bridges, then the closest
    placed limit surface, then the order tried)."""

    warned: bool
    error: float
    reach: float
    mesh: Mesh
    positions: np.ndarray
    index: int
    caught: list


def cage_choices(surface, n_faces: int = 1000, expected: dict | None = None) -> list[tuple[Mesh, np.ndarray]]:
    """Step 5 of the module docs: the placed cage kept, first; then, when that is the adaptive cage, the next best
    candidate as well (its closest placed surface does not always fit best: `ccjax.fit_scan` fits both a few
    iterations and goes on with the closer). Warnings of the cage kept are re-emitted."""
    if expected is None:
        expected = cage_topology(Mesh(np.asarray(surface.faces), len(surface.vertices)))
    adaptive, mixed = len(REMESH_VARIANTS), len(REMESH_VARIANTS) + 1  # the indices after the Instant Meshes variants
    candidates, error = [], None
    remesher_input = remesh_input(surface, expected)
    for index, options in enumerate(REMESH_VARIANTS):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                mesh, positions = quad_remesh(remesher_input, n_faces, expected, **options)
            except InputError as failure:
                error = error or failure
                continue
        if index > 0 and mesh.n_faces > (1 + MAX_EXTRA_FACES) * n_faces:
            continue
        candidates.append(_placed(mesh, positions, surface, index, caught))
    if not candidates:
        raise error
    # One more candidate sized by the error: a coarser cage whose worst-placed faces are split.
    default = next((c for c in candidates if c.index == 0), None)
    if default is not None and ADAPTIVE_SHARE > 0:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                coarse, placed = quad_remesh(remesher_input, int(round((1 - ADAPTIVE_SHARE) * n_faces)), expected)
            except InputError:
                coarse = None
        if coarse is not None and cage_topology(coarse) == expected:
            placed = fit_limit_to_surface(coarse, placed, surface)
            mesh, positions = split_worst_faces(coarse, placed, surface, default.mesh.n_vertices)
            if mesh.n_vertices > coarse.n_vertices:
                candidates.append(_placed(mesh, positions, surface, adaptive, caught))
    # And the mixed cage, of as many faces: quadric decimation, its triangles paired into quads. Its placement
    # error counts `MIXED_PENALTY` times: a quad cage with few extraordinary vertices is kept unless the mixed
    # cage places clearly closer.
    try:
        mesh, positions = mixed_cage(surface, n_faces, expected)
    except InputError:
        mesh = None
    if mesh is not None and mesh.n_faces <= (1 + MAX_EXTRA_FACES) * n_faces:
        candidates.append(_placed(mesh, positions, surface, mixed, [], penalty=MIXED_PENALTY))
    ranked = _rank(candidates)
    for warning in ranked[0].caught:
        warnings.warn(warning.message, warning.category, stacklevel=4)
    choices = [(ranked[0].mesh, ranked[0].positions)]
    if ranked[0].index == adaptive:
        choices += [(c.mesh, c.positions) for c in ranked if c.index != adaptive][:1]
    return choices


def remesh_input(surface, expected: dict | None = None, max_triangles: int | None = None):
    """What Instant Meshes reads for `surface`: `surface` itself, or, when it has more than `max_triangles`
    (default `REMESH_MAX_TRIANGLES`) triangles, a quadric decimation of it to that many whose topology
    (`cage_topology`) is `expected` (default that of `surface`; if the decimation changes it, `surface`)."""
    import trimesh

    max_triangles = REMESH_MAX_TRIANGLES if max_triangles is None else max_triangles
    if len(surface.faces) <= max_triangles:
        return surface
    try:
        import fast_simplification
    except ImportError:
        return surface
    if expected is None:
        expected = cage_topology(Mesh(np.asarray(surface.faces), len(surface.vertices)))
    vertices, faces = fast_simplification.simplify(np.asarray(surface.vertices, np.float64),
                                                   np.asarray(surface.faces, np.int32), target_count=max_triangles)
    decimated = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=True)
    try:
        same = cage_topology(Mesh(np.asarray(decimated.faces), len(decimated.vertices))) == expected
    except (TopologyError, InputError, ValueError):  # a decimation with non-manifold edges
        same = False
    return decimated if same else surface


def _placed(mesh: Mesh, positions, surface, index: int, caught: list, *, penalty: float = 1.0) -> _Candidate:
    """A candidate of step 5: `mesh` creased along the features of `surface` (`positions` on it), placed
    (`fit_limit_to_surface`), its placement error times `penalty` and its reach; `caught` the warnings its
    remeshing gave."""
    mesh = boundary_corners(feature_creases(mesh, positions, surface), positions)
    positions = fit_limit_to_surface(mesh, positions, surface)
    fine, x, nearest = _nearest_vertices(mesh, positions, surface, 2)  # once for the error and the reach
    return _Candidate(len(caught) > 0, penalty * _error_at(fine, x, nearest, surface), _reach_at(x, nearest, surface),
                      mesh, positions, index, caught)


def _rank(candidates: list[_Candidate]) -> list[_Candidate]:
    """The candidates best first: those that kept the scan's topology (no warning) first; among them, those whose
    reach is within `BRIDGE_FACTOR` of the smallest; then by placement error, then in the order tried."""
    unwarned = [c.reach for c in candidates if not c.warned] or [c.reach for c in candidates]
    shortest = min(unwarned)
    return sorted(candidates, key=lambda c: (c.warned, c.reach > BRIDGE_FACTOR * shortest, c.error, c.index))


def check_cage_options(n_faces, method: str = "quads", max_hole: float = 0.25) -> None:
    """Raises `InputError` for an `n_faces` below `MIN_FACES`, an unknown `method` or a `max_hole` outside `[0, 1]`."""
    if isinstance(n_faces, bool) or not isinstance(n_faces, (int, np.integer)) or n_faces < MIN_FACES:
        raise InputError(f"n_faces must be an integer >= {MIN_FACES}, got {n_faces!r}")
    if method not in CAGE_METHODS:
        raise InputError(f"method must be one of {CAGE_METHODS}, got {method!r}")
    if not (isinstance(max_hole, (int, float)) and 0.0 <= max_hole <= 1.0):
        raise InputError(f"max_hole must be a fraction in [0, 1], got {max_hole!r}")


# ----------------------------------------------------------------------------------------------- surfaces


def clean_surface(surface, min_component: float = 0.02):
    """A cleaned copy of a triangle mesh: see step 1 of the module docs (components with less than
    `min_component` of the area are dropped, the largest is always kept). Raises `InputError` if nothing is left."""
    import trimesh

    vertices = np.asarray(surface.vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(surface.faces, dtype=np.int64).reshape(-1, 3)
    bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
    if bad.size:
        raise InputError(f"scan mesh has {bad.size} vertex/vertices with NaN or Inf coordinates: {list_some(bad)}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError("scan mesh has face indices out of range")
    tm = trimesh.Trimesh(vertices, faces, process=True, validate=True)
    tm.update_faces(tm.unique_faces())
    # Faces on edges shared by three or more faces: drop them all (the gap is filled like a hole).
    edges = tm.edges_sorted
    _, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    on_bad_edge = (counts[inverse.reshape(-1)] > 2).reshape(-1, 3).any(axis=1)
    if on_bad_edge.any():
        tm.update_faces(~on_bad_edge)
    tm.remove_unreferenced_vertices()
    _drop_bowties(tm)
    if len(tm.faces) == 0:
        raise InputError("the scan mesh has no usable faces (all degenerate, repeated or non-manifold)")
    labels = trimesh.graph.connected_component_labels(tm.face_adjacency, node_count=len(tm.faces))
    area = np.bincount(labels, weights=tm.area_faces)
    if len(area) > 1:
        keep = (area >= min_component * area.sum()) | (area == area.max())
        dropped = 1 - area[keep].sum() / area.sum()
        if dropped > 0.01:
            warnings.warn(
                f"the scan has {len(area)} connected components; keeping the {int(keep.sum())} with at least "
                f"{100 * min_component:g}% of its area, dropping {100 * dropped:.1f}% of its area", stacklevel=4,
            )
        tm.update_faces(keep[labels])
        tm.remove_unreferenced_vertices()
    trimesh.repair.fix_winding(tm)
    if tm.is_watertight and tm.volume < 0:
        tm.invert()
    _drop_bowties(tm)
    return tm


def _drop_bowties(tm, max_rounds: int = 8) -> None:
    """Removes (in place) the faces around vertices where separate fans of faces meet, until there are none."""
    for _ in range(max_rounds):
        if len(tm.faces) == 0:
            return
        try:
            Mesh(np.asarray(tm.faces), len(tm.vertices))
            return
        except TopologyError as error:
            if error.code != TopologyErrorCode.NON_MANIFOLD_VERTEX:
                raise InputError(f"the scan mesh cannot be repaired: {error}") from None
            bad = np.zeros(len(tm.vertices), dtype=bool)
            bad[error.indices] = True
            tm.update_faces(~bad[tm.faces].any(axis=1))
            tm.remove_unreferenced_vertices()
    raise InputError("the scan mesh keeps non-manifold vertices after repair")


def reconstruct_surface(points: Float[np.ndarray, "n 3"], *, k: int = 16, depth: int | None = None):
    """A triangle mesh through a point cloud: see step 1 of the module docs (needs `gpytoolbox`)."""
    import trimesh

    points = check_points(points, name="scan")
    points = np.unique(points, axis=0)
    if len(points) < 4 * k:
        raise InputError(f"a point cloud needs at least {4 * k} distinct points to reconstruct a surface, got {len(points)}")
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if spread[1] <= 1e-9 * spread[0]:
        raise InputError("the scan's points are collinear: no surface to reconstruct")
    try:
        import gpytoolbox
    except ImportError:
        raise ImportError(f"reconstructing a surface from a point cloud needs gpytoolbox: {_INSTALL}") from None
    normals, spacing = _oriented_normals(points, k)
    if depth is None:
        # Depth 9 for 10^4 to 10^5 points, less for fewer: deeper or shallower trees give spurious handles.
        depth = int(np.clip(np.round(np.log2(len(points)) / 2) + 2, 7, 9))
    with _quiet():
        vertices, faces = gpytoolbox.point_cloud_to_mesh(points, normals, psr_depth=depth, psr_screening_weight=10.0)
    tm = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=True)
    # Cut away what no point supports: faces farther than 1.5 spacings (8th-neighbour distances) from every point.
    distance, _ = cKDTree(points).query(tm.triangles_center, workers=-1)
    tm.update_faces(distance <= 1.5 * spacing)
    tm.remove_unreferenced_vertices()
    if len(tm.faces) == 0:
        raise InputError("surface reconstruction of the point cloud produced no surface near the points")
    return tm


def _oriented_normals(points: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """Unit normals by local PCA, oriented consistently along a minimum spanning tree of the k-NN graph, outward
    on the whole (positive flux through the points' centroid); and the median distance to the 8th neighbour."""
    tree = cKDTree(points)
    distance, neighbours = tree.query(points, k=k + 1, workers=-1)
    local = points[neighbours] - points[neighbours].mean(axis=1, keepdims=True)
    _, eigenvectors = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    normals = eigenvectors[:, :, 0]
    n = len(points)
    rows = np.repeat(np.arange(n), k)
    cols = neighbours[:, 1:].ravel()
    cost = 1.0 + 1e-6 - np.abs(np.einsum("ij,ij->i", normals[rows], normals[cols]))
    graph = sp.coo_array((cost, (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    tree_graph = csgraph.minimum_spanning_tree(graph)
    tree_graph = tree_graph + tree_graph.T
    n_parts, part = csgraph.connected_components(tree_graph, directed=False)
    parent = np.arange(n)
    for root in np.unique(part, return_index=True)[1]:  # one search per component (few)
        order, predecessors = csgraph.breadth_first_order(tree_graph, int(root), directed=False)
        parent[order[1:]] = predecessors[order[1:]]
    # Flip relative to the parent where the normals disagree; compose the flips to the root by pointer jumping.
    sign = np.where(np.einsum("ij,ij->i", normals, normals[parent]) < 0, -1.0, 1.0)
    sign[parent == np.arange(n)] = 1.0
    pointer = parent.copy()
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 1):
        sign = sign * sign[pointer]
        pointer = pointer[pointer]
    normals = normals * sign[:, None]
    # Each component outward on the whole.
    flux = np.bincount(part, weights=np.einsum("ij,ij->i", normals, points - points.mean(axis=0)), minlength=n_parts)
    normals = normals * np.where(flux[part] < 0, -1.0, 1.0)[:, None]
    return normals, float(np.median(distance[:, min(8, k)]))


def boundary_loops(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The boundary half-edges of a triangle (or any polygon) mesh and their loops.

    **Returns:** `(half_edges (b, 2), loop (b,))`: each boundary half-edge `(from, to)` in its face's order,
    and the index of its loop (connected components of the boundary edges).
    """
    faces = np.asarray(faces, dtype=np.int64)
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2)
    key = np.sort(directed, axis=1)
    code = key[:, 0] * max(n_vertices, 1) + key[:, 1]  # one integer per edge: a 1-D `unique`, 10x faster
    _, inverse, counts = np.unique(code, return_inverse=True, return_counts=True)
    half_edges = directed[counts[inverse.reshape(-1)] == 1]
    if len(half_edges) == 0:
        return half_edges, np.zeros(0, dtype=np.int64)
    graph = sp.coo_array((np.ones(len(half_edges)), (half_edges[:, 0], half_edges[:, 1])), shape=(n_vertices,) * 2)
    _, label = csgraph.connected_components(graph, directed=False)
    _, loop = np.unique(label[half_edges[:, 0]], return_inverse=True)
    return half_edges, loop.reshape(-1)


def fill_holes(surface, max_hole: float = 0.25):
    """Closes each boundary loop whose fan from its centroid has at most `max_hole` of the area of its
    connected component.

    **Returns:** a new `trimesh.Trimesh` (the input if nothing is filled).
    """
    import trimesh

    vertices = np.asarray(surface.vertices, dtype=np.float64)
    faces = np.asarray(surface.faces, dtype=np.int64)
    half_edges, loop = boundary_loops(faces, len(vertices))
    if len(half_edges) == 0:
        return surface
    n_loops = int(loop.max()) + 1
    centroid = np.stack([np.bincount(loop, weights=vertices[half_edges[:, 0], i]) for i in range(3)], 1)
    centroid /= np.bincount(loop)[:, None]
    a, b, c = vertices[half_edges[:, 1]], vertices[half_edges[:, 0]], centroid[loop]
    fan_area = np.bincount(loop, weights=0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1), minlength=n_loops)
    # Compare each fan with the area of its own connected component (a small open part keeps its outline).
    edges = np.asarray(surface.edges_unique)
    graph = sp.coo_array((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(vertices),) * 2)
    _, part = csgraph.connected_components(graph, directed=False)
    part_area = np.bincount(part[faces[:, 0]], weights=np.asarray(surface.area_faces), minlength=len(vertices))
    loop_area = np.zeros(n_loops)
    loop_area[loop] = part_area[part[half_edges[:, 0]]]
    holes = fan_area <= max_hole * loop_area
    if not holes.any():
        return surface
    new_index = len(vertices) + np.cumsum(holes) - 1
    fill = holes[loop]
    # The fan runs against the boundary half-edges, so it keeps the surface's orientation.
    triangles = np.stack([half_edges[fill, 1], half_edges[fill, 0], new_index[loop[fill]]], axis=1)
    return trimesh.Trimesh(
        np.concatenate([vertices, centroid[holes]]), np.concatenate([faces, triangles]), process=False
    )


# -------------------------------------------------------------------------------------------------- cages


def cage_topology(mesh: Mesh) -> dict:
    """`{"components", "boundary_loops", "genus"}` of a mesh (genus per component from Euler's formula)."""
    used = np.bincount(mesh.face_verts, minlength=mesh.n_vertices) > 0
    edges = mesh.edges
    graph = sp.coo_array((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(mesh.n_vertices,) * 2)
    _, label = csgraph.connected_components(graph, directed=False)
    components = len(np.unique(label[used]))
    boundary = edges[mesh.is_boundary_edge]
    loops = 0
    if len(boundary):
        bgraph = sp.coo_array((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=graph.shape)
        _, blabel = csgraph.connected_components(bgraph, directed=False)
        loops = len(np.unique(blabel[boundary.ravel()]))
    chi = int(used.sum()) - mesh.n_edges + mesh.n_faces
    return {"components": components, "boundary_loops": loops, "genus": (2 * components - chi - loops) // 2}


def quad_remesh(surface, n_faces: int, expected: dict | None = None, **options) -> tuple[Mesh, np.ndarray]:
    """A pure-quad cage of about `n_faces` faces over `surface` (Instant Meshes): step 3 of the module docs.

    `expected`: the `cage_topology` the cage must have (default: that of `surface`); `options`: more keyword
    arguments of `pynanoinstantmeshes.remesh` (`creaseAngle`, `extrinsic`, ...).
    """
    try:
        import pynanoinstantmeshes
    except ImportError:
        raise ImportError("quad remeshing needs pynanoinstantmeshes: pip install pynanoinstantmeshes") from None
    vertices = np.ascontiguousarray(surface.vertices, dtype=np.float32)
    faces = np.ascontiguousarray(surface.faces, dtype=np.uint32)
    if expected is None:
        expected = cage_topology(Mesh(np.asarray(surface.faces), len(surface.vertices)))
    if expected["genus"] > 0 and n_faces < 9 * expected["genus"]:
        raise InputError(
            f"n_faces={n_faces} is too small for a scan of genus {expected['genus']}: a quad cage of genus g needs "
            f"at least 9 g faces (here {9 * expected['genus']})"
        )
    problems, fallback = [], None
    for scale in (1.0, 1.1, 0.9, 0.8):
        target = max(int(round(scale * n_faces / 4)), 2)
        with _quiet():
            out_vertices, out_faces = pynanoinstantmeshes.remesh(
                vertices, faces, target, deterministic=True, align_to_boundaries=expected["boundary_loops"] > 0,
                **options,
            )
        result = _clean_cage(np.asarray(out_vertices, np.float64), np.asarray(out_faces, np.int64))
        if isinstance(result, str):
            problems.append(f"{4 * target} faces: {result}")
            continue
        mesh, positions = result
        mesh, positions, found = _without_extra_holes(mesh, positions, surface, expected)
        if found == expected:
            return _orient_like(mesh, positions, surface), positions
        problems.append(f"{mesh.n_faces} faces: {_describe(found)}")
        # Handles and holes smaller than the cage's faces may close; nothing else may change.
        smaller = (1 <= found["components"] <= expected["components"] and found["genus"] <= expected["genus"]
                   and found["boundary_loops"] <= expected["boundary_loops"])
        if smaller and (fallback is None or _size(found) > _size(fallback[2])):
            fallback = (mesh, positions, found)
    if fallback is not None:
        mesh, positions, found = fallback
        warnings.warn(
            f"the cage has {_describe(found)}, the scan {_describe(expected)}: handles or holes smaller than the "
            f"cage's faces were closed (a larger n_faces keeps them)", stacklevel=4,
        )
        return _orient_like(mesh, positions, surface), positions
    raise InputError(
        f"could not build a valid quad cage of about {n_faces} faces for a scan with {_describe(expected)}; "
        f"the quad remesher gave: {'; '.join(problems)}"
    )


def _without_extra_holes(mesh: Mesh, positions: np.ndarray, surface, expected: dict) -> tuple[Mesh, np.ndarray, dict]:
    """`(mesh, positions, cage_topology)`: the cage with its holes closed (`_close_cage_holes`) when it has more
    boundary loops than `expected`, else as it is."""
    found = cage_topology(mesh)
    if found["boundary_loops"] > expected["boundary_loops"]:
        mesh, positions = _close_cage_holes(mesh, positions, surface)
        found = cage_topology(mesh)
    return mesh, positions, found


def _close_cage_holes(mesh: Mesh, positions: np.ndarray, surface) -> tuple[Mesh, np.ndarray]:
    """Closes the cage's boundary loops that are not near a boundary of `surface` (holes the remesher left
    where it could not extract faces) with a fan of quads around a new vertex at the loop's centroid (one
    triangle for a loop of odd length)."""
    corners = np.flatnonzero(mesh.corner_twin < 0)
    if corners.size == 0:
        return mesh, positions
    start, end = mesh.face_verts[corners], mesh.face_verts[mesh.corner_next[corners]]
    # Order each loop: the next half-edge starts where this one ends; ranks by pointer jumping.
    following = np.full(mesh.n_vertices, -1, dtype=np.int64)
    following[start] = np.arange(len(corners))
    nxt = following[end]
    if (nxt < 0).any():
        return mesh, positions
    graph = sp.coo_array((np.ones(len(nxt)), (np.arange(len(nxt)), nxt)), shape=(len(nxt),) * 2)
    _, loop = csgraph.connected_components(graph, directed=False)
    anchor = np.full(loop.max() + 1, len(nxt))
    np.minimum.at(anchor, loop, np.arange(len(nxt)))
    # Distance from each half-edge back to its loop's anchor, walking `prev` (the anchor stops the walk).
    prev = np.empty_like(nxt)
    prev[nxt] = np.arange(len(nxt))
    is_anchor = anchor[loop] == np.arange(len(nxt))
    pointer = np.where(is_anchor, np.arange(len(nxt)), prev)
    rank = (~is_anchor).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(len(nxt), 2)))) + 1):
        rank = rank + rank[pointer]
        pointer = pointer[pointer]
    length = np.bincount(loop)
    # Loops along the scan's own boundary stay open.
    half_edges, _ = boundary_loops(np.asarray(surface.faces), len(surface.vertices))
    spacing = np.median(np.linalg.norm(positions[mesh.edges[:, 0]] - positions[mesh.edges[:, 1]], axis=1))
    if len(half_edges):
        near, _ = cKDTree(np.asarray(surface.vertices)[np.unique(half_edges)]).query(positions[start], workers=-1)
        near_boundary = np.bincount(loop, weights=near < 2.0 * spacing) / length
    else:
        near_boundary = np.zeros(len(length))
    spurious = (near_boundary < 0.5) & (length >= 3)
    if not spurious.any():
        return mesh, positions
    offset = np.concatenate([[0], np.cumsum(length)])
    ordered = np.empty(len(nxt), dtype=np.int64)
    ordered[offset[loop] + rank] = start
    centre_index = mesh.n_vertices + np.cumsum(spurious) - 1
    centres = np.stack([np.bincount(loop, weights=positions[start, i]) for i in range(3)], 1) / length[:, None]

    def at(step):
        return ordered[offset[loop] + (rank + step) % length[loop]]

    k = length[loop]
    quad = spurious[loop] & (rank % 2 == 0) & (rank + 2 <= k)
    triangle = spurious[loop] & (k % 2 == 1) & (rank == k - 1)
    quads = np.stack([centre_index[loop], at(2), at(1), at(0)], 1)[quad]
    triangles = np.stack([centre_index[loop], at(1), at(0)], 1)[triangle]
    face_verts = np.concatenate([mesh.face_verts, quads.ravel(), triangles.ravel()])
    sizes = np.concatenate([mesh.face_sizes, np.full(len(quads), 4), np.full(len(triangles), 3)])
    try:
        closed = Mesh.from_flat(face_verts, sizes, mesh.n_vertices + int(spurious.sum()))
    except TopologyError:
        return mesh, positions
    return dissolve_valence_two(closed, np.concatenate([positions, centres[spurious]]))


def dissolve_valence_two(mesh: Mesh, positions: np.ndarray, max_rounds: int = 8) -> tuple[Mesh, np.ndarray]:
    """`(mesh, positions)` without interior vertices of valence 2: each one's two faces `(v, a, ..., b)` and
    `(v, b, ..., a)` are merged into one face (`a, ..., b` then the rest of the second face) and `v` is removed (two quads become one
    quad). The limit surface has no exact evaluation at such vertices, and they are poor cage vertices anyway.
    Merges that would repeat a corner are skipped."""
    for _ in range(max_rounds):
        lone = np.flatnonzero((mesh.vertex_valence == 2) & (mesh.vertex_n_faces == 2) & ~mesh.is_boundary_vertex)
        if lone.size == 0:
            break
        first = mesh.corners_by_vertex[mesh.vertex_corner_offsets[lone]]
        second = mesh.corners_by_vertex[mesh.vertex_corner_offsets[lone] + 1]
        f1, f2 = mesh.corner_face[first], mesh.corner_face[second]
        # One merge per face and round: a vertex goes when it is the first candidate of both its faces.
        index = np.arange(len(lone))
        owner = np.full(mesh.n_faces, len(lone))
        np.minimum.at(owner, f1, index)
        np.minimum.at(owner, f2, index)
        width = int(mesh.face_sizes.max())
        k = np.arange(width)

        def rotated(corner):  # the face of `corner`, starting at it, padded with -1
            face = mesh.corner_face[corner]
            size = mesh.face_sizes[face][:, None]
            local = (mesh.corner_local[corner][:, None] + k) % size
            return np.where(k < size, mesh.face_verts[mesh.face_offsets[face][:, None] + local], -1), size

        r1, s1 = rotated(first)
        r2, s2 = rotated(second)
        merged = np.concatenate([np.where((k >= 1) & (k < s1), r1, -1), np.where((k >= 2) & (k < s2 - 1), r2, -1)], 1)
        ordered = np.sort(merged, axis=1)
        repeated = ((ordered[:, 1:] == ordered[:, :-1]) & (ordered[:, 1:] >= 0)).any(axis=1)
        size = (merged >= 0).sum(axis=1)
        take = (owner[f1] == index) & (owner[f2] == index) & (f1 != f2) & ~repeated & (size >= 3)
        if not take.any():
            break
        drop = np.zeros(mesh.n_faces, dtype=bool)
        drop[f1[take]] = drop[f2[take]] = True
        keep_corner = ~drop[mesh.corner_face]
        new = merged[take]
        face_verts = np.concatenate([mesh.face_verts[keep_corner], new[new >= 0]])
        sizes = np.concatenate([mesh.face_sizes[~drop], size[take]])
        alive = np.ones(mesh.n_vertices, dtype=bool)
        alive[lone[take]] = False
        renumber = np.cumsum(alive) - 1
        try:
            mesh = Mesh.from_flat(renumber[face_verts], sizes, int(alive.sum()))
        except TopologyError:
            break
        positions = positions[alive]
    return mesh, positions


def _size(topology: dict) -> int:
    return 100 * topology["components"] + topology["genus"] + topology["boundary_loops"]


def _describe(topology: dict) -> str:
    return (f"{topology['components']} component(s), genus {topology['genus']}, "
            f"{topology['boundary_loops']} boundary loop(s)")


def clean_cage(vertices, faces, surface) -> tuple[Mesh, np.ndarray]:
    """A validated cage from a remesher's `vertices (n, 3)` and `faces (m, k)` (see `_clean_cage`), oriented like
    `surface`. Raises `InputError` saying why when no valid cage is left."""
    result = _clean_cage(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    if isinstance(result, str):
        raise InputError(f"the remeshed cage is not valid: {result}")
    return _orient_like(result[0], result[1], surface), result[1]


def _clean_cage(vertices: np.ndarray, faces: np.ndarray, retries: int = 3):
    """Drops repeated corners, degenerate and duplicate faces and all but the largest component, then validates.

    **Returns:** `(Mesh, positions)`, or a string saying why the result is not a valid cage.
    """
    if len(faces) == 0:
        return "no faces"
    faces = faces.reshape(len(faces), -1)
    width = faces.shape[1]
    # A corner equal to the next one is dropped (a triangle stored as a degenerate quad becomes a triangle).
    repeated = faces == np.roll(faces, -1, axis=1)
    sizes = width - repeated.sum(axis=1)
    keep = sizes >= 3
    face_verts, sizes = faces[keep][~repeated[keep]], sizes[keep]
    owner = np.repeat(np.arange(len(sizes)), sizes)
    # Duplicate faces (the same vertex set): keep the first of each.
    order = np.lexsort((face_verts, owner))
    rank = np.arange(len(face_verts)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    padded = np.full((len(sizes), width), -1, dtype=np.int64)
    padded[owner, rank] = face_verts[order]
    _, first = np.unique(padded, axis=0, return_index=True)
    unique = np.zeros(len(sizes), dtype=bool)
    unique[first] = True
    # The largest connected component (by faces), through the face-vertex incidence graph.
    incidence = sp.coo_array((np.ones(len(face_verts)), (owner, face_verts)), shape=(len(sizes), len(vertices)))
    _, label = csgraph.connected_components(sp.bmat([[None, incidence], [incidence.T, None]]), directed=False)
    face_label = label[: len(sizes)]
    # Components of a few faces are remesher debris; real parts of the scan are far larger.
    count = np.bincount(face_label[unique], minlength=int(face_label.max()) + 1)
    keep_face = unique & (count[face_label] >= max(8, 0.01 * count.sum()))
    face_verts, sizes = face_verts[keep_face[owner]], sizes[keep_face]
    used, face_verts = np.unique(face_verts, return_inverse=True)
    try:
        mesh = Mesh.from_flat(face_verts.reshape(-1), sizes, len(used))
    except TopologyError as error:
        repairable = (TopologyErrorCode.NON_MANIFOLD_VERTEX, TopologyErrorCode.NON_MANIFOLD_EDGE)
        if error.code not in repairable or retries == 0:
            return str(error)
        # Separate fans meeting at a vertex (usually on a boundary), or an edge of three faces (a decimation's
        # collapse in a thin part): drop the faces at its vertices and clean again; the hole left is closed by
        # the caller (`_close_cage_holes`) when the scan has no boundary there.
        at_bad = np.isin(face_verts.reshape(-1), error.indices)
        keep = ~np.bincount(np.repeat(np.arange(len(sizes)), sizes), weights=at_bad, minlength=len(sizes)).astype(bool)
        owner = np.repeat(np.arange(len(sizes)), sizes)
        padded = np.full((len(sizes), width), -1, dtype=np.int64)
        rank = np.arange(len(face_verts)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
        padded[owner, rank] = used[face_verts.reshape(-1)]
        padded = padded[keep]
        # Pad shorter faces by repeating their last corner (dropped again as a repeated corner).
        last = padded[np.arange(len(padded)), sizes[keep] - 1]
        padded = np.where(padded < 0, last[:, None], padded)
        return _clean_cage(vertices, padded, retries - 1)
    positions = vertices[used]
    area = _face_areas(mesh, positions)
    flat = np.flatnonzero(area <= 1e-12 * area.max())
    if flat.size:
        return f"{flat.size} face(s) of zero area"
    return dissolve_valence_two(mesh, positions)


def _face_areas(mesh: Mesh, positions: np.ndarray) -> np.ndarray:
    """`(n_faces,)` area of each face (of its triangle fan)."""
    corners = positions[mesh.triangles()]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    owner = np.repeat(np.arange(mesh.n_faces), mesh.face_sizes - 2)
    return np.bincount(owner, weights=0.5 * np.linalg.norm(normal, axis=1), minlength=mesh.n_faces)


def _orient_like(mesh: Mesh, positions: np.ndarray, surface) -> Mesh:
    """`mesh`, its faces reversed if on the whole they face against the normals of `surface` nearby."""
    corners = positions[mesh.triangles()]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    _, nearest = cKDTree(np.asarray(surface.vertices)).query(corners.mean(axis=1), workers=-1)
    agreement = np.einsum("ij,ij->", normal, np.asarray(surface.vertex_normals)[nearest])
    if agreement >= 0:
        return mesh
    reverse = mesh.face_offsets[mesh.corner_face] + mesh.face_sizes[mesh.corner_face] - 1 - mesh.corner_local
    return Mesh.from_flat(mesh.face_verts[reverse], mesh.face_sizes, mesh.n_vertices)


def _qem_cage(surface, n_faces: int, expected: dict, *, quads: bool) -> tuple[Mesh, np.ndarray]:
    """Quadric decimation (`fast-simplification`), optionally followed by one Catmull-Clark split into quads.

    A surface of no more triangles than asked is taken as it is. Decimation can leave an edge with three faces or
    change the topology; it is retried at 3% more and fewer
    triangles and with less aggressive collapses (`agg` 7 down to 3; a try that stops more than 10% short of its
    target ends the search: gentler collapses get no farther) before an `InputError` lists what each try gave."""
    try:
        import fast_simplification
    except ImportError:
        raise ImportError("QEM cages need fast-simplification: pip install fast-simplification") from None
    from .._refinement.hierarchy import subdivide

    triangles = n_faces // 3 if quads else n_faces
    all_vertices, all_faces = np.asarray(surface.vertices, np.float64), np.asarray(surface.faces, np.int32)
    problems = []
    for aggressiveness, scale in [(a, s) for a in (7, 6, 5, 4, 3) for s in (1.0, 1.03, 0.97)]:
        target = max(int(round(scale * triangles)), 4)
        if target >= len(all_faces):  # nothing to decimate: the surface's own triangles
            vertices, faces = all_vertices, all_faces
        else:
            vertices, faces = fast_simplification.simplify(all_vertices, all_faces, target_count=target,
                                                           agg=aggressiveness)
        if len(faces) > 1.1 * target:  # stopped short of the target: gentler collapses get no farther
            problems.append(f"{target} triangles (agg {aggressiveness}): stopped at {len(faces)}")
            break
        result = _clean_cage(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
        if isinstance(result, str):
            problems.append(f"{target} triangles (agg {aggressiveness}): {result}")
            continue
        mesh, positions, found = _without_extra_holes(*result, surface, expected)  # holes of `_clean_cage`'s repairs
        mesh = _orient_like(mesh, positions, surface)
        if found != expected:
            problems.append(f"{target} triangles (agg {aggressiveness}): {_describe(found)}")
            continue
        return subdivide(mesh, positions, 1) if quads else (mesh, positions)
    raise InputError(f"quadric decimation to about {triangles} triangles gave no valid cage with "
                     f"{_describe(expected)}: {'; '.join(problems)}")


def feature_creases(mesh: Mesh, positions, surface, *, angle: float = FEATURE_ANGLE, tolerance: float = 0.2,
                    min_length: float | None = None) -> Mesh:
    """`mesh` with its edges along the sharp features of `surface` tagged infinitely sharp (creases; where three
    or more meet, the crease rules make a corner).

    A scan edge is a feature edge when the normals of its two faces differ by more than `angle` degrees. A cage
    edge follows a feature when 5 points along it (its ends, a quarter, half and three quarters of the way) each
    lie within `tolerance` times its length of a feature edge, and the feature there runs along it (|cos| > 0.9).
    Such edges are kept in chains (connected through shared vertices) at least `min_length` times the scan's
    bounding-box diagonal long (default `FEATURE_MIN_LENGTH`); shorter chains are left smooth.

    **Arguments:** `mesh` and `positions (n_vertices, 3)` on the scan (a remesher's output, before the limit
    placement), `surface` a `trimesh.Trimesh`.

    **Returns:** `mesh`, or a copy of it with `edge_sharpness` 10 on the feature edges (other tags kept).
    """
    min_length = FEATURE_MIN_LENGTH if min_length is None else min_length
    x = np.asarray(positions, dtype=np.float64)
    sharp_pairs = np.asarray(surface.face_adjacency_angles) > np.radians(angle)
    if not sharp_pairs.any():
        return mesh
    vertices = np.asarray(surface.vertices, dtype=np.float64)
    ends = np.asarray(surface.face_adjacency_edges)[sharp_pairs]
    t = np.linspace(0.0, 1.0, 5)[:, None]
    samples = (vertices[ends[:, 0], None] * (1 - t) + vertices[ends[:, 1], None] * t).reshape(-1, 3)
    along = vertices[ends[:, 1]] - vertices[ends[:, 0]]
    along = np.repeat(along / np.linalg.norm(along, axis=1, keepdims=True), len(t), axis=0)
    tree = cKDTree(samples)
    a, b = mesh.edges[:, 0], mesh.edges[:, 1]
    vector = x[b] - x[a]
    length = np.linalg.norm(vector, axis=1)
    unit = vector / np.maximum(length, 1e-300)[:, None]
    follows = length > 0
    for s in (0.0, 0.25, 0.5, 0.75, 1.0):
        distance, nearest = tree.query(x[a] + s * vector, workers=-1)
        follows &= distance < tolerance * length
        if 0.0 < s < 1.0:
            follows &= np.abs(np.einsum("ij,ij->i", along[nearest], unit)) > 0.9
    if not follows.any():
        return mesh
    edges = np.flatnonzero(follows)
    graph = sp.coo_array((np.ones(len(edges)), (a[edges], b[edges])), shape=(mesh.n_vertices, mesh.n_vertices))
    _, label = csgraph.connected_components(graph, directed=False)
    chain = np.bincount(label[a[edges]], weights=length[edges], minlength=int(label.max()) + 1)
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    edges = edges[chain[label[a[edges]]] >= min_length * diagonal]
    if not len(edges):
        return mesh
    sharpness = np.array(mesh.edge_sharpness, dtype=np.float64)
    sharpness[edges] = np.maximum(sharpness[edges], 10.0)
    return mesh.with_tags(edge_sharpness=sharpness)


def boundary_corners(mesh: Mesh, positions, *, angle: float = CORNER_ANGLE) -> Mesh:
    """`mesh` with the vertices where its boundary turns by more than `angle` degrees tagged infinitely sharp
    (corners: the limit surface passes through them and its boundary curve has a kink there). Catmull-Clark's
    boundary curve rounds every boundary vertex; at a corner of the scan's boundary (a cut sheet, a machined part)
    the surface then leaves the scan's corner bare and the fit stretches the boundary past the scan's edge
    beside it to cover it.

    **Arguments:** `mesh` and `positions (n_vertices, 3)` on the scan (a remesher's output).

    **Returns:** `mesh`, or a copy of it with `vertex_sharpness` 10 at the corners (other tags kept).
    """
    x = np.asarray(positions, dtype=np.float64)
    corner = np.flatnonzero(mesh.is_boundary_edge[mesh.corner_edge])  # boundary half-edges (start -> end)
    start, end = mesh.face_verts[corner], mesh.face_verts[mesh.corner_next[corner]]
    following, preceding = np.full(mesh.n_vertices, -1), np.full(mesh.n_vertices, -1)
    following[start], preceding[end] = end, start
    vertex = start[np.bincount(start, minlength=mesh.n_vertices)[start] == 1]  # on one boundary fan
    a, b = x[preceding[vertex]] - x[vertex], x[following[vertex]] - x[vertex]
    cosine = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
    corners = vertex[cosine > np.cos(np.radians(180.0 - angle))]  # the edges meet at under 180 - angle degrees
    if not len(corners):
        return mesh
    sharpness = np.array(mesh.vertex_sharpness, dtype=np.float64)
    sharpness[corners] = np.maximum(sharpness[corners], 10.0)
    return mesh.with_tags(vertex_sharpness=sharpness)


def mixed_cage(surface, n_faces: int, expected: dict | None = None) -> tuple[Mesh, np.ndarray]:
    """The mixed cage of about `n_faces` faces over `surface`: quadric decimation to a triangle mesh, its triangles
    paired into quads (`pair_triangles`); decimated again to fewer triangles (twice at most) while it has more
    than `MAX_EXTRA_FACES` more faces than asked. Vertices are where the decimation put them (not placed).

    **Returns:** `(mesh, positions (n_vertices, 3))`: quads and the triangles left unpaired, with the topology
    `expected` (default: that of `surface`). Raises `InputError` when decimation gives no valid cage."""
    if expected is None:
        expected = cage_topology(Mesh(np.asarray(surface.faces), len(surface.vertices)))
    triangles = 2 * n_faces  # a closed triangle mesh has about 2 V triangles; pairing halves most of them
    for _ in range(3):
        triangles_mesh, positions = _qem_cage(surface, triangles, expected, quads=False)
        mesh = pair_triangles(triangles_mesh, positions)
        if mesh.n_faces <= (1 + MAX_EXTRA_FACES) * n_faces:
            break
        triangles = int(round(triangles_mesh.n_faces * n_faces / mesh.n_faces))
    return mesh, positions


def pair_triangles(mesh: Mesh, positions, *, max_cos: float = PAIR_MAX_COS, max_dihedral: float = PAIR_MAX_DIHEDRAL
                   ) -> Mesh:
    """Merges pairs of adjacent triangles of `mesh` into quads, best-shaped first (greedy matching).

    Two triangles sharing an edge are a candidate when the quad they make has every corner angle's |cos| below
    `max_cos` (so it is convex and not a sliver) and the angle between their normals is below `max_dihedral`
    degrees; candidates are taken in order of `1 - max |cos| - dihedral / 180`, each triangle in at most one
    quad (rounds of "the best candidate of both its triangles", vectorised). Faces that are not triangles, and
    triangles left unpaired, are kept as they are.

    **Arguments:** `mesh`, `positions (n_vertices, 3)`.

    **Returns:** the mesh of quads and remaining faces over the same vertices (quads first).
    """
    x = np.asarray(positions, dtype=np.float64)
    face = mesh.corner_face
    twin = mesh.corner_twin
    triangle = mesh.face_sizes == 3
    # A candidate per interior edge between two triangles, from its corner of lower index.
    corner = np.flatnonzero((twin > np.arange(mesh.n_corners)) & triangle[face] & triangle[face[np.maximum(twin, 0)]])
    other = twin[corner]
    verts = mesh.face_verts
    a, b = verts[corner], verts[mesh.corner_next[corner]]
    c, d = verts[mesh.corner_prev[corner]], verts[mesh.corner_prev[other]]
    quads = np.stack([b, c, a, d], axis=1)  # a -> b -> c and b -> a -> d: the boundary b c a d keeps the orientation
    p = x[quads]
    forward = np.roll(p, -1, axis=1) - p
    backward = np.roll(p, 1, axis=1) - p
    cos = np.einsum("qkj,qkj->qk", forward, backward) / np.maximum(
        np.linalg.norm(forward, axis=2) * np.linalg.norm(backward, axis=2), 1e-300)
    worst = np.abs(cos).max(axis=1)
    n0 = np.cross(x[b] - x[a], x[c] - x[a])
    n1 = np.cross(x[a] - x[b], x[d] - x[b])
    dihedral = np.degrees(np.arccos(np.clip(np.einsum("qj,qj->q", n0, n1) / np.maximum(
        np.linalg.norm(n0, axis=1) * np.linalg.norm(n1, axis=1), 1e-300), -1.0, 1.0)))
    eligible = (worst < max_cos) & (dihedral < max_dihedral)
    corner, other, quads = corner[eligible], other[eligible], quads[eligible]
    score = (1.0 - worst - dihedral / 180.0)[eligible]
    rank = np.empty(len(score), dtype=np.int64)
    rank[np.argsort(-score, kind="stable")] = np.arange(len(score))
    f0, f1 = face[corner], face[other]
    taken = np.zeros(mesh.n_faces, dtype=bool)
    chosen = np.zeros(len(score), dtype=bool)
    alive = np.ones(len(score), dtype=bool)
    while alive.any():  # each round takes at least the best live candidate
        best = np.full(mesh.n_faces, len(score), dtype=np.int64)
        np.minimum.at(best, f0[alive], rank[alive])
        np.minimum.at(best, f1[alive], rank[alive])
        now = alive & (best[f0] == rank) & (best[f1] == rank)
        chosen |= now
        taken[f0[now]] = taken[f1[now]] = True
        alive &= ~(taken[f0] | taken[f1])
    kept = np.flatnonzero(~taken)
    kept_corners = np.flatnonzero(~taken[face])
    flat = np.concatenate([quads[chosen].ravel(), verts[kept_corners]])
    sizes = np.concatenate([np.full(int(chosen.sum()), 4), mesh.face_sizes[kept]])
    return Mesh.from_flat(flat, sizes, mesh.n_vertices)


# ---------------------------------------------------------------------------------------- limit placement


def fit_limit_to_surface(
    mesh: Mesh, positions, surface, *, iterations: int = 4, levels: int = 2, damping: float = 1e-3,
    n_samples: int = 20000, seed: int = 0, points: Float[np.ndarray, "m 3"] | None = None, closest: bool = False,
) -> Float[np.ndarray, "n_vertices 3"]:
    """Moves the cage so that its limit surface lies on `surface`: step 4 of the module docs.

    Each iteration solves `min |S P - C|^2 / m + |S_Q P - Q|^2 / s + damping |P - P_prev|^2 / n` for the cage
    `P`, with `S` the limit positions of the level-`levels` vertices as a sparse matrix of the cage, `C` their
    closest points on the scan (on the tangent plane of the nearest scan vertex), `Q` `s` area samples of the
    scan and `S_Q` the rows of the limit vertices nearest to them.

    `closest`: `S_Q` are instead the rows of the samples' closest points on the limit surface (on its
    level-`levels + 1` tessellation: the barycentric combination of the rows of the closest triangle's corners,
    `closest_points`). For a surface already near the scan (`ccjax.fit_scan`'s polish): the nearest vertex
    pulls a vertex up to half a tessellation edge along the surface, which on a precise fit costs more than the
    step gains (a genus-3 surface fitted to 0.0043% of the diagonal went to 0.0106% symmetric RMS; with the
    closest points, to 0.0037%). For a cage far from the scan (the placement of a remesher's cage, which the
    limit surface shrinks inside) the nearest vertices are kept: there the closest points gave the bunny's
    2,000-face cage a start whose fit bulged 2% of the diagonal below the base (`benchmarks/RESULTS.md`, Scans).

    `points`: `(m, 3)` the scan's points, for a scan that is a point cloud and `surface` its reconstruction: `C`
    are then the projections onto the tangent planes of the nearest point (its normal from the nearest vertex of
    `surface`) and `Q` `n_samples` of the points, so that the placement follows the points, not the
    reconstruction, which lies off them where they are sparse (Nefertiti's vertices: 0.14% RMS of the diagonal).
    """
    import trimesh

    positions = np.asarray(positions, dtype=np.float64)
    levels_mesh = hierarchy(mesh, levels + int(closest))  # one level finer for the closest points
    limit = sp.csr_array(limit_masks(levels_mesh.meshes[levels])[0] @ levels_mesh.composite(levels))
    if closest:
        fine_limit = sp.csr_array(limit_masks(levels_mesh.mesh)[0] @ levels_mesh.composite())
        triangles = np.asarray(levels_mesh.mesh.without_holes().triangles())
    normals = np.asarray(surface.vertex_normals, np.float64)
    if points is None:
        samples, _ = trimesh.sample.sample_surface(surface, int(n_samples), seed=seed)
        samples = np.asarray(samples, np.float64)
        vertices = np.asarray(surface.vertices, np.float64)
    else:
        vertices = np.asarray(points, np.float64)
        normals = normals[cKDTree(np.asarray(surface.vertices)).query(vertices, workers=-1)[1]]
        chosen = np.random.default_rng(seed).choice(len(vertices), min(int(n_samples), len(vertices)), replace=False)
        samples = vertices[np.sort(chosen)]
    surface_tree = cKDTree(vertices)
    n = mesh.n_vertices
    for _ in range(iterations):
        x = limit @ positions
        _, nearest = surface_tree.query(x, workers=-1)
        offset = np.einsum("ij,ij->i", x - vertices[nearest], normals[nearest])
        on_scan = x - offset[:, None] * normals[nearest]
        if closest:
            _, triangle, barycentric = closest_points(fine_limit @ positions, triangles, samples)
            corners = triangles[triangle]
            rows = sum(sp.diags_array(barycentric[:, j]) @ fine_limit[corners[:, j]] for j in range(3))
        else:
            rows = limit[cKDTree(x).query(samples, workers=-1)[1]]
        lhs = (limit.T @ limit) / len(x) + (rows.T @ rows) / len(samples) + damping * sp.identity(n) / n
        rhs = (limit.T @ on_scan) / len(x) + (rows.T @ samples) / len(samples) + damping * positions / n
        positions = spla.spsolve(sp.csc_matrix(lhs), rhs)
    return positions


def split_worst_faces(mesh: Mesh, positions, surface, max_vertices: int) -> tuple[Mesh, np.ndarray]:
    """`(mesh, positions)` with the faces where the limit surface is farthest from `surface` (`face_errors`)
    split, worst first, as many as keep at most `max_vertices` vertices (`split_faces`; positions not placed)."""
    positions = np.asarray(positions, dtype=np.float64)
    order = np.argsort(face_errors(mesh, positions, surface))[::-1]

    def split(k):
        chosen = np.zeros(mesh.n_faces, dtype=bool)
        chosen[order[:k]] = True
        return split_faces(mesh, positions, chosen)

    # The number of vertices grows with k (the closure of a larger choice holds the smaller's): bisect.
    low, high = 0, mesh.n_faces
    while low < high:
        k = (low + high + 1) // 2
        if split(k)[0].n_vertices <= max_vertices:
            low = k
        else:
            high = k - 1
    return split(low) if low else (mesh, positions)


def split_faces(mesh: Mesh, positions, chosen) -> tuple[Mesh, np.ndarray]:
    """Splits the faces `chosen` (`(n_faces,)` bool) like one Catmull-Clark step (a vertex at the centroid and at
    each edge's midpoint, a quad per corner), after closing the choice under "a face with two or more split edges
    is split"; a face with one split edge gains its midpoint as a corner (a quad becomes a pentagon).

    **Returns:** the new `Mesh` (old vertices keep their indices, then the edge midpoints, then the centroids) and
    its positions (midpoints and centroids of the old ones).
    """
    positions = np.asarray(positions, dtype=np.float64)
    chosen = np.asarray(chosen, dtype=bool).copy()
    face = mesh.corner_face
    while True:
        edge_split = np.zeros(mesh.n_edges, dtype=bool)
        edge_split[mesh.corner_edge[chosen[face]]] = True
        count = np.bincount(face, weights=edge_split[mesh.corner_edge], minlength=mesh.n_faces)
        more = ~chosen & (count >= 2)
        if not more.any():
            break
        chosen |= more
    n = mesh.n_vertices
    midpoint = np.full(mesh.n_edges, -1, dtype=np.int64)
    midpoint[edge_split] = n + np.arange(int(edge_split.sum()))
    centre = np.full(mesh.n_faces, -1, dtype=np.int64)
    centre[chosen] = n + int(edge_split.sum()) + np.arange(int(chosen.sum()))
    centroid = np.stack([np.bincount(face, weights=positions[mesh.face_verts, i], minlength=mesh.n_faces)
                         for i in range(positions.shape[1])], 1) / mesh.face_sizes[:, None]
    edges = mesh.edges[edge_split]
    new_positions = np.concatenate([positions, 0.5 * (positions[edges[:, 0]] + positions[edges[:, 1]]),
                                    centroid[chosen]])
    corners = np.flatnonzero(chosen[face])
    quads = np.stack([mesh.face_verts[corners], midpoint[mesh.corner_edge[corners]], centre[face[corners]],
                      midpoint[mesh.corner_edge[mesh.corner_prev[corners]]]], 1)
    kept = np.flatnonzero(~chosen[face])
    sequence = np.stack([mesh.face_verts[kept], midpoint[mesh.corner_edge[kept]]], 1).ravel()
    owner = np.repeat(face[kept], 2)
    sequence, owner = sequence[sequence >= 0], owner[sequence >= 0]
    sizes = np.concatenate([np.bincount(owner, minlength=mesh.n_faces)[~chosen], np.full(len(quads), 4)])
    return Mesh.from_flat(np.concatenate([sequence, quads.ravel()]), sizes, len(new_positions)), new_positions


def _limit_points(mesh: Mesh, positions, levels: int):
    """`(hierarchy, x (n_level_vertices, 3))`: the level-`levels` hierarchy of `mesh` and its vertices pushed to
    the limit surface of `positions`."""
    levels_mesh = hierarchy(mesh, levels)
    return levels_mesh, limit_masks(levels_mesh.mesh)[0] @ (levels_mesh.composite() @ np.asarray(positions, np.float64))


def _inward(fine: Mesh, x, surface, n_samples: int, seed: int):
    """`(samples (s, 3), distance (s,))`: area samples of `surface` and their signed distances to the tangent plane
    of their nearest limit vertex `x (n, 3)` (of the mesh `fine`)."""
    import trimesh

    samples, _ = trimesh.sample.sample_surface(surface, int(n_samples), seed=seed)
    samples = np.asarray(samples)
    normals = np.asarray(trimesh.Trimesh(x, fine.triangles(), process=False).vertex_normals)
    _, nearest = cKDTree(x).query(samples, workers=-1)
    return samples, np.einsum("ij,ij->i", samples - x[nearest], normals[nearest])


def face_errors(mesh: Mesh, positions, surface, *, levels: int = 2, n_samples: int = 20000, seed: int = 0
                ) -> Float[np.ndarray, " n_faces"]:
    """`(n_faces,)` squared distances between the limit surface and `surface`, summed per cage face: of its
    level-`levels` faces' centres to the nearest scan vertex, and of the area samples of the scan nearest to them
    to their nearest limit vertex's tangent plane (weighted so that both directions count alike)."""
    levels_mesh, x = _limit_points(mesh, positions, levels)
    fine = levels_mesh.mesh
    # Child faces start at their parent's corners: walk each finest face up to its cage face.
    owner = np.arange(fine.n_faces)
    for parent in reversed(levels_mesh.meshes[:-1]):
        owner = parent.corner_face[owner]
    centres = np.stack([np.bincount(fine.corner_face, weights=x[fine.face_verts, i], minlength=fine.n_faces)
                        for i in range(3)], 1) / fine.face_sizes[:, None]
    outward, _ = cKDTree(np.asarray(surface.vertices)).query(centres, workers=-1)
    errors = np.bincount(owner, weights=outward**2, minlength=mesh.n_faces)
    samples, inward = _inward(fine, x, surface, n_samples, seed)
    _, at = cKDTree(centres).query(samples, workers=-1)
    errors += np.bincount(owner[at], weights=inward**2 * len(centres) / len(samples), minlength=mesh.n_faces)
    return errors


def placement_error(mesh: Mesh, positions, surface, *, levels: int = 2, n_samples: int = 20000, seed: int = 0) -> float:
    """A quick symmetric RMS distance between the limit surface of `(mesh, positions)` and `surface`: the
    level-`levels` limit vertices to their nearest scan vertex, and area samples of the scan to the tangent plane of
    their nearest limit vertex (KD-trees only; for ranking cages, not a measurement)."""
    return _error_at(*_nearest_vertices(mesh, positions, surface, levels), surface, n_samples, seed)


def placement_reach(mesh: Mesh, positions, surface, *, levels: int = 2) -> float:
    """How far the limit surface of `(mesh, positions)` reaches from `surface`: the largest exact distance of its
    level-`levels` limit vertices to the triangles of `surface` (`point_mesh_distance`). A cage whose faces span a
    gap between two parts of the scan (two fingers, two claws) reaches far into it, whatever its RMS."""
    _, x, nearest = _nearest_vertices(mesh, positions, surface, levels)
    return _reach_at(x, nearest, surface)


def _nearest_vertices(mesh: Mesh, positions, surface, levels: int) -> tuple[Mesh, np.ndarray, np.ndarray]:
    """`(fine, x, nearest)`: the level-`levels` mesh, its vertices pushed to the limit surface, and their distances
    to the nearest vertex of `surface`; what `placement_error` and `placement_reach` share."""
    levels_mesh, x = _limit_points(mesh, positions, levels)
    nearest, _ = cKDTree(np.asarray(surface.vertices)).query(x, workers=-1)
    return levels_mesh.mesh, x, nearest


def _error_at(fine: Mesh, x, outward, surface, n_samples: int = 20000, seed: int = 0) -> float:
    """`placement_error` from the limit points `x` of the mesh `fine` and their distances `outward` to the nearest
    scan vertex."""
    _, inward = _inward(fine, x, surface, n_samples, seed)
    return float(np.sqrt((np.sum(outward**2) + np.sum(inward**2)) / (len(outward) + len(inward))))


def _reach_at(x, nearest_vertex, surface) -> float:
    """`placement_reach` from the limit points `x` and their distances to the nearest scan vertex, an upper bound
    of the exact distance: exact distances are taken farthest first by that bound, in batches, until the bound
    falls below the largest found (a few batches instead of every point). The batches grow 4x each time: every
    call builds an AABB tree of the scan (0.3 s on 362k triangles)."""
    order = np.argsort(nearest_vertex)[::-1]
    farthest, begin, size = 0.0, 0, 1024
    while begin < len(order):
        batch = order[begin : begin + size]
        if nearest_vertex[batch[0]] <= farthest:
            break
        farthest = max(farthest, float(point_mesh_distance(surface, x[batch]).max()))
        begin, size = begin + size, 4 * size
    return farthest


class _quiet:
    """Silences C/C++ output written to the process's stdout and stderr (the remesher prints its progress)."""

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self._saved = [os.dup(1), os.dup(2)]
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)
        os.dup2(self._null, 2)
        return self

    def __exit__(self, *exc):
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(self._saved[0], 1)
        os.dup2(self._saved[1], 2)
        for fd in self._saved + [self._null]:
            os.close(fd)
        return False
