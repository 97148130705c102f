"""On-policy distillation of a planner into a method's policy network (DAgger).

With ``method.algo: distill`` the trainer keeps the method's networks, inputs and auxiliary
losses and replaces reinforcement learning by imitation of a privileged planner on the states
the student itself visits (Ross et al., 2011, DAgger): at every decision of a training rollout
the teacher (:data:`TEACHERS`, a policy of :mod:`jaxnav.policies` that reads the true simulator
state) labels the state with its action, the environment executes the teacher's action with
probability ``beta`` and the student's otherwise, and the policy head is fitted to the
teacher's actions by cross-entropy (:func:`jaxnav.learn.losses.distill_actor_loss`). ``beta``
falls linearly from ``distill.beta0`` to 0 over the first ``distill.beta_fraction`` of the
updates, after which the student drives alone and is corrected where it goes.

With ``method.algo: ppo`` and ``distill.imitation_coef`` > 0 the same teacher labels PPO's
rollouts with ``beta`` 0 (the student's action is always executed, so the rollout is PPO's own)
and the actor loss gains the decaying cross-entropy to the labels (:func:`imitation_coefficient`):
PPO with an imitation term, a start near the planner that reinforcement learning then leaves.

A teacher that reads the motion (``planner_motion``) keeps its Bayes filter over the training
environments: its carry rides beside the student's (``runner_env["teacher"]``,
:func:`teacher_carry`), is restarted at every episode's first observation, scores the
``policy.decision_interval``-step transition the executed action made (the student's or its
own) and so reads exactly the motion the student's observations show.

The student sees only what its method's policy sees (the teacher's true state never enters the
network), so a student that cannot reach its teacher's completion names the architecture or
the observation as the bottleneck, not the reinforcement learning.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.policies import PolicyOptions, belief, make_policy

#: teachers a student can imitate
TEACHERS = ("planner_informed", "planner_knows_intention", "planner_blind", "planner_motion")
#: teachers with a memory (the motion filter's carry, kept per training environment)
CARRYING = ("planner_motion",)


def teacher_policy(cfg, env, env_params):
    """The teacher of ``cfg.distill`` as a privileged driver policy ``(carry, ob, key) ->
    (carry, action, extras)`` in the one world ``env_params`` (its lookahead ``horizon_s``; a
    motion-reading teacher's filter steps ``cfg.policy.decision_interval`` simulator steps)."""
    name = cfg.distill.teacher
    if name not in TEACHERS:
        raise ValueError(f"distill.teacher must be one of {list(TEACHERS)}, got {name!r}")
    options = PolicyOptions(horizon_s=cfg.distill.horizon_s, decision_interval=cfg.policy.decision_interval)
    policy, _ = make_policy(name, env, env_params, options)
    return policy


def labels(cfg) -> bool:
    """Whether a teacher labels ``cfg``'s training decisions: distillation, or PPO with an
    imitation term (``distill.imitation_coef`` > 0)."""
    return cfg.method.algo == "distill" or (cfg.method.algo == "ppo" and cfg.distill.imitation_coef > 0)


def carries(cfg) -> bool:
    """Whether ``cfg``'s training decisions are labelled by a teacher with a memory (:data:`CARRYING`)."""
    return labels(cfg) and cfg.distill.teacher in CARRYING


def teacher_carry(cfg, env, env_params, batch: int):
    """The teacher's memory for ``batch`` training environments (:func:`jaxnav.policies.belief.initial_carry`,
    ``[batch]`` leading axis), or ``None`` for a teacher without one."""
    if not carries(cfg):
        return None
    return belief.initial_carry(env, env_params, batch)


def _falling(start: float, fraction: float, cfg, update):
    """``start * max(0, 1 - update / (fraction * updates))`` (float32) at update ``update``."""
    span = jnp.maximum(1.0, fraction * cfg.num_updates)
    return (start * jnp.clip(1.0 - jnp.asarray(update).astype(jnp.float32) / span, 0.0, 1.0)).astype(jnp.float32)


def mixing_probability(cfg, update):
    """``beta`` at update ``update`` (int32 scalar): the probability that a training decision
    executes the teacher's action, ``beta0 * max(0, 1 - update / (beta_fraction * updates))``."""
    return _falling(cfg.distill.beta0, cfg.distill.beta_fraction, cfg, update)


def imitation_coefficient(cfg, update):
    """PPO's imitation weight at update ``update`` (int32 scalar), ``imitation_coef * max(0, 1 -
    update / (imitation_fraction * updates))``: 0 without an imitation term (the config allows
    one with ``method.algo: ppo`` only)."""
    return _falling(cfg.distill.imitation_coef, cfg.distill.imitation_fraction, cfg, update)


def critical(teacher_extras) -> jax.Array:
    """Whether a planner teacher's decision is critical (bool scalar): in its lookahead exactly
    one of going and holding avoids a collision (``go_ok != hold_ok``), so the other action
    risks one. Where both are safe (going is then only faster) or neither is, it is not."""
    return teacher_extras["go_ok"] != teacher_extras["hold_ok"]


def dagger_policy(student, teacher, beta, carrying: bool = False):
    """The rollout policy of a distillation update: ``student`` acts (its carry advances), the
    ``teacher`` labels the same privileged observation, and the teacher's action is executed
    with probability ``beta``. Extras: the student's, with ``teacher_action`` and the ``logp`` of
    the executed action under the student.

    With ``carrying`` (a teacher of :data:`CARRYING`) the carry is ``{"student", "teacher"}`` and
    the teacher's next carry records the executed action (the motion its filter will score);
    otherwise the carry is the student's and the teacher's is not read."""

    def policy(carry, ob, key):
        k_student, k_teacher, k_mix = jax.random.split(key, 3)
        s_carry, t_carry = (carry["student"], carry["teacher"]) if carrying else (carry, jnp.zeros((), jnp.int32))
        s_carry, action, extras = student(s_carry, ob, k_student)
        t_carry, taught, t_extras = teacher(t_carry, ob, k_teacher)
        executed = jnp.where(jax.random.uniform(k_mix) < beta, taught, action).astype(action.dtype)
        logp = jax.nn.log_softmax(extras["logits"])[executed]
        extras = {**extras, "logp": logp, "teacher_action": taught.astype(jnp.int32),
                  "teacher_critical": critical(t_extras)}
        if carrying:
            return {"student": s_carry, "teacher": {**t_carry, "action": executed.astype(t_carry["action"].dtype)}}, \
                executed, extras
        return s_carry, executed, extras

    return policy


def replay_slots(cfg) -> int:
    """How many earlier updates' labelled segments the student keeps (``distill.replay_segments
    - 1``; 0 without aggregation)."""
    return cfg.distill.replay_segments - 1          # the config allows more than 1 with distill only


def empty_replay(slots: int, carry0, data):
    """A ring of ``slots`` segments shaped like one update's initial carries ``carry0`` (``[B,
    ...]`` leaves) and data ``data`` (``[T, B, ...]`` leaves, or their shapes): zeros
    ``{"carry": [B, slots, ...], "data": [B, slots, T, ...]}``, the environment axis first like
    every leaf of the runner's ``env`` (so a device mesh splits it over environments)."""
    return {"carry": jax.tree.map(lambda x: jnp.zeros((x.shape[0], slots) + x.shape[1:], x.dtype), carry0),
            "data": jax.tree.map(lambda x: jnp.zeros((x.shape[1], slots, x.shape[0]) + x.shape[2:], x.dtype), data)}


def aggregate(replay, carry0, data, update):
    """DAgger's aggregated data set for one update: the current segment (``carry0`` ``[B, ...]``,
    ``data`` ``[T, B, ...]``) and the ``slots`` kept in ``replay`` (:func:`empty_replay`). At the
    first update (``update`` 0) every slot is the current segment, so no slot is ever empty.
    Returns ``(carry [B * (1 + slots), ...], data [T, B * (1 + slots), ...], replay)``: the
    current segment first, then slot by slot; the new ring has the current segment in slot
    ``update % slots``, where the oldest was."""
    slots = jax.tree.leaves(replay["carry"])[0].shape[1]
    first = jnp.asarray(update) == 0
    seg = {"carry": carry0, "data": jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), data)}      # [B, ...]
    fill = lambda: jax.tree.map(lambda r, s: jnp.broadcast_to(s[:, None], r.shape), replay, seg)
    kept = jax.lax.cond(first, fill, lambda: replay)          # the copy runs at the first update only
    flat = lambda r: jnp.swapaxes(r, 0, 1).reshape((r.shape[0] * r.shape[1],) + r.shape[2:])   # [slots * B, ...]
    carry = jax.tree.map(lambda c, r: jnp.concatenate([c, flat(r)]), carry0, kept["carry"])
    out = jax.tree.map(lambda d, r: jnp.concatenate([d, jnp.swapaxes(flat(r), 0, 1)], axis=1), data, kept["data"])
    slot = jnp.asarray(update) % slots
    ring = jax.tree.map(lambda r, s: r.at[:, slot].set(s), kept, seg)
    return carry, out, ring
