"""Scripted policies and planners (:mod:`jaxnav.policies`) on the fixed evaluation scenarios, as
rows of the same :class:`~jaxnav.evaluate.table.EvalTable` as a trained method's.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.evaluate.checks import check_args, check_p
from jaxnav.evaluate.metrics import METRICS, reduce_metrics
from jaxnav.evaluate.scenarios import SWEEP_AXIS, in_chunks, queue_slots, run_scenarios
from jaxnav.evaluate.table import EvalTable
from jaxnav.policies import INFERS, MOTION, POLICIES, PolicyOptions, belief, make_policy, model_params, no_extras
from jaxnav.sim import make
from jaxnav.sim.scenarios import batched_params, eval_key, scenario_keys, with_pedestrians


@functools.lru_cache(maxsize=32)
def compiled_policy(name: str, layout: str, n_vehicles: int, n_pedestrians: int, options: PolicyOptions,
                    max_steps: int, slots: int | None = None):
    """jit(vmap_p(run)): (env_params [P], keys [B]) -> per-episode stats [P, B]; ``slots``: the
    work queue's environments (:func:`~jaxnav.evaluate.scenarios.run_queued`; ``None``: none)."""
    run = _policy_scenarios(name, layout, n_vehicles, n_pedestrians, options, max_steps, slots, trace=False)
    return jax.jit(jax.vmap(lambda e, k: run(e, k)[0], in_axes=(0, None), axis_name=SWEEP_AXIS))


@functools.lru_cache(maxsize=8)
def compiled_policy_trace(name: str, layout: str, n_vehicles: int, n_pedestrians: int, options: PolicyOptions,
                          max_steps: int):
    """jit(run): (one EnvParams, keys [B]) -> (per-episode stats [B], per-step trace [B, T])
    (:func:`~jaxnav.evaluate.scenarios.run_scenarios` with ``trace``; no work queue)."""
    return jax.jit(_policy_scenarios(name, layout, n_vehicles, n_pedestrians, options, max_steps, None, trace=True))


def _policy_scenarios(name, layout, n_vehicles, n_pedestrians, options, max_steps, slots, trace):
    """``run(env_params, keys) -> (stats, trace | None)`` of scripted policy ``name``."""
    env = make(layout, n_vehicles=n_vehicles, n_pedestrians=n_pedestrians)

    def step_record(ob, action, extras, result):
        rec = {k: extras[k] for k in ("trait_correct", "intention_correct")} if name in INFERS else no_extras(n_vehicles)
        if options.manipulate != "none":
            rec.update(flip_eligible=extras["flip_eligible"], flipped=extras["flipped"])
        return rec

    def run(env_params, keys):
        policy, privileged = make_policy(name, env, env_params, options)
        b = keys.shape[0]
        if name in MOTION:
            carry0 = belief.initial_carry(env, model_params(name, env_params, options), b)
        elif options.manipulate != "none":
            # the flip draws' key, constant over a scenario: the one a learned method's flips use
            carry0 = jax.vmap(lambda k: jax.random.fold_in(k, 2 ** 31 - 1))(keys)
        else:
            carry0 = jnp.zeros((b,), jnp.int32)
        return run_scenarios(env, policy, carry0, env_params, keys, max_steps, horizon=1, step_record=step_record,
                             privileged=privileged, slots=slots, trace=trace, decision_interval=options.decision_interval,
                             sweep_axis=None if trace else SWEEP_AXIS)

    return run


def evaluate_policy(name: str, episodes: int = 1000, p_aggressive=None, layout: str = "four_way",
                    pedestrians: bool | None = None, env_params=None, key=None, batch_size: int | None = None,
                    n_vehicles: int = 8, n_pedestrians: int = 4, options: PolicyOptions = PolicyOptions(),
                    devices: str | int = 1, slots: int | str | None = "auto") -> EvalTable:
    """Evaluate scripted policy ``name`` on the fixed scenarios (the same keys as
    :func:`jaxnav.evaluate`), one row per ``p_aggressive`` value.

    ``env_params`` defaults to the layout's defaults; ``pedestrians`` (``True`` / ``False``)
    overrides its ``pedestrians``, ``None`` keeps it; ``p_aggressive`` (one value or a list)
    overrides its ``p_aggressive``. Prediction metrics are ``None`` (a scripted
    policy has no heads), and so are the inference metrics except for ``planner_motion``'s
    filter. ``devices`` splits the scenarios over a device
    mesh and ``slots`` sets the work queue as for :func:`jaxnav.evaluate`. Raises ``ValueError`` for an unknown policy or
    layout, a probability outside [0, 1] or a bad episode count.
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose one of {list(POLICIES)}")
    check_args(episodes, layout, "none", batch_size, None)
    ps = check_p(p_aggressive)
    t0 = time.perf_counter()
    if env_params is None:
        env_params = make(layout, n_vehicles=n_vehicles, n_pedestrians=n_pedestrians).default_params
    base = with_pedestrians(env_params, pedestrians)
    if ps is None:
        ps = [float(np.asarray(base.p_aggressive))]
    batched = batched_params(base, ps)
    fn = compiled_policy(name, layout, int(n_vehicles), int(n_pedestrians), options, int(np.asarray(base.max_steps)),
                         queue_slots(slots, episodes, batch_size, devices))
    _, key_repr = eval_key(key)
    keys = scenario_keys(episodes, key)
    stats = jax.tree.map(lambda x: x[:, None], in_chunks(lambda k: fn(batched, k), keys, batch_size, devices))   # [P, 1, E]
    metrics = reduce_metrics(stats)
    seconds = time.perf_counter() - t0
    rows = []
    for i, p in enumerate(ps):
        row = dict(method=name, p_aggressive=p, layout=layout, pedestrians=bool(base.pedestrians),
                   manipulate=options.manipulate,
                   episodes=int(episodes), seeds=1, greedy=True, eval_key=key_repr, checkpoint_step=None,
                   policy_options=dataclasses.asdict(options))
        per_seed = {}
        for m in METRICS:
            if m in ("ade", "fde") or (m == "flip_frac" and options.manipulate == "none") or (name not in INFERS and m in (
                    "trait_acc", "intention_acc", "trait_acc_near", "intention_acc_near")):
                row[f"{m}_mean"] = row[f"{m}_std"] = None
                continue
            v = float(np.asarray(metrics[m][i]).reshape(-1)[0])
            row[f"{m}_mean"], row[f"{m}_std"] = v, 0.0
            per_seed[m] = [v]
        row["per_seed"] = per_seed
        rows.append(row)
    return EvalTable(rows=rows, seconds=seconds, episode_stats=stats)
