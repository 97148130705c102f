"""Action and observation spaces with gymnax's interface (``sample``, ``contains``, ``n``,
``shape``, ``dtype``, ``low``, ``high``), without importing gymnax.

``jaxnav.make(name, gymnax=True)`` returns the environment with gymnax's own space classes
instead (for gymnax's wrappers, which check their types).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


class Discrete:
    """``num_categories`` actions ``0 .. n-1`` (int32 scalars)."""

    def __init__(self, num_categories: int):
        self.n = int(num_categories)
        self.shape = ()
        self.dtype = jnp.int32

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.randint(key, self.shape, 0, self.n).astype(self.dtype)

    def contains(self, x) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.logical_and(x >= 0, x < self.n)

    def __repr__(self):
        return f"Discrete({self.n})"


class Box:
    """Arrays of ``shape`` and ``dtype`` with every entry in ``[low, high]``."""

    def __init__(self, low, high, shape: tuple[int, ...], dtype=jnp.float32):
        self.low, self.high = low, high
        self.shape = tuple(shape)
        self.dtype = dtype

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high).astype(self.dtype)

    def contains(self, x) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.logical_and(jnp.all(x >= self.low), jnp.all(x <= self.high))

    def __repr__(self):
        return f"Box({self.low}, {self.high}, {self.shape}, {jnp.dtype(self.dtype).name})"
