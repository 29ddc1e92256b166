"""Data shipped in the package."""

import numpy as np
import pytest

import ccjax


def test_bundled_spot_cage():
    mesh, positions = ccjax.bundled_cage("spot")
    assert (mesh.n_vertices, mesh.n_faces) == (188, 180)
    assert np.isfinite(positions).all()
    with pytest.raises(ValueError, match="unknown bundled cage"):
        ccjax.bundled_cage("cow")


def test_bundled_names_are_listed():
    assert "spot" in ccjax.BUNDLED_CAGES and "spot-points" in ccjax.BUNDLED_SCANS
    points, surface = ccjax.bundled_scan("spot-points")
    assert points.shape == (20000, 3) and surface is not None
