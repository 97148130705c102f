"""The one seam between the simulator and everything that drives it.

Training collection (:mod:`jaxnav.learn.rollout`), evaluation (:mod:`jaxnav.evaluate.scenarios`),
counterfactual pre-training (:mod:`jaxnav.learn.pretrain`) and the scripted policies and
planners (:mod:`jaxnav.evaluate.policies`) all go through these three functions:

* :func:`reset` — fresh episodes and their first :class:`Observation` (observation + labels);
* :func:`observe` — the :class:`Observation` of ``env.step``'s outputs;
* :func:`drive` — a ``lax.scan`` over time of "policy acts, environment steps" for a batch of
  environments, parameterised by a policy function::

      policy(carry, ob, key) -> (carry, action, extras)

  for *one* environment (the driver vmaps it), where ``ob`` is an :class:`Observation` (a
  :class:`PrivilegedObservation`, which adds the true simulator state, for ``privileged=True``),
  ``action`` an int32 scalar and ``extras`` any pytree the policy wants recorded.

A fix to reset or label handling is made here once. Labels always describe the observation they
travel with (after an auto-reset, the new episode's), as ``env.step`` guarantees.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.sim.state import EnvState


@struct.dataclass
class Observation:
    """What an agent has at a step, with the labels of that observation.

    Shapes for one environment (a batch adds leading axes): ``obs`` float32 ``[A, 7]`` (see
    :mod:`jaxnav.sim.env`); ``trait``, ``intention`` int32 ``[N]``; ``true_pos`` float32 ``[A, 2]``
    noise-free positions (m); ``new_agent`` bool ``[A]`` (the slot took a new agent: restart its
    memory); ``episode_start`` bool scalar (first observation of an episode).
    """

    obs: jax.Array
    trait: jax.Array
    intention: jax.Array
    true_pos: jax.Array
    new_agent: jax.Array
    episode_start: jax.Array


@struct.dataclass
class PrivilegedObservation(Observation):
    """An :class:`Observation` plus the true simulator state (for privileged planners only)."""

    state: EnvState = None


@struct.dataclass
class StepResult:
    """The transition taken from an observation (one environment; scalars unless noted).

    ``reward`` float32; ``done = terminated | truncated``; ``goal``, ``collision``, ``timeout``
    bool; ``contact`` bool ``[A]`` (slots the ego's footprint overlapped).
    """

    reward: jax.Array
    done: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    goal: jax.Array
    collision: jax.Array
    timeout: jax.Array
    contact: jax.Array


def observe(obs, labels: dict, episode_start) -> Observation:
    """The :class:`Observation` of ``obs`` and its ``labels`` (``env.step``'s ``info`` or
    ``env.reset_with_labels``'s labels: ``trait``, ``intention``, ``true_agents``, ``new_agent``)."""
    return Observation(obs=obs, trait=labels["trait"], intention=labels["intention"],
                       true_pos=labels["true_agents"][..., :2], new_agent=labels["new_agent"],
                       episode_start=jnp.asarray(episode_start))


def _params_axis(env_params):
    """0 when ``env_params`` is batched (one world per environment), else ``None`` (shared)."""
    return 0 if jnp.ndim(env_params.p_aggressive) > 0 else None


def reset(env, keys: jax.Array, env_params) -> tuple[EnvState, Observation]:
    """Reset a batch of environments: ``keys`` ``[B, 2]`` -> (states ``[B]``, observations ``[B]``).

    ``env_params`` is shared or batched ``[B]``. Each environment's reset key is used as it is
    (``env.reset_with_labels(keys[i], params)``)."""

    def one(k, p):
        obs, state, labels = env.reset_with_labels(k, p)
        return state, observe(obs, labels, True)

    return jax.vmap(one, in_axes=(0, _params_axis(env_params)))(keys, env_params)


def step_keys(key: jax.Array, steps: int, batch: int) -> jax.Array:
    """Per-step, per-environment keys ``[steps, batch, 2]``: ``split(split(key, steps)[t], batch)``."""
    return jax.vmap(lambda k: jax.random.split(k, batch))(jax.random.split(key, steps))


def drive(env, policy: Callable, env_params, env_state, ob: Observation, carry, keys, *,
          record: Callable | None = None, fold: Callable | None = None, acc: Any = None,
          privileged: bool = False):
    """Scan "act, then step" over time for a batch of ``B`` environments.

    Args:
      env: an :class:`~jaxnav.sim.env.IntersectionEnv`.
      policy: ``policy(carry, ob, key) -> (carry, action, extras)`` for one environment.
      env_params: :class:`~jaxnav.sim.params.EnvParams`, shared or batched ``[B]``.
      env_state, ob, carry: the batch's simulator states, current observations and policy
        carries (leading axis ``B``).
      keys: ``[T, B, 2]`` step keys, each split into the policy's and the simulator's key
        (``jax.random.split(k)``); or a pair ``(policy_keys, env_keys)`` of ``[T, B, 2]``.
      record: optional ``record(ob, action, extras, result) -> pytree`` of what to keep of each
        step (stacked ``[T, B, ...]``); ``None`` keeps nothing.
      fold: optional ``fold(acc, t, ob, action, extras, result) -> acc`` folded over time per
        environment (``t`` is the unbatched step index), with ``acc`` its batched start.
      privileged: hand the policy (and ``record`` / ``fold``) a :class:`PrivilegedObservation`
        holding the true state the observation was made in.

    Returns:
      ``((env_state, ob, carry, acc), records)``: the batch after ``T`` steps and the records.
      Environments auto-reset (``env.step``), so a segment may span episodes; an observation's
      ``episode_start`` marks the first of an episode.
    """
    p_axis = _params_axis(env_params)
    if isinstance(keys, tuple):
        policy_keys, env_keys = keys
    else:
        split = jax.vmap(jax.vmap(jax.random.split))(keys)        # [T, B, 2, 2]
        policy_keys, env_keys = split[:, :, 0], split[:, :, 1]

    def one(t, state, ob, carry, acc, k_pol, k_env, p):
        seen = PrivilegedObservation(**vars(ob), state=state) if privileged else ob
        carry, action, extras = policy(carry, seen, k_pol)
        obs2, state2, reward, term, trunc, info = env.step(k_env, state, action, p)
        done = term | trunc
        result = StepResult(reward=reward, done=done, terminated=term, truncated=trunc, goal=info["goal"],
                            collision=info["collision"], timeout=info["timeout"], contact=info["contact"])
        out = None if record is None else record(seen, action, extras, result)
        if fold is not None:
            acc = fold(acc, t, seen, action, extras, result)
        return state2, observe(obs2, info, done), carry, acc, out

    acc_axis = None if acc is None else 0
    step_batch = jax.vmap(one, in_axes=(None, 0, 0, 0, acc_axis, 0, 0, p_axis))

    def body(c, x):
        t, k_pol, k_env = x
        state, ob, carry, acc = c
        state, ob, carry, acc, out = step_batch(t, state, ob, carry, acc, k_pol, k_env, env_params)
        return (state, ob, carry, acc), out

    steps = policy_keys.shape[0]
    return jax.lax.scan(body, (env_state, ob, carry, acc), (jnp.arange(steps), policy_keys, env_keys))
