"""PRNG key handling shared by the learners."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def raw_key(key) -> jax.Array:
    """Typed PRNG keys -> raw ``uint32[2]`` keys (Orbax stores plain arrays); raw keys as they are."""
    if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        return jax.random.key_data(key)
    return jnp.asarray(key, jnp.uint32)
