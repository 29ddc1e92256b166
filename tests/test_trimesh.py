"""trimesh interop both ways."""

import numpy as np
import trimesh

import ccjax
from helpers import DATA, shape


def test_trimesh_round_trip_triangulates_polygons():
    mesh, positions = shape("nonquads")
    tm = ccjax.to_trimesh(mesh, positions)
    assert isinstance(tm, trimesh.Trimesh)
    assert len(tm.faces) == (mesh.face_sizes - 2).sum()
    np.testing.assert_allclose(tm.vertices, positions)
    back, back_positions = ccjax.from_trimesh(tm)
    assert back.n_vertices == mesh.n_vertices and np.all(back.face_sizes == 3)
    np.testing.assert_allclose(back_positions, positions)
    closed, closed_positions = shape("spot")
    assert ccjax.to_trimesh(*ccjax.subdivide(closed, closed_positions, 1)).is_watertight


def test_to_trimesh_leaves_out_holes():
    mesh, positions = ccjax.load_obj(DATA / "catmark_hole_test1.obj")
    n_holes = int(mesh.holes.sum())
    assert n_holes > 0
    tm = ccjax.to_trimesh(mesh, positions)
    assert len(tm.faces) == 2 * (mesh.n_faces - n_holes)
