import numpy as np
import pytest

import ccjax
from ccjax import Mesh, TopologyError, TopologyErrorCode
from helpers import grid, shape

CUBE = [[0, 1, 3, 2], [2, 3, 5, 4], [4, 5, 7, 6], [6, 7, 1, 0], [1, 7, 5, 3], [6, 0, 2, 4]]


def test_cube_counts_and_tables():
    mesh = Mesh(CUBE)
    assert (mesh.n_vertices, mesh.n_faces, mesh.n_edges, mesh.n_corners) == (8, 6, 12, 24)
    np.testing.assert_array_equal(mesh.face_sizes, 4)
    np.testing.assert_array_equal(mesh.vertex_valence, 3)
    np.testing.assert_array_equal(mesh.edge_n_faces, 2)
    assert not mesh.is_boundary_edge.any() and not mesh.is_boundary_vertex.any()
    assert np.all(mesh.edges[:, 0] < mesh.edges[:, 1])
    assert (mesh.corner_twin >= 0).all()
    np.testing.assert_array_equal(mesh.corner_twin[mesh.corner_twin], np.arange(24))


def test_mixed_face_sizes_are_stored_ragged():
    mesh, _ = shape("nonquads")
    assert set(np.unique(mesh.face_sizes)) == {3, 4, 5, 6}
    assert mesh.face_offsets[-1] == mesh.n_corners == mesh.face_sizes.sum()
    np.testing.assert_array_equal(mesh.corner_face[mesh.face_offsets[:-1]], np.arange(mesh.n_faces))


@pytest.mark.parametrize("name", ["cube", "nonquads", "spot", "tent", "gregory_test2", "pole8"])
def test_vertex_rings_are_cyclically_ordered(name):
    mesh, _ = shape(name)
    offsets, ring = mesh.vertex_corner_offsets, mesh.vertex_corners
    assert np.array_equal(mesh.face_verts[ring], np.repeat(np.arange(mesh.n_vertices), np.diff(offsets)))
    for v in range(mesh.n_vertices):  # small meshes: a loop in a test is fine
        corners = ring[offsets[v] : offsets[v + 1]]
        if corners.size == 0:
            continue
        outgoing = mesh.corner_edge[corners]
        incoming = mesh.corner_edge[mesh.corner_prev[corners]]
        np.testing.assert_array_equal(outgoing[:-1], incoming[1:])
        if mesh.is_boundary_vertex[v]:
            assert mesh.is_boundary_edge[incoming[0]] and mesh.is_boundary_edge[outgoing[-1]]
        else:
            assert outgoing[-1] == incoming[0]


def test_boundary_tables_on_a_grid():
    faces, _ = grid(3, 2)
    mesh = Mesh(faces)
    assert mesh.n_vertices == 12
    assert np.count_nonzero(mesh.is_boundary_edge) == 2 * (3 + 2)
    assert np.count_nonzero(mesh.is_boundary_vertex) == 10
    corner_vertices = [0, 2, 9, 11]
    np.testing.assert_array_equal(mesh.vertex_n_faces[corner_vertices], 1)


def test_ptex_charts_one_per_quad_and_one_per_corner_of_other_faces():
    mesh, _ = shape("nonquads")
    face, corner = mesh.ptex_faces()
    expected = np.where(mesh.face_sizes == 4, 1, mesh.face_sizes).sum()
    assert mesh.n_ptex_faces == len(face) == expected
    quads = mesh.face_sizes[face] == 4
    np.testing.assert_array_equal(corner[quads], 0)
    assert np.all(corner[~quads] < mesh.face_sizes[face[~quads]])


def test_isolated_vertices_are_kept():
    mesh, positions = shape("nonman_bareverts")
    assert mesh.n_vertices == len(positions) == 25
    assert np.count_nonzero(mesh.vertex_n_faces == 0) == 10
    refined, points = ccjax.subdivide(mesh, positions, 1)
    isolated = np.flatnonzero(mesh.vertex_n_faces == 0)
    np.testing.assert_allclose(points[isolated], positions[isolated])


# ------------------------------------------------------------------------------------------- bad input


def _raises(code, faces, *args, match=None, **kwargs):
    with pytest.raises(TopologyError, match=match) as info:
        Mesh(faces, *args, **kwargs)
    assert info.value.code is code
    return info.value


def test_empty_mesh():
    _raises(TopologyErrorCode.EMPTY_MESH, [], 4, match="0 faces")


def test_face_with_two_vertices_names_the_face():
    error = _raises(TopologyErrorCode.DEGENERATE_FACE, [[0, 1, 2], [2, 1]], match="faces 1")
    np.testing.assert_array_equal(error.indices, [1])


