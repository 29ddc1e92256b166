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
