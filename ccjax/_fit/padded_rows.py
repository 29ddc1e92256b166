"""`PaddedRows`: a small sparse matrix on the device as one padded gather (compiles to a handful of ops).

The fit's cage-only linear terms (the smoothness residual map, at most a few tens of entries per row) are
applied inside every compiled solve, several times per solver step. Stored as `(rows, width)` column indices
and weights (rows padded with zero weights), `A @ x` is one gather of `(rows, width, d)` and one weighted sum,
and its transpose, derived by JAX, is one scatter-add: a constant number of HLO ops whatever the widths, where
the width-bucketed stencil tables of `StencilOperator` unroll one gather per column (fast at run time for the
wide refinement operators, but hundreds of ops to compile for a composite of several levels).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float, Int

__all__ = ["PaddedRows"]


class PaddedRows(eqx.Module):
    """A sparse `(n_out, n_in)` matrix as padded rows: `out[i] = sum_k weights[i, k] x[cols[i, k]]`.

    Build with `PaddedRows.from_scipy(matrix, dtype)`; apply as `op(x)` for `x (n_in, d)`. Linear, so `jvp`,
    `vjp` and transposition come from JAX (the transpose is a scatter-add).
    """

    cols: Int[Array, "n_out width"]
    weights: Float[Array, "n_out width"]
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
        return cls(jax.device_put(cols), jax.device_put(weights.astype(dtype)), int(csr.shape[1]))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.cols.shape[0], self.n_in)

    def __call__(self, x: Float[Array, "n_in d"]) -> Float[Array, "n_out d"]:
        gathered = x.at[self.cols].get(mode="promise_in_bounds")  # (n_out, width, d)
        return jnp.einsum("rk,rkd->rd", self.weights.astype(x.dtype), gathered)
