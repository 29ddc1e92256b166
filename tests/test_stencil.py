"""`StencilOperator`: any sparse matrix as a JAX operator (bucketed gathers), its tables and transforms."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

import ccjax
from helpers import shape


def test_weights_get_no_gradient():
    mesh, positions = shape("spot")
    op = ccjax.subdivision_operator(mesh, levels=1)
    grads = eqx.filter_grad(lambda o, x: jnp.sum(o(x)))(op, jnp.asarray(positions, jnp.float32))
    assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree_util.tree_leaves(grads) if g is not None)


def test_from_scipy_with_mixed_widths_and_empty_rows(x64):
    rng = np.random.default_rng(3)
    matrix = sp.random_array((300, 40), density=0.08, random_state=rng, format="csr")
    matrix = sp.vstack([matrix, sp.csr_array((5, 40))]).tocsr()  # 5 empty rows
    op = ccjax.StencilOperator.from_scipy(matrix, min_bucket_rows=16)
    assert len(op.layout.tables[0].widths) > 1
    x = rng.normal(size=(40, 2))
    np.testing.assert_allclose(np.asarray(op(x)), matrix @ x, atol=1e-12)
    np.testing.assert_allclose(np.asarray(op.T(np.ones((305, 2)))), matrix.T @ np.ones((305, 2)), atol=1e-12)
    np.testing.assert_allclose(op.to_scipy().toarray(), matrix.toarray(), atol=1e-15)


