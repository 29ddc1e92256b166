"""Starting cages (`ccjax._fit.cages`): the quad sphere and the sphere stretched around a point cloud."""

import numpy as np

import ccjax


def test_sphere_cage():
    mesh, positions = ccjax.sphere_cage(4)
    assert mesh.n_faces == 96 and mesh.n_vertices == 98 and (mesh.face_sizes == 4).all()
    assert ccjax.to_trimesh(mesh, positions).is_watertight
    assert np.allclose(np.linalg.norm(positions, axis=1), 1)


def test_enclosing_sphere_cage_follows_the_principal_axes():
    points = np.random.default_rng(0).standard_normal((500, 3)) * [3.0, 1.0, 0.5] + 7.0
    _, stretched = ccjax.enclosing_sphere_cage(points, n=4)
    extent = np.ptp(stretched, axis=0)
    assert extent[0] > 2.5 * extent[2] and np.allclose(stretched.mean(0), 7.0, atol=0.5)
