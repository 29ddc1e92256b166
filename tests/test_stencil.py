"""`StencilOperator`: any sparse matrix as a JAX operator (bucketed gathers), its tables and transforms."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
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




def test_weight_dtype_must_be_floating():
    with pytest.raises(ccjax.InputError, match="floating dtype"):
        ccjax.StencilOperator.from_scipy(sp.identity(3, format="csr"), dtype="int32")  # was an AttributeError


def test_concrete_input_with_nan_or_values_beyond_float32_is_named():
    op = ccjax.StencilOperator.from_scipy(sp.identity(4, format="csr"))
    x = np.ones((4, 3))
    x[2, 1] = np.nan
    with pytest.raises(ccjax.InputError, match="NaN or Inf at 1 vertex/vertices: 2"):
        op(x)
    with pytest.raises(ccjax.InputError, match="NaN or Inf at 1 vertex/vertices: 2"):
        op(jnp.asarray(x, jnp.float32))
    x[2, 1] = 1e300  # was a RuntimeWarning and a silent inf
    with pytest.raises(ccjax.InputError, match="once converted to float32 .* vertex/vertices: 2"):
        op(x)
    with pytest.raises(ccjax.InputError, match="floating-point array"):
        op([[1.0, 2.0], [3.0]])
    traced = jax.jit(lambda o, y: o(y))(op, jnp.full((4, 3), jnp.nan))  # inside jit values are not checked
    assert np.isnan(np.asarray(traced)).all()


def test_primitive_under_grad_of_a_numpy_array():
    from ccjax._operators.kernels import stencil_apply

    op = ccjax.StencilOperator.from_scipy(sp.identity(3, format="csr") * 2.0)
    loss = lambda x: jnp.sum(stencil_apply(x, op.arrays, op.layout, op.t_arrays, op.t_layout))  # noqa: E731
    np.testing.assert_allclose(np.asarray(jax.grad(loss)(np.ones((3, 2), np.float32))), 2.0)  # was AttributeError
    np.testing.assert_allclose(np.asarray(jax.grad(lambda x: jnp.sum(op(x)))(np.ones((3, 2), np.float32))), 2.0)
