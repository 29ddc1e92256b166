"""Small vector helpers for device code."""

import jax
import jax.numpy as jnp

__all__ = ["safe_normalize"]


def safe_normalize(v: jax.Array, axis: int = -1) -> jax.Array:
    """`v / |v|` along `axis`, with zero (and a zero gradient, never NaN) where `|v| = 0`."""
    sq = jnp.sum(v * v, axis=axis, keepdims=True)
    nonzero = sq > 0
    inv = jnp.where(nonzero, jax.lax.rsqrt(jnp.where(nonzero, sq, 1.0)), 0.0)
    return v * inv
