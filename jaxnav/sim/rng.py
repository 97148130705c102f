"""Cheap counter-based random numbers for the simulator's hot loop.

``jax.random``'s threefry costs ~100 integer operations per 32-bit word on the CPU, and one
step draws ~300 words (spawns, noise, and the auto-reset's fresh episode): it dominated the step.
Here the raw words of the step's key are mixed with a per-draw counter by the murmur3 32-bit
finaliser (6 integer operations per word). Streams are distinguished by ``stream`` so that the
draws of one step are independent; a new key (the caller's split) gives a new sequence.
Statistically this is ample for a traffic simulator (uniformity and independence are tested),
not for cryptography.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_GOLDEN = np.uint32(0x9E3779B9)


def _fmix32(h):
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def _seed(key) -> jax.Array:
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    data = data.astype(jnp.uint32).reshape(-1)
    return _fmix32(data[0] ^ _fmix32(data[-1] + _GOLDEN))


def bits(key, shape, stream: int) -> jax.Array:
    """uint32 words of ``shape`` from ``key`` and the integer ``stream`` id."""
    n = int(np.prod(shape)) if len(shape) else 1
    counter = jnp.arange(n, dtype=jnp.uint32) + jnp.uint32((stream * 0x10000) & 0xFFFFFFFF)
    h = _fmix32(_seed(key) ^ _fmix32(counter * _GOLDEN))
    return _fmix32(h + jnp.uint32(0x6A09E667)).reshape(shape)


def uniform(key, shape, stream: int) -> jax.Array:
    """float32 uniforms in [0, 1) (24-bit resolution)."""
    return (bits(key, shape, stream) >> 8).astype(jnp.float32) * jnp.float32(1.0 / (1 << 24))


def normal(key, shape, stream: int) -> jax.Array:
    """float32 standard normals by the inverse CDF (``sqrt(2) erfinv(2u - 1)``)."""
    return normal_from_bits(bits(key, shape, stream))


def normal_from_bits(words) -> jax.Array:
    """Standard normals from uint32 words; finite for every word."""
    # 23 bits + 0.5 is exact in float32, so u lies strictly inside (-1, 1): erfinv stays finite
    u = (words >> 9).astype(jnp.float32) + 0.5
    u = u * jnp.float32(2.0 / (1 << 23)) - 1.0
    return jnp.float32(np.sqrt(2.0)) * jax.scipy.special.erfinv(u)
