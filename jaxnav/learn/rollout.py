"""Acting in the environment with every network of a method, and the scanned rollout.

One *act* step (paper Algorithm 1 lines 5-9 / Algorithm 2) for one environment:

1. restart per-slot encoder memories where ``new_agent`` or an episode start is flagged;
2. auxiliary encoder -> inferred internal states and the with-ego predicted trajectories;
3. frozen counterfactual encoder -> the without-ego predicted trajectories;
4. interactivity scores (eq. 14);
5. the recurrent policy on the distance-ordered scene with the internal states of the phase
   (training: ground truth for ISI a/b/e/GT, inferred for c/d; testing: inferred, GT for GT).

What the policy reads in each phase comes from the method's spec (:mod:`jaxnav.methods`).
:func:`make_policy` wraps :func:`act` as a policy function for the simulator's one driver
(:func:`jaxnav.sim.driver.drive`); ``rollout`` drives it ``T`` steps over ``B`` environments and
returns a time-major :class:`Transition` batch. Params layout: ``{"actor", "critic", "aux"}``
(trainable) and the frozen counterfactual params ``{"encoder", "head"}`` passed separately.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import nets
from jaxnav.config import TrainConfig
from jaxnav.learn import distill
from jaxnav.learn.variants import (HIDINGS, INTENTION_FLIPS, ORACLE, Networks, hide_states, inferred_states,
                                   manipulate_states, one_hot_states)
from jaxnav.sim import driver
from jaxnav.sim.scenarios import batched_params
from jaxnav.sim.driver import Observation, observe
from jaxnav.sim.layout import MAX_STEPS
from jaxnav.sim.observation import PRESENT

__all__ = ["Observation", "Transition", "act", "aux_forward", "aux_heads", "aux_sequence", "cf_forward",
           "initial_carry", "make_policy", "observe", "policy_context", "policy_variables", "reset_envs", "rollout"]


@struct.dataclass
class Transition:
    """One step of experience (time-major ``[T, B, ...]`` after a rollout)."""

    obs: jax.Array
    slot_reset: jax.Array        # [A] encoder memory restarts before this step
    episode_start: jax.Array     # scalar
    action: jax.Array
    logp: jax.Array
    value: jax.Array
    reward: jax.Array            # discounted sum over the decision's held simulator steps
    done: jax.Array
    truncated: jax.Array         # the episode hit its time limit (done, not terminated)
    final_value: jax.Array       # V(final observation) where truncated, else 0 (bootstrap)
    sim_steps: jax.Array         # int32 simulator steps the decision took (k, fewer at an end)
    goal: jax.Array
    collision: jax.Array
    timeout: jax.Array
    trait: jax.Array             # [N]
    intention: jax.Array         # [N]
    true_pos: jax.Array          # [A, 2]
    new_agent: jax.Array         # [A]
    states_in: jax.Array         # [N, 4] internal-state features the policy read
    interactivity: jax.Array     # [A] interactivity scores the policy read
    mu_without: jax.Array        # [A, T_f, 2] counterfactual prediction (zeros if none)
    trait_correct: jax.Array     # [N] inference correct (acting time), for metrics
    intention_correct: jax.Array
    vehicle_present: jax.Array   # [N]
    teacher_action: jax.Array    # the distillation teacher's action (the action taken, without one)
    teacher_critical: jax.Array  # bool: only one of going and holding is safe for the teacher (False without one)
    elapsed: jax.Array           # simulator steps since the episode began (policy.time_input; else 0)


def initial_carry(cfg: TrainConfig, networks: Networks, num_agents: int) -> dict:
    """Zero recurrent state of one environment: policy, auxiliary and counterfactual encoders."""
    carry = {"policy": networks.policy.initial_carry()}
    if cfg.policy.time_input:
        carry["clock"] = jnp.zeros((), jnp.int32)       # simulator steps elapsed in the episode
    if networks.aux_encoder is not None:
        carry["aux"] = networks.aux_encoder.initial_carry(num_agents)
    if networks.cf_encoder is not None:
        carry["cf"] = networks.cf_encoder.initial_carry(num_agents)
    return carry


def policy_context(cfg: TrainConfig, context, elapsed):
    """The vector appended to the policy LSTM's input: the shared encoder's ego embedding
    ``context`` (``[..., D]`` or None) followed, with ``policy.time_input``, by the time elapsed in
    the episode over the time limit, ``elapsed / MAX_STEPS`` (``elapsed``: simulator steps
    ``[...]``; 0 at an episode's first decision, 1 at the 25 s limit). None when there is
    neither."""
    if not cfg.policy.time_input:
        return context
    clock = (jnp.asarray(elapsed, jnp.float32) / MAX_STEPS)[..., None]
    return clock if context is None else jnp.concatenate([context, clock.astype(context.dtype)], axis=-1)


def policy_variables(params):
    return {"params": {"actor": params["actor"], "critic": params["critic"]}}


def aux_forward(cfg: TrainConfig, networks: Networks, aux_params, carry, obs, slot_reset):
    """Auxiliary encoder and heads for one env step. Returns (carry, outputs dict)."""
    if networks.aux_encoder is None:
        return carry, {}
    carry, emb = networks.aux_encoder.apply({"params": aux_params["encoder"]}, carry, obs, slot_reset)
    return carry, aux_heads(cfg, networks, aux_params, emb, obs)


def aux_heads(cfg: TrainConfig, networks: Networks, aux_params, emb, obs):
    """The auxiliary heads on encoder embeddings ``emb`` ``[..., A, D]`` and the observations
    ``obs`` ``[..., A, 7]`` of the same steps (any leading axes). Returns ``{"emb", and where the
    method has them "trait_logits", "intention_logits" [..., N, 2], "mu" [..., A, T_f, 2]}``."""
    n = cfg.world.n_vehicles
    out: dict[str, Any] = {"emb": emb}
    if networks.isi_head is not None:
        tl, il = networks.isi_head.apply({"params": aux_params["isi"]}, emb[..., 1:1 + n, :])
        out["trait_logits"], out["intention_logits"] = tl, il
    if networks.tp_head is not None:
        out["mu"] = networks.tp_head.apply({"params": aux_params["tp"]}, emb, obs)
    return out


def aux_sequence(cfg: TrainConfig, networks: Networks, aux_params, carry, obs, slot_reset):
    """:func:`aux_forward` over time-major sequences, ``obs`` ``[T, B, A, 7]``, ``slot_reset``
    ``[T, B, A]``, ``carry`` ``[B, ...]``: the encoder level by level
    (:func:`jaxnav.nets.encode_sequence`), the heads on all steps at once. Returns
    the outputs dict with ``[T, B, ...]`` leaves: the numbers of ``T`` :func:`aux_forward` steps
    up to float rounding."""
    _, emb = nets.encode_sequence(networks.aux_encoder, aux_params["encoder"], carry, obs, slot_reset)
    return aux_heads(cfg, networks, aux_params, emb, obs)


def cf_forward(networks: Networks, cf_params, carry, obs, slot_reset):
    """Frozen counterfactual (w/o ego) encoder + TP head. Returns (carry, mu [A, T_f, 2])."""
    carry, emb = networks.cf_encoder.apply({"params": cf_params["encoder"]}, carry, obs, slot_reset)
    mu = networks.cf_head.apply({"params": cf_params["head"]}, emb, obs)
    return carry, jax.lax.stop_gradient(mu)


def state_prior(env_params):
    """``(p_aggressive, P(yield | cons.), P(yield | aggr.))`` of a world, for
    :func:`jaxnav.learn.variants.hide_states`."""
    return env_params.p_aggressive, env_params.p_yield_conservative, env_params.p_yield_aggressive


def act(cfg: TrainConfig, networks: Networks, params, cf_params, carry, ob: Observation, key,
        phase: str = "train", manipulate: str = "none", greedy: bool = False, manipulate_key=None,
        prior=None, with_value: bool = True):
    """One act step for one environment (see module doc). Returns (carry, action, extras).

    ``with_value=False`` (evaluation, which drives with the actor alone) leaves the critic's memory
    as it was, so that a compiled loop that carries it drops the critic's computation
    (``extras["value"]`` is then 0).

    ``manipulate`` (test phase): ``cons2aggr`` / ``aggr2cons`` (§VIII-C) flip inferred traits
    with probability 0.5, ``yield2not`` / ``not2yield`` the intentions the policy reads (true or
    inferred) likewise (:func:`jaxnav.learn.variants.manipulate_states`); ``hide_intention`` / ``hide_trait`` replace that state of the ground
    truth or inferred states the policy reads by a draw from its conditional given the other
    (:func:`jaxnav.learn.variants.hide_states`; ``prior`` = :func:`state_prior` of the world);
    ``true_states`` gives a policy that reads inferred states the true ones instead (its driving
    with a perfect inference; the inference metrics still score the inference head). Draws come
    from ``manipulate_key`` (default: this step's key) — pass a key that is constant over an
    episode so that each vehicle slot keeps its draw instead of flickering.
    """
    n = cfg.world.n_vehicles
    obs = ob.obs
    num = obs.shape[0]
    slot_reset = ob.new_agent | ob.episode_start
    carry = dict(carry)
    aux: dict[str, Any] = {}
    if networks.aux_encoder is not None:
        carry["aux"], aux = aux_forward(cfg, networks, params["aux"], carry["aux"], obs, slot_reset)
    present = obs[:, PRESENT] > 0.5
    mu_without = jnp.zeros((num, cfg.auxiliary.horizon, 2), jnp.float32)
    w = jnp.zeros((num,), jnp.float32)
    if networks.cf_encoder is not None:
        carry["cf"], mu_without = cf_forward(networks, cf_params, carry["cf"], obs, slot_reset)
        mask = present & (jnp.arange(num) > 0)
        w = jax.lax.stop_gradient(nets.interactivity(aux["mu"], mu_without, mask))

    spec = cfg.spec
    source = spec.states(phase)
    k_pol, k_man = jax.random.split(key)
    k_man = k_man if manipulate_key is None else manipulate_key
    if source == "gt" or (source == "inferred" and manipulate == ORACLE):
        states = one_hot_states(ob.trait, ob.intention)
        if manipulate in INTENTION_FLIPS:
            states = manipulate_states(states, k_man, manipulate)
    elif source == "inferred":
        states = inferred_states(aux["trait_logits"], aux["intention_logits"])
        states = manipulate_states(states, k_man, manipulate)
    else:
        states = jnp.zeros((n, 4), jnp.float32)
    if source != "none" and manipulate in HIDINGS:
        if prior is None:
            raise ValueError(f"manipulate={manipulate!r} needs the world's prior (rollout.state_prior)")
        states = hide_states(states, k_man, manipulate, *prior)
    elapsed = jnp.zeros((), jnp.int32)
    if cfg.policy.time_input:
        # the episode's clock: 0 at its first decision, then the decision interval per decision
        elapsed = jnp.where(ob.episode_start, 0, carry["clock"])
        carry["clock"] = elapsed + cfg.policy.decision_interval
    context = policy_context(cfg, aux["emb"][0] if spec.shared_encoder else None, elapsed)
    pcarry, logits, value = networks.policy.apply(
        policy_variables(params), carry["policy"], obs, ob.episode_start,
        internal_state=states if spec.policy_sees_states else None,
        interactivity=w if spec.counterfactual else None, context=context,
        critic_internal_state=critic_states(cfg, ob))
    if not with_value:
        pcarry, value = {**pcarry, "critic": carry["policy"]["critic"]}, jnp.zeros_like(value)
    carry["policy"] = pcarry
    action = jnp.where(greedy, jnp.argmax(logits), jax.random.categorical(k_pol, logits)).astype(jnp.int32)
    logp = jax.nn.log_softmax(logits)[action]
    veh_present = present[1:1 + n]
    if networks.isi_head is not None:
        tc = (aux["trait_logits"].argmax(-1) == ob.trait) & veh_present
        ic = (aux["intention_logits"].argmax(-1) == ob.intention) & veh_present
    else:
        tc = ic = jnp.zeros((n,), bool)
    extras = dict(logp=logp, value=value, logits=logits, states=states, w=w, mu_without=mu_without, elapsed=elapsed,
                  mu_with=aux.get("mu", jnp.zeros_like(mu_without)), slot_reset=slot_reset,
                  trait_correct=tc, intention_correct=ic, vehicle_present=veh_present,
                  trait_logits=aux["trait_logits"] if "trait_logits" in aux else jnp.zeros((n, 2)),
                  intention_logits=aux["intention_logits"] if "intention_logits" in aux else jnp.zeros((n, 2)))
    return carry, action, extras


def critic_states(cfg: TrainConfig, source):
    """The true internal states ``[..., N, 4]`` a privileged critic reads
    (``policy.privileged_critic``) from ``source``'s ``trait`` and ``intention`` (an
    :class:`Observation` or a :class:`Transition` batch), else None (the critic reads what the
    actor reads)."""
    return one_hot_states(source.trait, source.intention) if cfg.policy.privileged_critic else None


def make_policy(cfg: TrainConfig, networks: Networks, params, cf_params, phase: str = "train",
                manipulate: str = "none", greedy: bool = False, manipulate_key=None):
    """:func:`act` as a driver policy ``policy(carry, ob, key) -> (carry, action, extras)``."""

    def policy(carry, ob, key):
        return act(cfg, networks, params, cf_params, carry, ob, key, phase, manipulate, greedy, manipulate_key)

    return policy


def _transition(ob: Observation, action, ex, result: driver.StepResult) -> Transition:
    time_limited = result.truncated & ~result.terminated      # a goal or crash on the last step ends it
    return Transition(obs=ob.obs, slot_reset=ex["slot_reset"], episode_start=ob.episode_start,
                      action=action, logp=ex["logp"], value=ex["value"], reward=result.reward, done=result.done,
                      truncated=time_limited, sim_steps=result.steps,
                      final_value=(jnp.zeros_like(ex["value"]) if result.bootstrap is None
                                   else jnp.where(time_limited, result.bootstrap, 0.0)),
                      goal=result.goal, collision=result.collision, timeout=result.timeout,
                      trait=ob.trait, intention=ob.intention, true_pos=ob.true_pos,
                      new_agent=ob.new_agent, states_in=ex["states"], interactivity=ex["w"],
                      mu_without=ex["mu_without"], trait_correct=ex["trait_correct"],
                      intention_correct=ex["intention_correct"], vehicle_present=ex["vehicle_present"],
                      teacher_action=ex.get("teacher_action", action),
                      teacher_critical=ex.get("teacher_critical", jnp.zeros((), bool)), elapsed=ex["elapsed"])


def rollout(cfg, env, networks, params, cf_params, env_params, runner_env, key, phase="train",
            manipulate="none", greedy=False, steps=None, beta=None):
    """Drive ``steps`` (default ``cfg.ppo.rollout_len``) decisions over a batch of environments, each
    holding its action for ``cfg.policy.decision_interval`` simulator steps; with
    ``cfg.ppo.bootstrap_truncation`` the value of the observation a time-limited episode ended on is
    recorded (``Transition.final_value``).

    ``runner_env`` is a dict with ``env_state`` ``[B]``, ``ob`` (:class:`Observation` ``[B]``) and
    ``carry`` ``[B]``. ``env_params`` may be batched ``[B]`` (vmapped) or shared (a pytree of
    scalars). Step ``t`` of environment ``i`` uses ``split(split(key, steps)[t], B)[i]``, split
    into the policy's and the simulator's key. Returns (new runner_env, :class:`Transition`
    ``[T, B]``).

    With ``method.algo: distill`` (training phase) the teacher labels every decision and its
    action is executed with probability ``beta`` (:func:`jaxnav.learn.distill.dagger_policy`;
    ``env_params`` must then be one shared world).
    """
    steps = cfg.ppo.rollout_len if steps is None else steps
    batch = runner_env["ob"].obs.shape[0]
    policy = make_policy(cfg, networks, params, cf_params, phase, manipulate, greedy)
    privileged = distill.labels(cfg) and phase == "train"
    carrying = privileged and distill.carries(cfg)
    if privileged:
        if driver.params_axis(env_params) is not None:
            raise ValueError("a teacher's labels need one shared training world (world.p_aggressive_spread: 0)")
        policy = distill.dagger_policy(policy, distill.teacher_policy(cfg, env, env_params),
                                       jnp.asarray(1.0 if beta is None else beta, jnp.float32), carrying)
    student_of = (lambda c: c["student"]) if carrying else (lambda c: c)
    bootstrap = None
    if cfg.ppo.bootstrap_truncation:
        value_key = jax.random.PRNGKey(0)        # the value does not depend on the key

        def bootstrap(carry, final_ob):
            return act(cfg, networks, params, cf_params, student_of(carry), final_ob, value_key, phase)[2]["value"]

    carry0 = {"student": runner_env["carry"], "teacher": runner_env["teacher"]} if carrying else runner_env["carry"]
    (env_state, ob, carry, _), traj = driver.drive(
        env, policy, env_params, runner_env["env_state"], runner_env["ob"], carry0,
        driver.step_keys(key, steps, batch), record=_transition, decision_interval=cfg.policy.decision_interval,
        reward_discount=cfg.gamma_step, bootstrap=bootstrap, privileged=privileged)
    out = {**runner_env, "env_state": env_state, "ob": ob, "carry": student_of(carry)}
    if carrying:
        out["teacher"] = carry["teacher"]
    return out, traj


def training_worlds(cfg, env_params, num_envs: int | None = None):
    """The worlds the ``num_envs`` (default ``cfg.ppo.num_envs``) training environments run in:
    ``env_params`` itself (one shared world) unless ``cfg.world.p_aggressive_spread`` is set,
    then every leaf broadcast to ``[num_envs]`` with environment ``i`` at p(Aggressive)
    ``p + spread · i / (num_envs − 1)`` (``p`` the world's; a fixed world per environment slot
    for the whole run). Works on a shared world and, under ``vmap``, on one lane of a
    p(Aggressive) sweep. The counterfactual pre-training draws its ``counterfactual.num_envs``
    environments from the same range."""

    spread = cfg.world.p_aggressive_spread
    if not spread:
        return env_params
    frac = jnp.linspace(0.0, 1.0, cfg.ppo.num_envs if num_envs is None else num_envs)   # [0.] for one
    return batched_params(env_params, jnp.clip(env_params.p_aggressive + spread * frac, 0.0, 1.0))


def reset_envs(cfg, env, networks, env_params, key, batch):
    """Reset ``batch`` environments (keys ``split(key, batch)``); returns a runner_env dict
    (see :func:`rollout`), with the distillation teacher's memory under ``"teacher"`` where it
    has one (:func:`jaxnav.learn.distill.teacher_carry`)."""
    st, ob = driver.reset(env, jax.random.split(key, batch), env_params)
    carry = jax.vmap(lambda _: initial_carry(cfg, networks, env.num_agents))(jnp.arange(batch))
    runner_env = {"env_state": st, "ob": ob, "carry": carry}
    teacher = distill.teacher_carry(cfg, env, env_params, batch)
    if teacher is not None:
        runner_env["teacher"] = teacher
    return runner_env
