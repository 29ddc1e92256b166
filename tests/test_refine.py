"""One level of Catmull-Clark refinement: rules, orders and invariants (smooth and boundary rules)."""

import numpy as np
import pytest

import ccjax
from ccjax import Mesh
from helpers import bspline_basis, grid, shape, torus

SHAPES = ["cube", "pyramid", "torus", "tent", "flap", "quadstrips", "nonquads", "gregory_test2", "gregory_test5",
          "pole8", "pole64", "xord_boundary", "toroidal_tet", "smoothtris0", "spot", "bob"]


@pytest.mark.parametrize("name", SHAPES)
@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_stencil_rows_sum_to_one_at_every_level(name, boundary):
    mesh, _ = shape(name, boundary=boundary)
    for _ in range(3):
        mesh, stencils = ccjax.refine(mesh)
        np.testing.assert_allclose(stencils.sum(axis=1), 1.0, atol=1e-12)
        assert stencils.min() >= 0.0  # smooth and boundary weights are convex for valence >= 3
        assert mesh.n_faces == len(mesh.face_sizes) and np.all(mesh.face_sizes == 4)


def test_refined_counts_and_child_order():
    mesh, positions = shape("nonquads")
    child, stencils = ccjax.refine(mesh)
    n_v, n_f, n_e = mesh.n_vertices, mesh.n_faces, mesh.n_edges
    assert child.n_vertices == n_v + n_f + n_e
    assert child.n_faces == mesh.n_corners
    points = stencils @ positions
    # face points are the centroids, in face order
    centroids = np.add.reduceat(positions[mesh.face_verts], mesh.face_offsets[:-1]) / mesh.face_sizes[:, None]
    np.testing.assert_allclose(points[n_v : n_v + n_f], centroids)
    # boundary edge points are midpoints, in mesh.edges order
    boundary = np.flatnonzero(mesh.is_boundary_edge)
    np.testing.assert_allclose(points[n_v + n_f + boundary], positions[mesh.edges[boundary]].mean(axis=1))
    # child quad c starts at parent corner c's vertex, then its outgoing edge point, the face point ...
    faces = child.face_verts.reshape(-1, 4)
    np.testing.assert_array_equal(faces[:, 0], mesh.face_verts)
    np.testing.assert_array_equal(faces[:, 1], n_v + n_f + mesh.corner_edge)
    np.testing.assert_array_equal(faces[:, 2], n_v + mesh.corner_face)


def test_coarse_vertices_keep_their_index_at_every_level():
    mesh, positions = shape("spot")
    op = ccjax.subdivision_operator(mesh, levels=3)
    dense = op.to_scipy()
    # the child of vertex i at every level depends most on vertex i
    heaviest = np.asarray(dense[: mesh.n_vertices].argmax(axis=1)).ravel()
    np.testing.assert_array_equal(heaviest, np.arange(mesh.n_vertices))


def test_interior_vertex_rule_by_hand():
    mesh, positions = shape("cube")
    child, stencils = ccjax.refine(mesh)
    points = stencils @ positions
    v = 0
    faces = np.flatnonzero(np.isin(np.arange(mesh.n_faces), mesh.corner_face[mesh.face_verts == v]))
    n = mesh.vertex_valence[v]
    face_avg = np.mean([positions[mesh.face_verts[mesh.corner_face == f]].mean(axis=0) for f in faces], axis=0)
    ring = mesh.edges[(mesh.edges == v).any(axis=1)]
    mid_avg = positions[ring].mean(axis=1).mean(axis=0)
    expected = face_avg / n + 2 * mid_avg / n + (n - 3) * positions[v] / n
    np.testing.assert_allclose(points[v], expected)


def test_boundary_rules_on_a_grid():
    faces, positions = grid(3, 3)
    rng = np.random.default_rng(0)
    positions[:, 2] = rng.normal(size=len(positions))
    for boundary in ["edge_only", "edge_and_corner"]:
        mesh = Mesh(faces, boundary=boundary)
        _, stencils = ccjax.refine(mesh)
        points = stencils @ positions
        side = 1  # vertex (0, 1): on the boundary, two faces; neighbours (0, 0) and (0, 2)
        np.testing.assert_allclose(points[side], (positions[0] + 6 * positions[1] + positions[2]) / 8)
        corner = 0  # vertex (0, 0): one face
        expected = positions[0] if boundary == "edge_and_corner" else (positions[1] + 6 * positions[0] + positions[4]) / 8
        np.testing.assert_allclose(points[corner], expected)


def test_planar_cages_stay_planar():
    mesh, positions = shape("nonquads")
    positions = positions.copy()
    positions[:, 2] = 0.3 * positions[:, 0] - 1.7 * positions[:, 1] + 0.25
    _, refined = ccjax.subdivide(mesh, positions, 3)
    np.testing.assert_allclose(refined[:, 2], 0.3 * refined[:, 0] - 1.7 * refined[:, 1] + 0.25, atol=1e-12)


def _cardinal_bspline(net, spacing, x, y):
    """The uniform bicubic B-spline of a control net whose point (k, l) sits at (k, l) * spacing."""
    i, j = np.floor(x / spacing).astype(int), np.floor(y / spacing).astype(int)
    s, t = x / spacing - i, y / spacing - j
    out = []
    for a, b, sa, tb in zip(i, j, s, t):
        patch = net[a - 1 : a + 3, b - 1 : b + 3]  # (4, 4, 3)
        out.append(np.einsum("i,ijd,j->d", bspline_basis([sa])[0], patch, bspline_basis([tb])[0]))
    return np.asarray(out)


def test_regular_region_reproduces_the_bicubic_bspline():
    n = 10
    faces, flat = grid(n - 1, n - 1)
    rng = np.random.default_rng(1)
    positions = flat + rng.normal(scale=0.3, size=flat.shape)
    mesh = Mesh(faces)
    x = rng.uniform(4.0, 5.0, size=50)
    y = rng.uniform(4.0, 5.0, size=50)
    coarse = _cardinal_bspline(positions.reshape(n, n, 3), 1.0, x, y)
    for levels in [1, 2]:
        refined_mesh, refined = ccjax.subdivide(mesh, positions, levels)
        _, where = ccjax.subdivide(mesh, flat, levels)  # a planar uniform grid refines to the dyadic grid
        m = (n - 1) * 2**levels + 1
        index = np.round(where[:, :2] * 2**levels).astype(int)
        net = np.empty((m, m, 3))
        net[index[:, 0], index[:, 1]] = refined
        fine = _cardinal_bspline(net, 2.0**-levels, x, y)
        np.testing.assert_allclose(fine, coarse, atol=1e-12)


def test_refinement_of_a_large_torus_is_all_regular():
    faces, positions = torus(12, 8)
    mesh = Mesh(faces)
    child, _ = ccjax.refine(mesh)
    np.testing.assert_array_equal(child.vertex_valence, 4)
    assert child.n_faces == 4 * mesh.n_faces
