"""Limit masks at vertices (`ccjax._limit.masks`): rows sum to one (tangents to zero), eigenvector identities
under refinement, on smooth and on creased, cornered, dart, Chaikin and valence-2 cages."""

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import shape

import ccjax
from ccjax._limit.masks import limit_masks, subdominant_eigenvalue
from ccjax._refinement.refine import vertex_rules_of

SHAPES = ["cube", "pole8", "tent", "edgecorner", "nonquads", "gregory_test2", "xord_interior", "xord_boundary", "spot"]


@pytest.mark.parametrize("name", SHAPES)
def test_position_rows_sum_to_one_and_tangent_rows_to_zero(name):
    mesh, _ = shape(name)
    for level in (0, 1):
        position, t1, t2 = limit_masks(ccjax.hierarchy(mesh, level).mesh)
        np.testing.assert_allclose(position.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(t1.sum(axis=1), 0.0, atol=1e-12)
        np.testing.assert_allclose(t2.sum(axis=1), 0.0, atol=1e-12)


@pytest.mark.parametrize("name", SHAPES)
def test_limit_position_is_invariant_under_refinement(name):
    """The limit mask is a left eigenvector (eigenvalue 1): L_{k+1}[:n_k] S_{k+1} = L_k, exactly."""
    mesh, _ = shape(name)
    for level in (0, 1):
        coarse = ccjax.hierarchy(mesh, level).mesh
        fine, stencils = ccjax.refine(coarse)
        before = limit_masks(coarse)[0]
        after = limit_masks(fine)[0][: coarse.n_vertices] @ stencils
        assert abs(after - before).max() < 1e-12


def test_smooth_tangent_masks_are_subdominant_left_eigenvectors():
    """At interior vertices t1 S = lambda t1 (lambda the subdominant eigenvalue of the valence)."""
    mesh, _ = shape("xord_interior")  # interior valences 3, 5..12
    coarse = ccjax.hierarchy(mesh, 1).mesh
    fine, stencils = ccjax.refine(coarse)
    interior = np.flatnonzero(~coarse.is_boundary_vertex & (coarse.vertex_n_faces >= 3))
    lam = subdominant_eigenvalue(coarse.vertex_n_faces[interior])
    for k in (1, 2):
        before = limit_masks(coarse)[k][interior]
        after = limit_masks(fine)[k][interior] @ stencils
        assert abs(after - sp.diags_array(lam) @ before).max() < 1e-12



CREASED = ["cube_creases1", "cubes_infsharp", "dart_edgeonly", "chaikin2", "val2_interior", "edgeonly", "hole_test2"]


@pytest.mark.parametrize("name", CREASED)
def test_creased_masks_sum_to_one_and_are_invariant_under_refinement(name):
    """Creases, corners, darts, Chaikin and valence-2 vertices: position rows sum to 1, tangent rows to 0, and
    the position mask is a left eigenvector of refinement (`L_{k+1}[:n_k] S_{k+1} = L_k`)."""
    mesh, _ = shape(name)
    for level in (1, 2):
        coarse = ccjax.hierarchy(mesh, level).mesh
        position, t1, t2 = limit_masks(coarse)
        np.testing.assert_allclose(position.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(t1.sum(axis=1), 0.0, atol=1e-12)
        np.testing.assert_allclose(t2.sum(axis=1), 0.0, atol=1e-12)
        fine, stencils = ccjax.refine(coarse)
        assert abs(limit_masks(fine)[0][: coarse.n_vertices] @ stencils - position).max() < 1e-12


def test_dart_and_valence_two_masks_are_the_limits_of_refinement():
    """At a dart and at an interior vertex of valence 2 the limit is the eigenvector of the local subdivision
    matrix, not OpenSubdiv's smooth or corner mask: refining 40 times (around the vertex) converges to the
    mask, and the masks differ from OpenSubdiv's by far more than that."""
    from ccjax._limit.regions import faces_touching, refine_region

    mesh, x = shape("dart_edgeonly")
    dart = int(np.flatnonzero(vertex_rules_of(mesh) == 2)[0])  # Rule.DART
    pillow = ccjax.Mesh([[0, 1, 2, 3], [3, 2, 1, 0]])
    xp = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0.3], [0, 1, 0]])
    for m, points, v in ((mesh, x, dart), (pillow, xp, 0)):
        exact = (limit_masks(m)[0][[v]] @ points)[0]
        ring = m.vertex_faces[m.vertex_corner_offsets[v] : m.vertex_corner_offsets[v + 1]]
        approximation = points[m.face_verts[np.isin(m.corner_face, ring)]].mean(axis=0)  # far from exact
        refined, vertex = points, v
        for _ in range(40):
            around = np.zeros(m.n_vertices, dtype=bool)
            around[vertex] = True
            region = refine_region(m, np.flatnonzero(faces_touching(m, around)))
            m, refined = region.mesh, region.stencils @ refined
            vertex = int(np.searchsorted(region.vertices, vertex))  # vertex points keep their ids
        size = np.abs(points).max()
        assert np.abs(refined[vertex] - exact).max() < 1e-9 * size
        assert np.abs(approximation - exact).max() > 1e-3 * size


def test_interior_crease_tangents_span_the_sector_of_the_first_corner():
    """On an infinitely sharp crease the masks give the crease's limit point and tangent and a cross tangent
    into the sector of the vertex's first corner: their normal is the one-sided limit normal of that sector
    (the surface has a kink there), evaluated here on the face of the first corner."""
    from helpers import torus

    from ccjax._limit.patch_tables import patch_tables
    from ccjax._limit.stencils import limit_stencils

    faces, x = torus(8, 6)
    mesh = ccjax.Mesh(faces, edge_sharpness={(i * 6, ((i + 1) % 8) * 6): 10.0 for i in range(8)})
    position, t1, t2 = limit_masks(mesh)
    crease = np.arange(8) * 6
    neighbours = x[(crease + 6) % 48] + x[(crease - 6) % 48]
    np.testing.assert_allclose(position[crease] @ x, (neighbours + 4 * x[crease]) / 6, atol=1e-14)
    normal = np.cross(t1 @ x, t2 @ x)[crease]
    first = mesh.vertex_corners[mesh.vertex_corner_offsets[crease]]
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])[mesh.corner_local[first]]
    _, du, dv = (s @ x for s in limit_stencils(patch_tables(mesh), mesh.corner_face[first], uv[:, 0], uv[:, 1], 1))
    sector = np.cross(du, dv)
    unit = lambda a: a / np.linalg.norm(a, axis=1, keepdims=True)
    np.testing.assert_allclose(unit(normal), unit(sector), atol=1e-12)
