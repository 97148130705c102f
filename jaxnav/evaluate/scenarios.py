"""The fixed evaluation scenarios and the compiled functions that run a policy on them.

**Scenarios.** Scenario ``i`` is fully determined by ``key_i = fold_in(eval_key, i)`` with the
fixed evaluation key :data:`DEFAULT_EVAL_KEY` (``jax.random.PRNGKey(2024)``): the reset uses
``fold_in(key_i, 0)`` and step ``t`` uses ``fold_in(key_i, t + 1)`` (split into the policy's and
the simulator's key). Nothing is derived from a batch split, so every method, seed, scripted
policy and batch size sees the same scenarios. Each scenario runs exactly one episode: reset,
then ``max_steps`` (250) act + env steps through the simulator's driver
(:func:`jaxnav.sim.driver.drive`); the first episode end is recorded by
:func:`~jaxnav.evaluate.metrics.update_stats` and everything after it is masked out.

:func:`run_scenarios` runs *any* driver policy (a learned method's, or a scripted one from
:mod:`jaxnav.policies`) on a batch of scenarios; :func:`compiled_method` /
:func:`compiled_method_trace` wrap it for a trained method, cached per computation.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.evaluate.metrics import RETURN_GAMMA_STEP, init_stats, public_stats, update_stats
from jaxnav.learn import distribute
from jaxnav.learn import rollout as R
from jaxnav.learn.variants import (FLIPS, HIDINGS, ORACLE, TRAIT_FLIPS, build_networks, flip_eligible,
                                   inferred_states, one_hot_states)
from jaxnav.sim import driver, make
from jaxnav.sim.params import validate_params
from jaxnav.sim.scenarios import (DEFAULT_EVAL_KEY, batched_params, eval_key, scenario_keys,  # noqa: F401 (re-exported)
                                  scenario_reset_keys, scenario_step_key, scenario_step_keys, with_pedestrians)
from jaxnav.sim.layout import lane_arrays
from jaxnav.sim.observation import PRESENT

LAYOUTS = ("four_way", "t_junction")
MANIPULATIONS = ("none",) + FLIPS + HIDINGS + (ORACLE,)


# ================================================================================================
# KEYS AND WORLDS
# ================================================================================================

def eval_env_params(cfg, layout: str, pedestrians: bool | None = None):
    """The evaluation world of a training config: the training world's EnvParams for the
    training layout, else the target layout's defaults (T-junction: conservative always yield,
    aggressive never, no pedestrians) with the training noise/timing overrides.
    ``pedestrians`` (``True`` / ``False``) overrides that world's ``pedestrians``; ``None``
    keeps it."""
    if layout == cfg.world.layout:
        base = cfg.env_params()
    else:
        base = make(layout, n_vehicles=cfg.world.n_vehicles, n_pedestrians=cfg.world.n_pedestrians).default_params
        keep = {k: v for k, v in cfg.world.env.items()
                if k not in ("p_aggressive", "p_yield_conservative", "p_yield_aggressive", "pedestrians")}
        base = validate_params(base.replace(**keep))
    return with_pedestrians(base, pedestrians)


#: the ``vmap`` axis name of a sweep over worlds (p(Aggressive) values) in the compiled evaluations
SWEEP_AXIS = "sweep"
#: the work queue's environments per chunk of scenarios, as a fraction of the chunk (``"auto"``)
QUEUE_FRACTION = 0.125


def queue_slots(slots, episodes: int, batch_size: int | None, devices: str | int = 1) -> int | None:
    """The work queue's environments for chunks of ``batch_size`` of ``episodes`` scenarios
    (see :func:`run_queued`): ``"auto"`` an eighth of the chunk (:data:`QUEUE_FRACTION`, at
    least 1), ``None`` no queue (every scenario simulated for the whole episode length, finished
    ones masked), or a number (at most the chunk). With several devices there is no queue (the
    scenarios are split over the mesh instead). Raises ``ValueError`` for any other ``slots``."""
    if slots is not None and slots != "auto" and (
            isinstance(slots, bool) or not isinstance(slots, (int, np.integer)) or int(slots) < 1):
        raise ValueError(f"slots must be 'auto', None or a positive int, got {slots!r}")
    if slots is None or distribute.device_count(str(devices)) > 1:
        return None
    chunk = episodes if batch_size is None else min(int(batch_size), episodes)
    if slots == "auto":
        return max(1, int(round(chunk * QUEUE_FRACTION)))
    return min(int(slots), chunk)


def in_chunks(fn, keys, batch_size: int | None, devices: str | int = 1):
    """Run ``fn(keys_chunk) -> stats`` (leaves ``[..., bs]``) over chunks of ``batch_size``
    scenarios of ``keys`` ``[E, 2]`` (default: one chunk) and concatenate the stats over the last
    axis. The last chunk is padded by repeating its final key (one compiled shape) and the
    padding dropped, so results do not depend on ``batch_size``.

    ``devices`` (``"all"`` or a number): with several, each chunk (rounded up to a multiple of
    the device count, the extra scenarios padded and dropped the same way) is split over a
    device mesh along the scenario axis; every scenario's episode is computed as on one
    device."""
    episodes = keys.shape[0]
    n = distribute.device_count(str(devices))
    bs = episodes if batch_size is None else min(int(batch_size), episodes)
    bs = -(-bs // n) * n
    sharding = None
    if n > 1:
        mesh = distribute.make_mesh(n)
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(distribute.AXIS))
    chunks = []
    for start in range(0, episodes, bs):
        k = keys[start:start + bs]
        real = k.shape[0]
        pad = bs - real
        if pad:
            k = jnp.concatenate([k, jnp.broadcast_to(k[-1:], (pad, 2))], 0)
        if sharding is not None:
            k = distribute.place(np.asarray(k), sharding)
        out = distribute.to_host(fn(k))
        chunks.append(jax.tree.map(lambda x: np.asarray(x)[..., :real], out))
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=-1), *chunks)


# ================================================================================================
# ANY POLICY ON A BATCH OF SCENARIOS
# ================================================================================================

def run_scenarios(env, policy: Callable, carry0, env_params, keys, max_steps: int, *, horizon: int,
                  step_record: Callable, trace: bool = False, privileged: bool = False,
                  decision_interval: int = 1, slots: int | None = None, sweep_axis: str | None = None):
    """Run ``policy`` for one episode on each scenario of ``keys`` ``[B, 2]``.

    Args:
      env, policy, privileged: as for :func:`jaxnav.sim.driver.drive`.
      carry0: the policy's initial carry of each scenario, batched ``[B, ...]``.
      env_params: one (unbatched) world; vmap the call for a sweep.
      max_steps: simulator steps to run (the world's episode length).
      horizon: prediction horizon of the ``mu`` the records carry (1 if none).
      step_record: ``step_record(ob, action, extras, result) -> dict`` of the method-specific
        fields of :func:`~jaxnav.evaluate.metrics.update_stats`'s record (``trait_correct``,
        ``intention_correct``, optional ``mu``, ``flip_eligible``, ``flipped``); the outcome and
        label fields are filled in here.
      trace: also return per-step traces ``[B, T]`` (state, action, outcomes, ``contact``, ``extras["w"]`` and
        ``extras["p_conservative"]`` when the policy gives them).
      decision_interval: simulator steps per decision (the policy's action is held; traces
        are then per decision). Decision ``t`` uses the key ``fold_in(key, t + 1)``, as a step
        does for ``decision_interval = 1``.
      slots: ``None`` simulates every scenario side by side for all ``T`` decisions (finished
        ones masked). A number ``S <= B`` runs a work queue instead (:func:`run_queued`): ``S``
        environments, each taking the next scenario when its episode ends, until all ``B`` are
        done. Each scenario sees the same keys, reset and initial carry either way, so its
        statistics are the same (up to float rounding of batched products); the queue simulates
        about the decisions the episodes take instead of ``B x T``. Not with ``trace``.
      sweep_axis: the ``vmap`` axis name of a sweep over this call (see :func:`run_queued`).

    Returns:
      ``(stats [B], trace [B, T] | None)``.
    """
    n, a = env.n_vehicles, env.num_agents
    b = keys.shape[0]
    vertical = jnp.asarray(lane_arrays(env.layout, n)["vertical"])             # [N] static
    decisions = -(-max_steps // decision_interval)

    def fold(stats, t, ob, action, extras, result):
        rec = dict(done=result.done, goal=result.goal, collision=result.collision, timeout=result.timeout,
                   sim_steps=result.steps, reward=result.reward,
                   present=ob.obs[:, PRESENT] > 0.5, new_agent=ob.new_agent, trait=ob.trait, true_pos=ob.true_pos,
                   contact=result.contact, intention=ob.intention, vertical=vertical,
                   **step_record(ob, action, extras, result))
        return update_stats(stats, rec, t)

    if slots is not None:
        if trace:
            raise ValueError("run_scenarios: a work queue (slots) keeps no per-step trace; use slots=None")
        stats = run_queued(env, policy, carry0, env_params, keys, decisions, fold=fold,
                           stats0=init_stats(a, n, horizon), slots=int(slots), privileged=privileged,
                           decision_interval=decision_interval, sweep_axis=sweep_axis)
        return stats, None

    state, ob = driver.reset(env, scenario_reset_keys(keys), env_params)
    stats0 = jax.vmap(lambda _: init_stats(a, n, horizon))(jnp.arange(b))
    steps = scenario_step_keys(keys, decisions)

    def record(ob, action, extras, result):
        out = dict(state=ob.state, action=action, done=result.done, goal=result.goal,
                   collision=result.collision, timeout=result.timeout, contact=result.contact)
        for k in ("w", "p_conservative"):
            if isinstance(extras, dict) and k in extras:
                out[k] = extras[k]
        return out

    (_, _, _, stats), steps_out = driver.drive(
        env, policy, env_params, state, ob, carry0, steps, fold=fold, acc=stats0,
        record=record if trace else None, privileged=privileged or trace, decision_interval=decision_interval,
        reward_discount=RETURN_GAMMA_STEP)
    if trace:
        steps_out = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), steps_out)      # [B, T, ...]
    return public_stats(stats), steps_out


def run_queued(env, policy: Callable, carry0, env_params, keys, decisions: int, *, fold: Callable, stats0: dict,
               slots: int, privileged: bool = False, decision_interval: int = 1, refills: int | None = None,
               sweep_axis: str | None = None) -> dict:
    """The scenarios of ``keys`` ``[B, 2]`` run as a work queue on ``slots`` environments.

    Slot ``j`` starts on scenario ``j``. When a slot's episode ends (its first ``done``, or
    ``decisions`` decisions) its accumulators are written to that scenario's row and the slot
    falls vacant; after each decision up to ``refills`` vacant slots (default ``slots // 8``)
    take the next scenarios not yet started: the scenario's reset state and observation (reset
    key ``fold_in(key_i, 0)``, all ``B`` computed up front), its initial carry ``carry0[i]`` and
    fresh accumulators ``stats0``. Only those rows are copied, so a decision costs about what
    it costs without a queue. Decision ``t`` of scenario ``i`` uses ``fold_in(key_i, t + 1)``
    (:func:`~jaxnav.sim.scenarios.scenario_step_key`, split into the policy's and the
    simulator's key as :func:`jaxnav.sim.driver.drive` does), so a scenario's episode is the
    one :func:`run_scenarios` simulates without a queue.

    ``env_params`` is one world for every scenario, or batched ``[B]``: scenario ``i`` then runs
    in world ``i`` (a slot carries its scenario's world), so that one queue serves a whole sweep
    over worlds (see :func:`sweep_queued`) and no world's slots wait for another's.

    A ``lax.while_loop`` runs until every scenario has ended. Under ``jax.vmap`` (a sweep) name
    the mapped axis (``vmap(..., axis_name=sweep_axis)``): the loop then runs until every
    member's scenarios have ended with one unbatched condition; without it ``vmap`` turns the
    loop's condition into a per-member select that copies the whole loop state every decision.

    ``fold(stats, t, ob, action, extras, result) -> stats`` folds one decision of one scenario
    (``t`` its decision index, here per slot). Returns the accumulators of every scenario
    without the prediction ring buffers (leaves ``[B, ...]``).
    """
    b = keys.shape[0]
    s = int(slots)
    if not 1 <= s <= b:
        raise ValueError(f"slots must be in [1, {b}] (the scenarios of the batch), got {slots!r}")
    r = max(1, s // 8) if refills is None else int(refills)
    per_scenario = driver.params_axis(env_params) == 0
    if per_scenario and jnp.shape(env_params.p_aggressive)[0] != b:
        raise ValueError(f"env_params batched over {jnp.shape(env_params.p_aggressive)[0]} worlds for {b} scenarios")
    reset_state, reset_ob = driver.reset(env, scenario_reset_keys(keys), env_params)      # [B]
    fold_batch = jax.vmap(fold, in_axes=(0, 0, 0, 0, 0, 0))
    take = lambda tree, idx: jax.tree.map(lambda x: x[idx], tree)
    broadcast = lambda tree, m: jax.tree.map(lambda x: jnp.broadcast_to(x, (m,) + x.shape), tree)
    put = lambda tree, idx, rows: jax.tree.map(lambda x, y: x.at[idx].set(y, mode="drop"), tree, rows)
    scenario_rows = dict(state=reset_state, ob=reset_ob, carry=carry0)
    if per_scenario:
        scenario_rows["params"] = env_params

    first = jnp.arange(s)
    init = dict(sid=first, t=jnp.zeros((s,), jnp.int32), running=jnp.ones((s,), bool),
                stats=broadcast(stats0, s), next=jnp.asarray(s, jnp.int32),
                out=broadcast(public_stats(stats0), b), **take(scenario_rows, first))

    def body(c):
        step = driver.act_step(env, policy, c["params"] if per_scenario else env_params, privileged=privileged,
                               decision_interval=decision_interval, reward_discount=RETURN_GAMMA_STEP)
        k = jax.vmap(scenario_step_key)(keys[c["sid"]], c["t"])
        k_pol, k_env = driver.split_decision_keys(k)
        seen, action, extras, carry, state, ob, result = step(c["state"], c["ob"], c["carry"], k_pol, k_env)
        stats = fold_batch(c["stats"], c["t"], seen, action, extras, result)
        ended = c["running"] & (result.done | (c["t"] + 1 >= decisions))
        row = jnp.where(ended, c["sid"], b)                                   # b: dropped
        out = put(c["out"], row, public_stats(stats))
        running = c["running"] & ~ended
        # the first r vacant slots take the next r scenarios (fill value s: dropped)
        vacant = jnp.nonzero(~running, size=r, fill_value=s)[0]                # [r]
        new_sid = c["next"] + jnp.arange(r)
        ok = (vacant < s) & (new_sid < b)
        dst = jnp.where(ok, vacant, s)
        src = jnp.minimum(new_sid, b - 1)
        moved = dict(state=state, ob=ob, carry=carry, params=c.get("params"))
        return dict(sid=put(c["sid"], dst, new_sid), t=put(c["t"] + 1, dst, jnp.zeros_like(new_sid)),
                    running=put(running, dst, jnp.ones_like(ok)), stats=put(stats, dst, broadcast(stats0, r)),
                    next=c["next"] + ok.sum(dtype=jnp.int32), out=out,
                    **{k: put(moved[k], dst, take(rows, src)) for k, rows in scenario_rows.items()})

    def more(c):
        left = (c["running"].any() | (c["next"] < b)).astype(jnp.int32)
        return (left if sweep_axis is None else jax.lax.psum(left, sweep_axis)) > 0

    return jax.lax.while_loop(more, body, init)["out"]


def sweep_queued(run: Callable, env_params, keys, slots: int):
    """A sweep over ``P`` worlds (``env_params`` batched ``[P]``) of the scenarios ``keys``
    ``[B, 2]`` as *one* work queue: ``run(env_params [P * B], keys [P * B], slots) -> stats
    [P * B]`` (world-major: world ``p``'s scenario ``i`` is row ``p * B + i``) on ``P * slots``
    environments (:func:`run_queued` with a world per scenario). Returns stats ``[P, B]``.

    Each world's scenarios keep their keys, so their statistics are those of a queue per world;
    but a world whose episodes run long (more time-outs) no longer holds the others' slots idle
    until it is done, which a ``vmap`` of one queue per world does. One world (``P = 1``) runs
    as a shared world."""
    p = int(jnp.shape(env_params.p_aggressive)[0])
    b = keys.shape[0]
    if p == 1:
        stats = run(jax.tree.map(lambda x: x[0], env_params), keys, int(slots))
        return jax.tree.map(lambda x: x[None], stats)
    worlds = jax.tree.map(lambda x: jnp.repeat(x, b, axis=0), env_params)
    stats = run(worlds, jnp.tile(keys, (p, 1)), p * int(slots))
    return jax.tree.map(lambda x: x.reshape((p, b) + x.shape[1:]), stats)


# ================================================================================================
# A TRAINED METHOD ON THE SCENARIOS
# ================================================================================================

def method_scenarios(cfg, env, networks, manipulate: str, greedy: bool, max_steps: int, trace: bool,
                     slots: int | None = None):
    """``run(params, cf_params, env_params, keys [B, 2], override) -> (stats [B], trace | None)``
    for one seed's params of a trained method; ``override >= 0`` replaces the policy's action
    (the networks still run, so the inference metrics stay meaningful)."""

    has_tp = networks.tp_head is not None
    horizon = cfg.auxiliary.horizon if has_tp else 1

    def step_record(ob, action, ex, result):
        rec = dict(trait_correct=ex["trait_correct"], intention_correct=ex["intention_correct"])
        if has_tp:
            rec["mu"] = ex["mu_with"]
        if manipulate in FLIPS:
            if cfg.spec.states("test") == "gt":
                read = one_hot_states(ob.trait, ob.intention)                # what ISI(GT) reads unflipped
            else:
                read = inferred_states(ex["trait_logits"], ex["intention_logits"])
            col = 0 if manipulate in TRAIT_FLIPS else 2
            rec["flip_eligible"] = flip_eligible(read, manipulate)          # same rule as manipulate_states
            rec["flipped"] = ex["states"][:, col] != read[:, col]
        return rec

    def run(params, cf_params, env_params, keys, override, slots=slots, sweep_axis=SWEEP_AXIS):
        """``env_params`` one world, or batched ``[B]`` (a world per scenario; work queue only)."""
        def policy(c, ob, k):
            # one manipulation draw per slot per scenario (the key rides in the carry, and so does
            # the scenario's world prior, which the hiding manipulations read)
            carry, action, ex = R.act(cfg, networks, params, cf_params, c["net"], ob, k, phase="test",
                                      manipulate=manipulate, greedy=greedy, manipulate_key=c["manip"],
                                      prior=c["prior"], with_value=False)
            action = jnp.where(override >= 0, override, action).astype(action.dtype)
            ex = {**ex, "p_conservative": jax.nn.softmax(ex["trait_logits"], -1)[:, 0]}
            return {**c, "net": carry}, action, ex

        b = keys.shape[0]
        carry0 = {"net": jax.vmap(lambda _: R.initial_carry(cfg, networks, env.num_agents))(jnp.arange(b)),
                  "manip": jax.vmap(lambda k: jax.random.fold_in(k, 2 ** 31 - 1))(keys),
                  "prior": tuple(jnp.broadcast_to(x, (b,)) for x in R.state_prior(env_params))}
        return run_scenarios(env, policy, carry0, env_params, keys, max_steps, horizon=horizon,
                             step_record=step_record, trace=trace, decision_interval=cfg.policy.decision_interval,
                             slots=slots, sweep_axis=sweep_axis)

    return run


def _env_and_networks(cfg, layout):

    return make(layout, n_vehicles=cfg.world.n_vehicles, n_pedestrians=cfg.world.n_pedestrians), build_networks(cfg)


@functools.lru_cache(maxsize=32)
def compiled_method(cfg, layout, manipulate, greedy, max_steps, slots=None):
    """jit(vmap_p(run)): (one seed's params, cf, env_params [P], keys [B], override) -> stats
    [P, B]; with a work queue (``slots``) the P worlds' scenarios run as one queue instead
    (:func:`sweep_queued`). Seeds are separate calls of the same executable: the params then stay
    unbatched, so every layer is one plain matmul over all P x B scenarios. ``cfg`` should be
    :func:`jaxnav.learn.run.compiled_config`'s (configs that compute the same share code)."""
    env, networks = _env_and_networks(cfg, layout)
    run = method_scenarios(cfg, env, networks, manipulate, greedy, max_steps, False, slots)
    if slots is not None:
        # one work queue for the whole sweep (a world per scenario), not one per world
        def queued(p, c, e, k, o):
            return sweep_queued(lambda worlds, keys, s: run(p, c, worlds, keys, o, slots=s, sweep_axis=None)[0],
                                e, k, slots)
        return jax.jit(queued)
    stats_only = lambda p, c, e, k, o: run(p, c, e, k, o)[0]
    return jax.jit(jax.vmap(stats_only, in_axes=(None, None, 0, None, None), axis_name=SWEEP_AXIS))


@functools.lru_cache(maxsize=8)
def compiled_method_trace(cfg, layout, manipulate, greedy, max_steps):
    """jit(run) with per-step traces ``[B, T]``, for one seed and one EnvParams."""
    env, networks = _env_and_networks(cfg, layout)
    return jax.jit(method_scenarios(cfg, env, networks, manipulate, greedy, max_steps, True))
