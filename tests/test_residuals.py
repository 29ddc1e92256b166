"""Residual pieces of fits (`ccjax._fit.residuals`): robust weights and energies, the point-to-plane residual."""

import jax.numpy as jnp
import numpy as np

from ccjax._fit.residuals import plane, robust_objective, robust_weights


def test_robust_weights():
    e = np.array([0.0, 0.5, 1.0, 2.0, 10.0])
    assert np.allclose(robust_weights(e, None, 1.0), 1)
    assert np.allclose(robust_weights(e, "huber", 1.0), [1, 1, 1, 0.5, 0.1])
    assert np.allclose(robust_weights(e, "cauchy", 1.0), 1 / (1 + e**2))


def test_robust_weights_are_the_derivative_of_the_energy_over_e():
    e, h = np.linspace(0.1, 5.0, 30), 1e-6
    for loss in (None, "huber", "cauchy"):
        derivative = (robust_objective(e + h, loss, 1.3) - robust_objective(e - h, loss, 1.3)) / (2 * h)
        assert np.allclose(derivative / e, robust_weights(e, loss, 1.3), rtol=1e-6)


def test_plane_keeps_the_normal_part_and_a_share_of_the_tangential_part():
    d = jnp.array([[1.0, 2.0, 3.0]])
    normal = jnp.array([[0.0, 0.0, 1.0]])
    assert np.allclose(plane(d, normal, jnp.asarray(0.5)), [[0.5, 1.0, 3.0]])
    assert np.allclose(plane(d, normal, jnp.asarray(1.0)), d)
