"""Limit masks at vertices (`ccjax._limit.masks`): rows sum to one (tangents to zero), eigenvector identities
under refinement, and sharp tags rejected."""

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import shape

import ccjax
from ccjax._limit.masks import limit_masks, subdominant_eigenvalue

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



def test_sharp_tags_are_rejected():
    tagged = shape("cube")[0].with_tags(edge_sharpness={(0, 1): 2.0})
    with pytest.raises(NotImplementedError, match="sharp"):
        limit_masks(tagged)
