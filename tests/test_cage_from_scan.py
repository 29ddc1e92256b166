"""`cage_from_scan`: quad cages whose genus, boundaries and limit surface follow a scan; bad input."""

import sys
import warnings

import numpy as np
import pytest
import trimesh

import ccjax
from ccjax._fit.cage_from_scan import cage_topology, fill_holes


def torus():
    return trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=48, minor_sections=24)


def open_cylinder(height=4.0):
    """A cylinder of radius 1 without its caps: two boundary loops."""
    tm = trimesh.creation.cylinder(radius=1.0, height=height, sections=48)
    tm = trimesh.Trimesh(tm.vertices, tm.faces, process=True)
    tm = trimesh.remesh.subdivide_to_size(tm.vertices, tm.faces, max_edge=0.2)
    tm = trimesh.Trimesh(*tm, process=True)
    side = np.abs(tm.face_normals[:, 2]) < 0.5
    tm.update_faces(side)
    tm.remove_unreferenced_vertices()
    return tm


def height_field(n=40):
    """An open, gently curved square sheet (like a single range image): one boundary loop."""
    t = np.linspace(-1.0, 1.0, n)
    x, y = np.meshgrid(t, t, indexing="ij")
    z = 0.2 * np.sin(2 * x) * np.cos(2 * y)
    index = np.arange(n * n).reshape(n, n)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return trimesh.Trimesh(np.stack([x.ravel(), y.ravel(), z.ravel()], 1), faces, process=True)


def limit_error(mesh, positions, scan, points=None):
    """Symmetric RMS and max of the limit surface to the scan, relative to the diagonal."""
    points = np.asarray(scan.vertices) if points is None else points
    return ccjax.surface_distance(mesh, positions, points, scan, levels=3, n_samples=5000).relative()


def assert_quad_cage(mesh, positions):
    assert isinstance(mesh, ccjax.Mesh)
    assert positions.shape == (mesh.n_vertices, 3) and np.isfinite(positions).all()
    # All quads, but for the pentagons around split faces when the adaptive candidate is kept, or the triangles
    # left unpaired when the mixed cage is.
    sizes = mesh.face_sizes
    assert np.isin(sizes, [4, 5]).all() and np.mean(sizes == 4) >= 0.8 or (
        np.isin(sizes, [3, 4]).all() and np.mean(sizes == 4) >= 0.5)
    ccjax.Mesh(mesh.faces_list(), mesh.n_vertices)  # revalidates: manifold, oriented, no repeated corners


def test_torus_gives_a_closed_genus_one_quad_cage_whose_limit_lies_on_it():
    scan = torus()
    mesh, positions = ccjax.cage_from_scan(scan, 300)
    assert_quad_cage(mesh, positions)
    assert cage_topology(mesh) == {"components": 1, "boundary_loops": 0, "genus": 1}
    assert 240 <= mesh.n_faces <= 360
    error = limit_error(mesh, positions, scan)
    assert error["rms"] < 0.002 and error["max"] < 0.01


def test_limit_placement_brings_the_limit_surface_onto_the_scan():
    scan = trimesh.creation.icosphere(subdivisions=4)
    on_scan = ccjax.cage_from_scan(scan, 200, fit_limit=False)
    placed = ccjax.cage_from_scan(scan, 200)
    before, after = limit_error(*on_scan, scan), limit_error(*placed, scan)
    assert after["rms"] < 0.25 * before["rms"]
    # Closed cages face outward, like the scan.
    assert ccjax.to_trimesh(*placed).volume > 0


