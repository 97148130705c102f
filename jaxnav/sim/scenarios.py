"""The fixed evaluation scenarios' keys and the broadcast of one world over a batch.

Scenario ``i`` is fully determined by ``key_i = fold_in(eval_key, i)`` with the fixed evaluation
key :data:`DEFAULT_EVAL_KEY` (``jax.random.PRNGKey(2024)``): the reset uses ``fold_in(key_i, 0)``
and step ``t`` uses ``fold_in(key_i, t + 1)``. Nothing is derived from a batch split, so every
method, seed, scripted policy and batch size sees the same scenarios.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

DEFAULT_EVAL_KEY = 2024          # jax.random.PRNGKey(2024): the fixed evaluation scenarios


def eval_key(key=None):
    """``(raw key uint32[2], JSON-able description)`` of an evaluation key: ``None`` (the default
    :data:`DEFAULT_EVAL_KEY`), an int seed, or a PRNG key."""
    if key is None:
        key = DEFAULT_EVAL_KEY
    if isinstance(key, (int, np.integer)):
        return jax.random.PRNGKey(int(key)), int(key)
    k = jnp.asarray(key)
    if jnp.issubdtype(k.dtype, jax.dtypes.prng_key):
        k = jax.random.key_data(k)
    k = jnp.asarray(k, jnp.uint32)
    return k, [int(x) for x in np.asarray(k).ravel()]


def scenario_keys(episodes: int, key=None) -> jax.Array:
    """Keys of scenarios ``0..episodes-1``: ``fold_in(eval_key, i)`` (raw uint32 ``[E, 2]``)."""
    k, _ = eval_key(key)
    return jax.vmap(lambda i: jax.random.fold_in(k, i))(jnp.arange(episodes, dtype=jnp.uint32))


def scenario_reset_keys(keys: jax.Array) -> jax.Array:
    """The reset key of each scenario of ``keys`` ``[B, 2]``: ``fold_in(key, 0)`` (``[B, 2]``)."""
    return jax.vmap(lambda k: jax.random.fold_in(k, 0))(keys)


def scenario_step_key(key: jax.Array, t) -> jax.Array:
    """The key of step (or decision) ``t`` of the scenario of ``key``: ``fold_in(key, t + 1)``."""
    return jax.random.fold_in(key, t + 1)


def scenario_step_keys(keys: jax.Array, steps: int) -> jax.Array:
    """The keys of steps (or decisions) ``t = 0..steps-1`` of each scenario of ``keys``
    ``[B, 2]``: :func:`scenario_step_key` (``[steps, B, 2]``, time-major for ``lax.scan``)."""
    return jax.vmap(lambda t: jax.vmap(lambda k: scenario_step_key(k, t))(keys))(jnp.arange(steps))


def with_pedestrians(params, pedestrians: bool | None):
    """``params`` with ``pedestrians`` set (``True`` / ``False``), or unchanged for ``None``."""
    return params if pedestrians is None else params.replace(pedestrians=bool(pedestrians))


def batched_params(base, ps):
    """EnvParams with every leaf broadcast to ``[P]`` and ``p_aggressive`` set per row (``ps``:
    ``P`` floats or a ``[P]`` array, traced too: the training worlds of
    :func:`jaxnav.learn.rollout.training_worlds`)."""
    P = len(ps)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (P,)), base)
    return batched.replace(p_aggressive=jnp.asarray(ps, jnp.float32))
