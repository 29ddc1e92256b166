"""`DampedDescent` (`ccjax._fit.descent`): the step for trust-region step size `s` is the ridge solution with
damping `1 / s`, handed to the linear solver as an option."""

import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from helpers import ridge

import ccjax
from ccjax._fit.descent import DampedDescent


def test_step_is_the_damped_least_squares_step(x64):
    rng = np.random.default_rng(0)
    A = rng.standard_normal((20, 6))
    r = rng.standard_normal(20)
    f_info = optx.FunctionInfo.ResidualJac(jnp.asarray(r), lx.MatrixLinearOperator(jnp.asarray(A)))
    descent = DampedDescent(ccjax.CGLS(rtol=1e-14, max_steps=100))
    state = descent.query(jnp.zeros(6), f_info, descent.init(jnp.zeros(6), f_info))
    for step_size in (0.25, 4.0):
        step, result = descent.step(jnp.asarray(step_size), state)
        assert result == optx.RESULTS.successful
        assert np.abs(np.asarray(step) + ridge(A, r, 1 / step_size)).max() < 1e-10
    tiny, _ = descent.step(jnp.asarray(0.0), state)  # no trust region left: a zero step, not NaN
    assert np.all(np.isfinite(np.asarray(tiny))) and np.abs(np.asarray(tiny)).max() < 1e-100
