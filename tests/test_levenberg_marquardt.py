"""`LevenbergMarquardt` (`ccjax._fit.levenberg_marquardt`): the same iterates as optimistix's
Levenberg-Marquardt with the same trust region, and a final step size reported for the next solve."""

import equinox as eqx
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import pytest

import ccjax
from ccjax._fit.levenberg_marquardt import LevenbergMarquardt
from ccjax._fit.linear import Truncated


def _rosenbrock(y, _):
    return 10.0 * (y[1] - y[0] ** 2), 1.0 - y[0]


def test_iterates_match_optimistix_levenberg_marquardt(x64):
    """After 6 steps (accepted and rejected ones, still far from the optimum) the iterates agree."""
    y0, max_steps = jnp.array([-1.2, 1.0]), 6
    ours = optx.least_squares(_rosenbrock, LevenbergMarquardt(Truncated(lx.QR())), y0, max_steps=max_steps, throw=False)
    reference = optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10, norm=optx.rms_norm, linear_solver=lx.QR())
    search = optx.ClassicalTrustRegion(high_cutoff=0.75, low_cutoff=0.01, high_constant=2.0, low_constant=0.25)
    reference = eqx.tree_at(lambda s: s.search, reference, search)
    theirs = optx.least_squares(_rosenbrock, reference, y0, max_steps=max_steps, throw=False)
    assert np.abs(np.asarray(ours.value) - np.asarray(theirs.value)).max() < 1e-12
    assert int(ours.stats["num_steps"]) == int(theirs.stats["num_steps"]) == max_steps
    assert np.abs(np.asarray(ours.value) - 1.0).max() > 1e-3  # not converged yet: a real check of the path


def test_converges_and_reports_the_step_size_to_carry(x64):
    sol = optx.least_squares(_rosenbrock, LevenbergMarquardt(ccjax.CGLS(rtol=1e-14, max_steps=10)),
                             jnp.array([-1.2, 1.0]), max_steps=100)
    assert np.abs(np.asarray(sol.value) - 1.0).max() < 1e-6
    # A linear problem: every step achieves its predicted reduction, so the step size doubles per step after
    # the first evaluation, starting from the carried-in value.
    A, b = jnp.asarray([[2.0, 0.0], [1.0, 1.0], [0.0, 3.0]]), jnp.asarray([1.0, 2.0, 3.0])
    solver = LevenbergMarquardt(ccjax.CGLS(rtol=1e-14, max_steps=10), jnp.asarray(0.01))
    sol = optx.least_squares(lambda y, _: A @ y - b, solver, jnp.zeros(2), max_steps=4, throw=False)
    assert float(sol.stats["step_size"]) == pytest.approx(0.08)
    assert int(sol.stats["num_accepted_steps"]) == 4
