"""`CGLS` (`ccjax._fit.cgls`): least-squares conjugate gradients, undamped and damped, against dense solves."""

import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest
from helpers import ridge

import ccjax


def test_cgls_matches_lstsq(x64):
    rng = np.random.default_rng(1)
    A = rng.standard_normal((60, 15))
    b = rng.standard_normal(60)
    sol = lx.linear_solve(lx.MatrixLinearOperator(jnp.asarray(A)), jnp.asarray(b), ccjax.CGLS(rtol=1e-12, max_steps=200))
    assert sol.result == lx.RESULTS.successful
    assert np.abs(np.asarray(sol.value) - np.linalg.lstsq(A, b, rcond=None)[0]).max() < 1e-8


@pytest.mark.parametrize("damping", [0.3, 30.0])
def test_damped_cgls_solves_the_ridge_problem_on_pytrees(x64, damping):
    """`options["damping"]` adds `damping |x|^2`; inputs and outputs may be pytrees."""
    rng = np.random.default_rng(2)
    A = rng.standard_normal((40, 12))
    b = rng.standard_normal(40)
    operator = lx.FunctionLinearOperator(
        lambda x: (jnp.asarray(A[:25]) @ jnp.concatenate([x[0], x[1]]), jnp.asarray(A[25:]) @ jnp.concatenate(x)),
        (jnp.zeros(5), jnp.zeros(7)),
    )
    vector = (jnp.asarray(b[:25]), jnp.asarray(b[25:]))
    sol = lx.linear_solve(operator, vector, ccjax.CGLS(rtol=1e-13, max_steps=100), options={"damping": damping})
    got = np.concatenate([np.asarray(v) for v in sol.value])
    assert np.abs(got - ridge(A, b, damping)).max() < 1e-8


def test_cgls_stops_at_max_steps_and_reports_success(x64):
    rng = np.random.default_rng(3)
    A = rng.standard_normal((50, 20))
    sol = lx.linear_solve(lx.MatrixLinearOperator(jnp.asarray(A)), jnp.asarray(rng.standard_normal(50)),
                          ccjax.CGLS(rtol=1e-14, max_steps=3))
    assert sol.result == lx.RESULTS.successful and int(sol.stats["num_steps"]) == 3
