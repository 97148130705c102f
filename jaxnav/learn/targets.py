"""Learning targets computed from a rollout: GAE advantages and future-trajectory targets.

Time-major shapes: ``T`` rollout steps, ``B`` environments, ``A`` agent slots. Convention:
``done[t]`` is True when the transition taken at step ``t`` ended the episode, so the
observation at ``t + 1`` starts a new one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def gae(rewards, values, dones, last_value, gamma, lam: float, final_values=None):
    """Generalised advantage estimation with time-limit bootstrapping.

    Args:
      rewards, values, dones: ``[T, B]``. last_value: ``[B]``, V of the observation after the
        last step. gamma: the discount of each step, a scalar or ``[T, B]`` (a decision that
        took ``n`` simulator steps discounts by ``gamma_step ** n``). lam: GAE lambda per step.
      final_values: optional ``[T, B]``, V of the observation a *truncated* episode ended on
        (zero elsewhere): a time-limit end bootstraps ``r + gamma V(final)``; a termination
        (and, without ``final_values``, every end) cuts the bootstrap.
    Returns:
      (advantages ``[T, B]``, returns ``[T, B]`` = advantages + values).
    """
    not_done = 1.0 - dones.astype(jnp.float32)
    gamma = jnp.broadcast_to(jnp.asarray(gamma, jnp.float32), rewards.shape)
    boot = jnp.zeros_like(rewards) if final_values is None else final_values

    def step(carry, x):
        next_adv, next_value = carry
        r, v, nd, g, b = x
        delta = r + g * (next_value * nd + b) - v
        adv = delta + g * lam * nd * next_adv
        return (adv, v), adv

    _, adv = jax.lax.scan(step, (jnp.zeros_like(last_value), last_value), (rewards, values, not_done, gamma, boot),
                          reverse=True)
    return adv, adv + values


def future_trajectories(true_pos, present, new_agent, done, horizon: int):
    """Targets and masks for predicting the next ``horizon`` positions of every slot.

    Args:
      true_pos: ``[T, B, A, 2]`` noise-free positions of the observation at each step.
      present: ``[T, B, A]`` bool, slot occupied at that step.
      new_agent: ``[T, B, A]`` bool, slot took a new agent at that step (its observation there
        is of a different agent than at the step before).
      done: ``[T, B]`` bool, episode ended by the step's transition.
      horizon: ``T_f``.
    Returns:
      target ``[T, B, A, T_f, 2]`` (positions at t+1..t+T_f) and mask ``[T, B, A, T_f]``: valid
      where the same agent is present at t and t+h, no episode ended in between, and t+h lies
      inside the rollout.
    """
    T = true_pos.shape[0]
    valid = present
    targets, masks = [], []
    for h in range(1, horizon + 1):
        pad = [(0, h)] + [(0, 0)] * (true_pos.ndim - 1)
        pos_h = jnp.pad(true_pos[h:], pad)
        pres_h = jnp.pad(present[h:], pad[:-1])
        new_h = jnp.pad(new_agent[h:], pad[:-1])
        # the episode ended at step t+h-1 -> observation t+h belongs to a new episode
        ended = jnp.pad(done[h - 1:], [(0, h - 1)] + [(0, 0)] * (done.ndim - 1))[:T]
        in_rollout = (jnp.arange(T) + h < T).reshape((T,) + (1,) * (present.ndim - 1))
        valid = valid & pres_h & ~new_h & ~ended[..., None] & in_rollout
        targets.append(pos_h)
        masks.append(valid)
    return jnp.stack(targets, axis=-2), jnp.stack(masks, axis=-1)
