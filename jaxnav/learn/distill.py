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

The student sees only what its method's policy sees (the teacher's true state never enters the
network), so a student that cannot reach its teacher's completion names the architecture or
the observation as the bottleneck, not the reinforcement learning.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.policies import PolicyOptions, make_policy

#: teachers a student can imitate: planners whose carry is not read (one scalar per environment)
TEACHERS = ("planner_informed", "planner_knows_intention", "planner_blind")


def teacher_policy(cfg, env, env_params):
    """The teacher of ``cfg.distill`` as a privileged driver policy ``(carry, ob, key) ->
    (carry, action, extras)`` in the one world ``env_params`` (its lookahead ``horizon_s``)."""
    name = cfg.distill.teacher
    if name not in TEACHERS:
        raise ValueError(f"distill.teacher must be one of {list(TEACHERS)}, got {name!r}")
    policy, _ = make_policy(name, env, env_params, PolicyOptions(horizon_s=cfg.distill.horizon_s))
    return policy


def mixing_probability(cfg, update):
    """``beta`` at update ``update`` (int32 scalar): the probability that a training decision
    executes the teacher's action, ``beta0 * max(0, 1 - update / (beta_fraction * updates))``."""
    span = jnp.maximum(1.0, cfg.distill.beta_fraction * cfg.num_updates)
    return cfg.distill.beta0 * jnp.clip(1.0 - update.astype(jnp.float32) / span, 0.0, 1.0)


def dagger_policy(student, teacher, beta):
    """The rollout policy of a distillation update: ``student`` acts (its carry advances), the
    ``teacher`` labels the same privileged observation, and the teacher's action is executed
    with probability ``beta``. Extras: the student's, with ``teacher_action`` and the ``logp`` of
    the executed action under the student."""

    def policy(carry, ob, key):
        k_student, k_teacher, k_mix = jax.random.split(key, 3)
        carry, action, extras = student(carry, ob, k_student)
        _, taught, _ = teacher(jnp.zeros((), jnp.int32), ob, k_teacher)
        executed = jnp.where(jax.random.uniform(k_mix) < beta, taught, action).astype(action.dtype)
        logp = jax.nn.log_softmax(extras["logits"])[executed]
        return carry, executed, {**extras, "logp": logp, "teacher_action": taught.astype(jnp.int32)}

    return policy
