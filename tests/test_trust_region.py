"""`CarriedTrustRegion` (`ccjax._fit.trust_region`): starts at the given step size, accepts and widens on good
model agreement, rejects and shrinks on a worse loss, accepts the first step unconditionally."""

import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import pytest

from ccjax._fit.trust_region import CarriedTrustRegion

A = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
B = np.array([1.0, -1.0, 0.5])


def _info(y):
    return optx.FunctionInfo.ResidualJac(jnp.asarray(A @ y - B), lx.MatrixLinearOperator(jnp.asarray(A)))


def test_trust_region_updates(x64):
    search = CarriedTrustRegion(initial_step_size=jnp.asarray(0.3))
    y = np.zeros(2)
    state = search.init(jnp.asarray(y), _info(y))
    assert float(state.step_size) == pytest.approx(0.3)
    step = lambda first, y_eval, st: search.step(jnp.asarray(first), jnp.asarray(y), jnp.asarray(y_eval), _info(y),
                                                 _info(y_eval), st)
    size, accept, result, first = step(True, y, state)  # the first step is always accepted, size unchanged
    assert bool(accept) and float(size) == pytest.approx(0.3) and result == optx.RESULTS.successful
    exact = np.linalg.lstsq(A, B, rcond=None)[0]
    size, accept, _, good = step(False, 0.5 * exact, first)  # linear model: actual = predicted reduction
    assert bool(accept) and float(size) == pytest.approx(0.6)
    size, accept, _, _ = step(False, exact + np.array([3.0, -3.0]), good)  # the loss grows: reject, shrink
    assert not bool(accept) and float(size) == pytest.approx(0.15)


def test_trust_region_rejects_bad_constants():
    with pytest.raises(ValueError, match="cutoff"):
        CarriedTrustRegion(high_cutoff=0.1, low_cutoff=0.5)
    with pytest.raises(ValueError, match="constant"):
        CarriedTrustRegion(low_constant=2.0)
