"""Fits under stress (issue 13), reduced: a torus cage's own limit surface as the target, started smoothed
and perturbed; 5% gross outliers, noise, a missing region, a far start, NaN targets.

`benchmarks/bench_stress.py` runs the full-size cases (Spot, 3,000 points, several seeds).
"""

import numpy as np
import pytest

import ccjax
from helpers import diagonal, outliers, perturbed, torus

N_POINTS = 800
STOPPED = (ccjax.RESULTS.converged, ccjax.RESULTS.max_iterations)


@pytest.fixture(scope="module")
def problem():
    """`(mesh, start, clean points, clean surface)`, the clean surface a bumpy torus cage's limit surface."""
    faces, positions = torus(8, 6)
    mesh = ccjax.Mesh(faces)
    positions = positions * (1.0 + 0.15 * np.sin(3 * np.arctan2(positions[:, 1], positions[:, 0])))[:, None]
    surface = ccjax.limit_surface_mesh(mesh, positions, 3)
    points = ccjax.sample_surface(surface, N_POINTS, seed=1)
    return mesh, perturbed(mesh, positions, diagonal(points), seed=0), points, surface


def fit(problem, points, start=None, **options):
    mesh, default_start, _, _ = problem
    start = default_start if start is None else start
    return ccjax.fit_cage(mesh, start, points, ccjax.Lifted(**options), progress=False, throw=False)


def error(problem, result) -> float:
    """Symmetric RMS distance of the fit's limit surface to the clean surface, relative to the diagonal."""
    mesh, _, points, surface = problem
    assert result.result in STOPPED, result.message
    return ccjax.surface_distance(mesh, result.positions, points, surface, n_samples=5000).relative()["rms"]


@pytest.fixture(scope="module")
def clean_error(problem):
    return error(problem, fit(problem, problem[2]))


@pytest.mark.slow  # a robust fit (~11 s); the weights that single out the outliers are checked by default
def test_robust_fit_with_gross_outliers_is_within_2x_of_the_clean_fit(problem, clean_error):
    corrupt, _ = outliers(problem[2], 0.05, seed=0)
    assert error(problem, fit(problem, corrupt, robust="cauchy")) <= 2.0 * clean_error
    assert error(problem, fit(problem, corrupt)) > 2.0 * clean_error  # (least squares is not robust)


def test_robust_weights_single_out_the_outliers(problem):
    corrupt, replaced = outliers(problem[2], 0.05, seed=0)
    weights = fit(problem, corrupt, robust="cauchy").weights
    inlier = np.ones(len(corrupt), bool)
    inlier[replaced] = False
    assert weights[inlier].mean() > 0.8 and weights[~inlier].max() < 0.1


@pytest.mark.slow  # two fits (~12 s)
def test_noisy_fit_is_within_2x_of_the_clean_fit_and_the_noise_floor(problem, clean_error):
    mesh, _, points, _ = problem
    sigma = 0.005  # relative to the diagonal: 3-D RMS noise of 0.5%
    rng = np.random.default_rng(0)
    noisy = points + rng.normal(scale=sigma * diagonal(points) / np.sqrt(3), size=points.shape)
    floor = sigma * np.sqrt(3 * mesh.n_vertices / len(points))  # least squares: p unknowns, n points
    assert error(problem, fit(problem, noisy)) <= 2.0 * np.hypot(clean_error, floor)


@pytest.mark.slow  # two fits (~6 s)
def test_fit_with_a_missing_region_stops_with_a_reason_and_fits_the_rest(problem, clean_error):
    mesh, _, points, _ = problem
    keep = np.linalg.norm(points - points[0], axis=1) > 0.25 * diagonal(points)
    result = fit(problem, points[keep])
    assert result.result in STOPPED and np.isfinite(result.positions).all()
    assert np.sqrt(np.mean(result.distances**2)) / diagonal(points) < 2.0 * clean_error


def test_fit_from_a_far_start_stops_with_a_reason(problem):
    mesh, start, points, _ = problem
    centre = start.mean(axis=0)
    far = (start - centre) * 0.6 + centre + 0.3 * diagonal(points) / np.sqrt(3)
    result = fit(problem, points, far)
    assert result.result in STOPPED and np.isfinite(result.positions).all()
    assert result.history.rms[-1] < 0.5 * result.history.rms[0]


def test_nan_targets_are_input_errors(problem):
    mesh, start, points, _ = problem
    bad = points.copy()
    bad[[3, 17], 1] = np.nan
    with pytest.raises(ccjax.InputError, match=r"NaN or Inf.*rows 3, 17"):
        ccjax.fit_cage(mesh, start, bad, progress=False)