def test_placement_on_points_follows_the_points_not_their_reconstruction():
    """`fit_limit_to_surface(points=...)`: with a reconstruction 5% too large (as Poisson bulges between sparse
    points), the limit surface lands on the points; without them, on the reconstruction."""
    from ccjax._fit.cage_from_scan import fit_limit_to_surface

    points = ccjax.sample_surface(trimesh.creation.icosphere(subdivisions=4), 4000)
    reconstruction = trimesh.creation.icosphere(subdivisions=4, radius=1.05)
    mesh, start = ccjax.cage_from_scan(reconstruction, 200, fit_limit=False)

    def radius(positions):
        limit = ccjax.limit_surface_mesh(mesh, positions, levels=3).vertices
        return np.linalg.norm(limit, axis=1)

    on_points = radius(fit_limit_to_surface(mesh, start, reconstruction, points=points))
    on_reconstruction = radius(fit_limit_to_surface(mesh, start, reconstruction))
    assert np.abs(on_points - 1.0).max() < 0.01
    assert np.abs(on_reconstruction - 1.05).max() < 0.01


def test_placement_leaves_a_surface_on_the_scan_where_it_is():
    """`fit_limit_to_surface(closest=True)` (the polish) from a cage whose limit surface *is* the scan has (almost)
    nothing to correct: each area sample of the scan is matched to its closest point on the level-3 tessellation
    of the limit surface.
    Matching it to the nearest level-2 limit vertex instead (`closest=False`) moved this surface by 1.2e-4 of the
    diagonal RMS and 5.5e-4 max; the closest point on the level-2 tessellation, whose chords lie inside the
    surface, by 1.1e-4 / 2.5e-4; on the level-3 tessellation by 2.8e-5 / 6.3e-5."""
    from ccjax._fit.cage_from_scan import fit_limit_to_surface

    mesh, positions = ccjax.cage_from_scan(trimesh.creation.icosphere(subdivisions=3), 150, fit_limit=False)
    positions = positions * np.array([1.0, 0.8, 0.6])  # an ellipsoid-like cage, not a sphere
    scan = ccjax.limit_surface_mesh(mesh, positions, levels=5)
    placed = fit_limit_to_surface(mesh, positions, scan, iterations=2, closest=True)
    moved = ccjax.surface_distance(mesh, placed, np.asarray(scan.vertices), scan, levels=5, n_samples=5000)
    assert moved.relative()["rms"] < 5e-5 and moved.relative()["max"] < 1.2e-4


@pytest.mark.slow  # ~13 s; the open sheet below keeps a boundary in the default run
def test_open_cylinder_keeps_or_closes_its_boundaries():
    scan = open_cylinder()
    mesh, positions = ccjax.cage_from_scan(scan, 300, close_holes=False)
    assert_quad_cage(mesh, positions)
    assert cage_topology(mesh) == {"components": 1, "boundary_loops": 2, "genus": 0}
    error = limit_error(mesh, positions, scan)
    assert error["rms"] < 0.004
    # Each cap's fan is 1/8 of the side's area: a hole by default, not with max_hole below that.
    closed, _ = ccjax.cage_from_scan(scan, 300)
    assert cage_topology(closed) == {"components": 1, "boundary_loops": 0, "genus": 0}
    still_open, _ = ccjax.cage_from_scan(scan, 300, max_hole=0.05)
    assert cage_topology(still_open)["boundary_loops"] == 2


def test_an_open_sheet_stays_open_even_with_close_holes():
    scan = height_field()
    mesh, positions = ccjax.cage_from_scan(scan, 200)
    assert_quad_cage(mesh, positions)
    assert cage_topology(mesh) == {"components": 1, "boundary_loops": 1, "genus": 0}
    assert limit_error(mesh, positions, scan)["rms"] < 0.004


def test_fill_holes_keeps_the_orientation():
    scan = open_cylinder()
    filled = fill_holes(scan, 0.25)
    assert filled.is_watertight and filled.is_winding_consistent
    assert len(filled.vertices) == len(scan.vertices) + 2


def test_point_cloud_of_a_torus_gives_a_genus_one_cage(tmp_path):
    pytest.importorskip("gpytoolbox", reason="point clouds need the 'points' extra (gpytoolbox)")
    scan = torus()
    points = ccjax.sample_surface(scan, 4000, seed=1)
    path = tmp_path / "torus.xyz"
    np.savetxt(path, points)
    mesh, positions = ccjax.cage_from_scan(path, 300)  # a file without faces
    assert_quad_cage(mesh, positions)
    assert cage_topology(mesh) == {"components": 1, "boundary_loops": 0, "genus": 1}
    from_mesh = limit_error(*ccjax.cage_from_scan(scan, 300), scan, points)
    from_points = limit_error(mesh, positions, scan, points)
    assert from_points["rms"] < 1.5 * from_mesh["rms"] + 1e-3


