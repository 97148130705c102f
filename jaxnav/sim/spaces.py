"""The environment's spaces: gymnax's own classes when gymnax is importable, else stand-ins.

:func:`classes` returns the module whose ``Discrete``, ``Box`` and ``Dict`` the environment's
``action_space``/``observation_space``/``state_space`` build: ``gymnax.environments.spaces``
when gymnax can be imported (so gymnax's wrappers, whose ``isinstance`` checks are on the spaces,
and its gymnasium bridge ``gymnax_space_to_gym_space`` accept them), otherwise this module. The
import is made on the first call, never at ``import jaxnav.sim``, which therefore loads neither
gymnax nor flax (gymnax imports flax).

The stand-ins below have gymnax's interface (``sample``, ``contains``, ``n``, ``shape``,
``dtype``, ``low``, ``high``, ``spaces``) without gymnax.
"""

from __future__ import annotations

import collections
import sys
from types import ModuleType

import jax
import jax.numpy as jnp


def classes() -> ModuleType:
    """``gymnax.environments.spaces`` if gymnax imports, else :mod:`jaxnav.sim.spaces`."""
    try:
        from gymnax.environments import spaces as gymnax_spaces   # optional: gymnax (and flax)
    except ImportError:
        return sys.modules[__name__]
    return gymnax_spaces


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


class Dict:
    """A mapping of named sub-spaces; ``contains`` checks the attributes of the same names."""

    def __init__(self, spaces: dict):
        self.spaces = spaces
        self.num_spaces = len(spaces)

    def sample(self, key: jax.Array) -> collections.OrderedDict:
        keys = jax.random.split(key, self.num_spaces)
        return collections.OrderedDict((k, s.sample(keys[i])) for i, k in enumerate(self.spaces))

    def contains(self, x) -> jax.Array:
        inside = [s.contains(getattr(x, k)) for k, s in self.spaces.items()]
        return jnp.all(jnp.stack(inside)) if inside else jnp.asarray(True)

    def __repr__(self):
        return f"Dict({self.spaces!r})"
