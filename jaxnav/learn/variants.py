"""The networks of a method, built from its :class:`jaxnav.methods.MethodSpec`, and the
internal-state features the policy reads (ground truth, inferred, manipulated).

Which method has which part, and what each part reads, is the table in :mod:`jaxnav.methods`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxnav import nets
from jaxnav.config import TrainConfig


@dataclasses.dataclass(frozen=True)
class Networks:
    """The flax modules of one method (``None`` where the method has no such part)."""

    policy: nets.Policy
    aux_encoder: nets.Encoder | None
    isi_head: nets.InternalStateHead | None
    tp_head: nets.TrajectoryHead | None
    cf_encoder: nets.Encoder | None
    cf_head: nets.TrajectoryHead | None


def build_networks(cfg: TrainConfig) -> Networks:
    """The flax modules ``cfg.method`` has (sizes from ``cfg``)."""
    h, spec = cfg.hidden, cfg.method
    slots = (cfg.n_vehicles, cfg.n_pedestrians)        # the simulator's fixed slot layout
    encoder = lambda with_ego: nets.Encoder(kind=cfg.encoder, hidden=h, with_ego=with_ego, slot_layout=slots)
    return Networks(
        policy=nets.Policy(hidden=h, arch=cfg.policy_input),
        aux_encoder=encoder(True) if spec.aux_encoder else None,
        isi_head=nets.InternalStateHead(hidden=h) if spec.isi_head else None,
        tp_head=nets.TrajectoryHead(horizon=cfg.horizon, hidden=h) if spec.tp_head else None,
        cf_encoder=encoder(False) if spec.counterfactual else None,
        cf_head=nets.TrajectoryHead(horizon=cfg.horizon, hidden=h) if spec.counterfactual else None,
    )


def one_hot_states(trait, intention):
    """Ground-truth internal states ``[N]`` ints -> ``[N, 4]`` one-hot features."""
    return jnp.concatenate([jax.nn.one_hot(trait, 2), jax.nn.one_hot(intention, 2)], axis=-1)


def inferred_states(trait_logits, intention_logits):
    """Inferred internal states ``[N, 2]`` x 2 logits -> ``[N, 4]`` probabilities (no gradient)."""
    return jax.lax.stop_gradient(jnp.concatenate([jax.nn.softmax(trait_logits), jax.nn.softmax(intention_logits)], -1))


def manipulate_states(probs, key, mode: str, fraction: float = 0.5):
    """§VIII-C: flip inferred conservative vehicles to aggressive (``cons2aggr``) or the reverse
    (``aggr2cons``), each with probability ``fraction``. ``probs`` ``[N, 4]`` (trait first)."""
    if mode == "none":
        return probs
    p_cons = probs[:, 0]
    is_cons = p_cons >= 0.5
    flip = jax.random.uniform(key, p_cons.shape) < fraction
    sel = (is_cons if mode == "cons2aggr" else ~is_cons) & flip
    swapped = jnp.concatenate([probs[:, 1:2], probs[:, 0:1], probs[:, 2:]], -1)
    return jnp.where(sel[:, None], swapped, probs)