def test_other_methods():
    scan = trimesh.creation.icosphere(subdivisions=3)
    mesh, positions = ccjax.cage_from_scan(scan, 200, method="qem-quads")
    assert_quad_cage(mesh, positions)
    triangles, _ = ccjax.cage_from_scan(scan, 200, method="qem")
    assert np.all(triangles.face_sizes == 3) and cage_topology(triangles)["genus"] == 0


def test_several_components_keep_the_large_ones_and_drop_specks():
    big = trimesh.creation.icosphere(subdivisions=3)
    other = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    other.apply_translation([3.0, 0, 0])
    speck = trimesh.creation.icosphere(subdivisions=1, radius=0.15)  # 1.5% of the area
    speck.apply_translation([0, 3.0, 0])
    scan = trimesh.util.concatenate([big, other, speck])
    with pytest.warns(UserWarning, match="connected components"):
        mesh, _ = ccjax.cage_from_scan(scan, 300)
    assert cage_topology(mesh) == {"components": 2, "boundary_loops": 0, "genus": 0}


def test_non_manifold_scan_is_repaired():
    scan = trimesh.creation.icosphere(subdivisions=3)
    a, b = scan.edges_unique[0]
    flap = len(scan.vertices)
    vertices = np.concatenate([scan.vertices, [scan.vertices[a] * 1.3]])
    faces = np.concatenate([scan.faces, [[a, b, flap]]])  # a third face on edge (a, b)
    broken = trimesh.Trimesh(vertices, faces, process=False)
    with pytest.raises(ccjax.TopologyError):
        ccjax.Mesh(broken.faces, len(broken.vertices))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mesh, positions = ccjax.cage_from_scan(broken, 200)
    assert_quad_cage(mesh, positions)
    assert cage_topology(mesh) == {"components": 1, "boundary_loops": 0, "genus": 0}


@pytest.mark.parametrize(
    "scan, options, message",
    [
        (np.zeros((0, 3)), {}, "no points"),
        (np.full((100, 3), np.nan), {}, "NaN"),
        (np.random.default_rng(0).normal(size=(10, 3)), {}, "at least"),
        (np.outer(np.linspace(0, 1, 200), [1.0, 2.0, 3.0]), {}, "collinear"),
        (trimesh.creation.icosphere(subdivisions=2), {"n_faces": 4}, "n_faces"),
        (trimesh.creation.icosphere(subdivisions=2), {"max_hole": 2.0}, "max_hole"),
        (trimesh.creation.icosphere(subdivisions=2), {"method": "voronoi"}, "method"),
    ],
)
def test_bad_input_gets_an_input_error(scan, options, message):
    with pytest.raises(ccjax.InputError, match=message):
        ccjax.cage_from_scan(scan, **options)


def test_nan_in_a_scan_mesh_is_named():
    scan = trimesh.creation.icosphere(subdivisions=2)
    vertices = np.array(scan.vertices)
    vertices[7] = np.nan
    with pytest.raises(ccjax.InputError, match="NaN"):
        ccjax.cage_from_scan(trimesh.Trimesh(vertices, scan.faces, process=False), 100)


def test_a_budget_below_the_genus_is_an_error():
    with pytest.raises(ccjax.InputError, match="too small for a scan of genus 1"):
        ccjax.cage_from_scan(torus(), 8)


def test_a_point_cloud_without_the_points_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "gpytoolbox", None)  # import fails as if not installed
    points = ccjax.sample_surface(trimesh.creation.icosphere(subdivisions=2), 500)
    with pytest.raises(ImportError, match=r"ccjax\[points\]"):
        ccjax.cage_from_scan(points, 100)


