"""Internal-state inference and trajectory-prediction heads, interactivity and the TP loss.

Paper §VI-B (ISI MLP), §VII (TP heads, interactivity eq. 14, weighted TP loss eq. 15),
§VIII-A (three-layer MLPs with hidden size 64).
"""

from __future__ import annotations

from typing import Optional

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxnav.sim.observation import OBS_DIM, POSITION, PRESENT

DEFAULT_HORIZON = 10  # T_f steps: 1 s at dt = 0.1 s
TRAJ_OFFSET_SCALE = 10.0  # m: the TP MLP's raw outputs are offsets in units of 10 m


class MLP(nn.Module):
    """``len(features)`` Dense layers with ReLU between them (none after the last)."""

    features: tuple[int, ...]

    @nn.compact
    def __call__(self, x):
        for k, f in enumerate(self.features):
            x = nn.Dense(f, name=f"dense_{k}")(x)
            if k < len(self.features) - 1:
                x = jax.nn.relu(x)
        return x


class InternalStateHead(nn.Module):
    """Trait / intention classifier over vehicle embeddings (paper §VI-B).

    A 3-layer MLP ``D -> hidden -> hidden -> 4`` (shared trunk; the last linear layer's 4
    outputs are split into the two 2-way logit vectors).

    Call: ``trait_logits, intention_logits = head(emb_vehicles)`` with ``emb_vehicles``
    float ``[..., N, D]`` (e.g. ``emb[1:1 + N]``); each output float32 ``[..., N, 2]``.
    Trait index 0 conservative / 1 aggressive, intention 0 yield / 1 not yield (the
    simulator's ``info["trait"]`` / ``info["intention"]`` labels).
    """

    hidden: int = 64

    @nn.compact
    def __call__(self, emb_vehicles: jax.Array):
        chex.assert_rank(emb_vehicles, {2, 3, 4})
        out = MLP((self.hidden, self.hidden, 4), name="mlp")(emb_vehicles)
        return out[..., :2], out[..., 2:]


class TrajectoryHead(nn.Module):
    """Future-position head (paper §VII-A): a 3-layer MLP ``D -> hidden -> hidden -> 2*T_f``.

    Call: ``mu = head(emb, obs)`` with ``emb`` float ``[..., A, D]`` and the same step's
    ``obs`` float ``[..., A, 7]``; returns ``mu`` float32 ``[..., A, T_f, 2]``, absolute future
    positions ``(x, y)`` in metres for steps ``t+1 .. t+T_f``:
    ``mu = obs[..., :2] + TRAJ_OFFSET_SCALE * MLP(emb)`` (offsets from the agent's current
    observed position). Rows of absent slots (``present = 0``) are exactly 0.
    """

    horizon: int = DEFAULT_HORIZON
    hidden: int = 64

    @nn.compact
    def __call__(self, emb: jax.Array, obs: jax.Array):
        chex.assert_axis_dimension(obs, -1, OBS_DIM)
        chex.assert_equal_shape_prefix([emb, obs], emb.ndim - 1)
        out = MLP((self.hidden, self.hidden, 2 * self.horizon), name="mlp")(emb)
        offsets = TRAJ_OFFSET_SCALE * out.reshape(out.shape[:-1] + (self.horizon, 2))
        mu = obs[..., None, POSITION] + offsets
        present = obs[..., PRESENT] > 0.5
        return jnp.where(present[..., None, None], mu, 0.0)


def interactivity(
    mu_with_ego: jax.Array, mu_without_ego: jax.Array, mask: Optional[jax.Array] = None
) -> jax.Array:
    """Interactivity score, eq. (14): ``w_i = ||mu_i^{w/ ego} - mu_i^{w/o ego}||^2``.

    Args:
      mu_with_ego, mu_without_ego: float ``[..., A, T_f, 2]`` predicted positions (m).
      mask: optional bool ``[..., A]``; scores where it is False are set to 0 (e.g. the ego
        row and empty slots).

    Returns:
      float32 ``[..., A]``, squared L2 distance summed over the whole horizon and both
      coordinates (m^2).
    """
    chex.assert_equal_shape([mu_with_ego, mu_without_ego])
    chex.assert_axis_dimension(mu_with_ego, -1, 2)
    w = jnp.sum(jnp.square(mu_with_ego - mu_without_ego), axis=(-2, -1))
    if mask is not None:
        w = jnp.where(mask, w, 0.0)
    return w


def trajectory_loss(
    mu: jax.Array,
    target: jax.Array,
    mask: jax.Array,
    weights: Optional[jax.Array] = None,
) -> jax.Array:
    """Trajectory-prediction loss, eq. (15).

    ``e_i = sum_{t : mask[i, t]} ||mu[i, t] - target[i, t]||^2`` (per-step squared error,
    summed over the valid steps), ``L = sum_i w_i e_i / max(#{i : any_t mask[i, t]}, 1)``:
    the (weighted) sum of agent errors divided by the number of agents with at least one
    valid target step. All leading axes are pooled (a batch ``[B, A, ...]`` divides by the
    number of valid agents in the whole batch). ``weights=None`` gives equal weights, TP(E);
    ``weights`` (e.g. interactivity scores ``[..., A]``) are ``stop_gradient``-ed.

    Args:
      mu: float ``[..., A, T_f, 2]`` predictions (m).
      target: float ``[..., A, T_f, 2]`` ground-truth future positions (m).
      mask: bool ``[..., A, T_f]`` valid target steps.
      weights: optional float ``[..., A]``.

    Returns:
      scalar float32 (m^2).
    """
    chex.assert_equal_shape([mu, target])
    chex.assert_shape(mask, mu.shape[:-1])
    mask = mask.astype(bool)
    # mask the difference (not the square) so NaN/garbage targets at invalid steps are inert
    diff = jnp.where(mask[..., None], mu - target, 0.0)
    err = jnp.sum(jnp.square(diff), axis=(-2, -1))
    if weights is not None:
        chex.assert_shape(weights, err.shape)
        err = jax.lax.stop_gradient(weights) * err
    count = jnp.sum(jnp.any(mask, axis=-1))
    return jnp.sum(err) / jnp.maximum(count, 1).astype(err.dtype)
