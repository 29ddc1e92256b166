"""Creases, corners, holes, boundary modes and the triangle option: OpenSubdiv agreement, rules by hand, invariants.

Creased shapes are compared with the Blender (OpenSubdiv) fixtures; the options Blender cannot express
(Chaikin creasing, holes, boundary "none", smooth triangles) are checked against the documented rules on
small hand-computed cases. `docs/opensubdiv_shapes.md` lists every shape that is not matched and why.
"""

import json
import pathlib
import re
import warnings

import numpy as np
import pytest
from helpers import DATA, FIXTURES, diagonal, grid, point_set_distance, shape, subset_distance, torus

import ccjax
from ccjax import Mesh, TopologyError, TopologyErrorCode
from ccjax._refinement.refine import vertex_rules_of
from ccjax._topology.mesh import effective_holes
from ccjax._refinement.rules import (
    Rule,
    child_edge_sharpness,
    decrement_sharpness,
    fractional_weights,
    incidences,
    vertex_rules,
)

TOLERANCE = 1e-5  # of the bounding-box diagonal
INDEX = json.loads((FIXTURES / "index.json").read_text())["fixtures"]
SHAPES_DOC = pathlib.Path(__file__).parents[1] / "docs" / "opensubdiv_shapes.md"
ALL_SHAPES = sorted(p.name[len("catmark_") : -len(".obj")] for p in DATA.glob("catmark_*.obj"))


