"""Partial refinement (`ccjax._limit.regions`): the faces kept around a region refine exactly as the full mesh
does, level after level, and submeshes carry their tags."""

import numpy as np
import pytest
from helpers import shape

import ccjax
from ccjax._limit.regions import face_corners, refine_region, scatter_max, scatter_min, submesh


@pytest.mark.parametrize("name", ["chaikin1", "cubes_semisharp", "nonquads"])
def test_refining_a_region_three_times_equals_the_full_refinement_there(name):
    mesh, x = shape(name)
    levels = 3
    h = ccjax.hierarchy(mesh, levels)
    full = [x]
    for matrix in h.matrices:
        full.append(matrix @ full[-1])
    # Follow the children of one face.
    current, points, ids, faces = mesh, x, np.arange(mesh.n_vertices), np.array([0])
    for level in range(1, levels + 1):
        region = refine_region(current, faces)
        points = region.stencils @ points
        # Map to the ids of the true level: compose the partial ids level by level.
        ids = _true_ids(h.meshes[level - 1], h.meshes[level], ids, current, region)
        current, faces = region.mesh, region.children
        # Every vertex of the kept faces (the children and two rings around them) is exact.
        np.testing.assert_allclose(points, full[level][ids], atol=1e-12)
        assert current.n_faces < h.meshes[level].n_faces or level == 1


def _true_ids(true_parent, true_child, parent_ids, partial_parent, region):
    """Ids in the true child mesh of the partial child's vertices: vertex, face and edge points of the partial
    parent map to those of the true parent (child vertex order: vertices, faces, edges)."""
    nv, nf = partial_parent.n_vertices, partial_parent.n_faces
    full = region.vertices
    out = np.empty(len(full), dtype=np.int64)
    vert = full < nv
    out[vert] = parent_ids[full[vert]]
    face = (full >= nv) & (full < nv + nf)
    # A face point is identified by its face's vertices (as true-parent ids).
    true_faces = {tuple(sorted(f)): i for i, f in enumerate(true_parent.faces_list())}
    sub_faces = partial_parent.faces_list()
    out[face] = [true_parent.n_vertices + true_faces[tuple(sorted(parent_ids[sub_faces[i - nv]]))] for i in full[face]]
    edge = full >= nv + nf
    pairs = parent_ids[partial_parent.edges[full[edge] - nv - nf]]
    out[edge] = true_parent.n_vertices + true_parent.n_faces + true_parent.edge_index(pairs)
    return out


def test_submesh_keeps_tags_and_corner_order():
    mesh, _ = shape("cubes_semisharp")
    faces = np.array([3, 1, 7])
    sub, vertex = submesh(mesh, faces)
    np.testing.assert_array_equal(vertex[sub.face_verts], mesh.face_verts[face_corners(mesh, faces)])
    np.testing.assert_array_equal(sub.edge_sharpness, mesh.edge_sharpness[mesh.edge_index(vertex[sub.edges])])
    np.testing.assert_array_equal(sub.vertex_sharpness, mesh.vertex_sharpness[vertex])


def test_scatter_extremes_match_ufunc_at():
    rng = np.random.default_rng(0)
    index, values = rng.integers(0, 20, 200), rng.normal(size=200)
    expected_max, expected_min = np.full(25, -np.inf), np.full(25, np.inf)
    np.maximum.at(expected_max, index, values)
    np.minimum.at(expected_min, index, values)
    np.testing.assert_array_equal(scatter_max(25, index, values, -np.inf), expected_max)
    np.testing.assert_array_equal(scatter_min(25, index, values, np.inf), expected_min)
