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
