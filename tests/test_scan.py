"""Scans (`ccjax.io` `_scan`, `_bundled`): file formats and errors of `load_scan`, the bundled Spot points."""

import numpy as np
import pytest
from helpers import DATA, diagonal

import ccjax


def test_load_scan_formats_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    points = rng.standard_normal((50, 3))
    xyz = tmp_path / "scan.xyz"
    np.savetxt(xyz, np.hstack([points, rng.standard_normal((50, 3))]))  # extra columns (normals) ignored
    assert np.allclose(ccjax.load_scan(xyz)[0], points)
    npy = tmp_path / "scan.npy"
    np.save(npy, points)
    assert np.allclose(ccjax.load_scan(npy)[0], points)
    mesh, positions = ccjax.sphere_cage(3)
    ply = tmp_path / "sphere.ply"
    ccjax.to_trimesh(mesh, positions).export(ply)
    loaded, surface = ccjax.load_scan(ply)
    assert surface is not None and len(loaded) == mesh.n_vertices
    sampled, _ = ccjax.load_scan(ply, n_points=300)
    assert sampled.shape == (300, 3)
    (tmp_path / "empty.xyz").write_text("# nothing\n")
    with pytest.raises(ccjax.InputError, match="no points"):
        ccjax.load_scan(tmp_path / "empty.xyz")
    (tmp_path / "bad.xyz").write_text("1 2 x\n")
    with pytest.raises(ccjax.InputError, match="unreadable"):
        ccjax.load_scan(tmp_path / "bad.xyz")
    (tmp_path / "scan.abc").write_text("1 2 3\n")
    with pytest.raises(ccjax.InputError, match="unsupported"):
        ccjax.load_scan(tmp_path / "scan.abc")
    (tmp_path / "broken.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(ccjax.InputError, match="cannot read"):
        ccjax.load_scan(tmp_path / "broken.ply")
    with pytest.raises(FileNotFoundError):
        ccjax.load_scan(tmp_path / "missing.ply")


def test_bundled_scan_is_spot():
    points, surface = ccjax.bundled_scan("spot")
    assert points.shape == (20000, 3) and surface.is_watertight
    assert abs(diagonal(points) - diagonal(surface.vertices)) < 0.01 * diagonal(points)
    assert (DATA / "spot_control_mesh.obj").exists()
