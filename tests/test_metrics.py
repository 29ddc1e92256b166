"""Accuracy of fits (`ccjax._fit.metrics`): the symmetric surface distance is 0 on the surface itself and the
offset of a shifted surface."""

import numpy as np

import ccjax


def test_surface_distance():
    mesh, positions = ccjax.sphere_cage(4)
    surface = ccjax.limit_surface_mesh(mesh, positions, levels=4)
    own = ccjax.surface_distance(mesh, positions, np.asarray(surface.vertices), surface, levels=4, n_samples=2000)
    assert own.rms < 1e-9 and own.max < 1e-9
    shifted = ccjax.surface_distance(mesh, positions + [0.01, 0, 0], np.asarray(surface.vertices), surface, levels=4)
    assert 0.003 < shifted.rms < 0.011 and shifted.max <= 0.0101


def test_closest_points_with_and_without_gpytoolbox(monkeypatch):
    """`closest_points`: exact distances (trimesh's own closest points agree), and the barycentric coordinates
    rebuild the closest point on the triangle returned; the search without gpytoolbox gives the same distances."""
    import builtins

    import trimesh

    from ccjax._fit.metrics import closest_points

    sphere = trimesh.creation.icosphere(subdivisions=3)
    vertices = np.asarray(sphere.vertices) * [1.0, 0.7, 0.4]
    points = np.random.default_rng(0).normal(size=(500, 3)) * 0.8
    distance, triangle, barycentric = closest_points(vertices, sphere.faces, points)
    expected = trimesh.proximity.closest_point(trimesh.Trimesh(vertices, sphere.faces, process=False), points)[1]
    np.testing.assert_allclose(distance, expected, atol=1e-12)
    closest = np.einsum("nk,nkd->nd", barycentric, vertices[np.asarray(sphere.faces)[triangle]])
    np.testing.assert_allclose(np.linalg.norm(closest - points, axis=1), distance, atol=1e-12)
    assert (barycentric >= -1e-12).all() and np.allclose(barycentric.sum(axis=1), 1.0)

    real_import = builtins.__import__

    def without_gpytoolbox(name, *args, **kwargs):
        if name == "gpytoolbox":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", without_gpytoolbox)
    searched, _, _ = closest_points(vertices, sphere.faces, points, k=8)
    np.testing.assert_allclose(searched, distance, atol=1e-12)


def test_triangle_search_is_built_once_and_answers_as_closest_points():
    """`TriangleSearch` keeps its search structure between queries and gives `closest_points`' answers, with
    gpytoolbox's tree and with the KD-tree of the vertices alike."""
    import trimesh

    from ccjax._fit.metrics import TriangleSearch, closest_points

    sphere = trimesh.creation.icosphere(subdivisions=3)
    vertices = np.asarray(sphere.vertices) * [1.0, 0.7, 0.4]
    rng = np.random.default_rng(1)
    search = TriangleSearch(vertices, sphere.faces)
    for _ in range(2):
        points = rng.normal(size=(300, 3)) * 0.8
        distance, triangle, barycentric = search.closest(points)
        expected = closest_points(vertices, sphere.faces, points)
        np.testing.assert_allclose(distance, expected[0], atol=1e-12)
        np.testing.assert_allclose(np.einsum("nk,nkd->nd", barycentric, vertices[sphere.faces[triangle]]),
                                   np.einsum("nk,nkd->nd", expected[2], vertices[sphere.faces[expected[1]]]),
                                   atol=1e-12)
    tree = search._aabb
    assert tree is not None  # gpytoolbox is a test dependency
    search.closest(points)
    assert search._aabb is tree
    rings = TriangleSearch(vertices, sphere.faces, k=8)
    rings._gpytoolbox = False  # as without gpytoolbox
    np.testing.assert_allclose(rings.nearest_triangles(points)[0], distance, atol=1e-12)
    assert rings._tree is not None and rings._aabb is None


def test_plot_panel_rms_is_the_metric_surface_to_scan_rms():
    """The RMS a panel of `plot_fit` prints weights each triangle by its area, like `surface_distance`'s area samples:
    on a cage dense at one corner (the faces there split three times; its triangles' areas vary 80-fold, and the
    unweighted mean, 0.290, is 13% below the metric's 0.332), the two figures agree."""
    import trimesh

    from ccjax._fit.cage_from_scan import split_faces
    from ccjax.io._plot import surface_errors

    mesh, positions = ccjax.sphere_cage(1)  # the cube
    for _ in range(3):  # the faces at vertex 0, then their children at it
        chosen = np.zeros(mesh.n_faces, dtype=bool)
        chosen[mesh.corner_face[mesh.face_verts == 0]] = True
        mesh, positions = split_faces(mesh, positions, chosen)
    target = trimesh.creation.icosphere(subdivisions=4)
    points = np.asarray(target.vertices)
    _, faces, distance, rms, over_holes = surface_errors(mesh, positions, points, target, levels=3)
    metric = ccjax.surface_distance(mesh, positions, points, target, levels=3, n_samples=50_000)
    assert abs(rms / metric.to_target_rms - 1) < 0.03
    assert rms > 0.01 and over_holes == 0.0
    # With the cap over z > 0.8 cut from the target and given as the patch that closes its hole, the surface over it
    # is left out: about its share of the area, and the RMS of the rest.
    cap = target.triangles_center[:, 2] > 0.8
    holed = trimesh.Trimesh(target.vertices, target.faces[~cap], process=False)
    fill = trimesh.Trimesh(target.vertices, target.faces[cap], process=False)
    _, _, _, rest, over_holes = surface_errors(mesh, positions, points, holed, hole_fill=fill, levels=3)
    metric = ccjax.surface_distance(mesh, positions, points, holed, hole_fill=fill, levels=3, n_samples=50_000)
    assert abs(over_holes / metric.over_holes_area - 1) < 0.1 and 0.02 < over_holes < 0.2
    assert abs(rest / metric.to_target_rms - 1) < 0.03
