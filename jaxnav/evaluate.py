"""Evaluation: fixed test scenarios, the paper's metrics (§VIII-B), vmapped sweeps, pictures.

>>> table = jaxnav.evaluate(result, episodes=1000, p_aggressive=[0.5, 0.7, 0.9])
>>> print(table)                      # one row per p(Aggressive); mean ± std over seeds
>>> table.to_json("eval.json")

**Scenarios.** Scenario ``i`` is fully determined by ``key_i = fold_in(eval_key, i)`` with the
fixed evaluation key :data:`DEFAULT_EVAL_KEY` (``jax.random.PRNGKey(2024)``): the reset uses
``fold_in(key_i, 0)`` and step ``t`` uses ``fold_in(key_i, t + 1)`` (split into the policy's and
the simulator's key). Nothing is derived from a batch split, so every method, seed and batch size
sees the same 1000 scenarios and the results do not depend on ``batch_size``. Each scenario runs
exactly one episode: reset, then ``max_steps`` (250) act + env steps in one ``lax.scan``; the
first episode end (goal, collision or time-out) is recorded and everything after it (the
simulator auto-resets) is masked out.

**Metrics** (per seed, then mean and std over seeds): completion / collision / timeout rates
(they sum to one), time to completion in seconds over completed episodes only (``nan`` if none),
trait and intention accuracy of the inference head over present vehicles and all steps of the
episode (methods with an ISI head), ADE / FDE in metres of the with-ego trajectory head against
the true future positions of the surrounding agents (methods with a TP head; targets as in
:func:`jaxnav.learn.targets.future_trajectories`, accumulated online over the episode). Diagnostic
columns: the fraction of aggressive drivers among the vehicles that entered the evaluated
episodes (``aggr_frac``), and under manipulation the fraction of eligible present vehicles whose
internal state the policy read was flipped (``flip_frac``).

**Sweeps.** All values of ``p_aggressive`` are evaluated in one compiled call, vmapped over a
batch of :class:`jaxnav.EnvParams` (as well as over seeds and scenarios).

The pure pieces are public so they can be checked on hand-made inputs: :func:`init_stats`,
:func:`update_stats` (one step of one scenario), :func:`episode_stats` (a scan of it over a
``[T, ...]`` record) and :func:`reduce_metrics` (per-episode stats -> metrics).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time
import types
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import checkpoint
from jaxnav.sim import layout as L

DEFAULT_EVAL_KEY = 2024          # jax.random.PRNGKey(2024): the fixed evaluation scenarios
LAYOUTS = ("four_way", "t_junction")
MANIPULATIONS = ("none", "cons2aggr", "aggr2cons")
METRICS = ("completion_rate", "collision_rate", "timeout_rate", "time_to_completion", "trait_acc",
           "intention_acc", "ade", "fde", "aggr_frac", "flip_frac")


# ================================================================================================
# PURE METRIC COMPUTATION
# ================================================================================================

def init_stats(num_agents: int, n_vehicles: int, horizon: int) -> dict:
    """Zero accumulators of one scenario (see :func:`update_stats`)."""
    i0 = jnp.zeros((), jnp.int32)
    f0 = jnp.zeros((), jnp.float32)
    b0 = jnp.zeros((), bool)
    return dict(
        alive=jnp.ones((), bool), goal=b0, collision=b0, timeout=b0, steps=i0,
        vehicle_steps=i0, trait_correct=i0, intention_correct=i0,
        entered=i0, entered_aggressive=i0, pedestrian_steps=i0,
        ade_sum=f0, ade_count=i0, fde_sum=f0, fde_count=i0,
        flip_eligible=i0, flipped=i0, flipped_other=i0,
        # ring buffer of the last T_f predictions (made at step u: slot u % T_f) and whether the
        # agent each was about is still the same, present agent in the same episode
        pred=jnp.zeros((horizon, num_agents, horizon, 2), jnp.float32),
        pred_valid=jnp.zeros((horizon, num_agents), bool),
    )


def update_stats(stats: dict, rec: dict, t) -> dict:
    """Fold step ``t`` (int, counted from the reset) of one scenario into its accumulators.
    Pure; ``lax.scan``-able (keep ``t`` unbatched under ``vmap``: it indexes a ring buffer).

    ``rec`` describes observation ``t`` (what the agent saw and was labelled with) and the
    transition taken from it:

    * ``done``, ``goal``, ``collision``, ``timeout``: bool scalars of the transition;
    * ``present`` bool ``[A]`` and ``new_agent`` bool ``[A]`` of observation ``t``;
    * ``trait`` int ``[N]``; ``trait_correct``, ``intention_correct`` bool ``[N]`` (inference at t);
    * ``true_pos`` ``[A, 2]`` noise-free positions at t; optional ``mu`` ``[A, T_f, 2]`` predicted
      positions at t+1..t+T_f (with-ego head);
    * optional ``flip_eligible`` bool ``[N]`` (the manipulation may flip this vehicle: inferred
      conservative for ``cons2aggr``, aggressive for ``aggr2cons``) and ``flipped`` bool ``[N]``
      (the state the policy read differs from the inferred one).

    Besides outcomes and ``steps`` it counts present vehicle-steps and correct inferences,
    vehicles entering (``new_agent``) and the aggressive among them, present pedestrian-steps,
    scored predictions and their summed errors, eligible / flipped vehicle-steps and flips of
    ineligible vehicles (``flipped_other``, always 0 for a correct manipulation).

    Only the first episode counts: a step is counted while no earlier transition ended the
    episode (the ending step itself counts). A prediction made at ``t`` for horizon ``h`` is
    scored at ``t + h`` when that slot held the same agent throughout (present, no
    ``new_agent``), the episode had not ended before ``t + h``, and the slot is not the ego.
    """
    alive = stats["alive"]
    n = rec["trait"].shape[0]
    present = rec["present"].astype(bool)
    new = rec["new_agent"].astype(bool)
    veh = present[1:1 + n]
    a_i = alive.astype(jnp.int32)
    out = dict(stats)
    out["goal"] = stats["goal"] | (alive & rec["goal"])
    out["collision"] = stats["collision"] | (alive & rec["collision"])
    out["timeout"] = stats["timeout"] | (alive & rec["timeout"])
    out["steps"] = stats["steps"] + a_i
    out["vehicle_steps"] = stats["vehicle_steps"] + a_i * veh.sum()
    out["trait_correct"] = stats["trait_correct"] + a_i * (rec["trait_correct"] & veh).sum()
    out["intention_correct"] = stats["intention_correct"] + a_i * (rec["intention_correct"] & veh).sum()
    entered = veh & new[1:1 + n]
    out["entered"] = stats["entered"] + a_i * entered.sum()
    out["entered_aggressive"] = stats["entered_aggressive"] + a_i * (entered & (rec["trait"] == 1)).sum()
    out["pedestrian_steps"] = stats["pedestrian_steps"] + a_i * present[1 + n:].sum()
    if "flipped" in rec:
        out["flip_eligible"] = stats["flip_eligible"] + a_i * (rec["flip_eligible"] & veh).sum()
        out["flipped"] = stats["flipped"] + a_i * (rec["flipped"] & rec["flip_eligible"] & veh).sum()
        out["flipped_other"] = stats["flipped_other"] + a_i * (rec["flipped"] & ~rec["flip_eligible"] & veh).sum()
    if "mu" in rec:
        # ring buffer: the prediction made at step u lives in slot u % T_f
        pred, ring_valid = stats["pred"], stats["pred_valid"]
        horizon = pred.shape[0]
        j = jnp.arange(horizon)
        slots = (t - 1 - j) % horizon                                      # made j+1 steps ago
        pv = ring_valid[slots] & present[None] & ~new[None] & alive        # [T_f, A]
        at_t = pred[slots, :, j]                                           # [T_f, A, 2] (h = j+1)
        err = jnp.sqrt(jnp.sum(jnp.square(at_t - rec["true_pos"][None]), -1))
        out["ade_sum"] = stats["ade_sum"] + jnp.sum(jnp.where(pv, err, 0.0))
        out["ade_count"] = stats["ade_count"] + pv.sum()
        out["fde_sum"] = stats["fde_sum"] + jnp.sum(jnp.where(pv[-1], err[-1], 0.0))
        out["fde_count"] = stats["fde_count"] + pv[-1].sum()
        not_ego = jnp.arange(present.shape[0]) > 0
        w = t % horizon                                  # = slots[-1]: the oldest, now used up
        out["pred"] = jax.lax.dynamic_update_index_in_dim(pred, rec["mu"].astype(jnp.float32), w, 0)
        out["pred_valid"] = jax.lax.dynamic_update_index_in_dim(pv[slots], present & not_ego & alive, w, 0)
    out["alive"] = alive & ~rec["done"]
    return out


def episode_stats(records: dict, horizon: int | None = None) -> dict:
    """Accumulators of one scenario from a time-major record ``{field: [T, ...]}`` (see
    :func:`update_stats`); ``vmap`` it over episodes. The prediction buffers are dropped."""
    num_agents = records["present"].shape[1]
    n = records["trait"].shape[1]
    if horizon is None:
        horizon = records["mu"].shape[2] if "mu" in records else 1
    stats0 = init_stats(num_agents, n, horizon)
    T = records["present"].shape[0]
    stats, _ = jax.lax.scan(lambda s, x: (update_stats(s, x[0], x[1]), None), stats0,
                            (records, jnp.arange(T)))
    return _public(stats)


def _public(stats: dict) -> dict:
    return {k: v for k, v in stats.items() if k not in ("pred", "pred_valid")}


def _ratio(num, den):
    num, den = np.asarray(num, np.float64), np.asarray(den, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def reduce_metrics(stats: dict, dt: float = L.DT) -> dict:
    """Per-episode accumulators (leaves ``[..., E]`` over ``E`` episodes) -> metrics ``[...]``.

    Rates are fractions of the ``E`` episodes; ``time_to_completion`` (s) averages
    ``steps * dt`` over completed episodes only (``nan`` if none); accuracies pool all present
    vehicle-steps; ADE/FDE pool all scored predictions; ``aggr_frac`` pools entered vehicles;
    ``flip_frac`` pools eligible vehicle-steps. A ratio with nothing to count is ``nan``.
    """
    s = {k: np.asarray(v) for k, v in stats.items()}
    goal, coll, tout = s["goal"].astype(bool), s["collision"].astype(bool), s["timeout"].astype(bool)
    e = goal.shape[-1]
    steps = s["steps"].astype(np.float64)
    return {
        "completion_rate": goal.sum(-1) / e,
        "collision_rate": coll.sum(-1) / e,
        "timeout_rate": tout.sum(-1) / e,
        "unfinished_rate": (~(goal | coll | tout)).sum(-1) / e,
        "time_to_completion": _ratio((steps * goal).sum(-1) * dt, goal.sum(-1)),
        "trait_acc": _ratio(s["trait_correct"].sum(-1), s["vehicle_steps"].sum(-1)),
        "intention_acc": _ratio(s["intention_correct"].sum(-1), s["vehicle_steps"].sum(-1)),
        "ade": _ratio(s["ade_sum"].sum(-1), s["ade_count"].sum(-1)),
        "fde": _ratio(s["fde_sum"].sum(-1), s["fde_count"].sum(-1)),
        "aggr_frac": _ratio(s["entered_aggressive"].sum(-1), s["entered"].sum(-1)),
        "flip_frac": _ratio(s["flipped"].sum(-1), s["flip_eligible"].sum(-1)),
    }


# ================================================================================================
# COMPILED SCENARIOS
# ================================================================================================

def _norm_cfg(cfg):
    """Configs that differ only in what the forward pass does not read share compiled code."""
    from jaxnav.learn.run import _NOT_COMPILED

    return cfg.replace(**_NOT_COMPILED)


def _scenario(cfg, env, networks, manipulate, greedy, max_steps, trace):
    """One scenario (one seed's params, one EnvParams, one key, an action override: -1 = none)
    -> (stats, per-step trace | None)."""
    from jaxnav.learn import rollout as R
    from jaxnav.learn.variants import inferred_states

    n, a = cfg.n_vehicles, env.num_agents
    has_isi = networks.isi_head is not None
    has_tp = networks.tp_head is not None
    horizon = cfg.horizon if has_tp else 1
    track_flips = manipulate != "none"

    def run(params, cf_params, env_params, key, override):
        obs, st, true = env._reset(jax.random.fold_in(key, 0), env_params)
        ob = R.Observation(obs=obs, trait=st.vehicles.trait, intention=st.vehicles.intention,
                           true_pos=true[:, :2], new_agent=st.new_agent, episode_start=jnp.asarray(True))
        carry = R.initial_carry(cfg, networks, a)
        stats = init_stats(a, n, horizon)
        k_manip = jax.random.fold_in(key, 2 ** 31 - 1)

        def body(c, t):
            st, ob, carry, stats = c
            k_act, k_env = jax.random.split(jax.random.fold_in(key, t + 1))
            carry, action, ex = R.act(cfg, networks, params, cf_params, carry, ob, k_act,
                                      phase="test", manipulate=manipulate, greedy=greedy,
                                      manipulate_key=k_manip)   # one flip draw per slot per episode
            action = jnp.where(override >= 0, override, action).astype(action.dtype)
            obs2, st2, _, term, trunc, info = env.step(k_env, st, action, env_params)
            done = term | trunc
            rec = dict(done=done, goal=info["goal"], collision=info["collision"], timeout=info["timeout"],
                       present=ob.obs[:, 6] > 0.5, new_agent=ob.new_agent, trait=ob.trait,
                       trait_correct=ex["trait_correct"], intention_correct=ex["intention_correct"],
                       true_pos=ob.true_pos)
            if has_tp:
                rec["mu"] = ex["mu_with"]
            if track_flips:
                trait_logits = ex["trait_logits"]
                inferred = inferred_states(trait_logits, jnp.zeros_like(trait_logits))
                cons = inferred[:, 0] >= 0.5                 # same rule as manipulate_states
                rec["flip_eligible"] = cons if manipulate == "cons2aggr" else ~cons
                rec["flipped"] = ex["states"][:, 0] != inferred[:, 0]
            out = None
            if trace:
                out = dict(state=st, action=action, done=done, goal=info["goal"],
                           collision=info["collision"], timeout=info["timeout"], w=ex["w"],
                           p_conservative=jax.nn.softmax(ex["trait_logits"], -1)[:, 0])
            stats = update_stats(stats, rec, t)
            ob2 = R.observation_from(obs2, info, done)
            return (st2, ob2, carry, stats), out

        (_, _, _, stats), steps = jax.lax.scan(body, (st, ob, carry, stats), jnp.arange(max_steps))
        return _public(stats), steps

    return run


@functools.lru_cache(maxsize=32)
def _compiled(cfg, layout, manipulate, greedy, max_steps):
    """jit(vmap_p(vmap_scenario(run))): (one seed's params, cf, env_params [P], keys [B],
    override) -> stats [P, B]. Seeds are separate calls of the same executable: the params then
    stay unbatched, so every layer is one plain matmul over all P x B scenarios."""
    from jaxnav.learn.variants import build_networks
    from jaxnav.sim import make

    env = make(layout, n_vehicles=cfg.n_vehicles, n_pedestrians=cfg.n_pedestrians)
    run = _scenario(cfg, env, build_networks(cfg), manipulate, greedy, max_steps, False)
    stats_only = lambda p, c, e, k, o: run(p, c, e, k, o)[0]
    over_keys = jax.vmap(stats_only, in_axes=(None, None, None, 0, None))
    over_p = jax.vmap(over_keys, in_axes=(None, None, 0, None, None))
    return jax.jit(over_p)


@functools.lru_cache(maxsize=8)
def _compiled_trace(cfg, layout, manipulate, greedy, max_steps):
    """jit(vmap_scenario(run)) with per-step traces, for one seed and one EnvParams."""
    from jaxnav.learn.variants import build_networks
    from jaxnav.sim import make

    env = make(layout, n_vehicles=cfg.n_vehicles, n_pedestrians=cfg.n_pedestrians)
    run = _scenario(cfg, env, build_networks(cfg), manipulate, greedy, max_steps, True)
    return jax.jit(jax.vmap(run, in_axes=(None, None, None, 0, None)))


# ================================================================================================
# ARGUMENTS AND RUNS
# ================================================================================================

def _check_p(p_aggressive) -> list[float] | None:
    if p_aggressive is None:
        return None
    values = np.atleast_1d(np.asarray(p_aggressive, dtype=np.float64)).ravel() \
        if not isinstance(p_aggressive, (list, tuple)) else np.asarray([float(v) for v in p_aggressive])
    if values.size == 0:
        raise ValueError("p_aggressive must hold at least one probability")
    bad = [float(v) for v in values if not (np.isfinite(v) and 0.0 <= v <= 1.0)]
    if bad:
        raise ValueError(f"p_aggressive values must be probabilities in [0, 1], got {bad}")
    return [float(v) for v in values]


def _check_args(episodes, layout, manipulate, batch_size, action_override):
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if layout is not None and layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; choose one of {list(LAYOUTS)}")
    if manipulate not in MANIPULATIONS:
        raise ValueError(f"unknown manipulate {manipulate!r}; choose one of {list(MANIPULATIONS)}")
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer))
                                   or batch_size < 1):
        raise ValueError(f"batch_size must be a positive integer or None, got {batch_size!r}")
    if action_override is not None and action_override not in (0, 1, 2):
        raise ValueError(f"action_override must be None or an action index 0, 1, 2; got {action_override!r}")


def load(result_or_run_dir):
    """A :class:`~jaxnav.learn.run.TrainResult` as is, or the run in a directory. Anything wrong
    with a directory (missing, no config, no or corrupt checkpoint) is a
    :class:`jaxnav.checkpoint.CheckpointError` naming the path."""
    from jaxnav.learn.run import TrainResult, load_run

    if isinstance(result_or_run_dir, TrainResult):
        return result_or_run_dir
    if not isinstance(result_or_run_dir, (str, os.PathLike)):
        raise TypeError(f"expected a TrainResult or a run directory, got {type(result_or_run_dir).__name__}")
    path = os.fspath(result_or_run_dir)
    if not os.path.isdir(path):
        raise checkpoint.CheckpointError(f"no run directory at {path}")
    try:
        return load_run(path)
    except checkpoint.CheckpointError:
        raise
    except Exception as e:  # orbax and friends raise many types for damaged directories
        raise checkpoint.CheckpointError(f"could not load the run in {path}: {type(e).__name__}: {e}") from e


def _eval_key(key):
    if key is None:
        key = DEFAULT_EVAL_KEY
    if isinstance(key, (int, np.integer)):
        return jax.random.PRNGKey(int(key)), int(key)
    k = jnp.asarray(key)
    if jnp.issubdtype(k.dtype, jax.dtypes.prng_key):
        k = jax.random.key_data(k)
    k = jnp.asarray(k, jnp.uint32)
    return k, [int(x) for x in np.asarray(k).ravel()]


def scenario_keys(episodes: int, key=None) -> jax.Array:
    """Keys of scenarios ``0..episodes-1``: ``fold_in(eval_key, i)`` (raw uint32 ``[E, 2]``)."""
    k, _ = _eval_key(key)
    return jax.vmap(lambda i: jax.random.fold_in(k, i))(jnp.arange(episodes, dtype=jnp.uint32))


def _env_params(cfg, layout: str, pedestrians: bool):
    """The evaluation world: the training world's EnvParams for the training layout, else the
    target layout's defaults (T-junction: conservative always yield, aggressive never) with the
    training noise/timing overrides."""
    from jaxnav.sim import make
    from jaxnav.sim.params import validate_params

    if layout == cfg.layout:
        base = cfg.env_params()
    else:
        base = make(layout, n_vehicles=cfg.n_vehicles, n_pedestrians=cfg.n_pedestrians).default_params
        keep = {k: v for k, v in cfg.env.items()
                if k not in ("p_aggressive", "p_yield_conservative", "p_yield_aggressive")}
        base = validate_params(base.replace(**keep))
    return base.replace(pedestrians=bool(pedestrians))


def _batched_params(base, ps: list[float]):
    """EnvParams with every leaf broadcast to ``[P]`` and ``p_aggressive`` set per row."""
    P = len(ps)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (P,)), base)
    return batched.replace(p_aggressive=jnp.asarray(ps, jnp.float32))


def _checkpoint_step(result) -> int | None:
    d = os.path.join(result.run_dir, "checkpoints") if result.run_dir else None
    try:
        if d and os.path.isdir(d):
            return checkpoint.latest_step(d)
    except Exception:
        pass
    if result.metrics:
        return int(result.metrics[-1].get("update", 0))
    return None


def method_name(result) -> str:
    """A run's label: its directory's name (``runs/<name>``), else its config name."""
    if result.run_dir:
        return os.path.basename(os.path.normpath(result.run_dir))
    return result.cfg.name


def setting_key(row: dict) -> str:
    """Where a row lives in ``eval.json``, e.g. ``"four_way|p=0.5|peds|none|n=1000"``."""
    parts = [row["layout"], f"p={row['p_aggressive']:g}", "peds" if row["pedestrians"] else "no_peds",
             row["manipulate"], f"n={row['episodes']}"]
    if not row.get("greedy", True):
        parts.append("sampled")
    if row.get("eval_key", DEFAULT_EVAL_KEY) != DEFAULT_EVAL_KEY:
        parts.append(f"key={row['eval_key']}")
    if row.get("action_override") is not None:
        parts.append(f"action={row['action_override']}")
    return "|".join(parts)


# ================================================================================================
# EVALUATE
# ================================================================================================

def evaluate(result, episodes: int = 1000, p_aggressive=None, layout: str | None = None,
             pedestrians: bool = True, manipulate: str = "none", key=None, batch_size: int | None = None,
             seeds: Sequence[int] | None = None, greedy: bool = True, action_override: int | None = None,
             ) -> "EvalTable":
    """Evaluate a trained method on ``episodes`` fixed scenarios (module doc).

    Args:
      result: a :class:`~jaxnav.learn.run.TrainResult` or a run directory (``runs/<name>``).
      episodes: number of fixed scenarios (the paper uses 1000).
      p_aggressive: one probability or a list (a robustness sweep, all values in one compiled
        call, one table row each); ``None``: the training value.
      layout: ``"four_way"`` or ``"t_junction"`` (transfer test with the T-junction's own
        defaults: conservative drivers always yield, aggressive never); ``None``: training layout.
      pedestrians: ``False`` evaluates in a world without pedestrians.
      manipulate: ``"none"``, ``"cons2aggr"`` or ``"aggr2cons"`` (§VIII-C): flip the inferred
        trait the policy reads with probability 0.5 — one draw per vehicle slot per scenario, so a
        flipped vehicle stays flipped (methods with inferred test states).
      key: the evaluation key (int seed or PRNG key); default :data:`DEFAULT_EVAL_KEY`.
      batch_size: scenarios per compiled call (default: all); results do not depend on it.
      seeds: which of the run's seeds to evaluate (default: all).
      greedy: act with the most likely action (default) instead of sampling.
      action_override: always take this action instead of the policy's (0 = stay parked); the
        networks still run, so the inference metrics stay meaningful. For tests and baselines.

    Returns:
      an :class:`EvalTable` (``print`` it); ``table.seconds`` is the wall time taken.

    Raises:
      ValueError: a probability outside [0, 1] (naming ``p_aggressive``), an unknown layout or
        manipulation, a manipulation for a method whose policy does not read inferred states.
      jaxnav.checkpoint.CheckpointError: a missing or damaged run directory (naming the path).
    """
    t0 = time.perf_counter()
    _check_args(episodes, layout, manipulate, batch_size, action_override)
    ps = _check_p(p_aggressive)
    result = load(result)
    cfg = result.cfg
    layout = cfg.layout if layout is None else layout
    if manipulate != "none" and cfg.test_states() != "inferred":
        raise ValueError(f"manipulate={manipulate!r} needs a method whose policy reads inferred internal "
                         f"states (isi a-e); {method_name(result)} has isi={cfg.isi!r}")
    base = _env_params(cfg, layout, pedestrians)
    if ps is None:
        ps = [float(np.asarray(base.p_aggressive))]
    env_params = _batched_params(base, ps)

    num_seeds = int(np.asarray(jax.tree.leaves(result.params)[0]).shape[0])
    seed_idx = list(range(num_seeds)) if seeds is None else [int(s) for s in seeds]
    if not seed_idx or any(s < 0 or s >= num_seeds for s in seed_idx):
        raise ValueError(f"seeds must be indices in [0, {num_seeds}), got {seeds!r}")
    cf_params = result.cf_params if cfg.uses_counterfactual else None

    max_steps = int(np.asarray(base.max_steps))
    fn = _compiled(_norm_cfg(cfg), layout, manipulate, bool(greedy), max_steps)
    override = jnp.asarray(-1 if action_override is None else int(action_override), jnp.int32)
    _, key_repr = _eval_key(key)
    keys = scenario_keys(episodes, key)
    bs = episodes if batch_size is None else min(int(batch_size), episodes)
    per_seed = []
    for s in seed_idx:
        params = jax.tree.map(lambda x: np.asarray(x)[s], result.params)
        chunks = []
        for start in range(0, episodes, bs):
            k = keys[start:start + bs]
            pad = bs - k.shape[0]
            if pad:
                k = jnp.concatenate([k, jnp.broadcast_to(k[-1:], (pad, 2))], 0)
            out = fn(params, cf_params, env_params, k, override)                  # [P, bs]
            chunks.append(jax.tree.map(lambda x: np.asarray(x)[..., :bs - pad], out))
        per_seed.append(jax.tree.map(lambda *xs: np.concatenate(xs, axis=-1), *chunks))
    stats = jax.tree.map(lambda *xs: np.stack(xs, axis=1), *per_seed)          # [P, S, E]
    metrics = reduce_metrics(stats)
    seconds = time.perf_counter() - t0

    nets_has_isi = cfg.uses_isi_head
    nets_has_tp = cfg.tp != "none"
    rows = []
    for i, p in enumerate(ps):
        row: dict[str, Any] = dict(
            method=method_name(result), p_aggressive=p, layout=layout, pedestrians=bool(pedestrians),
            manipulate=manipulate, episodes=int(episodes), seeds=len(seed_idx), greedy=bool(greedy),
            eval_key=key_repr, checkpoint_step=_checkpoint_step(result))
        if action_override is not None:
            row["action_override"] = int(action_override)
        per_seed = {}
        for m in METRICS:
            if m in ("trait_acc", "intention_acc") and not nets_has_isi:
                v = None
            elif m in ("ade", "fde") and not nets_has_tp:
                v = None
            elif m == "flip_frac" and manipulate == "none":
                v = None
            else:
                v = np.asarray(metrics[m][i], np.float64)
            if v is None:
                row[f"{m}_mean"] = row[f"{m}_std"] = None
                continue
            finite = v[np.isfinite(v)]
            row[f"{m}_mean"] = float(finite.mean()) if finite.size else float("nan")
            row[f"{m}_std"] = float(finite.std()) if finite.size else float("nan")
            per_seed[m] = [float(x) for x in v]
        row["per_seed"] = per_seed
        rows.append(row)
    return EvalTable(rows=rows, seconds=seconds, episode_stats=stats)


# ================================================================================================
# TABLE
# ================================================================================================

_COLUMNS = (  # (header, metric, format)
    ("completion", "completion_rate", "{:.3f}"), ("collision", "collision_rate", "{:.3f}"),
    ("timeout", "timeout_rate", "{:.3f}"), ("TTC s", "time_to_completion", "{:.2f}"),
    ("trait acc", "trait_acc", "{:.3f}"), ("int acc", "intention_acc", "{:.3f}"),
    ("ADE m", "ade", "{:.2f}"), ("FDE m", "fde", "{:.2f}"), ("aggr frac", "aggr_frac", "{:.2f}"),
    ("flip frac", "flip_frac", "{:.2f}"),
)


def _clean(x):
    """JSON-safe: nan/inf -> None, numpy scalars -> Python."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


@dataclasses.dataclass
class EvalTable:
    """Evaluation results: one row (a dict) per method and setting. ``print(table)`` shows an
    aligned text table (mean ± std over seeds); ``seconds`` is the evaluation wall time."""

    rows: list[dict]
    seconds: float = float("nan")
    #: per-episode accumulators ``{name: [P, S, E]}`` (rows x seeds x scenarios) of the call
    #: that made the table; not serialised
    episode_stats: dict | None = dataclasses.field(default=None, repr=False, compare=False)

    def __len__(self):
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def __getitem__(self, i):
        return self.rows[i]

    def column(self, metric: str, stat: str = "mean") -> list:
        """``[row[f"{metric}_{stat}"] for row in rows]``, e.g. ``column("completion_rate")``."""
        return [r.get(f"{metric}_{stat}") for r in self.rows]

    def to_dict(self) -> dict:
        return _clean({"seconds": self.seconds, "rows": self.rows})

    def to_json(self, path: str) -> str:
        with open(path, "w") as f:
            json.dump(self.to_dict(), f, indent=2)
        return path

    @classmethod
    def from_dict(cls, d: dict) -> "EvalTable":
        """Inverse of :meth:`to_dict` (JSON ``null`` -> ``nan`` for metrics a method has)."""
        rows = [_restore_row(r) for r in d["rows"]]
        secs = d.get("seconds")
        return cls(rows=rows, seconds=float("nan") if secs is None else float(secs))

    @classmethod
    def concat(cls, tables: Sequence["EvalTable"]) -> "EvalTable":
        rows = [r for t in tables for r in t.rows]
        secs = [t.seconds for t in tables if t.seconds is not None and np.isfinite(t.seconds)]
        return cls(rows=rows, seconds=float(sum(secs)) if secs else float("nan"))

    def __str__(self) -> str:
        if not self.rows:
            return "(empty evaluation table)"
        multi = any(r.get("seeds", 1) > 1 for r in self.rows)
        cols = [c for c in _COLUMNS if any(r.get(f"{c[1]}_mean") is not None for r in self.rows)]
        head = ["method", "p(aggr)", "layout", "peds", "manip"] + [c[0] for c in cols] + ["episodes"]
        body = []
        for r in self.rows:
            line = [str(r["method"]), f"{r['p_aggressive']:.2f}", r["layout"], "yes" if r["pedestrians"] else "no",
                    r["manipulate"]]
            for _, m, fmt in cols:
                mean, std = r.get(f"{m}_mean"), r.get(f"{m}_std")
                if mean is None:
                    line.append("-")
                elif not np.isfinite(mean):
                    line.append("nan")
                else:
                    line.append(fmt.format(mean) + (("±" + fmt.format(std)) if multi and std is not None
                                                    and np.isfinite(std) else ""))
            line.append(f"{r['episodes']}x{r.get('seeds', 1)}")
            body.append(line)
        widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
        fmt_line = lambda cells: "  ".join(c.ljust(w) if i < 5 else c.rjust(w) for i, (c, w) in
                                            enumerate(zip(cells, widths)))
        lines = [fmt_line(head), "  ".join("-" * w for w in widths)] + [fmt_line(b) for b in body]
        seeds = sorted({r.get("seeds", 1) for r in self.rows})
        note = (f"{'/'.join(map(str, seeds))} seed(s) per method" + (" (mean ± std over seeds)" if multi else "")
                + "; rates sum to one; TTC over completed episodes")
        if self.seconds is not None and np.isfinite(self.seconds):
            note += f"; evaluated in {self.seconds:.1f} s"
        return "\n".join(lines + [note])

    __repr__ = __str__


def _restore_row(row: dict) -> dict:
    """A JSON row back to Python: a metric the method has (it has per-seed values) but that was
    ``nan`` comes back as ``nan``; metrics the method does not have stay ``None``."""
    out = dict(row)
    per_seed = out.get("per_seed") or {}
    out["per_seed"] = {m: [float("nan") if v is None else v for v in vals] for m, vals in per_seed.items()}
    for m in METRICS:
        for stat in ("mean", "std"):
            k = f"{m}_{stat}"
            if out.get(k) is None and m in per_seed:
                out[k] = float("nan")
    return out


# ================================================================================================
# eval.json
# ================================================================================================

def eval_json_path(run_dir: str) -> str:
    return os.path.join(run_dir, "eval.json")


def read_eval_json(run_dir: str) -> dict:
    """``{setting_key: row}`` stored in ``<run_dir>/eval.json`` (empty if none or unreadable)."""
    path = eval_json_path(run_dir)
    if not os.path.exists(path):
        return {}
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def write_eval_json(table: EvalTable, run_dir: str) -> str:
    """Merge ``table``'s rows into ``<run_dir>/eval.json`` under their :func:`setting_key`s, so
    evaluations of other settings are kept; written atomically."""
    data = read_eval_json(run_dir)
    for r in table.rows:
        data[setting_key(r)] = _clean({**r, "seconds": table.seconds})
    path = eval_json_path(run_dir)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True)
    os.replace(tmp, path)
    return path


