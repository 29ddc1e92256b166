"""`SchurCG` (`ccjax._fit.schur`): the (u, v) blocks eliminated exactly, the damping passed explicitly; the
solution equals a dense least-squares solve of the damped problem."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest
from helpers import ridge

import ccjax


def _lifted_layout(rng, V=6, n=25, m=9):
    """A linearised lifted problem: unknowns `(cage (V, 3), uv (n, 2))`, residuals `(data (n, 3), cage (m, 3))`
    with data row `i` depending on `uv` through `uv_i` only."""
    W = jnp.asarray(rng.standard_normal((n, V)))
    R = jnp.asarray(rng.standard_normal((m, V)))
    A = jnp.asarray(rng.standard_normal((n, 3, 2)))

    def fn(z):
        P, uv = z
        data = W @ P + jnp.einsum("nij,nj->ni", A, uv) + jnp.sin(uv[:, :1]) * jnp.sum(P[:2])
        return data, R @ P

    z = (jnp.asarray(rng.standard_normal((V, 3))), jnp.asarray(rng.standard_normal((n, 2))))
    f, lin = jax.linearize(fn, z)
    return f, lx.FunctionLinearOperator(lin, jax.eval_shape(lambda: z))


@pytest.mark.parametrize("damping, uv_damping", [(0.7, 1.0), (0.7, 0.0), (0.0, 1.0)])
def test_schur_cg_solves_the_damped_lifted_step(x64, damping, uv_damping):
    """`min |J x - b|^2 + damping (|dP|^2 + uv_damping |duv|^2)`, matched by a dense solve (damping 0: the
    Gauss-Newton step)."""
    f, jac = _lifted_layout(np.random.default_rng(0))
    solver = ccjax.SchurCG(rtol=1e-12, max_steps=300, uv_damping=uv_damping)
    sol = lx.linear_solve(jac, f, solver, options={"damping": jnp.asarray(damping)})  # an array: one compile
    M = np.asarray(jac.as_matrix())
    b = np.concatenate([np.ravel(x) for x in f])
    n_cage = 6 * 3
    weights = np.concatenate([np.ones(n_cage), np.full(M.shape[1] - n_cage, uv_damping)])
    expected = ridge(M, b, damping, weights)
    got = np.concatenate([np.ravel(sol.value[0]), np.ravel(sol.value[1])])
    assert np.abs(got - expected).max() < 1e-4 * np.abs(expected).max()


def test_schur_cg_needs_the_lifted_unknowns(x64):
    op = lx.MatrixLinearOperator(jnp.eye(3))
    with pytest.raises(ValueError, match="cage"):
        lx.linear_solve(op, jnp.ones(3), ccjax.SchurCG())
