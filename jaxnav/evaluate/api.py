"""``evaluate(result, ...)``: a trained method on the fixed scenarios, one table row per
setting; the argument checks and the run loading it shares with :func:`~jaxnav.evaluate.render`.

Metrics are computed per seed, then reported as mean and std over seeds (see
:mod:`jaxnav.evaluate.metrics`). All values of ``p_aggressive`` are evaluated in one compiled
call, vmapped over a batch of :class:`jaxnav.EnvParams` (as well as over scenarios).
"""

from __future__ import annotations

import os
import time
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import checkpoint
from jaxnav.evaluate.metrics import METRICS, reduce_metrics
from jaxnav.evaluate.scenarios import (batched_params, compiled_method, eval_env_params, eval_key,
                                       in_chunks, queue_slots, scenario_keys)
from jaxnav.evaluate.checks import check_args, check_manipulation, check_p  # noqa: F401 (re-exported)
from jaxnav.evaluate.table import EvalTable
from jaxnav.learn.rundir import TrainResult, compiled_config, load_run
from jaxnav.learn.variants import FLIPS


def load(result_or_run_dir):
    """A :class:`~jaxnav.learn.run.TrainResult` as is, or the run in a directory. Anything wrong
    with a directory (missing, no config, no or corrupt checkpoint) is a
    :class:`jaxnav.checkpoint.CheckpointError` naming the path."""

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


def one_world(result, p_aggressive, layout: str | None, pedestrians: bool | None, who: str):
    """The loaded run and the single evaluation world that :func:`~jaxnav.evaluate.render` and
    :func:`~jaxnav.evaluate.paired.paired` trace it in: ``(result, layout, env_params)``, the
    layout defaulting to the training one and ``p_aggressive`` (at most one value, else a
    ``ValueError`` naming ``who``) overriding the evaluation world's."""
    ps = check_p(p_aggressive)
    if ps is not None and len(ps) != 1:
        raise ValueError(f"{who} takes a single p_aggressive value")
    result = load(result)
    layout = result.cfg.world.layout if layout is None else layout
    base = eval_env_params(result.cfg, layout, pedestrians)
    if ps is not None:
        base = base.replace(p_aggressive=ps[0])
    return result, layout, jax.tree.map(jnp.asarray, base)


def checkpoint_step(result) -> int | None:
    """The checkpoint a result's params came from (``result.step`` when it was loaded from one,
    else the run directory's newest, else the last update trained)."""
    if getattr(result, "step", None) is not None:
        return int(result.step)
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
    return result.cfg.run.name


def evaluate(result, episodes: int = 1000, p_aggressive=None, layout: str | None = None,
             pedestrians: bool | None = None, manipulate: str = "none", key=None, batch_size: int | None = None,
             seeds: Sequence[int] | None = None, greedy: bool = True, action_override: int | None = None,
             devices: str | int = 1, slots: int | str | None = "auto") -> "EvalTable":
    """Evaluate a trained method on ``episodes`` fixed scenarios (module doc).

    Args:
      result: a :class:`~jaxnav.learn.run.TrainResult` or a run directory (``runs/<name>``).
      episodes: number of fixed scenarios (the paper uses 1000).
      p_aggressive: one probability or a list (a robustness sweep, all values in one compiled
        call, one table row each); ``None``: the training value.
      layout: ``"four_way"`` or ``"t_junction"`` (transfer test with the T-junction's own
        defaults: conservative drivers always yield, aggressive never, no pedestrians); ``None``:
        the training layout.
      pedestrians: ``False`` evaluates in a world without pedestrians, ``True`` with them;
        ``None``: as the evaluation world has it (the training world on the training layout,
        else the layout's defaults — the T-junction has none, as in §VIII-D).
      manipulate: ``"none"``, ``"cons2aggr"`` or ``"aggr2cons"`` (§VIII-C): flip the inferred
        trait the policy reads with probability 0.5 — one draw per vehicle slot per scenario, so a
        flipped vehicle stays flipped (methods with inferred test states); ``"yield2not"`` /
        ``"not2yield"``: the same for the intention the policy reads, true (ISI(GT)) or inferred; ``"hide_intention"``
        or ``"hide_trait"``: replace that state of the (true or inferred) states the policy
        reads by a draw from its conditional given the other, one draw per slot per scenario
        (:func:`jaxnav.learn.variants.hide_states`): what the state is worth to the policy;
        ``"true_states"``: a policy that reads inferred states reads the true ones instead (its
        driving with a perfect inference; the inference metrics still score its inference head).
      key: the evaluation key (int seed or PRNG key); default :data:`DEFAULT_EVAL_KEY`.
      batch_size: scenarios per compiled call (default: all); results do not depend on it.
      seeds: which of the run's seeds to evaluate (default: all).
      greedy: act with the most likely action (default) instead of sampling.
      action_override: always take this action instead of the policy's (0 = stay parked); the
        networks still run, so the inference metrics stay meaningful. For tests and baselines.
      devices: ``"all"`` or a number: split the scenarios over a device mesh (the metrics are
        those of one device; see :func:`~jaxnav.evaluate.scenarios.in_chunks`).
      slots: ``"auto"`` (default) runs each chunk of scenarios as a work queue on an eighth as
        many environments, each taking the next scenario when its episode ends
        (:func:`~jaxnav.evaluate.scenarios.run_queued`); a number sets the environments; ``None``
        simulates every scenario for the whole episode length, finished ones masked. The
        results are the same either way, up to float rounding (every scenario keeps its keys);
        on one device only.

    Returns:
      an :class:`EvalTable` (``print`` it); ``table.seconds`` is the wall time taken.

    Raises:
      ValueError: a probability outside [0, 1] (naming ``p_aggressive``), a bad ``slots``, an unknown layout or
        manipulation, a manipulation for a method whose policy does not read inferred states.
      jaxnav.checkpoint.CheckpointError: a missing or damaged run directory (naming the path).
    """

    t0 = time.perf_counter()
    check_args(episodes, layout, manipulate, batch_size, action_override)
    ps = check_p(p_aggressive)
    result = load(result)
    cfg = result.cfg
    layout = cfg.world.layout if layout is None else layout
    spec = cfg.spec
    check_manipulation(manipulate, spec, f"{method_name(result)} has isi={cfg.method.isi!r}")
    base = eval_env_params(cfg, layout, pedestrians)
    if ps is None:
        ps = [float(np.asarray(base.p_aggressive))]
    env_params = batched_params(base, ps)
    seed_idx = _seed_indices(result, seeds)
    max_steps = int(np.asarray(base.max_steps))
    fn = compiled_method(compiled_config(cfg), layout, manipulate, bool(greedy), max_steps,
                         queue_slots(slots, episodes, batch_size, devices))
    override = jnp.asarray(-1 if action_override is None else int(action_override), jnp.int32)
    _, key_repr = eval_key(key)
    keys = scenario_keys(episodes, key)
    stats = _run_seeds(result, fn, env_params, seed_idx, keys, override, batch_size, devices)   # [P, S, E]
    metrics = reduce_metrics(stats)
    seconds = time.perf_counter() - t0
    rows = []
    for i, p in enumerate(ps):
        row = _row_head(result, p, layout, bool(base.pedestrians), manipulate, episodes, len(seed_idx), greedy,
                        key_repr, action_override)
        rows.append(_with_metrics(row, metrics, i, spec, manipulate))
    return EvalTable(rows=rows, seconds=seconds, episode_stats=stats)


