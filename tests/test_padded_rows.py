"""`PaddedRows`: a sparse matrix as padded rows, applied slot by slot, against scipy."""

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from ccjax._fit.padded_rows import PaddedRows


def test_padded_rows_apply_and_transpose_equal_scipy():
    rng = np.random.default_rng(3)
    matrix = sp.random_array((40, 25), density=0.15, random_state=rng, format="csr")
    matrix[7] = 0.0  # an empty row
    op = PaddedRows.from_scipy(matrix, np.float32)
    assert op.shape == (40, 25)
    assert op.cols.shape[0] == int(np.diff(sp.csr_array(matrix).indptr).max())  # padded to the widest row
    x = rng.normal(size=(25, 3)).astype(np.float32)
    np.testing.assert_allclose(op(jnp.asarray(x)), matrix @ x, rtol=1e-5, atol=1e-6)
    y = rng.normal(size=(40, 3)).astype(np.float32)
    transposed = jax.linear_transpose(op, jnp.asarray(x))(jnp.asarray(y))[0]
    np.testing.assert_allclose(transposed, matrix.T @ y, rtol=1e-5, atol=1e-5)
    value, tangent = jax.jvp(op, (jnp.asarray(x),), (jnp.asarray(x),))
    np.testing.assert_allclose(tangent, value, rtol=1e-6)  # linear
