"""Which networks a method has and how they are wired (design §4: variants are config values).

======================  ================  ===============  ==================================
method (paper name)     policy reads      encoder          losses / optimisers
======================  ================  ===============  ==================================
Base                    obs               --               PPO
Base+ISI(a)             obs + GT states   separate         PPO | CE (own optimiser)
  (test: inferred)
Base+ISI(b)             obs + GT states   shared           PPO + CE both reach the encoder
  (test: inferred)      + ego embedding
Base+ISI(c)             obs + inferred    separate         PPO | CE
Base+ISI(d)             obs + inferred    shared           PPO + CE both reach the encoder
                        + ego embedding
Base+ISI(e)             as (b)            shared           one optimiser on PPO + 0.1 (CE+TP)
Base+ISI(GT)            obs + GT states   (TP only)        PPO
                        (test: GT)
+TP / +TP(E)            --                the aux encoder  + weighted / equal-weight TP loss
+IS                     + interactivity   + frozen w/o-ego encoder and TP head (pre-trained)
======================  ================  ===============  ==================================

"Shared" means the policy's input includes the ego row's embedding from the auxiliary graph
encoder, so policy gradients reach that encoder; "separate" means the encoder serves only the
auxiliary heads and the policy keeps its own LSTM. Inferred states enter the policy as
probabilities with ``stop_gradient`` (the policy loss never trains the inference head).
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
    h = cfg.hidden
    slots = (cfg.n_vehicles, cfg.n_pedestrians)        # the simulator's fixed slot layout
    aux = nets.Encoder(kind=cfg.encoder, hidden=h, with_ego=True, slot_layout=slots) if cfg.uses_aux_encoder else None
    return Networks(
        policy=nets.Policy(hidden=h),
        aux_encoder=aux,
        isi_head=nets.InternalStateHead(hidden=h) if cfg.uses_isi_head else None,
        tp_head=nets.TrajectoryHead(horizon=cfg.horizon, hidden=h) if cfg.tp != "none" else None,
        cf_encoder=nets.Encoder(kind=cfg.encoder, hidden=h, with_ego=False, slot_layout=slots)
        if cfg.uses_counterfactual else None,
        cf_head=nets.TrajectoryHead(horizon=cfg.horizon, hidden=h) if cfg.uses_counterfactual else None,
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
