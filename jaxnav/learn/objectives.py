"""The update's objectives over ``[T, b]`` sequences of a rollout's transitions: the policy's
outputs over a sequence, the supervised (auxiliary) loss and the policy loss (PPO, A2C or
distillation, plus a shared encoder's supervised losses), for :class:`jaxnav.learn.trainer.Trainer`
(whose ``_policy_sequence``, ``_aux_loss`` and ``_ppo_loss`` call these with its networks).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav import nets
from jaxnav.config import TrainConfig
from jaxnav.learn import losses, rollout as R
from jaxnav.learn.variants import Networks, inferred_states


def policy_sequence(networks: Networks, spec, params, carry0, traj, states, context, critic_states=None):
    """Policy over a [T, b] sequence -> logits [T, b, 3], values [T, b]. ``context``
    ([T, b, D] ego embeddings for shared-encoder methods) and ``critic_states`` ([T, b, N, 4],
    what a privileged critic reads: :func:`jaxnav.learn.rollout.critic_states`) may be None;
    ``spec`` is the method's :class:`jaxnav.methods.MethodSpec`."""
    nw = networks
    variables = R.policy_variables(params)

    def inputs(obs, st, w, ctx, critic_st):
        return nw.policy.apply(variables, obs, st if spec.policy_sees_states else None,
                               w if spec.counterfactual else None, ctx, critic_st, method=nets.Policy.inputs)

    # the non-recurrent part (features, ordering / attention) for all T x b steps at once;
    # only the LSTMs' recurrences are scanned (Policy.sequence)
    x = nets.time_tiled(jax.vmap(jax.vmap(inputs)), (traj.obs, states, traj.interactivity, context, critic_states))
    _, logits, values = nw.policy.apply(variables, carry0, x, traj.episode_start, method=nets.Policy.sequence)
    return logits, values


def aux_loss(cfg: TrainConfig, networks: Networks, out, traj, tgt, tmask):
    """Supervised losses over a [T, b] batch: ISI cross-entropy + ``cfg.auxiliary.tp_loss_weight`` x the
    (interactivity-weighted) TP loss; ``info`` reports both unweighted."""
    nw = networks
    total = jnp.zeros(())
    info = {}
    if nw.isi_head is not None:
        l_isi, i_isi = losses.isi_loss(out["trait_logits"], out["intention_logits"], traj.trait,
                                       traj.intention, traj.vehicle_present)
        total = total + l_isi
        info.update(isi_loss=l_isi, **i_isi)
    if nw.tp_head is not None:
        mu = out["mu"]
        a = mu.shape[-3]
        mask = tmask & (jnp.arange(a) > 0)[:, None]
        weights = None
        if cfg.spec.tp == "weighted":
            w = nets.interactivity(mu, traj.mu_without)            # [T, b, A]
            valid = mask.any(-1)
            mean_w = jnp.sum(jnp.where(valid, w, 0.0)) / jnp.maximum(valid.sum(), 1)
            weights = jax.lax.stop_gradient(w / (mean_w + 1e-6))
        l_tp = nets.trajectory_loss(mu, tgt, mask, weights)
        sq = jnp.sum(jnp.square(jnp.where(mask[..., None], mu - tgt, 0.0)), -1)
        ade = jnp.sum(jnp.sqrt(sq + 1e-12) * mask) / jnp.maximum(mask.sum(), 1)
        total = total + cfg.auxiliary.tp_loss_weight * l_tp
        info.update(tp_loss=l_tp, ade=ade)
    return total, info


def policy_loss(cfg: TrainConfig, networks: Networks, params, carry0, traj, adv, ret, tgt, tmask, ent_coef,
                imitation_coef=0.0):
    """The policy minibatch's loss over a [T, b] sequence: the actor loss of ``method.algo``
    (PPO's clipped surrogate, A2C's, or the cross-entropy to the distillation teacher's actions;
    with ``distill.imitation_coef`` PPO's plus ``imitation_coef`` x the cross-entropy to the
    teacher's labels, :func:`jaxnav.learn.distill.imitation_coefficient`)
    + ``ppo.vf_coef`` x the value loss + the method's auxiliary weight x the supervised losses
    (shared-encoder methods, whose inferred states the policy then reads). Returns ``(loss,
    info)``."""
    spec = cfg.spec
    info = {}
    context = None
    states = traj.states_in
    aux_total = jnp.zeros(())
    if spec.shared_encoder:
        out = R.aux_sequence(cfg, networks, params["aux"], carry0["aux"], traj.obs, traj.slot_reset)
        context = out["emb"][:, :, 0]
        if spec.states("train") == "inferred":
            states = inferred_states(out["trait_logits"], out["intention_logits"])
        aux_total, info = aux_loss(cfg, networks, out, traj, tgt, tmask)
    context = R.policy_context(cfg, context, traj.elapsed)
    logits, values = policy_sequence(networks, spec, params, carry0["policy"], traj, states, context,
                                     R.critic_states(cfg, traj))
    if cfg.method.algo == "ppo":
        l_pi, i_pi = losses.ppo_actor_loss(logits, traj.action, traj.logp, adv, cfg.ppo.clip_eps, ent_coef)
        l_v = losses.ppo_value_loss(values, traj.value, ret, cfg.ppo.clip_eps)
        if cfg.distill.imitation_coef:
            l_im, i_im = losses.distill_actor_loss(logits, traj.teacher_action, 0.0, traj.teacher_critical,
                                                   cfg.distill.critical_weight)
            l_pi = l_pi + imitation_coef * l_im
            i_pi = {**i_pi, "imitation_loss": i_im.pop("pg_loss"),
                    **{k: i_im[k] for k in ("teacher_agreement", "critical_share", "critical_agreement")}}
    elif cfg.method.algo == "distill":
        l_pi, i_pi = losses.distill_actor_loss(logits, traj.teacher_action, ent_coef, traj.teacher_critical,
                                               cfg.distill.critical_weight)
        l_v = losses.ppo_value_loss(values, traj.value, ret, cfg.ppo.clip_eps)
    else:
        l_pi, i_pi = losses.a2c_actor_loss(logits, traj.action, adv, ent_coef)
        l_v = losses.a2c_value_loss(values, ret)
    total = l_pi + cfg.ppo.vf_coef * l_v + spec.aux_weight * aux_total
    return total, {**info, **i_pi, "value_loss": l_v}
