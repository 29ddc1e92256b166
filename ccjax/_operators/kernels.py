"""Stencil application on device: width-bucketed row gathers, as one JAX primitive.

A table (see `tables`) is stored per *bucket* of rows of equal width `K`: `cols (K, rows)` int32 and
`weights (K, rows)`, so that `out[rows] = sum_k weights[k, :, None] * x[cols[k]]` is `K` contiguous row
gathers (measured 2-4x faster than scipy CSR and than gathering a `(rows, K, d)` block). Bucket outputs are
concatenated and, when the rows were reordered, put back in order with one gather by `perm (n_out,)`.

The primitive `stencil_apply_p` carries the forward and the transposed table. Its JVP applies the same
table to the tangent; its transpose applies the transposed table (a gather, never a scatter); its batching
rule folds the batch axis into the trailing feature axes. So it works under jit, jvp, vjp/grad, vmap,
jacfwd, jacrev and inside optimistix solves.
"""

import jax
import jax.numpy as jnp
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

from .tables import ChainLayout, TableLayout

__all__ = ["stencil_apply", "stencil_apply_p"]

# ------------------------------------------------------------------------------------------- the primitive

stencil_apply_p = Primitive("ccjax_stencil_apply")


def stencil_apply(x: jax.Array, arrays: tuple, layout: ChainLayout, t_arrays: tuple, t_layout: ChainLayout):
    """`(layout.n_out, *rest)` = tables @ `x (n_in, *rest)`; the transposed chain serves reverse mode."""
    return stencil_apply_p.bind(x, *arrays, *t_arrays, layout=layout, t_layout=t_layout)


def _apply_table(x, arrays, layout: TableLayout):
    perm, cols, weights = layout.split(arrays)
    x = jnp.asarray(x)  # a JVP may hand the rule a numpy-backed literal, which has no `.at`
    flat = x.reshape(x.shape[0], -1)
    parts = []
    for c, w in zip(cols, weights):
        w = w.astype(x.dtype)
        terms = [w[k][:, None] * flat.at[c[k]].get(mode="promise_in_bounds") for k in range(c.shape[0])]
        parts.append(_sum_terms(terms) if terms else jnp.zeros((c.shape[1], flat.shape[1]), x.dtype))
    out = parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=0)
    if perm is not None:
        out = out.at[perm].get(mode="promise_in_bounds")
    return out.reshape((layout.n_out,) + x.shape[1:])


PAIRWISE_WIDTH = 16
"""Rows wider than this are summed pairwise: a sequential float32 sum of the ~2N terms of a valence-N pole row
loses ~N ulps (7.6e-6 of the cage at N = 500), a pairwise one ~log2(2N)."""


def _sum_terms(terms: list):
    """The sum of a bucket's terms: in order (narrow rows), or as a balanced tree (rows wider than
    `PAIRWISE_WIDTH`); the same number of additions, fused by XLA either way."""
    if len(terms) <= PAIRWISE_WIDTH:
        acc = terms[0]
        for term in terms[1:]:
            acc = acc + term
        return acc
    while len(terms) > 1:
        terms = [terms[i] + terms[i + 1] for i in range(0, len(terms) - 1, 2)] + terms[len(terms) - len(terms) % 2 :]
    return terms[0]


def _apply_chain(x, arrays, chain: ChainLayout):
    for group, table in zip(chain.split(arrays), chain.tables):
        x = _apply_table(x, group, table)
    return x


def _impl(x, *arrays, layout, t_layout):
    return _apply_chain(x, arrays[: layout.n_arrays], layout)


def _abstract_eval(x, *arrays, layout, t_layout):
    return jax.core.ShapedArray((layout.n_out,) + tuple(x.shape[1:]), x.dtype)


def _jvp(primals, tangents, *, layout, t_layout):
    x, *arrays = primals
    out = stencil_apply_p.bind(x, *arrays, layout=layout, t_layout=t_layout)
    dx = tangents[0]
    if type(dx) is ad.Zero:
        return out, ad.Zero.from_primal_value(out)
    return out, stencil_apply_p.bind(dx, *arrays, layout=layout, t_layout=t_layout)


def _transpose(ct, x, *arrays, layout, t_layout):
    if any(ad.is_undefined_primal(a) for a in arrays):
        raise NotImplementedError("ccjax stencil operators are not differentiable with respect to their weights")
    nones = [None] * len(arrays)
    if type(ct) is ad.Zero:
        return [ad.Zero(x.aval)] + nones
    table, t_table = arrays[: layout.n_arrays], arrays[layout.n_arrays :]
    return [stencil_apply_p.bind(ct, *t_table, *table, layout=t_layout, t_layout=layout)] + nones


def _batch(batched_args, batch_dims, *, layout, t_layout):
    x, *arrays = batched_args
    bx, *b_arrays = batch_dims
    if any(b is not None for b in b_arrays):
        raise NotImplementedError("vmap over ccjax operators themselves is not supported; vmap over the points")
    x = jnp.moveaxis(x, bx, 1)
    return stencil_apply_p.bind(x, *arrays, layout=layout, t_layout=t_layout), 1


stencil_apply_p.def_impl(_impl)
stencil_apply_p.def_abstract_eval(_abstract_eval)
mlir.register_lowering(stencil_apply_p, mlir.lower_fun(_impl, multiple_results=False))
ad.primitive_jvps[stencil_apply_p] = _jvp
ad.primitive_transposes[stencil_apply_p] = _transpose
batching.primitive_batchers[stencil_apply_p] = _batch