def test_index_out_of_range_names_face_and_vertex():
    error = _raises(TopologyErrorCode.INDEX_OUT_OF_RANGE, [[0, 1, 2], [0, 2, 7]], 4, match="face 1 uses vertex 7")
    np.testing.assert_array_equal(error.indices, [[1, 7]])
    _raises(TopologyErrorCode.INDEX_OUT_OF_RANGE, [[0, -1, 2]], 3, match="vertex -1")


def test_repeated_vertex_in_face():
    error = _raises(TopologyErrorCode.REPEATED_VERTEX, [[0, 1, 2, 3], [0, 4, 5, 4]], match="faces 1")
    np.testing.assert_array_equal(error.indices, [1])


def test_non_manifold_edge_names_edge_and_faces():
    faces = [[0, 1, 2], [1, 0, 3], [0, 1, 4]]
    error = _raises(TopologyErrorCode.NON_MANIFOLD_EDGE, faces, match=r"edge \(0, 1\) at faces \[0, 1, 2\]")
    np.testing.assert_array_equal(error.indices, [[0, 1]])


def test_opensubdiv_non_manifold_shapes_are_rejected_with_their_problem():
    with pytest.raises(TopologyError, match="REPEATED_VERTEX.*faces 24, 31"):
        shape("nonman_edges")
    with pytest.raises(TopologyError, match="NON_MANIFOLD_EDGE"):
        shape("fan")
    with pytest.raises(TopologyError, match="NON_MANIFOLD_VERTEX"):
        shape("nonman_verts")


def test_inconsistent_orientation_names_the_edge():
    faces = [[0, 1, 2], [0, 1, 3]]  # both use 0 -> 1
    error = _raises(TopologyErrorCode.INCONSISTENT_ORIENTATION, faces, match=r"edge \(0, 1\) in faces 0 and 1")
    np.testing.assert_array_equal(error.indices, [[0, 1]])


def test_non_manifold_vertex_two_fans():
    # Two triangle fans (each an open disc) that touch only at vertex 0.
    faces = [[0, 1, 2], [0, 2, 3], [0, 4, 5], [0, 5, 6]]
    error = _raises(TopologyErrorCode.NON_MANIFOLD_VERTEX, faces, match="vertices 0")
    np.testing.assert_array_equal(error.indices, [0])


def test_non_manifold_vertex_two_closed_cones():
    # Two closed octahedron halves glued at one apex: every edge manifold, vertex 0 has two closed fans.
    top = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [5, 2, 1], [5, 3, 2], [5, 4, 3], [5, 1, 4]]
    bottom = [[0, 7, 6], [0, 8, 7], [0, 9, 8], [0, 6, 9], [10, 6, 7], [10, 7, 8], [10, 8, 9], [10, 9, 6]]
    _raises(TopologyErrorCode.NON_MANIFOLD_VERTEX, top + bottom, match="vertices 0")


def test_crease_on_missing_edge_is_named():
    error = _raises(TopologyErrorCode.BAD_TAG, CUBE, edge_sharpness={(0, 5): 1.0}, match=r"\(0, 5\)")
    np.testing.assert_array_equal(error.indices, [[0, 5]])


def test_negative_sharpness_and_bad_hole_and_corner():
    _raises(TopologyErrorCode.BAD_TAG, CUBE, edge_sharpness={(0, 1): -1.0}, match="sharpness must be finite")
    _raises(TopologyErrorCode.BAD_TAG, CUBE, holes=[6], match=r"hole names face indices outside \[0, 6\): 6")
    _raises(TopologyErrorCode.BAD_TAG, CUBE, vertex_sharpness={9: 1.0}, match="corner names vertex")


def test_bad_options():
    with pytest.raises(ValueError, match="boundary must be one of"):
        Mesh(CUBE, boundary="sharp")
    with pytest.raises(ValueError, match="crease_method"):
        Mesh(CUBE, crease_method="fast")


def test_tags_are_stored_per_edge_and_vertex():
    mesh = Mesh(CUBE, edge_sharpness={(1, 0): 2.5}, vertex_sharpness={3: 1.0}, holes=[2])
    edge = mesh.edge_index([[0, 1]])[0]
    assert mesh.edge_sharpness[edge] == 2.5 and mesh.edge_sharpness.sum() == 2.5
    assert mesh.vertex_sharpness[3] == 1.0 and mesh.holes[2] and mesh.holes.sum() == 1
    assert mesh.edge_index([[0, 5]])[0] == -1
