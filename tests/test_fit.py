"""`fit_cage` (`ccjax._fit.fit`): the result, method shorthands, argument checks, failures reported with the
last good cage, and compiled solves shared by fits of equal topology."""

from typing import ClassVar

import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from helpers import CompileCounter, holed_square

import ccjax
from ccjax._fit.fit import METHODS
from ccjax._fit.method import AbstractFitMethod
from ccjax._fit.problem import finite


def test_fit_result_fields(spot, spot_scan, lifted_fit):
    mesh, _ = spot
    points, _ = spot_scan
    result = lifted_fit
    chart, u, v = result.correspondences
    assert chart is result.correspondences.chart and len(result.correspondences) == len(points)
    assert result.positions.shape == (mesh.n_vertices, 3) and np.isfinite(result.positions).all()
    assert chart.shape == u.shape == v.shape == (len(points),)
    assert chart.min() >= 0 and chart.max() < mesh.n_ptex_faces
    assert (u >= 0).all() and (u <= 1).all() and (v >= 0).all() and (v <= 1).all()
    on_surface = np.asarray(ccjax.LimitEvaluator(mesh)(jnp.asarray(result.positions), chart, u, v))
    distances = np.linalg.norm(on_surface - points, axis=1)
    assert np.allclose(distances, result.distances, atol=1e-5 * result.diagonal)
    assert result.result in (ccjax.RESULTS.converged, ccjax.RESULTS.max_iterations)
    assert issubclass(ccjax.RESULTS, optx.RESULTS) and result.message and "FitResult(" in repr(result)


def test_method_names_stand_for_the_default_methods():
    assert METHODS["lifted"]() == ccjax.Lifted() and METHODS["closest_point"]() == ccjax.ClosestPoint()


def test_bad_arguments_raise(spot, spot_scan):
    mesh, positions = spot
    points, _ = spot_scan
    with pytest.raises(ValueError, match="method"):
        ccjax.fit_cage(mesh, positions, points, "icp", progress=False)
    with pytest.raises(ValueError, match="max_steps"):
        ccjax.fit_cage(mesh, positions, points, max_steps=-1, progress=False)
    with pytest.raises(ValueError, match="tol"):
        ccjax.fit_cage(mesh, positions, points, tol=float("nan"), progress=False)
    with pytest.raises(ValueError, match="levels"):
        ccjax.fit_cage(mesh, positions, points, levels=0, progress=False)
    with pytest.raises(ccjax.InputError, match="span no volume"):
        ccjax.fit_cage(mesh, positions, np.ones((5, 3)), progress=False)
    with pytest.raises(ValueError, match="smoothness"):
        ccjax.fit_cage(mesh, positions, points, regularization={"smoothness": -1.0}, progress=False)


class _NaNOnSecondStep(AbstractFitMethod):
    """A method whose first step moves the cage and whose second step produces NaN."""

    name: ClassVar[str] = "nan_on_second_step"
    robust: str | None = None
    robust_scale: float | None = None
    coverage: float = 0.0
    newton_steps: int = 2
    solver_steps: int = 1
    linear_solver: ccjax.CGLS = ccjax.CGLS()

    def step(self, problem, state, data):
        moved = not np.array_equal(state.positions, problem.cage)
        positions = finite(state.positions + (np.nan if moved else 1e-3))
        feet = problem.project(positions, state.chart, state.uv, steps=1)
        distances = np.linalg.norm(feet.position - problem.targets, axis=1)
        return state._replace(positions=positions, chart=feet.chart, uv=feet.uv, distances=distances), 1


def test_nan_during_the_fit_is_reported_never_returned(spot, spot_scan, spot_start):
    mesh, _ = spot
    points, _ = spot_scan
    seen = []
    with pytest.raises(ccjax.FitError, match="NaN") as info:
        ccjax.fit_cage(mesh, spot_start, points, _NaNOnSecondStep(), max_steps=3, progress=False,
                       callback=lambda i, positions, history: seen.append(positions))
    last_good = info.value.result.positions
    assert len(seen) == 1 and np.allclose(last_good, seen[0]) and not np.allclose(last_good, spot_start)
    result = ccjax.fit_cage(mesh, spot_start, points, _NaNOnSecondStep(), max_steps=3, progress=False, throw=False)
    assert result.result == ccjax.RESULTS.fit_nonfinite and not result.successful
    assert np.isfinite(result.positions).all() and np.allclose(result.positions, last_good)
    assert result.n_iterations == 2 and len(result.history) == 2


