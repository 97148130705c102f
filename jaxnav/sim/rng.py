"""Cheap counter-based random numbers for the simulator's hot loop.

``jax.random``'s threefry costs ~100 integer operations per 32-bit word on the CPU, and one
step draws ~300 words (spawns, noise, and the auto-reset's fresh episode): it dominated the step.
Here a 32-bit *seed* per environment, derived once from its key (murmur3's finaliser), is XOR-ed
with a per-draw constant (the hashed counter, folded at compile time) and mixed by one round of
Wellons' ``lowbias32`` (5 integer operations per word). Streams are
distinguished by ``stream`` so that the draws of one step are independent; a new key (the
caller's split) gives a new sequence. Statistically this is ample for a traffic simulator
(uniformity and independence are tested), not for cryptography.

Batch shapes trail: a key array of batch shape ``b`` (typed keys ``[*b]`` or raw ``uint32
[*b, 2]``) gives a seed of shape ``b`` and draws of shape ``[*shape, *b]`` — the batch-minor
layout of the simulator's core (see :mod:`jaxnav.sim.env`). For one key, ``b = ()``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_GOLDEN = np.uint32(0x9E3779B9)


def _xmx(h, m1: int, shift: int, m2: int):
    """``h ^= h >> 16; h *= m1; h ^= h >> shift; h *= m2; h ^= h >> 16`` on uint32 (jnp or,
    for compile-time constants, numpy): the shape of murmur3's finaliser and of ``lowbias32``."""
    if isinstance(h, np.ndarray):
        u = np.uint32
        with np.errstate(over="ignore"):
            h = h ^ (h >> u(16))
            h = h * u(m1)
            h = h ^ (h >> u(shift))
            h = h * u(m2)
            return h ^ (h >> u(16))
    h = h ^ (h >> 16)
    h = h * jnp.uint32(m1)
    h = h ^ (h >> shift)
    h = h * jnp.uint32(m2)
    return h ^ (h >> 16)


def _fmix32(h):
    """murmur3's 32-bit finaliser."""
    return _xmx(h, 0x85EBCA6B, 13, 0xC2B2AE35)


def _fmix32_np(h):
    """The same finaliser in numpy, for compile-time constants."""
    return _fmix32(np.asarray(h).astype(np.uint32))


def _lowbias32(h):
    """C. Wellons' ``lowbias32`` integer hash: a bijection with near-ideal avalanche."""
    return _xmx(h, 0x7FEB352D, 15, 0x846CA68B)


def seed(key) -> jax.Array:
    """uint32 seed of batch shape ``b`` from a typed key ``[*b]`` or raw key data ``[*b, 2]``."""
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    data = jnp.asarray(data).astype(jnp.uint32)
    return _fmix32(data[..., 0] ^ _fmix32(data[..., -1] + _GOLDEN))


def derive(s: jax.Array, stream: int) -> jax.Array:
    """An independent seed (same shape) for sub-stream ``stream`` of seed ``s``."""
    return _fmix32(s ^ jnp.uint32(_fmix32_np((stream * 0x01000193 + 0x2545F491) & 0xFFFFFFFF)))


def bits_from_seed(s: jax.Array, shape, stream: int) -> jax.Array:
    """uint32 words ``[*shape, *s.shape]`` from seed ``s`` and the integer ``stream`` id."""
    shape = tuple(shape)
    n = int(np.prod(shape)) if shape else 1
    # the counter hash is a compile-time constant
    with np.errstate(over="ignore"):
        counter = np.arange(n, dtype=np.uint32) + np.uint32((stream * 0x10000) & 0xFFFFFFFF)
        ch = _fmix32_np(counter * _GOLDEN)
    ch = jnp.asarray(ch.reshape(shape + (1,) * s.ndim))
    return _lowbias32(s ^ ch)


def bits(key, shape, stream: int) -> jax.Array:
    """uint32 words of ``[*shape, *b]`` from ``key`` (batch shape ``b``) and ``stream``."""
    return bits_from_seed(seed(key), shape, stream)


def to_uniform(words) -> jax.Array:
    """float32 uniforms in [0, 1) (24-bit resolution) from uint32 words."""
    return (words >> 8).astype(jnp.float32) * jnp.float32(1.0 / (1 << 24))


def uniform(key, shape, stream: int) -> jax.Array:
    """float32 uniforms in [0, 1) of ``[*shape, *b]``."""
    return to_uniform(bits(key, shape, stream))


def uniform_from_seed(s, shape, stream: int) -> jax.Array:
    return to_uniform(bits_from_seed(s, shape, stream))


def normal(key, shape, stream: int) -> jax.Array:
    """float32 standard normals by the inverse CDF (``sqrt(2) erfinv(2u - 1)``)."""
    return normal_from_bits(bits(key, shape, stream))


def normal_from_seed(s, shape, stream: int) -> jax.Array:
    return normal_from_bits(bits_from_seed(s, shape, stream))


def normal_from_bits(words) -> jax.Array:
    """Standard normals from uint32 words; finite for every word."""
    # 23 bits + 0.5 is exact in float32, so u lies strictly inside (-1, 1): erfinv stays finite
    u = (words >> 9).astype(jnp.float32) + 0.5
    u = u * jnp.float32(2.0 / (1 << 23)) - 1.0
    return jnp.float32(np.sqrt(2.0)) * jax.scipy.special.erfinv(u)