def cached_rows(run_dir: str, settings: Sequence[dict]) -> list[dict] | None:
    """Rows of ``eval.json`` for all ``settings`` (dicts with the :func:`setting_key` fields),
    or ``None`` when one is missing or was computed from an older checkpoint."""
    data = read_eval_json(run_dir)
    try:
        step = checkpoint.latest_step(os.path.join(run_dir, "checkpoints"))
    except Exception:
        return None
    rows = []
    for s in settings:
        r = data.get(setting_key(s))
        if r is None or r.get("checkpoint_step") != step:
            return None
        rows.append({**_restore_row(r), "method": os.path.basename(os.path.normpath(run_dir))})
    return rows


# ================================================================================================
# PICTURES
# ================================================================================================

def _labels(p_cons, w, present, has_isi, has_is):
    out = []
    for i in range(len(present)):
        if not present[i]:
            out.append("")
            continue
        parts = []
        if has_isi:
            parts.append(f"{p_cons[i]:.2f}")
        if has_is:
            parts.append(f"{w[i]:.2f}")
        out.append(" | ".join(parts))
    return out


def _legend(has_isi, has_is):
    parts = (["p(conservative)"] if has_isi else []) + (["interactivity"] if has_is else [])
    return " | ".join(parts)


def render(result, k: int = 4, out_dir: str | None = None, p_aggressive: float | None = None,
           layout: str | None = None, pedestrians: bool = True, manipulate: str = "none", key=None,
           seed: int = 0, every: int = 5, greedy: bool = True) -> dict:
    """Render the first ``k`` fixed evaluation scenarios of one seed.

    Writes ``out_dir/scenario_XXX/frame_TTT.png`` every ``every`` steps until the episode ends,
    ``out_dir/scenario_XXX.gif`` and ``out_dir/four_frames.png`` (four evenly spaced frames of
    the first scenario, like the paper's Fig. 11). Surrounding vehicles are coloured by their
    true trait; each is labelled ``"p_cons | w"``: the inferred probability of being
    conservative and its interactivity score (only what the method has). ``out_dir`` defaults to
    ``<run_dir>/frames``. Returns ``{"frames": [...], "gifs": [...], "figure": path, "outcomes": [...]}``.
    """
    from PIL import Image

    from jaxnav.sim import render as rnd

    _check_args(1, layout, manipulate, None, None)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k (scenarios to render) must be >= 1, got {k!r}")
    if int(every) < 1:
        raise ValueError(f"every must be >= 1, got {every!r}")
    ps = _check_p(p_aggressive)
    if ps is not None and len(ps) != 1:
        raise ValueError("render takes a single p_aggressive value")
    result = load(result)
    cfg = result.cfg
    layout = cfg.layout if layout is None else layout
    if manipulate != "none" and cfg.test_states() != "inferred":
        raise ValueError(f"manipulate={manipulate!r} needs a method whose policy reads inferred internal states")
    base = _env_params(cfg, layout, pedestrians)
    if ps is not None:
        base = base.replace(p_aggressive=ps[0])
    env_params = jax.tree.map(jnp.asarray, base)
    num_seeds = int(np.asarray(jax.tree.leaves(result.params)[0]).shape[0])
    if not 0 <= int(seed) < num_seeds:
        raise ValueError(f"seed must be an index in [0, {num_seeds}), got {seed!r}")
    params = jax.tree.map(lambda x: np.asarray(x)[int(seed)], result.params)
    cf_params = result.cf_params if cfg.uses_counterfactual else None
    fn = _compiled_trace(_norm_cfg(cfg), layout, manipulate, bool(greedy), int(np.asarray(base.max_steps)))
    _, trace = fn(params, cf_params, env_params, scenario_keys(int(k), key), jnp.asarray(-1, jnp.int32))
    trace = jax.tree.map(np.asarray, trace)                                    # [K, T, ...]

    out_dir = out_dir or os.path.join(result.run_dir or ".", "frames")
    os.makedirs(out_dir, exist_ok=True)
    has_isi, has_is = cfg.uses_isi_head, cfg.interactivity
    n = cfg.n_vehicles
    frames, gifs, outcomes, first = [], [], [], None
    for i in range(int(k)):
        done = trace["done"][i]
        t_end = int(np.argmax(done)) if done.any() else done.shape[0] - 1
        outcome = ("completed" if trace["goal"][i, t_end] else "collision" if trace["collision"][i, t_end]
                   else "timeout")
        outcomes.append(dict(scenario=i, outcome=outcome, seconds=(t_end + 1) * L.DT))
        sdir = os.path.join(out_dir, f"scenario_{i:03d}")
        os.makedirs(sdir, exist_ok=True)
        steps = list(range(0, t_end + 1, every))
        if steps[-1] != t_end:
            steps.append(t_end)
        images = []
        for t in steps:
            st = rnd.unstack(jax.tree.map(lambda x: x[i], trace["state"]), t)
            labels = _labels(trace["p_conservative"][i, t], trace["w"][i, t, 1:1 + n],
                             np.asarray(st.vehicles.active), has_isi, has_is)
            title = f"{method_name(result)}  scenario {i}  t = {t * L.DT:.1f} s"
            if t == t_end:
                title += f"  ({outcome})"
            path = os.path.join(sdir, f"frame_{t:03d}.png")
            img = rnd.render_state(st, path, layout, labels=labels, title=title, size=4.0)
            images.append(Image.fromarray(img))
            frames.append(path)
        gif = os.path.join(out_dir, f"scenario_{i:03d}.gif")
        images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 * every * L.DT),
                       loop=0)                                           # real time
        gifs.append(gif)
        if first is None:
            first = (t_end, i, outcome)
    figure = _four_panel(result, trace, first, layout, has_isi, has_is, os.path.join(out_dir, "four_frames.png"))
    return {"frames": frames, "gifs": gifs, "figure": figure, "outcomes": outcomes, "dir": out_dir}