def test_the_cage_is_the_closest_placed_of_the_remeshing_variants():
    """`cage_on_surface` places a cage for each Instant Meshes setting and keeps the closest to the scan."""
    from ccjax._fit import cage_from_scan as cages

    surface = cages.scan_surface(np.asarray(torus().vertices), torus())[0]
    expected = cage_topology(ccjax.Mesh(np.asarray(surface.faces), len(surface.vertices)))
    errors = []
    for options in cages.REMESH_VARIANTS:
        mesh, positions = cages.quad_remesh(surface, 200, expected, **options)
        if mesh.n_faces <= (1 + cages.MAX_EXTRA_FACES) * 200:
            errors.append(cages.placement_error(mesh, cages.fit_limit_to_surface(mesh, positions, surface), surface))
    mixed, placed = cages.cage_on_surface(surface, cages.quad_remesh(surface, 200, expected)[0].n_vertices,
                                          method="mixed")
    mixed_error = cages.placement_error(mixed, placed, surface)
    mesh, positions = cages.cage_on_surface(surface, 200)
    assert cage_topology(mesh) == expected and mesh.n_faces <= (1 + cages.MAX_EXTRA_FACES) * 200
    # The closest of the Instant Meshes cages, unless the mixed cage is closer by more than its penalty (or the
    # adaptive cage is closer still).
    error = cages.placement_error(mesh, positions, surface)
    if np.all(mesh.face_sizes == 4):
        assert error == pytest.approx(min(errors)) and min(errors) <= cages.MIXED_PENALTY * mixed_error
    elif np.any(mesh.face_sizes == 3):
        assert error == pytest.approx(mixed_error) and cages.MIXED_PENALTY * mixed_error < min(errors)
    else:
        assert error < min(errors)
    # Without the placement there is nothing to compare: Instant Meshes' defaults.
    bare, _ = cages.cage_on_surface(surface, 200, fit_limit=False)
    assert np.array_equal(bare.face_verts, cages.quad_remesh(surface, 200, expected)[0].face_verts)


def test_a_cage_that_bridges_a_gap_ranks_after_one_that_does_not():
    """`_rank`: topology first, then a reach within `BRIDGE_FACTOR` of the shortest, then the placement error."""
    from ccjax._fit import cage_from_scan as cages

    def candidate(index, error, reach, warned=False):
        return cages._Candidate(warned, error, reach, None, None, index, [])

    close_but_bridging = candidate(0, 1.0, 2.5)
    farther = candidate(1, 1.2, 1.0)
    order = [c.index for c in cages._rank([close_but_bridging, farther])]
    assert order == [1, 0]
    # Within the factor the placement error decides.
    assert [c.index for c in cages._rank([candidate(0, 1.0, 1.4), farther])] == [0, 1]
    # A cage that lost the scan's topology comes last, and its reach does not set the bar.
    lost = candidate(2, 0.5, 0.1, warned=True)
    assert [c.index for c in cages._rank([lost, close_but_bridging, farther])] == [1, 0, 2]


def test_placement_reach_is_the_farthest_limit_point_from_the_scan():
    """`placement_reach`: a cage placed on a sphere reaches little from it; moved by 0.1, by about 0.1."""
    from ccjax._fit import cage_from_scan as cages

    scan = trimesh.creation.icosphere(subdivisions=4)
    mesh, positions = ccjax.cage_from_scan(scan, 100)
    on = cages.placement_reach(mesh, positions, scan)
    moved = cages.placement_reach(mesh, positions + np.array([0.1, 0.0, 0.0]), scan)
    assert on < 0.01
    assert 0.09 < moved < 0.11 + on
    # Exact although it stops early: the largest distance of all the level-2 limit vertices.
    from ccjax._fit.metrics import point_mesh_distance

    bumped = positions.copy()
    bumped[7] *= 1.3
    limit = cages._limit_points(mesh, bumped, 2)[1]
    assert cages.placement_reach(mesh, bumped, scan) == pytest.approx(point_mesh_distance(scan, limit).max())


