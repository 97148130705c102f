"""Loss functions: recurrent PPO and A2C (actor and critic parts), the distillation actor loss,
internal-state inference cross-entropy. Trajectory prediction uses :func:`jaxnav.nets.trajectory_loss` (eq. 15).

All functions take flat or time-major batches with matching leading shapes and return scalars
plus a dict of diagnostics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _log_softmax_pick(logits, actions):
    logp_all = jax.nn.log_softmax(logits)
    return jnp.take_along_axis(logp_all, actions[..., None], axis=-1)[..., 0], logp_all


def entropy(logits):
    logp = jax.nn.log_softmax(logits)
    return -(jnp.exp(logp) * logp).sum(-1)


def ppo_actor_loss(logits, actions, old_logp, advantages, clip_eps: float, ent_coef: float,
                   normalise: bool = True):
    """Clipped surrogate objective (negated, to minimise) minus ``ent_coef`` x entropy.

    Args:
      logits: ``[..., n_actions]``. actions, old_logp, advantages: ``[...]``.
    Returns:
      (loss, info) with ``info`` = policy loss, entropy, approx KL, clip fraction.
    """
    logp, _ = _log_softmax_pick(logits, actions)
    adv = advantages
    if normalise:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = jnp.exp(logp - old_logp)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv)
    pg_loss = -surrogate.mean()
    ent = entropy(logits).mean()
    info = dict(pg_loss=pg_loss, entropy=ent,
                approx_kl=((ratio - 1.0) - (logp - old_logp)).mean(),
                clip_frac=(jnp.abs(ratio - 1.0) > clip_eps).mean())
    return pg_loss - ent_coef * ent, info


def ppo_value_loss(values, old_values, returns, clip_eps: float):
    """Clipped value regression ``0.5 max((V - R)^2, (V_clip - R)^2)``."""
    v_clip = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
    return 0.5 * jnp.maximum((values - returns) ** 2, (v_clip - returns) ** 2).mean()


def a2c_actor_loss(logits, actions, advantages, ent_coef: float):
    """Advantage actor-critic: ``-E[log pi(a) A] - ent_coef H`` (advantages not normalised)."""
    logp, _ = _log_softmax_pick(logits, actions)
    pg_loss = -(logp * jax.lax.stop_gradient(advantages)).mean()
    ent = entropy(logits).mean()
    return pg_loss - ent_coef * ent, dict(pg_loss=pg_loss, entropy=ent,
                                          approx_kl=jnp.zeros(()), clip_frac=jnp.zeros(()))


def distill_actor_loss(logits, teacher_actions, ent_coef: float, critical=None, critical_weight: float = 1.0):
    """Imitation of a teacher (:mod:`jaxnav.learn.distill`): the weighted mean cross-entropy
    ``-sum_i w_i log pi(a_teacher_i) / sum_i w_i - ent_coef H``, with ``w_i = critical_weight`` on
    the teacher's critical decisions (:func:`jaxnav.learn.distill.critical`) and 1 elsewhere (the
    plain mean at ``critical_weight`` 1 or without ``critical``).

    Args:
      logits: ``[..., n_actions]``. teacher_actions: int ``[...]``. critical: bool ``[...]`` or None.
    Returns:
      (loss, info) with the weighted cross-entropy as ``pg_loss``, the entropy,
      ``teacher_agreement`` (the share of steps whose most likely action is the teacher's), and
      with ``critical`` given ``critical_share`` (the share of critical steps) and
      ``critical_agreement`` (the agreement on them; 0 where there are none).
    """
    logp, _ = _log_softmax_pick(logits, teacher_actions)
    agree = logits.argmax(-1) == teacher_actions
    info = {}
    if critical is None:
        ce = -logp.mean()
    else:
        w = jnp.where(critical, critical_weight, 1.0)
        ce = -(w * logp).sum() / w.sum()
        n_critical = critical.sum()
        info = dict(critical_share=critical.mean(),
                    critical_agreement=(agree & critical).sum() / jnp.maximum(n_critical, 1))
    ent = entropy(logits).mean()
    return ce - ent_coef * ent, dict(pg_loss=ce, entropy=ent, approx_kl=jnp.zeros(()), clip_frac=jnp.zeros(()),
                                     teacher_agreement=agree.mean(), **info)


def a2c_value_loss(values, returns):
    return 0.5 * ((values - returns) ** 2).mean()


def isi_loss(trait_logits, intention_logits, trait, intention, mask):
    """Cross-entropy of trait and intention over present vehicles (paper eq. 10).

    Args:
      trait_logits, intention_logits: ``[..., N, 2]``. trait, intention: int ``[..., N]``.
      mask: bool ``[..., N]`` (present vehicles), or float weights ``[..., N]`` (0 for absent
        ones): the means and accuracies are then weighted.
    Returns:
      (loss = mean CE(trait) + mean CE(intention), info with both accuracies).
    """
    m = mask.astype(jnp.float32)
    count = jnp.maximum(m.sum(), 1.0)
    lt = jax.nn.log_softmax(trait_logits)
    li = jax.nn.log_softmax(intention_logits)
    ce_t = -jnp.take_along_axis(lt, trait[..., None], -1)[..., 0]
    ce_i = -jnp.take_along_axis(li, intention[..., None], -1)[..., 0]
    loss_t = (ce_t * m).sum() / count
    loss_i = (ce_i * m).sum() / count
    acc_t = ((trait_logits.argmax(-1) == trait) * m).sum() / count
    acc_i = ((intention_logits.argmax(-1) == intention) * m).sum() / count
    return loss_t + loss_i, dict(isi_trait_loss=loss_t, isi_intention_loss=loss_i,
                                 trait_acc=acc_t, intention_acc=acc_i)
