"""`FitProblem` (`ccjax._fit.problem`): input checks, normalisation, foot points on the limit surface,
preconditioner scales, the coverage term, NaN detection."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import ccjax
from ccjax._fit.problem import FitProblem, NonFiniteError, finite
from helpers import holed_square, shape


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


def _coverage_residuals(problem, cage, weight=0.3):
    """`(terms, data, residual)`: the coverage term of `weight` at `cage` on the host, the solves' `Round` carrying
    it, and its residuals there as the solves compute them (`residuals.cage_residuals`, float64 numpy)."""
    import jax.numpy as jnp

    from ccjax._fit.residuals import Round, cage_residuals

    terms = problem.coverage(cage, weight)
    n = problem.n_points
    data = Round(problem.device(cage), jnp.zeros(n, jnp.int32), problem.device(np.zeros((n, 2))),
                 problem.device(np.ones(n)), problem.device(0.0), problem.device(0.0),
                 problem.device(np.ones(problem.mesh.n_vertices)), terms.data)
    _, _, residual = cage_residuals(problem.constants, data, problem.device(cage))
    return terms, data, np.asarray(residual, np.float64)


def test_coverage_energy_is_its_residuals(problem):
    """The coverage term's energy on the host is half the squared norm of its residuals in the solves
    (`residuals.cage_residuals`), and they are point-to-plane and linear in the cage: a change of the cage
    changes each by `sqrt_weight n . (rows @ change)`."""
    from ccjax._fit.residuals import cage_residuals

    cage = problem.cage + 0.002 * np.random.default_rng(2).standard_normal(problem.cage.shape)
    terms, data, residual = _coverage_residuals(problem, cage)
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


@pytest.fixture(scope="module")
def on_triangles(spot):
    """A `FitProblem` whose scan is a fine tessellation of Spot's own limit surface, with its triangles: the
    coverage sites then lie on the scan."""
    mesh, positions = spot
    scan = ccjax.limit_surface_mesh(mesh, positions, levels=3)
    rng = np.random.default_rng(4)
    points = np.asarray(scan.vertices)[rng.choice(len(scan.vertices), 1500, replace=False)]
    return FitProblem(mesh, positions, points, surface=scan), FitProblem(mesh, positions, points)


def test_coverage_on_the_scan_triangles(on_triangles):
    """With the scan's triangles, a site's anchor is its closest point on them and its normal that triangle's:
    the residual is the site's distance to the scan (up to its sign), which on the scan's own surface is the
    tessellation's chord error, far below the residual to the nearest of 1,500 points."""
    problem, without = on_triangles
    terms = problem.coverage(problem.cage, 0.1)
    (rows, *_), _ = problem.coverage_stencils()
    sites = rows @ problem.cage
    anchor, normal = (np.asarray(a, np.float64) for a in (terms.data.nearest, terms.data.normal))
    search, _, _ = problem._surface
    distance = search.nearest_triangles(sites)[0]
    np.testing.assert_allclose(np.linalg.norm(sites - anchor, axis=1), distance, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-5)
    residual = np.sum(normal * (sites - anchor), axis=1)
    assert np.all(np.abs(residual) <= distance + 1e-6)
    points = without.coverage(without.cage, 0.1)
    plain = np.sum(np.asarray(points.data.normal) * (sites - np.asarray(points.data.nearest)), axis=1)
    rms = lambda r: np.sqrt(np.mean(r**2))  # noqa: E731
    assert rms(residual) < 1e-4 and rms(residual) < 0.2 * rms(plain)
    # A cage moved off the scan: the residuals are the distances, along the triangles' normals.
    moved = problem.cage + 0.01 * np.asarray([0.0, 0.0, 1.0])
    far = problem.coverage(moved, 0.1)
    site_far = rows @ moved
    r = np.sum(np.asarray(far.data.normal) * (site_far - np.asarray(far.data.nearest)), axis=1)
    assert np.median(np.abs(r)) > 0.3 * 0.01


def test_coverage_on_triangles_energy_is_its_residuals(on_triangles):
    """As `test_coverage_energy_is_its_residuals`, for the residuals to the scan's triangles."""
    problem, _ = on_triangles
    cage = problem.cage + 0.003 * np.random.default_rng(5).standard_normal(problem.cage.shape)
    terms, _, residual = _coverage_residuals(problem, cage)
    np.testing.assert_allclose(0.5 * np.sum(residual**2), terms.energy, rtol=1e-3)


