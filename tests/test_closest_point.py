"""`ClosestPoint` (`ccjax._fit.closest_point`): recovery of Spot from a perturbed start, an open cage in
float64, NaN from the compiled solve reported, options."""

import jax.numpy as jnp
import numpy as np
import pytest
from test_lifted import check_recovery

import ccjax
from ccjax._fit.levenberg_marquardt import LevenbergMarquardt
from ccjax._fit.problem import FitProblem, NonFiniteError
from ccjax._fit.residuals import Round


def test_spot_recovery_from_a_perturbed_start(spot, spot_scan, spot_start, closest_point_fit):
    check_recovery(spot[0], spot_start, closest_point_fit, spot_scan, "closest_point")


@pytest.mark.slow  # float64 compiles of the alternating method (~9 s); Spot's recovery runs by default
def test_float64_fit_of_an_open_cage(x64, open_grid):
    """Under float64, an open cage (a bent 4x4 grid: boundaries, clamped walks) recovers a surface of its own
    family to near float64-solver precision."""
    mesh, flat, points = open_grid
    result = ccjax.fit_cage(mesh, flat, points, "closest_point", regularization=1e-6, max_steps=6, progress=False)
    assert result.positions.dtype == np.float64
    assert result.rms < 2e-4 * result.diagonal
    assert result.history.rms[-1] < 0.02 * result.history.rms[0]


def test_nan_from_the_solve_is_reported(spot, spot_scan, spot_start):
    """A NaN cage out of the compiled solve comes back as `NonFiniteError`, never as a cage."""
    mesh, _ = spot
    problem = FitProblem(mesh, spot_start, spot_scan[0])
    method = ccjax.ClosestPoint()
    state = method.init(problem)
    scales = problem.vertex_scales(state.chart, state.uv, state.weights, 1.0, 0.0)
    positions = state.positions.copy()
    positions[5] = np.nan
    data = Round(problem.device(positions), jnp.asarray(state.chart, jnp.int32), problem.device(state.uv),
                 problem.device(state.weights), problem.device(1.0), problem.device(0.0), problem.device(scales), None)
    with pytest.raises(NonFiniteError):
        method.step(problem, state, data)


@pytest.mark.parametrize(
    "options, error, message",
    [
        ({"residual": "plane2"}, ValueError, "residual"),
        ({"solver": "adam"}, ValueError, "solver"),
        ({"solver": 3}, TypeError, "solver"),
        ({"linear_solver": ccjax.SchurCG()}, ValueError, "SchurCG"),
        ({"robust": "tukey"}, ValueError, "robust"),
    ],
)
def test_bad_options_raise(options, error, message):
    with pytest.raises(error, match=message):
        ccjax.ClosestPoint(**options)


def test_levenberg_marquardt_carries_the_step_size():
    method = ccjax.ClosestPoint(solver="levenberg_marquardt")
    solver = method._solver(0.125)
    assert isinstance(solver, LevenbergMarquardt) and float(solver.search.initial_step_size) == 0.125
    assert isinstance(solver.descent.linear_solver, ccjax.CGLS)