def test_splitting_faces_keeps_the_topology_and_closes_the_choice():
    """`split_faces`: each chosen face becomes a quad per corner; a face with two split edges is split too; a face
    with one becomes a pentagon; the topology is kept; `split_worst_faces` stays within its vertex budget."""
    from ccjax._fit import cage_from_scan as cages

    mesh, positions = ccjax.sphere_cage(5)  # all quads
    chosen = np.zeros(mesh.n_faces, dtype=bool)
    chosen[0] = True
    split, moved = cages.split_faces(mesh, positions, chosen)
    assert cage_topology(split) == cage_topology(mesh)
    assert np.array_equal(moved[: mesh.n_vertices], positions) and moved.shape == (split.n_vertices, 3)
    # One quad: 4 quads, its 4 neighbours pentagons; 4 midpoints and a centre.
    assert (split.n_faces, split.n_vertices) == (mesh.n_faces + 3, mesh.n_vertices + 5)
    assert np.bincount(split.face_sizes).tolist()[4:] == [mesh.n_faces + 3 - 4, 4]
    # Every third face: the faces with two or more split edges between them are split as well.
    chosen = np.arange(mesh.n_faces) % 3 == 0
    closed, _ = cages.split_faces(mesh, positions, chosen)
    midpoint = np.arange(closed.n_vertices) >= mesh.n_vertices
    per_face = np.bincount(closed.corner_face, weights=midpoint[closed.face_verts] & (closed.face_sizes[
        closed.corner_face] > 4), minlength=closed.n_faces)
    assert per_face.max() <= 1 and (closed.n_faces - mesh.n_faces) // 3 > chosen.sum()  # more were split
    assert cage_topology(closed) == cage_topology(mesh)
    surface = ccjax.limit_surface_mesh(mesh, positions, 3)
    budget = mesh.n_vertices + 20
    worst, _ = cages.split_worst_faces(mesh, positions, surface, budget)
    assert mesh.n_vertices < worst.n_vertices <= budget


def grid_triangles(n=6, diagonal_first=True):
    """An `n x n` grid of unit squares, each split into two triangles along a diagonal: `(faces, positions)`."""
    index = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    triangles = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    squares = np.stack([a, b, c, d], -1).reshape(-1, 4)
    return triangles, np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1), squares


def test_pairing_triangles_recovers_the_squares_of_a_split_grid():
    """`pair_triangles`: the two halves of each square make the best quad (right angles), so a grid of split
    squares gives back its squares, in the triangles' orientation; the topology and the vertices are kept."""
    from ccjax._fit import cage_from_scan as cages

    triangles, positions, squares = grid_triangles()
    mesh = ccjax.Mesh(triangles, len(positions))
    paired = cages.pair_triangles(mesh, positions)
    assert np.all(paired.face_sizes == 4) and paired.n_faces == len(squares) and paired.n_vertices == mesh.n_vertices
    assert cage_topology(paired) == cage_topology(mesh)
    as_sets = {frozenset(q) for q in paired.faces_list()}
    assert as_sets == {frozenset(q) for q in squares.tolist()}
    # The orientation is the triangles': every quad's normal points along +z like theirs.
    corners = positions[np.asarray(paired.faces_list())]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    assert np.all(normal[:, 2] > 0) and np.all(np.cross(corners[:, 3] - corners[:, 2], corners[:, 0] - corners[:, 2])[:, 2] > 0)


