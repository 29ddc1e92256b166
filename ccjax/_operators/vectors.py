"""Small vector helpers for device code."""

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["safe_normalize", "to_device"]


def to_device(array, dtype=None) -> jax.Array:
    """A host array on the default device, converted to `dtype` in numpy first: `jnp.asarray(a, dtype=...)`
    converts on the device, which compiles a small program per dtype pair and shape (a fresh process pays each)."""
    return jax.device_put(np.ascontiguousarray(array, dtype=dtype))


def safe_normalize(v: jax.Array, axis: int = -1) -> jax.Array:
    """`v / |v|` along `axis`, with zero (and a zero gradient, never NaN) where `|v| = 0`.

    `v` is first divided by its largest component, so that `|v|^2` neither overflows nor underflows: normals of
    a surface at scale 1e-12 or 1e12 are unit vectors in float32 too (a cross product of tangents at scale `s`
    is of size `s^2`, and its square `s^4`).
    """
    # `v / |v|` does not depend on the scale: no gradient through it (whose square could underflow to 0).
    scale = jax.lax.stop_gradient(jnp.max(jnp.abs(v), axis=axis, keepdims=True))
    nonzero = scale > 0
    w = v / jnp.where(nonzero, scale, 1.0)
    sq = jnp.sum(w * w, axis=axis, keepdims=True)
    inv = jnp.where(nonzero, jax.lax.rsqrt(jnp.where(nonzero, sq, 1.0)), 0.0)
    return w * inv