def _rebuilt(mesh):
    """An equal-topology `Mesh` built separately from `mesh`'s arrays."""
    return ccjax.Mesh(mesh.face_verts.reshape(-1, 4).copy(), mesh.n_vertices)


def test_fits_of_equal_topology_meshes_built_separately_compile_the_solve_once(x64, open_grid):
    """No evaluator cache: each fit builds its own evaluator and operators, whose static parts are small values
    equal for equal topologies, so the second fit reuses every compiled function."""
    mesh, flat, points = open_grid
    ccjax.fit_cage(mesh, flat, points, "closest_point", max_steps=1, progress=False)
    with CompileCounter() as compiles:
        ccjax.fit_cage(_rebuilt(mesh), flat, points, "closest_point", max_steps=1, progress=False)
    assert compiles.count == 0


@pytest.mark.slow  # ~9 s each; the default run fits scans with the term (`test_fit_scan.py`)
@pytest.mark.parametrize("triangles", [False, True], ids=["to points", "to triangles"])
@pytest.mark.parametrize("method", [ccjax.Lifted(coverage=0.3), ccjax.ClosestPoint(coverage=0.3)])
def test_the_coverage_term_fits_in_both_methods(spot, spot_scan, spot_start, method, triangles):
    """With the surface -> scan term (its sites' sparse rows inside the solves), toward the points or onto the
    scan's triangles, both methods run, bring the surface to the scan and count the term in their objective."""
    mesh, _ = spot
    points, surface = spot_scan
    fit = ccjax.fit_cage(mesh, spot_start, points, method, max_steps=3, progress=False,
                         surface=surface if triangles else None)
    before = ccjax.surface_distance(mesh, spot_start, points, surface, levels=2, n_samples=2000)
    after = ccjax.surface_distance(mesh, fit.positions, points, surface, levels=2, n_samples=2000)
    assert fit.n_iterations == 3 and np.all(np.isfinite(fit.positions))
    assert after.relative()["to_target_rms"] < 0.2 * before.relative()["to_target_rms"]
    assert after.relative()["rms"] < 0.2 * before.relative()["rms"]


@pytest.mark.slow  # two fits (~14 s); test_problem checks the pull on the sites by default
def test_the_term_on_triangles_pulls_an_open_surface_back_to_the_scans_edge():
    """An open cage whose surface reaches past the scan's edge: the points alone leave it there (nothing pulls on
    the surface beyond the last point), and the term onto the scan's triangles pulls it back to the edge."""
    mesh, cage, scan, points = holed_square()
    reach = {}
    for name, coverage, triangles in (("none", 0.0, None), ("triangles", 0.05, scan)):
        fit = ccjax.fit_cage(mesh, cage, points, ccjax.Lifted(coverage=coverage), surface=triangles, max_steps=10,
                             progress=False)
        surface = np.asarray(ccjax.limit_surface_mesh(mesh, fit.positions, levels=3).vertices)
        reach[name] = np.abs(surface[:, :2] - 3).max(axis=1).max() - 2.2  # past the scan's edge at 2.2 from (3, 3)
        if name == "triangles":
            assert fit.rms < 0.05 * 0.01 * fit.diagonal  # still through the points
    assert reach["none"] > 0.2
    assert reach["triangles"] < 0.05


@pytest.mark.slow  # three short fits (~20 s)
def test_the_term_on_triangles_does_not_make_the_cage_slide(spot, spot_scan):
    """From Spot's own cage (its limit surface is the scan), the term toward the nearest points pulls the sites
    along the surface and the cage slides (RESULTS.md: a vertex moved by 5.5% of the diagonal); onto the scan's
    triangles, along their normals, the cage stays where the fit without the term leaves it."""
    mesh, cage = spot
    points, surface = spot_scan
    fits = {name: ccjax.fit_cage(mesh, cage, points, ccjax.Lifted(coverage=coverage), max_steps=6, progress=False,
                                 surface=triangles)
            for name, coverage, triangles in (("none", 0.0, None), ("points", 0.3, None), ("triangles", 0.3, surface))}
    moved = {name: np.abs(fit.positions - cage).max() / fit.diagonal for name, fit in fits.items()}
    rms = {name: ccjax.surface_distance(mesh, fit.positions, points, surface, levels=2, n_samples=4000).rms
           for name, fit in fits.items()}
    assert moved["triangles"] < 0.5 * moved["points"]
    assert moved["triangles"] < 1.5 * moved["none"] + 1e-3
    assert rms["triangles"] < 1.1 * rms["none"]