def _four_panel(result, trace, first, layout, has_isi, has_is, path):
    from jaxnav.sim import render as rnd

    plt, _ = rnd._mpl()
    t_end, i, outcome = first
    n = result.cfg.n_vehicles
    ts = sorted(set(int(round(x)) for x in np.linspace(0, t_end, 4)))
    fig, axes = plt.subplots(1, len(ts), figsize=(4 * len(ts), 4.3), dpi=100)
    axes = np.atleast_1d(axes)
    for j, (ax, t) in enumerate(zip(axes, ts)):
        st = rnd.unstack(jax.tree.map(lambda x: x[i], trace["state"]), t)
        labels = _labels(trace["p_conservative"][i, t], trace["w"][i, t, 1:1 + n],
                         np.asarray(st.vehicles.active), has_isi, has_is)
        rnd.draw_state(ax, st, layout, labels=labels, title=f"({'abcd'[j]}) t = {t * L.DT:.1f} s")
    legend = _legend(has_isi, has_is)
    fig.suptitle(f"{method_name(result)}: scenario {i} ({outcome})" + (f"; labels: {legend}" if legend else "")
                 + "; green conservative, red aggressive (true traits)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# ``jaxnav.evaluate`` is both this module and the function: importing the submodule rebinds the
# package attribute to the module, so the module itself is made callable (= :func:`evaluate`).
class _CallableModule(types.ModuleType):
    def __call__(self, *args, **kwargs):
        return evaluate(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