def _load(name: str, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # hierarchical edits are ignored with a warning
        return shape(name, **kwargs)


def _loads(name: str) -> bool:
    try:
        _load(name)
    except TopologyError:
        return False
    return True


def _has_tags(name: str) -> bool:
    text = (DATA / f"catmark_{name}.obj").read_text()
    return any(line.startswith(("t crease", "t corner")) for line in text.splitlines())


LOADABLE = [name for name in ALL_SHAPES if _loads(name)]
CREASED = [
    f for f in INDEX if not f["limit"] and f["creases_applied"] and f["shape"] in LOADABLE and _has_tags(f["shape"])
]


def _points(mesh: Mesh, positions, levels: int):
    return ccjax.subdivide(mesh, positions, levels)


def _smooth_vertex_point(mesh: Mesh, positions, v: int) -> np.ndarray:
    """The smooth Catmull-Clark vertex point of interior vertex `v`, from the cage (independent loops)."""
    faces = mesh.faces_list()
    around = [f for f in faces if v in f]
    neighbours = {int(u) for e in mesh.edges for u in e if v in e and u != v}
    n = len(neighbours)
    face_avg = np.mean([positions[f].mean(axis=0) for f in around], axis=0)
    mid_avg = np.mean([(positions[v] + positions[u]) / 2 for u in neighbours], axis=0)
    return face_avg / n + 2 * mid_avg / n + (n - 3) * positions[v] / n


def _smooth_edge_point(mesh: Mesh, positions, a: int, b: int) -> np.ndarray:
    faces = [f for f in mesh.faces_list() if a in f and b in f]
    return (positions[a] + positions[b] + sum(positions[f].mean(axis=0) for f in faces)) / 4


def _edge_point_index(mesh: Mesh, a: int, b: int) -> int:
    return mesh.n_vertices + mesh.n_faces + int(mesh.edge_index([(a, b)])[0])


# ------------------------------------------------------------------------------------------ OpenSubdiv


@pytest.mark.parametrize("fixture", CREASED, ids=[f["file"][:-4] for f in CREASED])
def test_creased_shapes_match_opensubdiv(fixture):
    reference = np.load(FIXTURES / fixture["file"])
    mesh, positions = _load(fixture["shape"], boundary=fixture["boundary"])
    assert mesh.has_tags
    refined_mesh, refined = _points(mesh, positions, fixture["level"])
    assert refined_mesh.n_vertices == int(reference["n_points"])
    assert refined_mesh.n_faces == int(reference["n_faces"])
    points = reference["points"]
    if len(points) == refined_mesh.n_vertices:
        assert point_set_distance(refined, points) <= TOLERANCE * diagonal(refined)
    else:
        assert subset_distance(points, refined) <= TOLERANCE * diagonal(refined)


def _documented_shapes() -> dict[str, str]:
    rows = re.findall(r"^\|\s*`?catmark_([a-z0-9_]+)`?\s*\|(.*)$", SHAPES_DOC.read_text(), flags=re.MULTILINE)
    return {name: rest for name, rest in rows}


def test_every_shape_is_matched_at_levels_1_to_3_or_documented():
    matched: dict[str, set[int]] = {}
    for f in INDEX:
        if f["limit"] or f["shape"] not in LOADABLE:
            continue
        tags_ok = f["creases_applied"] or not _has_tags(f["shape"])
        if tags_ok:  # the shape as written (its own tags) was compared
            matched.setdefault(f["shape"], set()).add(f["level"])
    documented = _documented_shapes()
    for name in ALL_SHAPES:
        if matched.get(name) == {1, 2, 3}:
            continue
        assert name in documented, f"catmark_{name} is neither matched at levels 1-3 nor listed in {SHAPES_DOC.name}"
    assert set(documented) <= set(ALL_SHAPES)


def test_documented_rejections_are_the_shapes_mesh_rejects():
    documented = _documented_shapes()
    rejected = sorted(set(ALL_SHAPES) - set(LOADABLE))
    for name in rejected:
        assert "reject" in documented[name].lower(), name
        with pytest.raises(TopologyError, match="NON_MANIFOLD|REPEATED"):
            _load(name)


@pytest.mark.parametrize("index", range(5))
def test_hierarchical_edit_shapes_refine_exactly_as_their_cage(index):
    """OpenSubdiv 3 ignores hierarchical edits; the square_hedit cages share tent's topology and options, whose
    refinement is matched against OpenSubdiv, so their stencils must be tent's."""
    square, _ = _load(f"square_hedit{index}")
    tent, _ = _load("tent")
    for _ in range(3):
        (square, a), (tent, b) = ccjax.refine(square), ccjax.refine(tent)
        assert (a != b).nnz == 0


# ------------------------------------------------------------------------------------------ invariants


@pytest.mark.parametrize("name", LOADABLE)
def test_rows_sum_to_one_at_every_level(name):
    mesh, _ = _load(name)
    for _ in range(3):
        mesh, stencils = ccjax.refine(mesh)
        np.testing.assert_allclose(stencils.sum(axis=1), 1.0, atol=1e-12)
        assert np.all(np.diff(stencils.indptr) > 0)


@pytest.mark.parametrize("name", ["cube_creases1", "car", "chaikin1", "hole_test3", "edgenone", "nonquads", "pole8"])
def test_refined_mesh_tables_equal_a_freshly_derived_mesh(name):
    mesh, _ = _load(name)
    for _ in range(2):
        mesh, _ = ccjax.refine(mesh)
        fresh = Mesh(mesh.face_verts.reshape(-1, 4), mesh.n_vertices)  # validated from scratch
        for table in [
            "edges",
            "edge_keys",
            "corner_edge",
            "edge_n_faces",
            "corner_twin",
            "vertex_valence",
            "vertex_n_faces",
            "is_boundary_vertex",
            "is_boundary_edge",
            "vertex_corner_offsets",
        ]:
            np.testing.assert_array_equal(getattr(mesh, table), getattr(fresh, table), err_msg=table)
        grouped = mesh.corners_by_vertex
        np.testing.assert_array_equal(np.sort(grouped), np.arange(mesh.n_corners))
        np.testing.assert_array_equal(
            mesh.face_verts[grouped], np.repeat(np.arange(mesh.n_vertices), mesh.vertex_n_faces)
        )


def test_child_sharpness_is_in_child_edge_order_and_decays_uniformly():
    mesh, _ = _load("cubes_semisharp")
    child, _ = ccjax.refine(mesh)
    sharp = np.flatnonzero(mesh.edge_sharpness)
    base = mesh.n_vertices + mesh.n_faces
    for end in (0, 1):
        halves = child.edge_index(np.stack([mesh.edges[sharp, end], base + sharp], axis=1))
        assert np.all(halves >= 0)
        np.testing.assert_allclose(child.edge_sharpness[halves], decrement_sharpness(mesh.edge_sharpness[sharp]))
    assert child.edge_sharpness.sum() == pytest.approx(2 * decrement_sharpness(mesh.edge_sharpness).sum())
    np.testing.assert_allclose(child.vertex_sharpness[: mesh.n_vertices], decrement_sharpness(mesh.vertex_sharpness))
    assert not child.vertex_sharpness[mesh.n_vertices :].any()


def _ring_torus(n=8, m=6, sharpness=10.0, seed=0):
    """A bumpy torus with the tube ring i = 0 (vertices 0..m-1) creased."""
    faces, positions = torus(n, m)
    positions = positions + np.random.default_rng(seed).normal(scale=0.1, size=positions.shape)
    ring = np.stack([np.arange(m), (np.arange(m) + 1) % m], axis=1)
    return Mesh(faces, edge_sharpness=(ring, sharpness)), positions, np.arange(m)


def _bspline_refine_closed(polygon: np.ndarray) -> np.ndarray:
    """One step of uniform cubic B-spline subdivision of a closed polygon: (1, 6, 1)/8 and midpoints."""
    prev, nxt = np.roll(polygon, 1, axis=0), np.roll(polygon, -1, axis=0)
    out = np.empty((2 * len(polygon), polygon.shape[1]))
    out[0::2] = (prev + 6 * polygon + nxt) / 8
    out[1::2] = (polygon + nxt) / 2
    return out


def _follow_ring(meshes, ring):
    """The crease ring's vertex ids at each level: vertex points interleaved with the edge points between."""
    rings = [ring]
    for parent in meshes[:-1]:
        r = rings[-1]
        edge_points = parent.n_vertices + parent.n_faces + parent.edge_index(np.stack([r, np.roll(r, -1)], axis=1))
        interleaved = np.empty(2 * len(r), dtype=np.int64)
        interleaved[0::2], interleaved[1::2] = r, edge_points
        rings.append(interleaved)
    return rings


def test_infinitely_sharp_loop_is_the_cubic_bspline_of_its_polygon():
    mesh, positions, ring = _ring_torus()
    meshes, points, polygon = [mesh], positions, positions[ring]
    rings = [ring]
    for level in range(3):
        child, stencils = ccjax.refine(meshes[-1])
        meshes.append(child)
        points = stencils @ points
        rings = _follow_ring(meshes, ring)
        polygon = _bspline_refine_closed(polygon)
        np.testing.assert_allclose(points[rings[-1]], polygon, atol=1e-12)
        halves = child.edge_index(np.stack([rings[-1], np.roll(rings[-1], -1)], axis=1))
        np.testing.assert_array_equal(child.edge_sharpness[halves], 10.0)
    # and the limit: the original vertices converge to the B-spline curve points (p- + 4 p + p+) / 6
    curve = (np.roll(positions[ring], 1, axis=0) + 4 * positions[ring] + np.roll(positions[ring], -1, axis=0)) / 6
    errors = []
    for levels in (2, 4):
        _, pts = ccjax.subdivide(mesh, positions, levels)
        errors.append(np.abs(pts[ring] - curve).max())
    assert errors[1] < errors[0] / 10


def test_boundary_loop_of_a_grid_is_a_closed_bspline_with_edge_only():
    faces, positions = grid(4, 3)
    positions[:, 2] = np.random.default_rng(2).normal(size=len(positions))
    mesh = Mesh(faces, boundary="edge_only")
    nu, nv = 5, 4
    loop = [i * nv for i in range(nu)] + [(nu - 1) * nv + j for j in range(1, nv)]
    loop += [i * nv + nv - 1 for i in range(nu - 2, -1, -1)] + [j for j in range(nv - 2, 0, -1)]
    loop = np.asarray(loop)
    meshes, points, polygon = [mesh], positions, positions[loop]
    for _ in range(2):
        child, stencils = ccjax.refine(meshes[-1])
        meshes.append(child)
        points = stencils @ points
        polygon = _bspline_refine_closed(polygon)
        np.testing.assert_allclose(points[_follow_ring(meshes, loop)[-1]], polygon, atol=1e-12)


@pytest.mark.parametrize("sharpness", [1, 2, 3])
def test_integer_sharpness_is_a_crease_for_s_levels_then_smooth(sharpness):
    mesh, positions, ring = _ring_torus(sharpness=float(sharpness))
    meshes, points, polygon = [mesh], positions, positions[ring]
    for level in range(1, sharpness + 1):
        child, stencils = ccjax.refine(meshes[-1])
        meshes.append(child)
        points = stencils @ points
        polygon = _bspline_refine_closed(polygon)
        np.testing.assert_allclose(points[_follow_ring(meshes, ring)[-1]], polygon, atol=1e-12)
        assert child.has_tags == (level < sharpness)
    # from level s on: exactly the smooth stencils of the same topology
    tagged = meshes[-1]
    smooth = Mesh.unchecked(tagged.face_verts, tagged.face_sizes, tagged.n_vertices)
    assert not tagged.edge_sharpness.any() and not tagged.vertex_sharpness.any()
    assert (ccjax.refine(tagged)[1] != ccjax.refine(smooth)[1]).nnz == 0


def test_fractional_edge_sharpness_blends_midpoint_and_smooth_rules():
    faces, positions = grid(4, 4)
    positions[:, 2] = np.random.default_rng(3).normal(size=len(positions))
    line = [(5 * 2 + j, 5 * 2 + j + 1) for j in range(4)]  # the grid row i = 2, vertices 10..14
    for s in (0.25, 0.5, 1.0):
        mesh = Mesh(faces, edge_sharpness=(line, s))
        _, stencils = ccjax.refine(mesh)
        points = stencils @ positions
        a, b = 11, 12  # an interior edge of the crease
        expected = s * (positions[a] + positions[b]) / 2 + (1 - s) * _smooth_edge_point(mesh, positions, a, b)
        np.testing.assert_allclose(points[_edge_point_index(mesh, a, b)], expected, atol=1e-12)
        # vertex 12 has two crease edges: crease -> smooth transition with weight s
        crease = (positions[11] + 6 * positions[12] + positions[13]) / 8
        expected = s * crease + (1 - s) * _smooth_vertex_point(mesh, positions, 12)
        np.testing.assert_allclose(points[12], expected, atol=1e-12)


def test_corner_sharpness_holds_then_blends_then_smooths():
    mesh, positions = _load("cube")
    v = 0
    # corner rule while the child is still sharp (10, 1.5), transition weighted by the decayed sharpness
    for s, weight in [(10.0, 1.0), (1.5, 1.0), (0.5, 0.5), (1.0, 1.0)]:
        m = mesh.with_tags(vertex_sharpness={v: s})
        point = (ccjax.refine(m)[1] @ positions)[v]
        expected = weight * positions[v] + (1 - weight) * _smooth_vertex_point(m, positions, v)
        np.testing.assert_allclose(point, expected, atol=1e-12)
    # sharpness 1.5 is 0.5 at level 1, so the level-2 point of v blends its corner and smooth rules 1:1
    sharp = mesh.with_tags(vertex_sharpness={v: 1.5})
    child, stencils = ccjax.refine(sharp)
    assert child.vertex_sharpness[v] == 0.5
    points = stencils @ positions
    grand, stencils = ccjax.refine(child)
    assert not grand.has_tags
    expected = 0.5 * points[v] + 0.5 * _smooth_vertex_point(child, points, v)
    np.testing.assert_allclose((stencils @ points)[v], expected, atol=1e-12)


def test_valence_two_vertex_with_two_creased_edges_uses_the_crease_rule():
    """OpenSubdiv's rule (Blender differs and sharpens such vertices into corners, see the shapes doc)."""
    # a cube with vertex 8 inserted on its edge (2, 3): valence 2, two faces, both edges creased
    faces = [[0, 1, 2, 8, 3], [3, 8, 2, 6, 4], [0, 3, 4, 5], [0, 5, 7, 1], [1, 7, 6, 2], [5, 4, 6, 7]]
    positions = np.random.default_rng(4).normal(size=(9, 3))
    mesh = Mesh(faces, edge_sharpness={(2, 8): 3.0, (8, 3): 3.0})
    assert mesh.vertex_valence[8] == 2
    _, stencils = ccjax.refine(mesh)
    np.testing.assert_allclose((stencils @ positions)[8], (positions[2] + 6 * positions[8] + positions[3]) / 8)


def test_vertex_rules_of_a_grid_by_hand():
    faces, _ = grid(3, 3)  # vertex (i, j) = 4 i + j
    line = [(4, 5), (5, 6), (6, 7)]  # row i = 1 from the left boundary to the right one
    mesh = Mesh(faces, edge_sharpness=(line, 2.0), vertex_sharpness={10: 0.5})
    rules = vertex_rules_of(mesh)
    assert rules[0] == Rule.CREASE and rules[1] == Rule.CREASE  # edge_only: boundary corners and sides
    assert rules[5] == Rule.CREASE and rules[6] == Rule.CREASE  # on the crease line
    assert rules[4] == Rule.CORNER  # two boundary edges and the crease
    assert rules[9] == Rule.SMOOTH and rules[10] == Rule.CORNER
    assert vertex_rules_of(mesh.with_tags(boundary="edge_and_corner"))[0] == Rule.CORNER


def test_isolated_vertices_are_copied_on_the_creased_path():
    cube, positions = _load("cube_creases1")
    mesh = Mesh(
        cube.faces_list(),
        cube.n_vertices + 1,
        edge_sharpness=cube.edge_sharpness,
        vertex_sharpness={cube.n_vertices: 3.0},
    )
    points = np.vstack([positions, [[5.0, 6.0, 7.0]]])
    _, stencils = ccjax.refine(mesh)
    np.testing.assert_array_equal((stencils @ points)[cube.n_vertices], [5.0, 6.0, 7.0])
    assert vertex_rules_of(mesh)[cube.n_vertices] == Rule.CORNER
    np.testing.assert_allclose(
        (stencils @ points)[: cube.n_vertices], (ccjax.refine(cube)[1] @ positions)[: cube.n_vertices]
    )
    np.testing.assert_allclose(stencils.sum(axis=1), 1.0, atol=1e-12)


# --------------------------------------------------------------------------------------------- Chaikin


def test_chaikin_child_sharpness_by_hand():
    """catmark_chaikin2: a crease 2-6-10-14-18 of sharpness 0.5, 1.5, 2.5, 3.5 (2 and 18 on the boundary)."""
    mesh, _ = _load("chaikin2")
    assert mesh.crease_method == "chaikin"
    child, _ = ccjax.refine(mesh)
    base = mesh.n_vertices + mesh.n_faces
    expected = {  # (end vertex, edge): 3/4 own + 1/4 the other semi-sharp edge at that end, minus 1
        (2, (2, 6)): 0.0,  # only semi-sharp edge at vertex 2: 0.5 - 1 -> 0
        (6, (2, 6)): 0.0,  # 0.75 * 0.5 + 0.25 * 1.5 - 1 < 0
        (6, (6, 10)): 0.25,  # 0.75 * 1.5 + 0.25 * 0.5 - 1
        (10, (6, 10)): 0.75,  # 0.75 * 1.5 + 0.25 * 2.5 - 1
        (10, (10, 14)): 1.25,
        (14, (10, 14)): 1.75,
        (14, (14, 18)): 2.25,
        (18, (14, 18)): 2.5,  # boundary edges are infinitely sharp, not semi-sharp: 3.5 - 1
    }
    for (v, edge), s in expected.items():
        half = child.edge_index([(v, base + mesh.edge_index([edge])[0])])[0]
        assert child.edge_sharpness[half] == pytest.approx(s), (v, edge)
    uniform, _ = ccjax.refine(mesh.with_tags(crease_method="uniform"))
    assert not np.allclose(child.edge_sharpness, uniform.edge_sharpness)


def test_chaikin_vertex_transition_by_hand():
    """At vertex 6 of chaikin2 both child edges but one decay: crease -> dart, blended by the decayed 0.5."""
    mesh, positions = _load("chaikin2")
    _, stencils = ccjax.refine(mesh)
    points = stencils @ positions
    crease = (positions[2] + 6 * positions[6] + positions[10]) / 8
    np.testing.assert_allclose(points[6], 0.5 * crease + 0.5 * _smooth_vertex_point(mesh, positions, 6), atol=1e-12)
    # edge (6, 10), sharpness 1.5, keeps both children sharp (0.25, 0.75): its edge point is the midpoint
    np.testing.assert_allclose(points[_edge_point_index(mesh, 6, 10)], (positions[6] + positions[10]) / 2)
    # edge (2, 6), sharpness 0.5, both children smooth: blend with weight 0.5
    expected = 0.25 * (positions[2] + positions[6]) + 0.5 * _smooth_edge_point(mesh, positions, 2, 6)
    np.testing.assert_allclose(points[_edge_point_index(mesh, 2, 6)], expected, atol=1e-12)


def test_chaikin_equals_uniform_when_sharpness_is_constant_along_each_crease():
    mesh, _, _ = _ring_torus(sharpness=2.5)
    a, b = mesh, mesh.with_tags(crease_method="chaikin")
    for _ in range(3):
        (a, sa), (b, sb) = ccjax.refine(a), ccjax.refine(b)
        np.testing.assert_allclose(sa.toarray(), sb.toarray(), atol=1e-15)
        np.testing.assert_allclose(a.edge_sharpness, b.edge_sharpness)


def test_chaikin_dart_child_keeps_openSubdiv_unclamped_blend():
    """Chaikin can decay one half of an edge of sharpness > 1 to zero: the child is a dart, and OpenSubdiv
    blends midpoint and smooth rule with the (unclamped) parent sharpness; rows still sum to 1."""
    faces, positions = grid(4, 4)
    positions[:, 2] = np.random.default_rng(5).normal(size=len(positions))
    mesh = Mesh(faces, edge_sharpness={(11, 12): 1.2, (12, 13): 0.1}, crease_method="chaikin")
    child, stencils = ccjax.refine(mesh)
    halves = child.edge_sharpness[
        child.edge_index([(11, _edge_point_index(mesh, 11, 12)), (12, _edge_point_index(mesh, 11, 12))])
    ]
    np.testing.assert_allclose(halves, [0.2, 0.0])  # at 11: 1.2 - 1; at 12: 0.9 + 0.025 - 1 < 0
    s = 1.2
    expected = s * (positions[11] + positions[12]) / 2 + (1 - s) * _smooth_edge_point(mesh, positions, 11, 12)
    np.testing.assert_allclose((stencils @ positions)[_edge_point_index(mesh, 11, 12)], expected, atol=1e-12)
    np.testing.assert_allclose(stencils.sum(axis=1), 1.0, atol=1e-12)


# --------------------------------------------------- against a loop-by-loop reading of OpenSubdiv's Sdc


def _reference_refinement(mesh: Mesh):
    """Dense stencils and child half-edge sharpness, one element at a time as `Sdc`/`Vtr` describe them.

    **Returns:** `(stencils (V + F + E, V), child_sharpness {(v, e): s})`.
    """
    n_v, n_f, n_e = mesh.n_vertices, mesh.n_faces, mesh.n_edges
    faces = mesh.faces_list()
    edges = [tuple(e) for e in mesh.edges.tolist()]
    edge_faces = {
        e: [f for f, verts in enumerate(faces) if set(e) <= set(verts) and _adjacent(verts, e)] for e in edges
    }
    vertex_edges = {v: [i for i, e in enumerate(edges) if v in e] for v in range(n_v)}
    vertex_faces = {v: [f for f, verts in enumerate(faces) if v in verts] for v in range(n_v)}
    sharp = [10.0 if len(edge_faces[e]) == 1 else float(mesh.edge_sharpness[i]) for i, e in enumerate(edges)]
    corner = [float(mesh.vertex_sharpness[v]) for v in range(n_v)]
    if mesh.boundary == "edge_and_corner":
        for v in range(n_v):
            if len(vertex_faces[v]) == 1 and len(vertex_edges[v]) == 2:
                corner[v] = 10.0

    def decrement(x):
        return 10.0 if x >= 10 else (x - 1.0 if x > 1 else 0.0)

    def child_sharpness(i, v):  # Sdc::Crease::SubdivideEdgeSharpnessAtVertex
        x = sharp[i]
        if mesh.crease_method == "uniform" or x <= 0 or x >= 10:
            return decrement(x)
        semi = [sharp[j] for j in vertex_edges[v] if 0 < sharp[j] < 10]
        if len(semi) > 1:
            x = 0.75 * x + 0.25 * (sum(semi) - x) / (len(semi) - 1)
        return max(x - 1.0, 0.0)

    def rule(vertex_sharpness, n_sharp):
        if vertex_sharpness > 0 or n_sharp > 2:
            return "corner"
        return ["smooth", "dart", "crease"][n_sharp]

    centroid = [np.bincount(verts, minlength=n_v) / len(verts) for verts in faces]
    stencils = np.zeros((n_v + n_f + n_e, n_v))
    for f in range(n_f):
        stencils[n_v + f] = centroid[f]
    for i, (a, b) in enumerate(edges):
        midpoint = np.zeros(n_v)
        midpoint[[a, b]] = 0.5
        fs = edge_faces[(a, b)]
        if mesh.triangle_rule == "smooth" and len(fs) == 2 and any(len(faces[f]) == 3 for f in fs):
            fw = sum(0.47 if len(faces[f]) == 3 else 0.25 for f in fs) / 2
            vw = (1 - 2 * fw) / 2
        else:
            fw, vw = 0.25, 0.25
        smooth = 2 * vw * midpoint + fw * sum(centroid[f] for f in fs) if len(fs) == 2 else midpoint
        if sharp[i] <= 0:
            row = smooth
        elif child_sharpness(i, a) > 0 and child_sharpness(i, b) > 0:
            row = midpoint
        else:
            row = sharp[i] * midpoint + (1 - sharp[i]) * smooth
        stencils[n_v + n_f + i] = row
    for v in range(n_v):
        own = np.zeros(n_v)
        own[v] = 1.0
        if not vertex_faces[v]:
            stencils[v] = own
            continue
        ring = vertex_edges[v]
        others = [edges[j][0] if edges[j][1] == v else edges[j][1] for j in ring]
        face_sum = sum(centroid[f] for f in vertex_faces[v])

        def mask(kind, sharpness, v=v, ring=ring, others=others, face_sum=face_sum):
            return _reference_vertex_mask(kind, v, ring, others, sharpness, face_sum, n_v)

        parent = {j: sharp[j] for j in ring}
        child = {j: child_sharpness(j, v) for j in ring}
        p_rule = rule(corner[v], sum(parent[j] > 0 for j in ring))
        c_rule = rule(decrement(corner[v]), sum(child[j] > 0 for j in ring))
        if p_rule in ("smooth", "dart") or p_rule == c_rule:
            stencils[v] = mask(p_rule, parent)
            continue
        decayed = [corner[v]] if corner[v] > 0 and decrement(corner[v]) <= 0 else []
        decayed += [parent[j] for j in ring if parent[j] > 0 and child[j] <= 0]
        weight = min(sum(decayed) / len(decayed), 1.0)
        stencils[v] = weight * mask(p_rule, parent) + (1 - weight) * mask(c_rule, child)
    halves = {(v, i): child_sharpness(i, v) for i, e in enumerate(edges) for v in e}
    return stencils, halves


def _reference_vertex_mask(kind, v, ring, others, sharpness, face_sum, n_v):
    """A vertex-vertex mask as a dense row: smooth/dart, crease along the sharp edges, or corner."""
    own = np.zeros(n_v)
    own[v] = 1.0
    n = len(ring)
    if kind in ("smooth", "dart"):
        out = (n - 2) / n * own + face_sum / n**2
        for u in others:
            out[u] += 1 / n**2
        return out
    if kind == "crease":
        out = 0.75 * own
        for j, u in zip(ring, others):
            if sharpness[j] > 0:
                out[u] += 0.125
        return out
    return own


def _adjacent(verts, edge):
    k = len(verts)
    return any({verts[j], verts[(j + 1) % k]} == set(edge) for j in range(k))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("name", ["nonquads", "gregory_test2", "pyramid", "tent", "torus", "xord_boundary"])
def test_random_tags_match_a_loop_by_loop_reference(name, seed):
    rng = np.random.default_rng(seed)
    mesh, _ = _load(name)
    levels = [0.3, 0.5, 1.0, 1.2, 1.5, 2.0, 2.7, 4.0, 10.0]
    edge_sharpness = np.where(rng.random(mesh.n_edges) < 0.35, rng.choice(levels, mesh.n_edges), 0.0)
    vertex_sharpness = np.where(rng.random(mesh.n_vertices) < 0.15, rng.choice(levels, mesh.n_vertices), 0.0)
    mesh = mesh.with_tags(
        edge_sharpness=edge_sharpness,
        vertex_sharpness=vertex_sharpness,
        boundary=["edge_only", "edge_and_corner", "none"][seed % 3],
        crease_method=["uniform", "chaikin"][seed % 2],
        triangle_rule=["catmark", "smooth"][(seed // 2) % 2],
    )
    for _ in range(2):
        expected, halves = _reference_refinement(mesh)
        child, stencils = ccjax.refine(mesh)
        np.testing.assert_allclose(stencils.toarray(), expected, atol=1e-12)
        base = mesh.n_vertices + mesh.n_faces
        for (v, e), s in halves.items():
            if not mesh.is_boundary_edge[e]:
                assert child.edge_sharpness[child.edge_index([(v, base + e)])[0]] == pytest.approx(s)
        mesh = child


# ----------------------------------------------------------------------------------------------- rules


def test_rule_table():
    rules = vertex_rules(np.array([0, 0, 0, 0, 0, 0.5, 10]), np.array([0, 1, 2, 3, 5, 0, 2]))
    assert rules.tolist() == [Rule.SMOOTH, Rule.DART, Rule.CREASE, Rule.CORNER, Rule.CORNER, Rule.CORNER, Rule.CORNER]


def test_decrement_and_fractional_weights_by_hand():
    np.testing.assert_array_equal(decrement_sharpness([0, 0.3, 1.0, 2.5, 9.5, 10, 12]), [0, 0, 0, 1.5, 8.5, 10, 10])
    # vertex 0: edges 0.5 and 0.25 decay (mean 0.375); vertex 1: its own 0.8 and an edge of 3 decaying -> 1
    parent_vertex, child_vertex = np.array([0.0, 0.8, 0.0]), np.array([0.0, 0.0, 0.0])
    incidence_vertex = np.array([0, 0, 0, 1, 2])
    parent = np.array([0.5, 0.25, 10.0, 3.0, 2.0])
    child = np.array([0.0, 0.0, 10.0, 0.0, 1.0])
    weights = fractional_weights(parent_vertex, child_vertex, incidence_vertex, parent, child)
    np.testing.assert_allclose(weights, [0.375, 1.0, 0.0])


def test_chaikin_rule_on_a_star_by_hand():
    # three semi-sharp edges at vertex 0 (sharpness 1, 2, 3) and one infinitely sharp one
    edges = np.array([[0, 1], [0, 2], [0, 3], [0, 4]])
    s = np.array([1.0, 2.0, 3.0, 10.0])
    child = child_edge_sharpness(s, edges, 5, "chaikin")
    at_center = [0.75 * 1 + 0.25 * 2.5 - 1, 0.75 * 2 + 0.25 * 2 - 1, 0.75 * 3 + 0.25 * 1.5 - 1, 10.0]
    np.testing.assert_allclose(child[:, 0], at_center)
    np.testing.assert_allclose(child[:, 1], [0.0, 1.0, 2.0, 10.0])  # alone at the far ends: uniform
    np.testing.assert_allclose(child_edge_sharpness(s, edges, 5, "uniform"), decrement_sharpness(s)[:, None] + [0, 0])
    vertex, other, edge = incidences(edges)
    np.testing.assert_array_equal(vertex[edge == 2], [0, 3])
    np.testing.assert_array_equal(other[edge == 2], [3, 0])


# ----------------------------------------------------------------------------------- smooth triangles


def test_smooth_triangle_edge_weights_by_hand():
    mesh, positions = _load("pyramid")  # four triangles around a quad base
    smooth = mesh.with_tags(triangle_rule="smooth")
    (_, catmark), (child, stencils) = ccjax.refine(mesh), ccjax.refine(smooth)
    points = stencils @ positions
    faces = mesh.faces_list()
    for e, (a, b) in enumerate(mesh.edges):
        adjacent = [f for f in faces if a in f and b in f]
        w = [0.47 if len(f) == 3 else 0.25 for f in adjacent]
        face_weight = (w[0] + w[1]) / 2
        expected = (1 - 2 * face_weight) / 2 * (positions[a] + positions[b])
        expected = expected + face_weight * sum(positions[f].mean(axis=0) for f in adjacent)
        np.testing.assert_allclose(points[mesh.n_vertices + mesh.n_faces + e], expected, atol=1e-12)
    # vertex and face points are unchanged, and so is everything after the first level (all quads)
    np.testing.assert_allclose(
        stencils[: mesh.n_vertices + mesh.n_faces].toarray(), catmark[: mesh.n_vertices + mesh.n_faces].toarray()
    )
    assert child.triangle_rule == "smooth"
    catmark_child, _ = ccjax.refine(mesh)
    assert (ccjax.refine(child)[1] != ccjax.refine(catmark_child)[1]).nnz == 0


def test_smoothtris1_differs_from_smoothtris0_only_in_edge_points():
    smooth, positions = _load("smoothtris1")
    catmark, _ = _load("smoothtris0")
    assert smooth.triangle_rule == "smooth" and catmark.triangle_rule == "catmark"
    a, b = ccjax.refine(smooth)[1] @ positions, ccjax.refine(catmark)[1] @ positions
    n = smooth.n_vertices + smooth.n_faces
    np.testing.assert_allclose(a[:n], b[:n])
    # every edge lies between two triangles: its point moves by 0.22 (F1 + F2 - a - b)
    faces = smooth.faces_list()
    for e, (u, v) in enumerate(smooth.edges):
        f1, f2 = [positions[f].mean(axis=0) for f in faces if u in f and v in f]
        np.testing.assert_allclose(a[n + e] - b[n + e], 0.22 * (f1 + f2 - positions[u] - positions[v]), atol=1e-12)


# ----------------------------------------------------------------------------------------------- holes


@pytest.mark.parametrize("name", ["hole_test1", "hole_test2", "hole_test3", "hole_test4"])
def test_holes_keep_every_stencil_and_tag_their_children(name):
    mesh, _ = _load(name)
    assert mesh.holes.any()
    solid = mesh.with_tags(holes=None)
    op = ccjax.subdivision_operator(mesh, levels=2)
    reference = ccjax.subdivision_operator(solid, levels=2)
    assert (op.to_scipy() != reference.to_scipy()).nnz == 0
    # the children of a hole are holes, every level
    child, _ = ccjax.refine(mesh)
    np.testing.assert_array_equal(child.holes, mesh.holes[mesh.corner_face])
    children = mesh.face_sizes  # a face of k corners has k children, then 4 each level
    fine = ccjax.hierarchy(mesh, 2).mesh
    assert fine.holes.sum() == 4 * children[mesh.holes].sum()
    visible = fine.without_holes()
    assert visible.n_faces == 4 * children[~mesh.holes].sum()
    assert visible.n_vertices == fine.n_vertices and not visible.holes.any()
    kept = fine.face_verts.reshape(-1, 4)[~fine.holes]
    np.testing.assert_array_equal(visible.face_verts.reshape(-1, 4), kept)


def test_hole_test1_is_the_cube_with_one_hole():
    cube, positions = _load("cube")
    holed, holed_positions = _load("hole_test1")
    np.testing.assert_array_equal(cube.face_verts, holed.face_verts)
    np.testing.assert_allclose(ccjax.subdivide(cube, positions, 2)[1], ccjax.subdivide(holed, holed_positions, 2)[1])


def test_without_holes_keeps_creases_on_surviving_edges():
    faces, _ = grid(2, 1)  # faces (0, 2, 3, 1) and (2, 4, 5, 3)
    mesh = Mesh(faces, edge_sharpness={(2, 3): 2.0, (0, 2): 1.0, (4, 5): 3.0}, holes=[1])
    visible = mesh.without_holes()
    assert visible.n_faces == 1 and visible.n_vertices == 6
    assert visible.edge_sharpness[visible.edge_index([(2, 3)])[0]] == 2.0
    assert visible.edge_sharpness[visible.edge_index([(0, 2)])[0]] == 1.0
    assert visible.edge_sharpness.sum() == 3.0
    assert Mesh(grid(2, 1)[0]).without_holes().n_faces == 2


# ------------------------------------------------------------------------------------- boundary "none"


def test_boundary_none_drops_faces_at_soft_boundary_vertices_by_hand():
    """catmark_edgenone: four 3x3 patches whose boundary has 0, 1, 2 and 3 sides tagged infinitely sharp."""
    mesh, _ = _load("edgenone")
    assert mesh.boundary == "none"
    kept = {4, 10, 13, 19, 20, 22, 23, 27, 28, 29, 30, 31, 32}
    np.testing.assert_array_equal(np.flatnonzero(~effective_holes(mesh)), sorted(kept))
    child, stencils = ccjax.refine(mesh)
    np.testing.assert_array_equal(child.holes, effective_holes(mesh)[mesh.corner_face])
    np.testing.assert_array_equal(effective_holes(child), child.holes)  # idempotent at the next level
    # refinement itself is edge-only's (OpenSubdiv sharpens boundary edges for every mode)
    edge_only = mesh.with_tags(boundary="edge_only")
    assert (ccjax.refine(edge_only)[1] != stencils).nnz == 0
    assert not ccjax.refine(edge_only)[0].holes.any()


def test_boundary_none_on_an_untagged_grid_keeps_only_interior_faces():
    faces, _ = grid(3, 3)
    mesh = Mesh(faces, boundary="none")
    np.testing.assert_array_equal(np.flatnonzero(~effective_holes(mesh)), [4])
    assert mesh.without_holes().n_faces == 1 and not mesh.holes.any()
    assert ccjax.hierarchy(mesh, 2).mesh.without_holes().n_faces == 16
    closed = Mesh(torus(4, 4)[0], boundary="none")
    assert not ccjax.refine(closed)[0].holes.any()


# ------------------------------------------------------------------------------- operator across levels


def test_operator_on_a_creased_cage(x64):
    import jax

    mesh, positions = _load("car")
    op = ccjax.subdivision_operator(mesh, levels=2)
    _, expected = ccjax.subdivide(mesh, positions, 2)
    np.testing.assert_allclose(np.asarray(jax.jit(lambda o, x: o(x))(op, positions)), expected, atol=1e-12)
    fine = ccjax.hierarchy(mesh, 2).mesh
    assert fine.edge_sharpness.max() == mesh.edge_sharpness.max() - 2
    assert fine.has_tags


# --------------------------------------------------------------------------------------------- bad input


def test_bad_tags_give_clear_errors():
    faces, _ = grid(2, 2)
    with pytest.raises(TopologyError, match=r"not edges of the mesh: \(0, 4\)") as info:
        Mesh(faces, edge_sharpness={(0, 4): 1.0})
    assert info.value.code is TopologyErrorCode.BAD_TAG
    with pytest.raises(TopologyError, match=r"edge sharpness must be finite and >= 0; got \(0, 1\): -1.0"):
        Mesh(faces, edge_sharpness={(0, 1): -1.0})
    with pytest.raises(TopologyError, match="vertex sharpness must be finite and >= 0; got 3: nan"):
        Mesh(faces, vertex_sharpness={3: float("nan")})
    with pytest.raises(TopologyError, match=r"hole names face indices outside \[0, 4\): 7"):
        Mesh(faces, holes=[7])
    with pytest.raises(TopologyError, match=r"hole names face indices outside \[0, 4\): -1"):
        Mesh(faces, holes=[-1])
    with pytest.raises(TopologyError, match=r"corner names vertex indices outside \[0, 9\): 9"):
        Mesh(faces, vertex_sharpness={9: 1.0})
    with pytest.raises(ValueError, match=r"edge_sharpness array must have shape \(n_edges,\) = \(12,\)"):
        Mesh(faces, edge_sharpness=np.ones(5))
    with pytest.raises(ValueError, match="crease_method must be one of"):
        Mesh(faces, crease_method="smooth")


def test_bad_tags_in_an_obj_file_name_the_element(tmp_path):
    path = tmp_path / "bad.obj"
    lines = ["v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0", "f 1 2 3 4"]
    path.write_text("\n".join(lines + ["t crease 2/1/0 0 2 1.0"]))
    with pytest.raises(TopologyError, match=r"\(0, 2\)"):
        ccjax.load_obj(path)
    path.write_text("\n".join(lines + ["t crease 2/1/0 0 1 -2.0"]))
    with pytest.raises(TopologyError, match="sharpness must be finite and >= 0"):
        ccjax.load_obj(path)
    path.write_text("\n".join(lines + ["t hole 1/0/0 3"]))
    with pytest.raises(TopologyError, match=r"hole names face indices outside \[0, 1\): 3"):
        ccjax.load_obj(path)
