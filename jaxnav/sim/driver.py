"""The one seam between the simulator and everything that drives it.

Training collection (:mod:`jaxnav.learn.rollout`), evaluation (:mod:`jaxnav.evaluate.scenarios`),
counterfactual pre-training (:mod:`jaxnav.learn.pretrain`) and the scripted policies and
planners (:mod:`jaxnav.policies`) all go through these functions:

* :func:`reset` — fresh episodes and their first :class:`Observation` (observation + labels);
* :func:`observe` — the :class:`Observation` of ``env.step``'s outputs;
* :func:`drive` — a ``lax.scan`` over time of "policy acts, environment steps" for a batch of
  environments, parameterised by a policy function::

      policy(carry, ob, key) -> (carry, action, extras)

  for *one* environment (the driver vmaps it), where ``ob`` is an :class:`Observation` (a
  :class:`PrivilegedObservation`, which adds the true simulator state, for ``privileged=True``),
  ``action`` an int32 scalar and ``extras`` any pytree the policy wants recorded;
* :func:`act_step` — the one decision :func:`drive` scans, for loops of another shape (the
  evaluation's work queue, :func:`jaxnav.evaluate.scenarios.run_queued`), with
  :func:`split_decision_keys` splitting a decision's key as :func:`drive` does.

A fix to reset or label handling is made here once. Labels always describe the observation they
travel with (after an auto-reset, the new episode's), as ``env.step`` guarantees.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from jaxnav.sim.state import EnvState
from jaxnav.sim import struct


@struct.dataclass
class Observation:
    """What an agent has at a step, with the labels of that observation.

    Shapes for one environment (a batch adds leading axes): ``obs`` float32 ``[A, 7]`` (see
    :mod:`jaxnav.sim.env`); ``trait``, ``intention`` int32 ``[N]``; ``true_pos`` float32 ``[A, 2]``
    noise-free positions (m); ``new_agent`` bool ``[A]`` (the slot took a new agent: restart its
    memory); ``episode_start`` bool scalar (first observation of an episode).
    """

    obs: jax.Array
    trait: jax.Array
    intention: jax.Array
    true_pos: jax.Array
    new_agent: jax.Array
    episode_start: jax.Array


@struct.dataclass
class PrivilegedObservation(Observation):
    """An :class:`Observation` plus the true simulator state (for privileged planners only)."""

    state: EnvState = None


@struct.dataclass
class StepResult:
    """The transition taken from an observation (one environment; scalars unless noted).

    ``reward`` float32 (with a decision interval ``k > 1``: the discounted sum over the held
    steps, see :func:`drive`); ``done = terminated | truncated``; ``goal``, ``collision``,
    ``timeout`` bool; ``contact`` bool ``[A]`` (slots the ego's footprint overlapped in the last
    simulated step); ``steps`` int32, simulator steps taken (``k``, fewer when the episode ended
    inside the interval); ``final`` the :class:`Observation` the finished episode ended on (equal
    to the next observation's when it goes on); ``bootstrap`` what :func:`drive`'s ``bootstrap``
    returned for ``final`` (``None`` without one).
    """

    reward: jax.Array
    done: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    goal: jax.Array
    collision: jax.Array
    timeout: jax.Array
    contact: jax.Array
    steps: jax.Array = None
    final: Any = None
    bootstrap: Any = None


def observe(obs, labels: dict, episode_start) -> Observation:
    """The :class:`Observation` of ``obs`` and its ``labels`` (``env.step``'s ``info`` or
    ``env.reset_with_labels``'s labels: ``trait``, ``intention``, ``true_agents``, ``new_agent``)."""
    return Observation(obs=obs, trait=labels["trait"], intention=labels["intention"],
                       true_pos=labels["true_agents"][..., :2], new_agent=labels["new_agent"],
                       episode_start=jnp.asarray(episode_start))


def params_axis(env_params):
    """0 when ``env_params`` is batched (one world per environment), else ``None`` (shared)."""
    return 0 if jnp.ndim(env_params.p_aggressive) > 0 else None


def reset(env, keys: jax.Array, env_params) -> tuple[EnvState, Observation]:
    """Reset a batch of environments: ``keys`` ``[B, 2]`` -> (states ``[B]``, observations ``[B]``).

    ``env_params`` is shared or batched ``[B]``. Each environment's reset key is used as it is
    (``env.reset_with_labels(keys[i], params)``)."""

    def one(k, p):
        obs, state, labels = env.reset_with_labels(k, p)
        return state, observe(obs, labels, True)

    return jax.vmap(one, in_axes=(0, params_axis(env_params)))(keys, env_params)


def step_keys(key: jax.Array, steps: int, batch: int) -> jax.Array:
    """Per-step, per-environment keys ``[steps, batch, 2]``: ``split(split(key, steps)[t], batch)``."""
    return jax.vmap(lambda k: jax.random.split(k, batch))(jax.random.split(key, steps))


def _held_step(env, keys, state, action, params, reward_discount: float):
    """Hold ``action`` for ``len(keys)`` simulator steps of one environment, stopping at the end
    of an episode. Returns ``(obs, state, info, reward, steps)`` as after the last step taken:
    the auto-reset observation when the episode ended inside the interval (later steps are
    skipped), the reward ``sum_j reward_discount**j r_j`` over the steps taken, and
    ``new_agent`` (also in ``final_labels``) marking every slot that took a new agent at any of
    the steps, so that memories restart although the observations in between are not seen."""

    def step(k, state):
        obs, state, reward, term, trunc, info = env.step(k, state, action, params)
        return obs, state, reward, info

    def body(c, k):
        obs, state, info, ret, n, done, fresh = c
        obs2, state2, r, info2 = step(k, state)
        live = ~done
        obs, state, info = jax.tree.map(lambda a, b: jnp.where(live, a, b), (obs2, state2, info2), (obs, state, info))
        ret = ret + jnp.where(live, reward_discount ** n.astype(jnp.float32) * r, 0.0)
        fresh = fresh | (live & info2["final_labels"]["new_agent"])
        done = done | (live & (info2["terminated"] | info2["truncated"]))
        return (obs, state, info, ret, n + live.astype(jnp.int32), done, fresh), None

    # one scan over all the steps (one simulator step in the program): the first step is always
    # live, so the carry's placeholders (zeros shaped like a step's outputs) are never returned
    obs0, _, r0, info0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(step, keys[0], state))
    (obs, state, info, ret, n, done, fresh), _ = jax.lax.scan(
        body, (obs0, state, info0, r0, jnp.zeros((), jnp.int32), jnp.asarray(False), info0["final_labels"]["new_agent"]),
        keys)
    # after an auto-reset the returned observation's new_agent already marks every present slot
    info = {**info, "new_agent": jnp.where(done, info["new_agent"], fresh),
            "final_labels": {**info["final_labels"], "new_agent": fresh}}
    return obs, state, info, ret, n


def split_decision_keys(keys: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A decision's key ``[..., 2]`` split into the policy's and the simulator's key
    (``jax.random.split(k)``: ``[0]`` and ``[1]``), each ``[..., 2]``."""
    flat = keys.reshape(-1, 2)
    split = jax.vmap(jax.random.split)(flat)                                  # [n, 2, 2]
    return split[:, 0].reshape(keys.shape), split[:, 1].reshape(keys.shape)


def act_step(env, policy: Callable, env_params, *, privileged: bool = False, decision_interval: int = 1,
             reward_discount: float = 1.0) -> Callable:
    """One decision of a batch: ``f(state [B], ob [B], carry [B], policy_keys [B, 2], env_keys
    [B, 2]) -> (seen, action, extras, carry, state, ob, result)``, all ``[B]`` — the policy acts
    on ``ob`` (``seen``: the :class:`PrivilegedObservation` with ``privileged``), then the
    environment steps (holding the action ``decision_interval`` steps) and auto-resets; ``ob``
    is the next observation and ``result`` the :class:`StepResult`. The arguments are
    :func:`drive`'s; :func:`drive` scans this function over time."""
    if int(decision_interval) < 1:
        raise ValueError(f"decision_interval must be >= 1, got {decision_interval!r}")

    def act_and_step(state, ob, carry, k_pol, k_env, p):
        seen = PrivilegedObservation(**vars(ob), state=state) if privileged else ob
        carry, action, extras = policy(carry, seen, k_pol)
        if decision_interval == 1:
            obs2, state2, reward, _, _, info = env.step(k_env, state, action, p)
            steps = jnp.ones((), jnp.int32)
        else:
            obs2, state2, info, reward, steps = _held_step(
                env, jax.random.split(k_env, decision_interval), state, action, p, reward_discount)
        term, trunc = info["terminated"], info["truncated"]
        done = term | trunc
        final = observe(info["final_observation"], info["final_labels"], False)
        result = StepResult(reward=reward, done=done, terminated=term, truncated=trunc, goal=info["goal"],
                            collision=info["collision"], timeout=info["timeout"], contact=info["contact"],
                            steps=steps, final=final)
        return seen, action, extras, carry, state2, observe(obs2, info, done), result

    batched = jax.vmap(act_and_step, in_axes=(0, 0, 0, 0, 0, params_axis(env_params)))
    return lambda state, ob, carry, k_pol, k_env: batched(state, ob, carry, k_pol, k_env, env_params)


def drive(env, policy: Callable, env_params, env_state, ob: Observation, carry, keys, *,
          record: Callable | None = None, fold: Callable | None = None, acc: Any = None,
          privileged: bool = False, decision_interval: int = 1, reward_discount: float = 1.0,
          bootstrap: Callable | None = None):
    """Scan "act, then step" over time for a batch of ``B`` environments.

    Args:
      env: an :class:`~jaxnav.sim.env.IntersectionEnv`.
      policy: ``policy(carry, ob, key) -> (carry, action, extras)`` for one environment.
      env_params: :class:`~jaxnav.sim.params.EnvParams`, shared or batched ``[B]``.
      env_state, ob, carry: the batch's simulator states, current observations and policy
        carries (leading axis ``B``).
      keys: ``[T, B, 2]`` keys, one per decision, each split into the policy's and the
        simulator's key (``jax.random.split(k)``); or a pair ``(policy_keys, env_keys)`` of
        ``[T, B, 2]``. With ``decision_interval = k > 1`` a decision's simulator key is split
        into its ``k`` steps' keys.
      record: optional ``record(ob, action, extras, result) -> pytree`` of what to keep of each
        decision (stacked ``[T, B, ...]``); ``None`` keeps nothing.
      fold: optional ``fold(acc, t, ob, action, extras, result) -> acc`` folded over time per
        environment (``t`` is the unbatched decision index), with ``acc`` its batched start.
      privileged: hand the policy (and ``record`` / ``fold``) a :class:`PrivilegedObservation`
        holding the true state the observation was made in.
      decision_interval: ``k``, simulator steps per decision: the policy sees every ``k``-th
        observation and its action is held for ``k`` steps (static). An episode that ends inside
        the interval ends the decision there (``result.steps < k``); the next observation is
        the new episode's first.
      reward_discount: per-simulator-step discount of the rewards summed over a decision
        (``k > 1`` only), so that ``result.reward`` is the decision's discounted return.
      bootstrap: optional ``bootstrap(carry, final_ob) -> pytree`` evaluated (vmapped) on the
        carry after acting and the observation a *truncated* episode ended on (the value for a
        time-limit bootstrap); it runs only on decisions where some environment of the batch
        was truncated (zeros elsewhere) and lands in ``result.bootstrap``.

    Returns:
      ``((env_state, ob, carry, acc), records)``: the batch after ``T`` decisions and the
      records. Environments auto-reset (``env.step``), so a segment may span episodes; an
      observation's ``episode_start`` marks the first of an episode.
    """
    if isinstance(keys, tuple):
        policy_keys, env_keys = keys
    else:
        policy_keys, env_keys = split_decision_keys(keys)
    act_batch = act_step(env, policy, env_params, privileged=privileged, decision_interval=decision_interval,
                         reward_discount=reward_discount)

    def keep(t, acc, seen, action, extras, result):
        out = None if record is None else record(seen, action, extras, result)
        if fold is not None:
            acc = fold(acc, t, seen, action, extras, result)
        return acc, out

    acc_axis = None if acc is None else 0
    keep_batch = jax.vmap(keep, in_axes=(None, acc_axis, 0, 0, 0, 0))

    def with_bootstrap(carry, result):
        values = lambda: jax.vmap(bootstrap)(carry, result.final)
        zeros = lambda: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(values))
        return result.replace(bootstrap=jax.lax.cond(result.truncated.any(), values, zeros))

    def body(c, x):
        t, k_pol, k_env = x
        state, ob, carry, acc = c
        seen, action, extras, carry, state, ob, result = act_batch(state, ob, carry, k_pol, k_env)
        if bootstrap is not None:
            result = with_bootstrap(carry, result)
        acc, out = keep_batch(t, acc, seen, action, extras, result)
        return (state, ob, carry, acc), out

    steps = policy_keys.shape[0]
    return jax.lax.scan(body, (env_state, ob, carry, acc), (jnp.arange(steps), policy_keys, env_keys))