def _row_head(result, p, layout, pedestrians, manipulate, episodes, seeds, greedy, key_repr, action_override) -> dict:
    """A table row's description of what was evaluated (method, world, manipulation, episodes,
    seeds, greedy, key, checkpoint step; ``action_override`` when set)."""
    row: dict[str, Any] = dict(
        method=method_name(result), p_aggressive=p, layout=layout, pedestrians=pedestrians,
        manipulate=manipulate, episodes=int(episodes), seeds=seeds, greedy=bool(greedy),
        eval_key=key_repr, checkpoint_step=checkpoint_step(result))
    if action_override is not None:
        row["action_override"] = int(action_override)
    return row


def _run_seeds(result, fn, env_params, seed_idx, keys, override, batch_size, devices):
    """The episode accumulators ``[P, S, E]`` of the compiled evaluation ``fn`` for each seed of
    ``seed_idx`` on the scenarios ``keys``, in chunks of ``batch_size`` over ``devices``."""
    cf_params = result.cf_params if result.cfg.spec.counterfactual else None
    per_seed = []
    for s in seed_idx:
        params = jax.tree.map(lambda x: np.asarray(x)[s], result.params)
        per_seed.append(in_chunks(lambda k: fn(params, cf_params, env_params, k, override), keys, batch_size, devices))
    return jax.tree.map(lambda *xs: np.stack(xs, axis=1), *per_seed)


def _seed_indices(result, seeds) -> list[int]:
    """The run's seeds to evaluate: ``seeds`` checked against the seeds ``result`` holds (all by
    default); a ``ValueError`` for an index out of range or none at all."""
    num_seeds = int(np.asarray(jax.tree.leaves(result.params)[0]).shape[0])
    seed_idx = list(range(num_seeds)) if seeds is None else [int(s) for s in seeds]
    if not seed_idx or any(s < 0 or s >= num_seeds for s in seed_idx):
        raise ValueError(f"seeds must be indices in [0, {num_seeds}), got {seeds!r}")
    return seed_idx


def _with_metrics(row: dict, metrics: dict, i: int, spec, manipulate: str) -> dict:
    """``row`` with ``<metric>_mean`` / ``_std`` over the seeds (finite values) of every metric
    of :data:`METRICS` (``metrics[name][i]``: world ``i``'s ``[S]``) and ``per_seed``; a
    metric the method does not have (inference without an ISI head, ADE/FDE without a TP head,
    ``flip_frac`` without a flip) is ``None``."""
    per_seed = {}
    for m in METRICS:
        if m in ("trait_acc", "intention_acc", "trait_acc_near", "intention_acc_near") and not spec.isi_head:
            v = None
        elif m in ("ade", "fde") and not spec.tp_head:
            v = None
        elif m == "flip_frac" and manipulate not in FLIPS:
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
    return row