def test_pairing_keeps_sharp_and_badly_shaped_pairs_apart_and_other_faces_as_they_are():
    """A cube whose faces are split into triangles pairs into its 6 squares (coplanar halves), never across its
    90-degree edges (also with `max_dihedral` 80); a face that is already a quad stays as it is; and a
    pair (|cos| at or above `max_cos`) is not merged."""
    from ccjax._fit import cage_from_scan as cages

    cube = trimesh.creation.box()
    mesh = ccjax.Mesh(np.asarray(cube.faces), len(cube.vertices))
    paired = cages.pair_triangles(mesh, cube.vertices)
    assert np.all(paired.face_sizes == 4) and paired.n_faces == 6 and cage_topology(paired) == cage_topology(mesh)
    # Mixed input: one square stays a quad, the other triangles still pair; nothing merges across 90 degrees.
    faces = [list(f) for f in paired.faces_list()]
    tri = trimesh.geometry.triangulate_quads(np.asarray(faces[1:]))
    mixed = ccjax.Mesh([faces[0]] + tri.tolist(), paired.n_vertices)
    again = cages.pair_triangles(mixed, cube.vertices)
    assert np.all(again.face_sizes == 4) and again.n_faces == 6
    assert faces[0] in again.faces_list()
    assert cages.pair_triangles(mesh, cube.vertices, max_dihedral=80.0).n_faces == 6
    # No corner has |cos| below 0, so max_cos=0 pairs nothing (the squares' corners have cos exactly 0).
    assert np.all(cages.pair_triangles(mesh, cube.vertices, max_cos=0.0).face_sizes == 3)
    assert np.all(cages.pair_triangles(mesh, cube.vertices, max_cos=-1.0).face_sizes == 3)


def test_the_mixed_cage_is_quad_dominant_with_the_scan_topology():
    """`method="mixed"`: quadric decimation and paired triangles, about `n_faces` faces: mostly quads, the scan's
    topology, valid, its limit surface on the scan."""
    from ccjax._fit import cage_from_scan as cages

    scan = torus()
    mesh, positions = ccjax.cage_from_scan(scan, 300, method="mixed")
    assert cage_topology(mesh) == {"components": 1, "boundary_loops": 0, "genus": 1}
    assert np.isin(mesh.face_sizes, [3, 4]).all() and np.mean(mesh.face_sizes == 4) >= 0.5
    assert 240 <= mesh.n_faces <= (1 + cages.MAX_EXTRA_FACES) * 300 and mesh.n_vertices < mesh.n_faces
    ccjax.Mesh(mesh.faces_list(), mesh.n_vertices)
    assert limit_error(mesh, positions, scan)["rms"] < 2e-3


def test_a_scan_with_fewer_triangles_than_the_mixed_cage_asks_for_is_taken_as_it_is():
    """A small scan mesh (320 triangles) and a budget of 200 faces: the mixed cage would decimate to 400 triangles,
    more than there are; it pairs the scan's own triangles instead (and the default choice still works)."""
    scan = trimesh.creation.icosphere(subdivisions=2)
    mesh, positions = ccjax.cage_from_scan(scan, 200, method="mixed")
    assert mesh.n_vertices == len(scan.vertices) and np.isin(mesh.face_sizes, [3, 4]).all()
    assert cage_topology(mesh)["genus"] == 0
    mesh, positions = ccjax.cage_from_scan(scan, 200)
    assert cage_topology(mesh) == {"components": 1, "boundary_loops": 0, "genus": 0}


def box_scan():
    box = trimesh.creation.box(extents=[2.0, 1.0, 0.5])
    return trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.1), process=True)


def test_feature_creases_tag_the_cage_edges_along_a_box_and_nothing_on_smooth_scans():
    """`feature_creases`: on a box every cage edge tagged lies on one of its 12 edges (two coordinates at the
    box's faces), and they make up all of them; a torus has no sharp feature; chains shorter than `min_length`
    stay smooth."""
    from ccjax._fit import cage_from_scan as cages

    scan = box_scan()
    mesh, positions = cages.quad_remesh(scan, 300)
    tagged = cages.feature_creases(mesh, positions, scan)
    sharp = tagged.edge_sharpness >= 10
    assert sharp.any() and np.array_equal(tagged.face_verts, mesh.face_verts)
    ends = positions[tagged.edges[sharp]]  # (k, 2, 3)
    # Both ends of each lie on two of the box's faces (Instant Meshes' vertices are within 3% of its edges).
    off_faces = np.sort(np.abs(np.abs(ends) - np.array([1.0, 0.5, 0.25])), axis=-1)[..., :2]
    assert off_faces.max() < 0.05
    # Together most of the length of the box's 12 edges (4 x (2 + 1 + 0.5) = 14), and no more.
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1).sum()
    assert 0.8 * 14.0 < length < 14.0 * 1.02
    assert cages.feature_creases(mesh, positions, scan, min_length=100.0) is mesh
    smooth, placed = cages.quad_remesh(torus(), 200)
    assert cages.feature_creases(smooth, placed, torus()) is smooth


