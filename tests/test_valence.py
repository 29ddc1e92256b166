"""Extreme valence: poles of valence 64, 360 and up to 500 refine, push to the limit and evaluate accurately in
float32 and float64 (`benchmarks/bench_valence.py` tabulates the errors for valences 3 to 500).

The reference is float64 host refinement followed by the exact limit masks at the same level; errors are
relative to the cage's bounding-box diagonal.
"""

import jax
import numpy as np
import pytest

import ccjax
from ccjax._limit.masks import limit_masks
from ccjax._ptex import PtexCharts
from helpers import shape
from meshgen import pole

TOLERANCE = {False: 1e-6, True: 1e-13}  # float32, float64 (x64)
EVAL_TOLERANCE = {False: 4e-6, True: 1e-13}  # the evaluator contracts ~2N-wide tables in float32 (measured 1.3e-6)


def _reference(mesh, positions, levels):
    h = ccjax.hierarchy(mesh, levels)
    refined = h.composite() @ positions
    return h, refined, limit_masks(h.mesh)[0] @ refined, float(np.linalg.norm(np.ptp(positions, axis=0)))


def _refinement_and_stencil_errors(mesh, positions, levels, x64):
    h, refined, limit, diag = _reference(mesh, positions, levels)
    for matrix in h.matrices:
        np.testing.assert_allclose(matrix.sum(axis=1), 1.0, atol=1e-12)
    with jax.enable_x64(x64):
        points = positions.astype(np.float64 if x64 else np.float32)
        refine_error = np.abs(np.asarray(ccjax.subdivision_operator(h)(points), np.float64) - refined).max()
        stencil_error = np.abs(np.asarray(ccjax.limit_operator(mesh, levels).positions(points)) - limit).max()
    return refine_error / diag, stencil_error / diag


def test_valence_500_refinement_and_limit_stencils_in_float32():
    # A sequential float32 sum of the ~1000 terms of a pole row lost 7.6e-6 of the cage; pairwise: ~1e-7.
    mesh, positions = pole(500)
    assert max(_refinement_and_stencil_errors(mesh, positions, 1, False)) < 5e-7


@pytest.mark.slow
@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize("name", ["pole360", "pole500"])
def test_refinement_and_limit_stencils_at_valence_360_and_500(name, x64):
    mesh, positions = shape(name) if name == "pole360" else pole(500)
    assert mesh.vertex_valence.max() == int(name[4:])
    assert max(_refinement_and_stencil_errors(mesh, positions, 2, x64)) < TOLERANCE[x64]


def _evaluation_error(mesh, positions, levels, x64):
    h, _, limit, diag = _reference(mesh, positions, levels)
    vertex, chart, u, v = PtexCharts(mesh, refined=h.meshes[1:]).vertex_charts(levels)
    with jax.enable_x64(x64):
        dtype = np.float64 if x64 else np.float32
        ev = ccjax.LimitEvaluator(mesh)
        got = np.asarray(ev(positions.astype(dtype), chart, u.astype(dtype), v.astype(dtype)), np.float64)
        normals = np.asarray(ev.normals(positions.astype(dtype), chart, u.astype(dtype), v.astype(dtype)))
    assert np.isfinite(normals).all() and np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    return np.abs(got - limit[vertex]).max() / diag


@pytest.mark.slow  # the default run evaluates a valence-120 pole exactly (test below)
@pytest.mark.parametrize("x64", [False, True])
def test_exact_evaluation_at_the_opensubdiv_pole64(x64):
    mesh, positions = shape("pole64")
    assert _evaluation_error(mesh, positions, 2, x64) < EVAL_TOLERANCE[x64]


@pytest.mark.slow
@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize("name", ["pole360", "pole500"])
def test_exact_evaluation_at_poles_of_valence_360_and_500(name, x64):
    mesh, positions = shape(name) if name == "pole360" else pole(500)
    assert _evaluation_error(mesh, positions, 2, x64) < EVAL_TOLERANCE[x64]


@pytest.mark.slow  # builds valence-360/500 tables (~10 s); the valence-500 stencils run by default
def test_extraordinary_tables_need_no_dense_eigen_decomposition_at_high_valence(monkeypatch):
    """Poles need only the few leading eigenpairs of their local subdivision matrix (W = 2N + 8 wide): a dense
    O(W^3) decomposition (minutes at N = 500) is refused above `DENSE_EIGEN_WIDTH`, and the tables still
    evaluate the pole exactly."""

    def refuse(name, original):
        def wrapped(a, *args, **kwargs):
            if np.shape(a)[0] > 200:
                raise AssertionError(f"dense {name} of a {np.shape(a)} matrix")
            return original(a, *args, **kwargs)

        return wrapped

    monkeypatch.setattr(np.linalg, "eig", refuse("eig", np.linalg.eig))
    monkeypatch.setattr(np.linalg, "eigvals", refuse("eigvals", np.linalg.eigvals))
    mesh, positions = pole(120)
    assert _evaluation_error(mesh, positions, 2, True) < EVAL_TOLERANCE[True]
