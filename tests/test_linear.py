"""The linear-solver interface of fits (`ccjax._fit.linear`): `Truncated` gives any lineax solver the damping
option and counts `max_steps` as success; `as_linear_solver` wraps what needs wrapping."""

import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest
from helpers import ridge

import ccjax
from ccjax._fit.linear import AbstractDampedSolver, Truncated, as_linear_solver


def test_truncation_counts_as_success(x64):
    rng = np.random.default_rng(1)
    op = lx.MatrixLinearOperator(jnp.asarray(rng.standard_normal((60, 15))))
    b = jnp.asarray(rng.standard_normal(60))
    truncated = lx.linear_solve(op, b, Truncated(lx.LSMR(rtol=1e-12, atol=1e-12, max_steps=2)))
    assert truncated.result == lx.RESULTS.successful
    plain = lx.linear_solve(op, b, lx.LSMR(rtol=1e-12, atol=1e-12, max_steps=2), throw=False)
    assert plain.result != lx.RESULTS.successful


def test_truncated_applies_the_damping_to_any_solver(x64):
    rng = np.random.default_rng(2)
    A = rng.standard_normal((30, 10))
    b = rng.standard_normal(30)
    solver = Truncated(lx.LSMR(rtol=1e-13, atol=1e-13, max_steps=200))
    sol = lx.linear_solve(lx.MatrixLinearOperator(jnp.asarray(A)), jnp.asarray(b), solver, options={"damping": 2.0})
    assert np.abs(np.asarray(sol.value) - ridge(A, b, 2.0)).max() < 1e-8


def test_as_linear_solver_wraps_plain_lineax_solvers():
    cgls = ccjax.CGLS()
    assert as_linear_solver(cgls) is cgls and isinstance(as_linear_solver(ccjax.SchurCG()), AbstractDampedSolver)
    wrapped = as_linear_solver(lx.LSMR(rtol=1e-3, atol=1e-3))
    assert isinstance(wrapped, Truncated) and isinstance(wrapped.inner, lx.LSMR)
    with pytest.raises(TypeError, match="linear_solver"):
        as_linear_solver("cg")