def test_boundary_corners_tag_the_vertices_where_an_open_cage_turns():
    """`boundary_corners`: the four corners of a square grid are tagged (the boundary turns by 90 degrees there),
    no vertex along its straight sides or inside; a gentle bend of the boundary is not a corner; a closed cage is
    left as it is. The limit surface then passes through the corner vertices."""
    from helpers import grid

    from ccjax._fit import cage_from_scan as cages

    faces, positions = grid(4, 3)
    mesh = ccjax.Mesh(faces, len(positions))
    tagged = cages.boundary_corners(mesh, positions)
    corners = np.flatnonzero(tagged.vertex_sharpness >= 10)
    np.testing.assert_array_equal(np.sort(positions[corners, :2], axis=0),
                                  np.sort(np.array([[0, 0], [4, 0], [0, 3], [4, 3]], float), axis=0))
    limit = np.asarray(ccjax.limit_surface_mesh(tagged, positions, levels=2).vertices)
    assert np.linalg.norm(limit[:, None] - positions[corners][None], axis=2).min(axis=0).max() < 1e-6
    rounded = np.asarray(ccjax.limit_surface_mesh(mesh, positions, levels=2).vertices)
    assert np.linalg.norm(rounded[:, None] - positions[corners][None], axis=2).min(axis=0).min() > 0.1
    bent = positions.copy()
    bent[:, 1] += 0.05 * (positions[:, 0] - 2.0) ** 2  # the long sides bend, the corners stay corners
    assert len(np.flatnonzero(cages.boundary_corners(mesh, bent).vertex_sharpness >= 10)) == 4
    assert cages.boundary_corners(mesh, positions, angle=100.0) is mesh
    closed, cube = ccjax.bundled_cage("spot")
    assert cages.boundary_corners(closed, cube) is closed


def test_a_box_scan_gets_a_creased_cage_whose_limit_surface_has_its_edges():
    """`cage_from_scan` on a box: the cage is creased along the box's edges, so that once placed its limit
    surface is closer to the box than the same cage's without creases (RMS 0.11% against 0.18% of the diagonal;
    fitted, 0.013% against 0.022%)."""
    from ccjax._fit import cage_from_scan as cages

    scan = box_scan()
    mesh, positions = ccjax.cage_from_scan(scan, 300)
    assert (mesh.edge_sharpness >= 10).sum() > 0
    plain = ccjax.Mesh.from_flat(mesh.face_verts, mesh.face_sizes, mesh.n_vertices)
    smooth = cages.fit_limit_to_surface(plain, positions, scan)
    creased = limit_error(mesh, positions, scan)
    assert creased["rms"] < 0.8 * limit_error(plain, smooth, scan)["rms"]


def test_a_large_scan_is_remeshed_from_a_decimated_copy_with_its_topology():
    """`remesh_input`: above `max_triangles` Instant Meshes reads a quadric decimation of the scan with the same
    topology (a torus stays genus 1); a scan within the cap is read as it is."""
    from ccjax._fit.cage_from_scan import remesh_input

    scan = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=96, minor_sections=48)
    expected = cage_topology(ccjax.Mesh(np.asarray(scan.faces), len(scan.vertices)))
    assert remesh_input(scan, max_triangles=len(scan.faces)) is scan
    decimated = remesh_input(scan, max_triangles=2000)
    assert decimated is not scan and len(decimated.faces) <= 2000
    assert cage_topology(ccjax.Mesh(np.asarray(decimated.faces), len(decimated.vertices))) == expected
    # Its cage has the scan's topology too.
    from ccjax._fit.cage_from_scan import quad_remesh

    mesh, _ = quad_remesh(decimated, 300, expected)
    assert cage_topology(mesh) == expected
