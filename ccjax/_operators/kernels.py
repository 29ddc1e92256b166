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

from .tables import ChainLayout, Copy, Gather, Stage, TableLayout

__all__ = ["stencil_apply", "stencil_apply_p"]

# ------------------------------------------------------------------------------------------- the primitive

stencil_apply_p = Primitive("ccjax_stencil_apply")


def stencil_apply(x: jax.Array, arrays: tuple, layout: ChainLayout, t_arrays: tuple, t_layout: ChainLayout):
    """`(layout.n_out, *rest)` = tables @ `x (n_in, *rest)`; the transposed chain serves reverse mode."""
    return stencil_apply_p.bind(x, *arrays, *t_arrays, layout=layout, t_layout=t_layout)


def _apply_table(x, arrays, table: TableLayout, token):
    x = jnp.asarray(x)  # a JVP may hand the rule a numpy-backed literal
    sources = [x.reshape(x.shape[0], -1)]
    for stage, group in zip(table.stages, table.split(arrays)):
        sources.append(_separately(token, _apply_stage, sources, group, stage))
    return sources[-1].reshape((table.n_out,) + x.shape[1:])


def _separately(token, apply, sources, group, stage: Stage):
    """`apply(sources, group, stage)` as a computation of its own, behind a `cond` on `token` (always true).

    XLA:CPU fuses a stage summed slot by slot (a part that is not compact: an elementwise sum of gathers) into
    every gather that reads it, recomputing it per read (measured twice as slow on a level of the torus);
    `optimization_barrier` is gone before fusion there, a conditional is not. A stage of compact parts only
    ends in a reduction, which XLA does not duplicate: it needs no barrier (a conditional costs compile time).
    """
    if token is None or all(isinstance(part, Copy) or part.compact for part in stage.parts):
        return apply(sources, group, stage)
    width = sources[0].shape[1]
    return jax.lax.cond(
        token,
        lambda s, g: apply(s, g, stage),
        lambda s, g: jnp.zeros((stage.n_out, width), s[0].dtype),
        sources,
        group,
    )


def _token(arrays):
    """A traced `True` XLA cannot fold: no stored index is `2**32 - 1` (see `_separately`)."""
    for a in arrays:
        if a.dtype == jnp.uint32 and a.size:
            return a.reshape(-1)[0] != jnp.uint32(0xFFFFFFFF)
    return None


def _apply_stage(sources, arrays, stage: Stage):
    perm, groups = stage.split(arrays)
    dtype = sources[0].dtype
    outs = []
    for part, group in zip(stage.parts, groups):
        if isinstance(part, Copy):
            outs.append(sources[part.source][part.start : part.stop])
        else:
            outs.append(_gather_rows(sources, group, part, dtype))
    out = outs[0] if len(outs) == 1 else jnp.concatenate(outs, axis=0)
    if perm is not None:
        out = out.at[perm].get(mode="promise_in_bounds")
    return out


def _gather_rows(sources, arrays, part: Gather, dtype):
    """`sum_k w[k] * source_k[cols[k]]`: `K` contiguous row gathers, fused by XLA into one loop (or, for a
    small part, one gather per source and a sum: much less to compile)."""
    cols = arrays[0]
    if part.weights == "uniform":
        weights = arrays[1].astype(dtype)[:, None, None]
    elif part.weights == "coded":
        codes, lut = arrays[1], arrays[2].astype(dtype)
        weights = lut.at[:, codes].get(mode="promise_in_bounds")[:, :, None]
    else:
        weights = arrays[1].astype(dtype)[:, :, None]
    if part.width == 0:
        return jnp.zeros((part.rows, sources[0].shape[1]), dtype)
    if part.compact:  # one gather from the sources side by side
        used = [(source, count) for source, count in zip(sources, part.counts) if count]
        if len(used) > 1:
            offsets, start = [], 0
            for source, count in zip(sources, part.counts):
                offsets += [start] * count
                start += source.shape[0] if count else 0
            cols = cols + jnp.asarray(offsets, cols.dtype)[:, None]
        stacked = used[0][0] if len(used) == 1 else jnp.concatenate([source for source, _ in used])
        block = stacked.at[cols].get(mode="promise_in_bounds")  # (K, rows, D)
        # Summed slab by slab as one elementwise expression: XLA:CPU's reduction over the leading axis of the
        # block ran 4-7x slower (catmark_car level 3: 6.8 ms against 1.0 ms; Spot 0.96 against 0.26 ms).
        return _sum_terms([weights[k] * block[k] for k in range(part.width)])
    terms, k, g = [], 0, 0
    ranges = part.ranges or (-1,) * part.width
    for source, count in zip(sources, part.counts):
        for _ in range(count):
            if ranges[k] >= 0:  # consecutive rows: a slice, no indices
                rows = source[ranges[k] : ranges[k] + part.rows]
            else:
                rows, g = source.at[cols[g]].get(mode="promise_in_bounds"), g + 1
            terms.append(weights[k] * rows)
            k += 1
    if not terms:
        return jnp.zeros((part.rows, sources[0].shape[1]), dtype)
    return _sum_terms(terms)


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
    token = _token(arrays)
    for group, table in zip(chain.split(arrays), chain.tables):
        x = _apply_table(x, group, table, token)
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


_compiled_impl = jax.jit(_impl, static_argnames=("layout", "t_layout"))


def _eager_impl(x, *arrays, layout, t_layout):
    """Outside `jit`, the whole chain runs as one compiled computation (cached per layout and shape)."""
    return _compiled_impl(x, *arrays[: layout.n_arrays], layout=layout, t_layout=t_layout)


stencil_apply_p.def_impl(_eager_impl)
stencil_apply_p.def_abstract_eval(_abstract_eval)
mlir.register_lowering(stencil_apply_p, mlir.lower_fun(_impl, multiple_results=False))
ad.primitive_jvps[stencil_apply_p] = _jvp
ad.primitive_transposes[stencil_apply_p] = _transpose
batching.primitive_batchers[stencil_apply_p] = _batch
