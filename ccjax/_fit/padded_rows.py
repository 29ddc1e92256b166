"""`PaddedRows`: a small sparse matrix on the device as padded rows, applied slot by slot in a `scan`.

The fit's cage-only linear terms (the smoothness residual map, at most a few tens of entries per row) are
applied inside every compiled solve, several times per solver step. Stored as `(width, rows)` column indices
and weights (rows padded with zero weights), `A @ x` is a `scan` over the `width` slots, each one contiguous
row gather scaled by its weights, and its transpose, derived by JAX, one scatter-add per slot: a constant number
of HLO ops whatever the widths, where the width-bucketed stencil tables of `StencilOperator` unroll one gather
per column (fast at run time for the wide refinement operators, but hundreds of ops to compile for a composite
of several levels). One gather of `(rows, width, d)` contracted by an `einsum` (a batch of tiny dots) was 3x
slower forward on XLA:CPU (`jacobian.sparse_rows_apply`, the same pattern).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float, Int

__all__ = ["PaddedRows"]


class PaddedRows(eqx.Module):
    """A sparse `(n_out, n_in)` matrix as padded rows: `out[i] = sum_k weights[k, i] x[cols[k, i]]`.

    Build with `PaddedRows.from_scipy(matrix, dtype)`; apply as `op(x)` for `x (n_in, d)`. Linear, so `jvp`,
    `vjp` and transposition come from JAX (the transpose is a scatter-add per slot).
    """

    cols: Int[Array, "width n_out"]
    weights: Float[Array, "width n_out"]
    n_in: int = eqx.field(static=True)

    @classmethod
    def from_scipy(cls, matrix, dtype) -> "PaddedRows":
        """`matrix` (any scipy sparse matrix) as padded rows of its widest row's width, in `dtype`."""
        csr = sp.csr_array(matrix)
        csr.sum_duplicates()
        counts = np.diff(csr.indptr)
        width = max(int(counts.max(initial=0)), 1)
        row = np.repeat(np.arange(csr.shape[0]), counts)
        slot = np.arange(csr.nnz) - np.repeat(csr.indptr[:-1], counts)
        cols = np.zeros((csr.shape[0], width), np.int32)
        weights = np.zeros((csr.shape[0], width), np.float64)
        cols[row, slot] = csr.indices
        weights[row, slot] = csr.data
        cols, weights = np.ascontiguousarray(cols.T), np.ascontiguousarray(weights.T.astype(dtype))
        return cls(jax.device_put(cols), jax.device_put(weights), int(csr.shape[1]))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.cols.shape[1], self.n_in)

    def __call__(self, x: Float[Array, "n_in d"]) -> Float[Array, "n_out d"]:
        def slot(out, weight_and_col):
            weight, col = weight_and_col  # (n_out,) each
            return out + weight[:, None] * x.at[col].get(mode="promise_in_bounds"), None

        zero = jnp.zeros((self.cols.shape[1],) + x.shape[1:], x.dtype)
        out, _ = jax.lax.scan(slot, zero, (self.weights.astype(x.dtype), self.cols))
        return out
