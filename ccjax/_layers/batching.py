"""Batching conventions shared by the layer Modules: `(*batch, n, d)` points, `(*batch, n)` per-element values.

The operators below this layer take one array of points; these helpers map a function of one sample over
any number of leading batch axes (folded into one `vmap`), and check per-element arrays such as sharpness
(shape, finiteness and sign, on concrete values only: traced values cannot be inspected).
"""

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._errors import InputError, list_some

__all__ = ["check_points_shape", "check_values", "fold_batch", "is_traced", "map_batch"]


def is_traced(*arrays) -> bool:
    """Whether any argument is a JAX tracer (inside `jit`, `grad`, `vmap`, ...)."""
    return any(isinstance(a, jax.core.Tracer) for a in arrays)


def check_points_shape(x, n: int, what: str) -> Array:
    """`x` as a floating JAX array of shape `(*batch, n, d)` (or `(n,)`), else `InputError`."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise InputError(f"{what}: points must be floating point, got dtype {x.dtype}")
    if x.ndim == 0 or (x.shape[-2] if x.ndim >= 2 else x.shape[0]) != n:
        raise InputError(f"{what}: points must have shape (*batch, {n}, d) or ({n},), got {x.shape}")
    return x


def check_values(values, n: int, what: str, dtype) -> Array:
    """Per-element values (sharpness) as an array `(*batch, n)` of `dtype`; concrete values must be finite
    and `>= 0` (`InputError` naming the elements); traced values are only shape-checked."""
    if not is_traced(values):
        array = np.asarray(values)
        if array.dtype == object or not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
            raise InputError(f"{what} must be a numeric array of shape (*batch, {n}), got dtype {array.dtype}")
        if array.ndim == 0 or array.shape[-1] != n:
            raise InputError(f"{what} must have shape (*batch, {n}), got {array.shape}")
        flat = array.reshape(-1, n)
        bad = np.flatnonzero(~(np.isfinite(flat) & (flat >= 0)).all(axis=0))
        if bad.size:
            raise InputError(
                f"{what} must be finite and >= 0; bad at {bad.size} element(s): "
                + list_some([f"{i}: {flat[:, i].min()}" for i in bad])
            )
    values = jnp.asarray(values)
    if values.ndim == 0 or values.shape[-1] != n:
        raise InputError(f"{what} must have shape (*batch, {n}), got {values.shape}")
    return values.astype(dtype)


def map_batch(fn: Callable, x: Array, *per_sample: Array, sample_ndims: tuple[int, ...]) -> Array:
    """Applies `fn(x_i, *per_sample_i)` over the broadcast leading batch axes of its arguments.

    `x` has `2` trailing sample axes, `per_sample[j]` has `sample_ndims[j]`; everything before them is batch
    and broadcasts. One `vmap` over the flattened batch (none when no argument is batched); the outputs keep
    their trailing axes after the batch shape.
    """
    ndims = (2, *sample_ndims)
    arrays = (x, *per_sample)
    batch = jnp.broadcast_shapes(*(a.shape[: a.ndim - k] for a, k in zip(arrays, ndims)))
    if not batch:
        return fn(*arrays)
    flat = [jnp.broadcast_to(a, batch + a.shape[a.ndim - k :]).reshape((-1,) + a.shape[a.ndim - k :])
            for a, k in zip(arrays, ndims)]
    out = jax.vmap(fn)(*flat)
    return jax.tree.map(lambda o: o.reshape(batch + o.shape[1:]), out)


def fold_batch(fn: Callable[[Array], Array], x: Array) -> Array:
    """Applies a map `(n, d) -> (m, d)` that treats columns independently to `(*batch, n, d)` by folding the
    batch into the columns (one call, no `vmap`)."""
    if x.ndim == 2:
        return fn(x)
    batch, (n, d) = x.shape[:-2], x.shape[-2:]
    moved = jnp.moveaxis(x, -2, 0).reshape(n, math.prod(batch) * d)
    out = fn(moved)
    return jnp.moveaxis(out.reshape((out.shape[0],) + batch + (d,)), 0, -2)
