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

from jaxnav.evaluate.metrics import init_stats, public_stats, update_stats
from jaxnav.learn import distribute
from jaxnav.learn import rollout as R
from jaxnav.learn.variants import HIDINGS, ORACLE, TRAIT_FLIPS, build_networks, inferred_states
from jaxnav.sim import driver, make
from jaxnav.sim.params import validate_params
from jaxnav.sim.scenarios import (DEFAULT_EVAL_KEY, batched_params, eval_key, scenario_keys,  # noqa: F401 (re-exported)
                                  scenario_reset_keys, scenario_step_keys, with_pedestrians)
from jaxnav.sim.layout import lane_arrays

LAYOUTS = ("four_way", "t_junction")
MANIPULATIONS = ("none",) + TRAIT_FLIPS + HIDINGS + (ORACLE,)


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
                  decision_interval: int = 1):
    """Run ``policy`` for one episode on each scenario of ``keys`` ``[B, 2]``.

    Args:
      env, policy, privileged: as for :func:`jaxnav.sim.driver.drive`.
      carry0: the policy's initial carry, batched ``[B, ...]``.
      env_params: one (unbatched) world; vmap the call for a sweep.
      max_steps: simulator steps to run (the world's episode length).
      horizon: prediction horizon of the ``mu`` the records carry (1 if none).
      step_record: ``step_record(ob, action, extras, result) -> dict`` of the method-specific
        fields of :func:`~jaxnav.evaluate.metrics.update_stats`'s record (``trait_correct``,
        ``intention_correct``, optional ``mu``, ``flip_eligible``, ``flipped``); the outcome and
        label fields are filled in here.
      trace: also return per-step traces ``[B, T]`` (state, action, outcomes, ``extras["w"]`` and
        ``extras["p_conservative"]`` when the policy gives them).
      decision_interval: simulator steps per decision (the policy's action is held; traces
        are then per decision). Decision ``t`` uses the key ``fold_in(key, t + 1)``, as a step
        does for ``decision_interval = 1``.

    Returns:
      ``(stats [B], trace [B, T] | None)``.
    """
    n, a = env.n_vehicles, env.num_agents
    b = keys.shape[0]
    vertical = jnp.asarray(lane_arrays(env.layout, n)["vertical"])             # [N] static
    state, ob = driver.reset(env, scenario_reset_keys(keys), env_params)
    stats0 = jax.vmap(lambda _: init_stats(a, n, horizon))(jnp.arange(b))
    steps = scenario_step_keys(keys, -(-max_steps // decision_interval))

    def fold(stats, t, ob, action, extras, result):
        rec = dict(done=result.done, goal=result.goal, collision=result.collision, timeout=result.timeout,
                   sim_steps=result.steps,
                   present=ob.obs[:, 6] > 0.5, new_agent=ob.new_agent, trait=ob.trait, true_pos=ob.true_pos,
                   contact=result.contact, intention=ob.intention, vertical=vertical,
                   **step_record(ob, action, extras, result))
        return update_stats(stats, rec, t)

    def record(ob, action, extras, result):
        out = dict(state=ob.state, action=action, done=result.done, goal=result.goal,
                   collision=result.collision, timeout=result.timeout)
        for k in ("w", "p_conservative"):
            if isinstance(extras, dict) and k in extras:
                out[k] = extras[k]
        return out

    (_, _, _, stats), steps_out = driver.drive(
        env, policy, env_params, state, ob, carry0, steps, fold=fold, acc=stats0,
        record=record if trace else None, privileged=privileged or trace, decision_interval=decision_interval)
    if trace:
        steps_out = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), steps_out)      # [B, T, ...]
    return public_stats(stats), steps_out


# ================================================================================================
# A TRAINED METHOD ON THE SCENARIOS
# ================================================================================================

def method_scenarios(cfg, env, networks, manipulate: str, greedy: bool, max_steps: int, trace: bool):
    """``run(params, cf_params, env_params, keys [B, 2], override) -> (stats [B], trace | None)``
    for one seed's params of a trained method; ``override >= 0`` replaces the policy's action
    (the networks still run, so the inference metrics stay meaningful)."""

    has_tp = networks.tp_head is not None
    horizon = cfg.auxiliary.horizon if has_tp else 1

    def step_record(ob, action, ex, result):
        rec = dict(trait_correct=ex["trait_correct"], intention_correct=ex["intention_correct"])
        if has_tp:
            rec["mu"] = ex["mu_with"]
        if manipulate in TRAIT_FLIPS:
            trait_logits = ex["trait_logits"]
            inferred = inferred_states(trait_logits, jnp.zeros_like(trait_logits))
            cons = inferred[:, 0] >= 0.5                 # same rule as manipulate_states
            rec["flip_eligible"] = cons if manipulate == "cons2aggr" else ~cons
            rec["flipped"] = ex["states"][:, 0] != inferred[:, 0]
        return rec

    def run(params, cf_params, env_params, keys, override):
        def policy(c, ob, k):
            # one manipulation draw per slot per scenario (the key rides in the carry)
            carry, action, ex = R.act(cfg, networks, params, cf_params, c["net"], ob, k, phase="test",
                                      manipulate=manipulate, greedy=greedy, manipulate_key=c["manip"],
                                      prior=R.state_prior(env_params))
            action = jnp.where(override >= 0, override, action).astype(action.dtype)
            ex = {**ex, "p_conservative": jax.nn.softmax(ex["trait_logits"], -1)[:, 0]}
            return {"net": carry, "manip": c["manip"]}, action, ex

        carry0 = {"net": jax.vmap(lambda _: R.initial_carry(cfg, networks, env.num_agents))(jnp.arange(keys.shape[0])),
                  "manip": jax.vmap(lambda k: jax.random.fold_in(k, 2 ** 31 - 1))(keys)}
        return run_scenarios(env, policy, carry0, env_params, keys, max_steps, horizon=horizon,
                             step_record=step_record, trace=trace, decision_interval=cfg.policy.decision_interval)

    return run


def _env_and_networks(cfg, layout):

    return make(layout, n_vehicles=cfg.world.n_vehicles, n_pedestrians=cfg.world.n_pedestrians), build_networks(cfg)


@functools.lru_cache(maxsize=32)
def compiled_method(cfg, layout, manipulate, greedy, max_steps):
    """jit(vmap_p(run)): (one seed's params, cf, env_params [P], keys [B], override) -> stats
    [P, B]. Seeds are separate calls of the same executable: the params then stay unbatched, so
    every layer is one plain matmul over all P x B scenarios. ``cfg`` should be
    :func:`jaxnav.learn.run.compiled_config`'s (configs that compute the same share code)."""
    env, networks = _env_and_networks(cfg, layout)
    run = method_scenarios(cfg, env, networks, manipulate, greedy, max_steps, False)
    stats_only = lambda p, c, e, k, o: run(p, c, e, k, o)[0]
    return jax.jit(jax.vmap(stats_only, in_axes=(None, None, 0, None, None)))


@functools.lru_cache(maxsize=8)
def compiled_method_trace(cfg, layout, manipulate, greedy, max_steps):
    """jit(run) with per-step traces ``[B, T]``, for one seed and one EnvParams."""
    env, networks = _env_and_networks(cfg, layout)
    return jax.jit(method_scenarios(cfg, env, networks, manipulate, greedy, max_steps, True))
