"""The `Mesh` value: derived relations, value semantics (frozen, equal and hashed by content), constructors."""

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


# ------------------------------------------------------------------------------------------ value semantics


def test_a_mesh_is_frozen_and_its_arrays_are_read_only():
    mesh = Mesh(CUBE, edge_sharpness={(0, 1): 2.0})
    with pytest.raises(AttributeError, match="immutable"):
        mesh.n_vertices = 9
    with pytest.raises(AttributeError, match="immutable"):
        del mesh.face_verts
    for name in ["face_verts", "face_sizes", "edges", "corner_twin", "vertex_corners", "edge_sharpness", "holes"]:
        with pytest.raises(ValueError, match="read-only"):
            getattr(mesh, name)[0] = 1


def test_equal_content_means_equal_and_same_hash():
    a = Mesh(CUBE, edge_sharpness={(0, 1): 2.0})
    b = Mesh(np.array(CUBE), edge_sharpness={(1, 0): 2.0})
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a != Mesh(CUBE) and a != Mesh(CUBE, edge_sharpness={(0, 1): 2.5})
    assert Mesh(CUBE) != Mesh(CUBE, boundary="edge_and_corner")
    assert Mesh(CUBE) != Mesh(CUBE, 9)  # an extra unused vertex
    assert Mesh(CUBE) != Mesh(CUBE[::-1])  # faces in another order are another mesh
    assert (Mesh(CUBE) == "cube") is False
    # a refined mesh equals the same topology built and validated from scratch
    child, _ = ccjax.refine(a)
    fresh = Mesh(child.face_verts.reshape(-1, 4), child.n_vertices, edge_sharpness=child.edge_sharpness)
    assert child == fresh and hash(child) == hash(fresh)


def test_unchecked_takes_trusted_arrays_and_lazy_relations():
    mesh = Mesh(CUBE)
    calls = []

    def twin():
        calls.append(1)
        return mesh.corner_twin

    fast = Mesh.unchecked(mesh.face_verts, mesh.face_sizes, mesh.n_vertices, relations={"corner_twin": twin})
    assert fast == mesh and not calls
    np.testing.assert_array_equal(fast.corner_twin, mesh.corner_twin)
    np.testing.assert_array_equal(fast.corner_twin, mesh.corner_twin)
    assert calls == [1]  # computed once, on first use
    with pytest.raises(ValueError, match="relations must be among"):
        Mesh.unchecked(mesh.face_verts, mesh.face_sizes, 8, relations={"edges": mesh.edges})


def test_with_tags_keeps_topology_and_changes_tags():
    mesh = Mesh(CUBE, vertex_sharpness={3: 1.0})
    _ = mesh.corner_twin, mesh.edge_keys
    tagged = mesh.with_tags(edge_sharpness={(0, 1): 3.0}, boundary="edge_and_corner")
    assert tagged.vertex_sharpness[3] == 1.0 and tagged.edge_sharpness.max() == 3.0
    assert tagged.boundary == "edge_and_corner" and mesh.boundary == "edge_only" and not mesh.edge_sharpness.any()
    np.testing.assert_array_equal(tagged.edges, mesh.edges)
    assert mesh.with_tags() == mesh
    with pytest.raises(TypeError, match="unexpected keywords"):
        mesh.with_tags(sharpness=1.0)
    with pytest.raises(TopologyError, match="not edges"):
        mesh.with_tags(edge_sharpness={(0, 5): 1.0})


def test_triangles_fan_every_face():
    mesh = Mesh([[0, 1, 2, 3, 4], [0, 4, 5]])
    np.testing.assert_array_equal(mesh.triangles(), [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])


def test_from_flat_validates_like_the_constructor():
    mesh = Mesh(CUBE, edge_sharpness={(0, 1): 2.0})
    flat = Mesh.from_flat(mesh.face_verts, mesh.face_sizes, edge_sharpness={(0, 1): 2.0})
    assert flat == mesh
    with pytest.raises(ValueError, match="sum to len"):
        Mesh.from_flat(mesh.face_verts, mesh.face_sizes[:-1])
    with pytest.raises(TopologyError, match="NON_MANIFOLD_EDGE"):
        Mesh.from_flat([0, 1, 2, 1, 0, 3, 0, 1, 4], [3, 3, 3])
    with pytest.raises(TypeError, match="unexpected tag keywords"):
        Mesh.from_flat(mesh.face_verts, mesh.face_sizes, sharpness=1.0)
