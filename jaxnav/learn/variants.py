"""The networks of a method, built from its :class:`jaxnav.methods.MethodSpec`, and the
internal-state features the policy reads (ground truth, inferred, manipulated).

Which method has which part, and what each part reads, is the table in :mod:`jaxnav.methods`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from jaxnav import nets
from jaxnav.config import TrainConfig
from jaxnav.policies.belief import p_aggressive_given_intention
from jaxnav.policies.planners import INTENTION_FLIPS


@dataclasses.dataclass(frozen=True)
class Networks:
    """The flax modules of one method (``None`` where the method has no such part)."""

    policy: nets.Policy
    aux_encoder: nets.Encoder | None
    isi_head: nets.InternalStateHead | None
    tp_head: nets.TrajectoryHead | None
    cf_encoder: nets.Encoder | None
    cf_head: nets.TrajectoryHead | None


def make_encoder(cfg: TrainConfig, with_ego: bool) -> nets.Encoder:
    """The graph encoder ``cfg`` asks for (kind, width, extensions; the simulator's fixed slot
    layout); ``with_ego=False`` is the counterfactual one (the pre-trainer's)."""
    return nets.Encoder(kind=cfg.encoder.kind, hidden=cfg.encoder.hidden, with_ego=with_ego,
                        slot_layout=(cfg.world.n_vehicles, cfg.world.n_pedestrians),
                        motion_inputs=cfg.encoder.motion_inputs, relative_edges=cfg.encoder.relative_edges)


def build_networks(cfg: TrainConfig) -> Networks:
    """The flax modules ``cfg.spec`` has (sizes from ``cfg``)."""
    h, spec = cfg.encoder.hidden, cfg.spec
    encoder = functools.partial(make_encoder, cfg)
    return Networks(
        policy=nets.Policy(hidden=h, arch=cfg.policy.input, conflict_inputs=cfg.policy.conflict_inputs),
        aux_encoder=encoder(True) if spec.aux_encoder else None,
        isi_head=nets.InternalStateHead(hidden=h) if spec.isi_head else None,
        tp_head=nets.TrajectoryHead(horizon=cfg.auxiliary.horizon, hidden=h) if spec.tp_head else None,
        cf_encoder=encoder(False) if spec.counterfactual else None,
        cf_head=nets.TrajectoryHead(horizon=cfg.auxiliary.horizon, hidden=h) if spec.counterfactual else None,
    )


def one_hot_states(trait, intention):
    """Ground-truth internal states ``[N]`` ints -> ``[N, 4]`` one-hot features."""
    return jnp.concatenate([jax.nn.one_hot(trait, 2), jax.nn.one_hot(intention, 2)], axis=-1)


def inferred_states(trait_logits, intention_logits):
    """Inferred internal states ``[N, 2]`` x 2 logits -> ``[N, 4]`` probabilities (no gradient)."""
    return jax.lax.stop_gradient(jnp.concatenate([jax.nn.softmax(trait_logits), jax.nn.softmax(intention_logits)], -1))


def manipulate_states(probs, key, mode: str, fraction: float = 0.5):
    """Flip the internal states a policy reads, each eligible vehicle with probability
    ``fraction`` (one uniform per slot from ``key``). §VIII-C's trait flips: vehicles read as
    conservative to aggressive (``cons2aggr``) or the reverse (``aggr2cons``); the intention
    flips: vehicles read as yielding to not yielding (``yield2not``) or the reverse
    (``not2yield``). ``probs`` ``[N, 4]`` (P(cons.), P(aggr.), P(yield), P(not yield)): one-hot
    ground truth or inferred probabilities; a vehicle is read as conservative (yielding) when
    that probability is >= 0.5. Any other mode (``"none"``, :data:`HIDINGS`) passes them through."""
    if mode not in FLIPS:
        return probs
    col = 0 if mode in TRAIT_FLIPS else 2
    first = probs[:, col] >= 0.5
    flip = jax.random.uniform(key, first.shape) < fraction
    sel = (first if mode in ("cons2aggr", "yield2not") else ~first) & flip
    pair = probs[:, col:col + 2]
    swapped = probs.at[:, col:col + 2].set(pair[:, ::-1])
    return jnp.where(sel[:, None], swapped, probs)


def flip_eligible(probs, mode: str):
    """``[N]`` bool: the vehicles :func:`manipulate_states` may flip under ``mode`` (read as
    conservative for ``cons2aggr``, aggressive for ``aggr2cons``, yielding for ``yield2not``, not
    yielding for ``not2yield``) given the unmanipulated ``probs`` ``[N, 4]``."""
    col = 0 if mode in TRAIT_FLIPS else 2
    first = probs[:, col] >= 0.5
    return first if mode in ("cons2aggr", "yield2not") else ~first


TRAIT_FLIPS = ("cons2aggr", "aggr2cons")
FLIPS = TRAIT_FLIPS + INTENTION_FLIPS
HIDINGS = ("hide_intention", "hide_trait")
ORACLE = "true_states"
"""Test-time manipulation for a policy that reads inferred states (ISI(a)-(e)): it reads the
true internal states instead, as ISI(GT) does — its driving with a perfect inference."""


def hide_states(states, key, mode: str, p_aggressive, p_yield_conservative, p_yield_aggressive):
    """What one internal state is worth to a policy: the state ``mode`` names replaced by a draw
    from its conditional given the other, as the policy reads that other (the planners'
    :func:`jaxnav.policies.planners.redraw_internal_states` in the policy's input).

    ``states`` ``[N, 4]`` (P(cons.), P(aggr.), P(yield), P(not yield): one-hot for ground truth,
    probabilities for inferred states). ``hide_intention``: the intention one-hot, yield drawn
    with P(yield) = P(cons.)·P(yield | cons.) + P(aggr.)·P(yield | aggr.); ``hide_trait``: the
    trait one-hot, aggressive drawn with P(yield)·P(aggr. | yield) + P(not yield)·P(aggr. | not
    yield) (Bayes with prior ``p_aggressive``). ``"none"`` and the trait flips pass through.
    Draws from ``key``: pass one constant over an episode so each slot keeps its draw."""
    if mode not in HIDINGS:
        return states
    u = jax.random.uniform(key, (2,) + states.shape[:1])
    p_cons, p_aggr, p_yield, p_not = states[:, 0], states[:, 1], states[:, 2], states[:, 3]
    if mode == "hide_intention":
        q_yield = p_cons * p_yield_conservative + p_aggr * p_yield_aggressive
        yields = (u[0] < q_yield).astype(jnp.float32)
        return jnp.stack([p_cons, p_aggr, yields, 1.0 - yields], -1)
    q_aggr = (p_yield * p_aggressive_given_intention(True, p_aggressive, p_yield_conservative, p_yield_aggressive)
              + p_not * p_aggressive_given_intention(False, p_aggressive, p_yield_conservative, p_yield_aggressive))
    aggr = (u[1] < q_aggr).astype(jnp.float32)
    return jnp.stack([1.0 - aggr, aggr, p_yield, p_not], -1)