def test_coverage_drops_sites_over_holes_and_facing_away(spot):
    """Sites whose closest point on the scan's triangles is on the scan's boundary (over a hole cut in it) or on a
    triangle facing the other way get no weight; the scan's orientation itself does not matter."""
    mesh, positions = spot
    scan = ccjax.limit_surface_mesh(mesh, positions, levels=3)
    vertices, faces = np.asarray(scan.vertices), np.asarray(scan.faces)
    rng = np.random.default_rng(6)
    points = vertices[rng.choice(len(vertices), 1500, replace=False)]
    centres = vertices[faces].mean(axis=1)
    region = np.linalg.norm(centres - centres[0], axis=1) < 0.08 * np.ptp(vertices, axis=0).max()

    def weights(faces):
        problem = FitProblem(mesh, positions, points, surface=(vertices, faces))
        terms = problem.coverage(problem.cage, 0.1)
        (rows, *_), _ = problem.coverage_stencils()
        return terms.weights, rows @ problem.cage, problem

    kept, sites, problem = weights(faces)
    assert np.all(kept > 0)
    assert np.all(weights(faces[:, ::-1])[0] > 0)  # the other orientation
    inner = np.linalg.norm(centres - centres[0], axis=1) < 0.05 * np.ptp(vertices, axis=0).max()
    inside = np.unique(cKDTree(sites).query((centres[inner] - problem.centre) / problem.diagonal)[1])
    holed, _, _ = weights(faces[~region])
    assert inside.size >= 3 and np.all(holed[inside] == 0) and (holed > 0).mean() > 0.9
    flipped = faces.copy()
    flipped[region] = flipped[region][:, ::-1]
    away, _, _ = weights(flipped)
    assert np.all(away[inside] == 0) and (away > 0).mean() > 0.9


def test_an_open_cage_has_sites_on_its_boundary_pulled_back_to_the_scans_edge():
    """An open cage gets sites on its boundary curve too (the midpoints of the level-2 quads' sides there). Near the
    cage's boundary, a site whose closest point is on the scan's boundary lies beyond the scan's edge: it is pulled
    to that point (its normal the direction from it), at full weight; away from the cage's boundary such a site is
    over a hole of the scan and drops out; the others are pulled along their triangle's normal."""
    mesh, cage, scan, points = holed_square()
    problem = FitProblem(mesh, cage, points, surface=scan)
    n_sites = 4 * mesh.n_faces + 4 * int(mesh.is_boundary_edge.sum())  # level-1 quads, level-2 boundary sides
    assert len(problem.coverage_sites) == n_sites == 4 * 36 + 96
    assert len(FitProblem(mesh, cage, points).coverage_sites) == 4 * 36  # without the scan's triangles: none
    terms = problem.coverage(problem.cage, 0.05)
    (rows, *_), _ = problem.coverage_stencils()
    sites = problem.to_data(rows @ problem.cage)
    anchor = problem.to_data(np.asarray(terms.data.nearest))
    normal = np.asarray(terms.data.normal)
    on_boundary = slice(4 * 36, None)
    uv = problem.coverage_sites.uv[on_boundary]  # on a side of their chart, on the cage's boundary
    assert np.all((np.isclose(uv, 0.0) | np.isclose(uv, 1.0)).any(axis=1))
    edge = np.abs(sites[on_boundary, :2] - 3).max(axis=1)  # the boundary curve: the square's edge, corners rounded
    assert np.all(edge > 2.85) and np.mean(np.abs(edge - 3.0) < 1e-3) >= 0.6
    beyond = np.abs(sites[:, :2] - 3).max(axis=1) > 2.2 + 1e-6
    assert beyond.sum() > 96 and np.all(terms.weights[beyond] > 0)
    assert np.allclose(np.abs(anchor[beyond, :2] - 3).max(axis=1), 2.2)  # anchors on the scan's edge
    towards = (sites[beyond] - anchor[beyond]) / np.linalg.norm(sites[beyond] - anchor[beyond], axis=1)[:, None]
    np.testing.assert_allclose(np.sum(normal[beyond] * towards, axis=1), 1.0, atol=1e-5)
    over_hole = np.hypot(sites[:, 0] - 3, sites[:, 1] - 3) < 0.45
    assert over_hole.sum() >= 4 and np.all(terms.weights[over_hole] == 0)
    inside = ~beyond & (np.hypot(sites[:, 0] - 3, sites[:, 1] - 3) > 0.8)
    assert np.all(terms.weights[inside] > 0) and np.all(np.abs(normal[inside, 2]) > 0.9)


@pytest.mark.parametrize(
    "surface, message",
    [
        ("mesh.obj", "trimesh.Trimesh or a \\(vertices, faces\\) pair"),
        ((np.zeros((3, 3)), np.array([[0, 1, 2, 0]])), "triangles"),
        ((np.zeros((3, 3)), np.array([[0, 1, 3]])), "face 0 has a vertex index out of range"),
        ((np.array([[0.0, 0.0, np.nan]] * 3), np.array([[0, 1, 2]])), "NaN"),
    ],
)
def test_bad_scan_triangles_raise(spot, spot_scan, surface, message):
    mesh, positions = spot
    with pytest.raises(ccjax.InputError, match=message):
        FitProblem(mesh, positions, spot_scan[0], surface=surface)


def test_nan_is_detected(problem):
    with pytest.raises(NonFiniteError):
        finite(np.array([1.0, np.nan]))
    bad = problem.cage.copy()
    bad[3] = np.nan
    with pytest.raises(NonFiniteError, match="NaN"):
        problem.evaluate(bad, problem.samples.chart, problem.samples.uv)
