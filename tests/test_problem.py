"""`FitProblem` (`ccjax._fit.problem`): input checks, normalisation, foot points on the limit surface,
preconditioner scales, the coverage term, NaN detection."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import ccjax
from ccjax._fit.problem import FitProblem, NonFiniteError, finite
from helpers import shape


@pytest.fixture(scope="module")
def problem(spot, spot_scan):
    mesh, positions = spot
    return FitProblem(mesh, positions, spot_scan[0])


@pytest.mark.parametrize(
    "targets, message",
    [
        (np.zeros((0, 3)), "no points"),
        (np.array([[0.0, 0.0, np.nan], [1.0, 1.0, 1.0]]), "NaN"),
        (np.zeros((10, 2)), "shape"),
        (np.zeros(30), "shape"),
        (np.ones((5, 3)), "span no volume"),
    ],
)
def test_bad_targets_raise(spot, targets, message):
    mesh, positions = spot
    with pytest.raises(ccjax.InputError, match=message):
        FitProblem(mesh, positions, targets)


def test_bad_arguments_raise(spot, spot_scan):
    mesh, positions = spot
    points, _ = spot_scan
    with pytest.raises(ccjax.InputError, match="shape"):
        FitProblem(mesh, positions[:-1], points)
    with pytest.raises(ccjax.InputError, match="shape"):
        FitProblem(mesh, positions[:, :2], points)
    bad = positions.copy()
    bad[7] = np.inf
    with pytest.raises(ccjax.InputError, match="7"):
        FitProblem(mesh, bad, points)
    with pytest.raises(TypeError, match="mesh"):
        FitProblem(positions, positions, points)
    for levels in (0, 1.5, True):
        with pytest.raises(ValueError, match="levels"):
            FitProblem(mesh, positions, points, levels=levels)
    with pytest.raises(ValueError, match="samples_per_side"):
        FitProblem(mesh, positions, points, samples_per_side=0)


def test_normalisation(problem, spot, spot_scan):
    points, _ = spot_scan
    t = problem.targets
    assert np.allclose(t.max(axis=0) + t.min(axis=0), 0) and np.isclose(np.linalg.norm(np.ptp(t, axis=0)), 1)
    assert np.allclose(problem.to_data(problem.targets), points) and np.allclose(problem.to_data(problem.cage), spot[1])
    assert problem.constants.targets.dtype == problem.dtype and problem.constants.targets.shape == points.shape


def test_closest_points_find_points_on_the_limit_surface(problem, spot):
    """Targets placed on the limit surface at random `(chart, u, v)` get foot points at distance ~0."""
    mesh, positions = spot
    rng = np.random.default_rng(0)
    chart = rng.integers(0, mesh.n_ptex_faces, 700)
    uv = rng.random((700, 2))
    on_surface = problem.to_data(problem.evaluate(problem.cage, chart, uv)[0])
    on_problem = FitProblem(mesh, positions, on_surface)
    feet = on_problem.closest_points(on_problem.cage, newton_steps=5)
    distance = np.linalg.norm(feet.position - on_problem.targets, axis=1)
    assert distance.max() < 1e-4  # normalised units: 1e-4 of the diagonal, float32
    assert np.all((feet.uv >= 0) & (feet.uv <= 1)) and feet.du.shape == feet.dv.shape == (700, 3)
    # The nearest KD-tree samples start within about half a level-2 quad.
    sample_distance, sample_chart, sample_uv = on_problem.nearest_samples(on_problem.cage)
    assert sample_distance.max() < 0.05 and sample_chart.shape == (700,) and sample_uv.shape == (700, 2)


def test_projections_never_move_away_and_share_one_program(problem):
    """`FitProblem.project` (`ccjax.project` from given starts, here the nearest samples): never farther than
    its start, for all targets or a subset; `steps=0` evaluates at the starts; every subset size and step count
    runs one program."""
    from ccjax._limit.project import _project

    rng = np.random.default_rng(1)
    n = problem.n_points
    _, chart, uv = problem.nearest_samples(problem.cage)
    start = problem.evaluate(problem.cage, chart, uv)
    d0 = np.linalg.norm(start[0] - problem.targets, axis=1)
    compiled = _project._cache_size()
    for steps, index in ((0, None), (2, None), (5, rng.choice(n, 37, replace=False)), (16, np.arange(0, n, 2))):
        rows = np.arange(n) if index is None else index
        feet = problem.project(problem.cage, chart[rows], uv[rows], steps, index=index)
        d = np.linalg.norm(feet.position - problem.targets[rows], axis=1)
        assert feet.chart.shape == (len(rows),) and feet.du.shape == (len(rows), 3)
        assert np.all(d <= d0[rows] * (1 + 1e-6) + 1e-7)
        if steps == 0:
            np.testing.assert_array_equal(feet.chart, chart)
            np.testing.assert_allclose(feet.position, start[0], atol=1e-6)
            np.testing.assert_allclose(feet.du, start[1], rtol=1e-5, atol=1e-5)
        else:
            assert np.sqrt(np.mean(d**2)) < 0.25 * np.sqrt(np.mean(d0[rows] ** 2))
    assert _project._cache_size() == compiled


def test_no_samples_or_foot_points_on_hole_faces():
    """A cage with hole faces: no KD-tree sample or coverage site lies on them, so no foot point starts there
    (the solves would stop on the evaluator's hole check)."""
    mesh, positions = shape("hole_test1")
    surface = ccjax.limit_surface_mesh(mesh, positions, levels=2)
    problem = FitProblem(mesh, positions, ccjax.sample_surface(surface, 1000, seed=0))
    holes = np.asarray(problem.evaluator.chart_hole)
    assert holes.any() and not holes[problem.samples.chart].any() and not holes[problem.coverage_sites.chart].any()
    rng = np.random.default_rng(0)
    chart = rng.choice(np.flatnonzero(~holes), 500)
    on_surface = problem.to_data(problem.evaluate(problem.cage, chart, rng.random((500, 2)))[0])
    on_problem = FitProblem(mesh, positions, on_surface)
    feet = on_problem.closest_points(on_problem.cage, newton_steps=8)
    assert not holes[feet.chart].any()
    assert np.linalg.norm(feet.position - on_problem.targets, axis=1).max() < 1e-4


def test_vertex_scales_and_coverage(problem):
    feet = problem.closest_points(problem.cage, newton_steps=2)
    weights = np.ones(problem.n_points)
    coverage = problem.coverage(problem.cage, 0.5)
    n_sites = len(problem.coverage_sites)
    assert n_sites == problem.mesh.face_sizes.sum()  # one site per level-1 quad (COVERAGE_LEVEL)
    assert coverage.weights.shape == (n_sites,) and np.all(coverage.weights >= 0)
    assert coverage.weights.max() <= 0.5 * problem.n_points / n_sites * (1 + 1e-12)
    assert coverage.energy >= 0 and coverage.data.nearest.shape == (n_sites, 3)
    plain = problem.vertex_scales(feet.chart, feet.uv, weights, 1.0, 0.0)
    more = problem.vertex_scales(feet.chart, feet.uv, weights, 1.0, 0.0, coverage)
    assert plain.shape == (problem.mesh.n_vertices,) and np.all(np.isfinite(plain)) and np.all(plain > 0)
    assert np.all(more <= plain * (1 + 1e-12))  # more data rows: larger diagonal, smaller scales


def test_coverage_rows_are_the_limit_surface(problem):
    """The coverage term's sparse rows (host stencils, and their device copy the solves apply) give the limit
    surface and its tangents at the sites, as the evaluator does, for any cage (the surface at a fixed site is
    linear in the cage)."""
    sites = problem.coverage_sites
    cage = problem.cage + 0.01 * np.random.default_rng(1).standard_normal(problem.cage.shape)
    position, du, dv = problem.evaluate(cage, sites.chart, sites.uv)
    (rows, du_rows, dv_rows, *_), device_rows = problem.coverage_stencils()
    scale = np.abs(position).max()
    np.testing.assert_allclose(rows @ cage, position, atol=1e-5 * scale)
    np.testing.assert_allclose(np.asarray(device_rows(problem.device(cage))), position, atol=1e-5 * scale)
    for stencil, tangent in ((du_rows, du), (dv_rows, dv)):
        np.testing.assert_allclose(stencil @ cage, tangent, atol=1e-4 * np.abs(tangent).max())


def test_coverage_energy_is_its_residuals(problem):
    """The coverage term's energy on the host is half the squared norm of its residuals in the solves
    (`residuals.cage_residuals`), and they are point-to-plane and linear in the cage: a change of the cage
    changes each by `sqrt_weight n . (rows @ change)`."""
    import jax.numpy as jnp

    from ccjax._fit.residuals import Round, cage_residuals

    cage = problem.cage + 0.002 * np.random.default_rng(2).standard_normal(problem.cage.shape)
    terms = problem.coverage(cage, 0.3)
    n = problem.n_points
    data = Round(problem.device(cage), jnp.zeros(n, jnp.int32), problem.device(np.zeros((n, 2))),
                 problem.device(np.ones(n)), problem.device(0.0), problem.device(0.0),
                 problem.device(np.ones(problem.mesh.n_vertices)), terms.data)
    _, _, residual = cage_residuals(problem.constants, data, problem.device(cage))
    residual = np.asarray(residual, np.float64)
    assert residual.shape == (len(problem.coverage_sites),)
    np.testing.assert_allclose(0.5 * np.sum(residual**2), terms.energy, rtol=1e-3)
    step = 1e-3 * np.random.default_rng(3).standard_normal(cage.shape)
    _, _, moved = cage_residuals(problem.constants, data, problem.device(cage + step))
    (rows, *_), _ = problem.coverage_stencils()
    expected = np.sqrt(terms.weights) * np.sum(np.asarray(terms.data.normal) * (rows @ step), axis=1)
    np.testing.assert_allclose(np.asarray(moved, np.float64) - residual, expected, atol=1e-4 * np.abs(expected).max())


def test_coverage_corrects_for_curvature(spot):
    """On a surface through every target, the plain plane residual of a site to its nearest target is the
    surface's height over its tangent plane there, about `kappa t^2 / 2`; against the osculating paraboloid
    (`FitProblem.coverage`) it is far smaller."""
    mesh, positions = spot
    exact = FitProblem(mesh, positions, positions)
    rng = np.random.default_rng(0)
    chart = rng.integers(0, exact.evaluator.n_charts, 2000)
    points = exact.to_data(exact.evaluate(exact.cage, chart, rng.random((2000, 2)))[0])
    problem = FitProblem(mesh, positions, points)
    terms = problem.coverage(problem.cage, 0.1)
    (rows, *_), _ = problem.coverage_stencils()
    sites = rows @ problem.cage
    normal = np.asarray(terms.data.normal, np.float64)
    corrected = np.sum((sites - np.asarray(terms.data.nearest, np.float64)) * normal, axis=1)
    _, nearest = cKDTree(problem.targets).query(sites)
    plain = np.sum((sites - problem.targets[nearest]) * normal, axis=1)
    rms = lambda r: np.sqrt(np.mean(r**2))  # noqa: E731
    assert rms(corrected) < 0.4 * rms(plain)
    assert np.all(np.abs(corrected) <= np.abs(plain) + 1e-6)


def test_nan_is_detected(problem):
    with pytest.raises(NonFiniteError):
        finite(np.array([1.0, np.nan]))
    bad = problem.cage.copy()
    bad[3] = np.nan
    with pytest.raises(NonFiniteError, match="NaN"):
        problem.evaluate(bad, problem.samples.chart, problem.samples.uv)
