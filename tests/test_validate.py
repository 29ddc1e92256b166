"""Topology validation: every kind of bad mesh gives a `TopologyError` naming all offenders."""

import numpy as np
import pytest

import ccjax
from ccjax import Mesh, TopologyError, TopologyErrorCode
from helpers import CUBE, raises_topology, shape

_raises = raises_topology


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


def test_huge_indices_are_topology_errors_not_overflows():
    for index in [2**31, 2**63, 2**64, -(2**63) - 1]:
        with pytest.raises(TopologyError) as info:
            Mesh([[0, 1, index]])
        assert info.value.code is TopologyErrorCode.INDEX_OUT_OF_RANGE
    with pytest.raises(TopologyError, match=r"above 2147483646 \(device tables are int32\): 1000000000000"):
        Mesh([[0, 1, 10**12]])  # would allocate terabytes of per-vertex tables
    with pytest.raises(TopologyError, match=r"index vertex 100000000.*pass n_vertices explicitly"):
        Mesh([[0, 1, 10**8]])  # gigabytes of per-vertex tables for 3 used vertices
    assert Mesh([[0, 1, 2]], 50).n_vertices == 50  # unused vertices given explicitly are fine


def test_face_indices_must_be_integers():
    with pytest.raises(TopologyError, match="must be integers"):
        Mesh([[0, 1, 2.5]])
    with pytest.raises(TopologyError, match="must be integers"):
        Mesh([[0, 1, "2"]])
    assert Mesh([[0.0, 1.0, 2.0]]).n_faces == 1  # integral floats are accepted
    with pytest.raises(ValueError, match="2-D"):
        Mesh(np.arange(6))
    with pytest.raises(ValueError, match="faces 1 are not"):
        Mesh([[0, 1, 2], 3])
    with pytest.raises(ValueError, match="list of vertex lists"):
        Mesh("012")


def test_faces_and_counts_of_the_wrong_kind_are_input_errors():
    for faces in ([{0, 1, 2}], [{0: 1, 1: 2, 2: 3}], [b"abc"], ["012"], [np.array(3)], (f for f in [[0, 1, 2]])):
        with pytest.raises(ccjax.InputError, match="sequence of vertex indices|list of vertex lists"):
            Mesh(faces)  # sets, mappings and strings were read in iteration order (b"abc" as vertices 97..99)
    for n_vertices in (True, 3.0, "3", -1, 2**31):
        with pytest.raises(ccjax.InputError, match="n_vertices must be"):
            Mesh([[0, 1, 2]], n_vertices)
    with pytest.raises(ccjax.InputError, match="2-D"):
        Mesh(np.arange(6))
    with pytest.raises(TopologyError, match="the mesh has no vertices; face 0 uses vertex 0"):
        Mesh([[0, 1, 2]], 0)
    assert Mesh((np.array([0, 1, 2]), (0, 2, 3))).faces_list() == [[0, 1, 2], [0, 2, 3]]
    assert Mesh([range(3)]).faces_list() == [[0, 1, 2]]
