"""`Lifted` (`ccjax._fit.lifted`): recovery of Spot from a perturbed start, robust losses, options, the
preconditioner of the `(u, v)` blocks."""

import lineax as lx
import numpy as np
import pytest
from helpers import diagonal

import ccjax
from ccjax._fit.lifted import _UV_BLOCK_FLOOR, _uv_scales
from ccjax._fit.linear import Truncated


def check_recovery(mesh, start, result, spot_scan, method):
    """Shared by both methods: the limit surface goes from ~2.5% to under 0.12% of the diagonal (symmetric
    RMS), and the history is consistent."""
    points, surface = spot_scan
    before = ccjax.surface_distance(mesh, start, points, surface, levels=3, n_samples=5000)
    after = ccjax.surface_distance(mesh, result.positions, points, surface, levels=3, n_samples=5000)
    assert before.relative()["rms"] > 0.015
    assert after.relative()["rms"] < 0.0012
    assert after.relative()["max"] < 0.02
    assert result.successful and result.method == method
    history = result.history
    assert len(history) == result.n_iterations + 1
    assert history.rms[-1] < 0.1 * history.rms[0]
    assert np.all(np.diff(history.time) >= 0) and np.all(history.step_time >= 0)


def test_spot_recovery_from_a_perturbed_start(spot, spot_scan, spot_start, lifted_fit):
    check_recovery(spot[0], spot_start, lifted_fit, spot_scan, "lifted")
    assert np.all(lifted_fit.history.solver_steps[1:] >= 1)


def test_robust_loss_downweights_outliers(spot, spot_scan):
    """With 10% gross outliers, Cauchy IRLS gives them tiny weights and fits the inliers far better."""
    mesh, positions = spot
    points, surface = spot_scan
    rng = np.random.default_rng(3)
    diag = diagonal(points)
    corrupt = points.copy()
    outliers = rng.choice(len(points), len(points) // 10, replace=False)
    normal_ish = rng.standard_normal((len(outliers), 3))
    corrupt[outliers] += 0.08 * diag * normal_ish / np.linalg.norm(normal_ish, axis=1, keepdims=True)
    inliers = np.setdiff1d(np.arange(len(points)), outliers)
    plain = ccjax.fit_cage(mesh, positions, corrupt, ccjax.Lifted(), max_steps=4, progress=False)
    robust = ccjax.fit_cage(mesh, positions, corrupt, ccjax.Lifted(robust="cauchy"), max_steps=4, progress=False)
    assert np.median(robust.weights[outliers]) < 0.05 * np.median(robust.weights[inliers])
    assert np.all(plain.weights == 1)
    truth = points[inliers]
    plain_error = ccjax.surface_distance(mesh, plain.positions, truth, surface, levels=3, n_samples=5000)
    robust_error = ccjax.surface_distance(mesh, robust.positions, truth, surface, levels=3, n_samples=5000)
    assert robust_error.rms < 0.5 * plain_error.rms


@pytest.mark.parametrize(
    "options, message",
    [
        ({"robust": "tukey"}, "robust"),
        ({"robust_scale": 0.0}, "robust_scale"),
        ({"coverage": -1.0}, "coverage"),
        ({"coverage": float("nan")}, "coverage"),
        ({"solver_steps": 0}, "solver_steps"),
        ({"newton_steps": 2.5}, "newton_steps"),
    ],
)
def test_bad_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        ccjax.Lifted(**options)


def test_options_live_on_the_method():
    method = ccjax.Lifted(robust="huber", robust_scale=0.01, coverage=0.2, solver_steps=3, reseed=False)
    assert (method.robust, method.coverage, method.solver_steps, method.reseed) == ("huber", 0.2, 3, False)
    assert isinstance(ccjax.Lifted().linear_solver, ccjax.SchurCG)
    wrapped = ccjax.Lifted(linear_solver=lx.LSMR(rtol=1e-3, atol=1e-3)).linear_solver
    assert isinstance(wrapped, Truncated)  # any lineax solver, its max_steps counted as an inexact step
    with pytest.raises(TypeError, match="linear_solver"):
        ccjax.Lifted(linear_solver="cg")


def test_uv_scales_whiten_the_uv_blocks():
    """`S H S^T = I` for each point's block `H = w [du dv]^T [du dv]` (up to the regularisation of 0.1% of the
    trace and 0.1% of the median trace, small for well-conditioned blocks of ordinary size)."""
    rng = np.random.default_rng(0)
    du, dv = rng.standard_normal((50, 3)), rng.standard_normal((50, 3))
    dv -= 0.7 * np.sum(du * dv, axis=1, keepdims=True) / np.sum(du * du, axis=1, keepdims=True) * du
    dv *= np.linalg.norm(du, axis=1, keepdims=True) / np.linalg.norm(dv, axis=1, keepdims=True)  # cond <= ~6
    weights = rng.uniform(0.5, 2.0, 50)
    S = _uv_scales(du, dv, weights)
    J = np.stack([du, dv], axis=2)  # (n, 3, 2)
    H = weights[:, None, None] * np.einsum("nki,nkj->nij", J, J)
    whitened = np.einsum("nij,njk,nlk->nil", S, H, S)
    trace = np.trace(H, axis1=1, axis2=2)
    ordinary = trace >= 0.5 * np.median(trace)
    assert ordinary.sum() > 25
    assert np.abs(whitened[ordinary] - np.eye(2)).max() < 1e-2
    assert np.abs(S - np.swapaxes(S, 1, 2)).max() < 1e-12  # symmetric


def test_uv_scales_are_bounded_for_vanishing_tangents():
    """A target whose tangents nearly vanish (projected onto a chart corner at an extraordinary vertex) gets a
    `(u, v)` scale of about `1 / sqrt(_UV_BLOCK_FLOOR x the median block's trace)`, not `1 / |du|`."""
    rng = np.random.default_rng(1)
    du, dv = rng.standard_normal((50, 3)), rng.standard_normal((50, 3))
    du[0], dv[0] = 1e-6 * du[0], 1e-6 * dv[0]
    S = _uv_scales(du, dv, np.ones(50))
    trace = np.sum(du * du, axis=1) + np.sum(dv * dv, axis=1)
    expected = 1.0 / np.sqrt(_UV_BLOCK_FLOOR * np.median(trace))
    assert 0.9 * expected <= np.linalg.norm(S[0], ord=2) <= 1.1 * expected
    assert np.linalg.norm(S[0], ord=2) < 1e-3 / np.sqrt(trace[0])  # far below the tangents' own scale
