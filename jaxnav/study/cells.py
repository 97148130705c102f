"""Running a study's cells: train (resuming), evaluate every test condition, write the cell's
summary under ``results/<tier>/cells/`` (atomically); the scripted baselines likewise.

A summary is a small JSON file that survives the machine (``runs/`` does not): the cell's
config, the git commit, the evaluation rows per seed, points of the learning curve, wall time,
peak memory (resident set, sampled) and the hardware. The report is generated from these files
alone (:mod:`jaxnav.study.report`).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import time

import jax
import numpy as np

from jaxnav import checkpoint
from jaxnav.evaluate import evaluate, render
from jaxnav.evaluate.baselines import evaluate_policy
from jaxnav.evaluate.paired import paired
from jaxnav.evaluate.metrics import METRICS
from jaxnav.files import atomic_write
from jaxnav.learn import distribute
from jaxnav.learn.run import train
from jaxnav.policies import INTENTION_FLIPS, MANIPULABLE, PolicyOptions
from jaxnav.study.spec import Cell, Plan

SCHEMA = 1
CURVE_POINTS = 200
ROW_FIELDS = ("method", "p_aggressive", "layout", "pedestrians", "manipulate", "episodes", "seeds", "checkpoint_step")


def cell_path(results_dir: str, name: str) -> str:
    return os.path.join(results_dir, "cells", f"{name}.json")


def read_summary(results_dir: str, name: str) -> dict | None:
    path = cell_path(results_dir, name)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def is_finished(results_dir: str, name: str) -> bool:
    """A cell whose summary says ``done`` (a failed one is tried again)."""
    s = read_summary(results_dir, name)
    return s is not None and s.get("status") == "done"


def git_commit(root: str | None = None) -> str:
    """``HEAD``'s commit, with ``+dirty`` when the work tree has uncommitted changes outside
    ``results/`` (the study's own output does not change what computed it); ``unknown`` outside a
    git checkout. ``root``: the checkout (default: the one this package is in)."""
    root = root or os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)results"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


#: the commit of the code this process runs: :func:`git_commit` when the study package was
#: imported (the modules are loaded then, so later edits of the checkout do not change what a
#: running study computes, and a summary written hours later still names the code that wrote it)
RUNNING_COMMIT = git_commit()


def hardware() -> dict:
    """The machine a summary was measured on."""
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "devices": sorted({d.device_kind for d in jax.devices()}),
            "device_count": jax.device_count(), "jax": jax.__version__}


class PeakMemory:
    """The process's peak resident set size (MiB) while the block runs, sampled every 0.2 s
    from ``/proc/self/status`` (``VmRSS``); ``None`` where that file does not exist."""

    def __enter__(self):
        self.peak, self._stop = None, threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _read(self):
        try:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        return int(line.split()[1]) / 1024.0
        except OSError:
            return None

    def _sample(self):
        while not self._stop.is_set():
            v = self._read()
            if v is not None:
                self.peak = v if self.peak is None else max(self.peak, v)
            self._stop.wait(0.2)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        return False


def _row(r: dict) -> dict:
    """An :class:`~jaxnav.evaluate.table.EvalTable` row as stored: its setting, each metric's
    mean and std over seeds, and the per-seed values."""
    out = {k: r.get(k) for k in ROW_FIELDS}
    for m in METRICS:
        for s in ("mean", "std"):
            v = r.get(f"{m}_{s}")
            out[f"{m}_{s}"] = None if v is None or not np.isfinite(v) else float(v)
    out["per_seed"] = {m: [None if not np.isfinite(v) else float(v) for v in vals]
                       for m, vals in (r.get("per_seed") or {}).items()}
    return out


def _curve(rows: list[dict], seeds: int) -> dict:
    """Up to :data:`CURVE_POINTS` evenly spaced points of the training curve (the last included)."""
    if not rows:
        return {"env_steps": [], "completion_rate": [], "timeout_rate": [], "collision_rate": [], "per_seed": []}
    idx = sorted(set(np.linspace(0, len(rows) - 1, min(CURVE_POINTS, len(rows))).round().astype(int).tolist()))
    pick = [rows[i] for i in idx]
    return {"env_steps": [int(r["env_steps"]) for r in pick],
            **{k: [float(r[k]) for r in pick] for k in ("completion_rate", "timeout_rate", "collision_rate")},
            "per_seed": [[float(r[f"completion_rate_seed{s}"]) for r in pick] for s in range(seeds)]}


def _write(results_dir: str, name: str, summary: dict) -> str:
    path = cell_path(results_dir, name)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with atomic_write(path) as f:
        json.dump(summary, f, indent=1, sort_keys=True)
        f.write("\n")
    return path


CLOCK_FILE = "study_clock.json"


def earlier_training(run_dir: str) -> tuple[float, int]:
    """``(seconds, processes)`` that earlier, interrupted processes spent training the cell whose
    run directory is ``run_dir``, up to the last chunk each one saved (``run_dir/study_clock.json``,
    written after every chunk); ``(0.0, 0)`` when the run directory has no complete checkpoint
    to resume (:func:`jaxnav.checkpoint.all_steps`, what training resumes from)."""
    path = os.path.join(run_dir, CLOCK_FILE)
    if not checkpoint.all_steps(os.path.join(run_dir, "checkpoints")) or not os.path.exists(path):
        return 0.0, 0
    with open(path) as f:
        clock = json.load(f)
    return float(clock["train_seconds"]), int(clock["processes"])


def resume_update(cell: Cell) -> int:
    """The update ``cell``'s training resumes from: its run directory's newest complete
    checkpoint (``0``: it starts afresh)."""
    steps = checkpoint.all_steps(os.path.join(cell.cfg.run.run_dir, cell.cfg.run.name, "checkpoints"))
    return steps[-1] if steps else 0


def run_cell(cell: Cell, plan: Plan, results_dir: str, quiet: bool = True, on_chunk=None) -> dict:
    """Train ``cell`` (resuming its run directory), evaluate it on each of its test conditions,
    and write its summary. Training that goes non-finite (``FloatingPointError``, naming the
    updates) is recorded as a failed summary and returned, not raised; an interrupt
    (``KeyboardInterrupt``) propagates, and running the cell again resumes from its newest
    checkpoint.

    The summary's ``train_seconds`` add up every process that trained the cell (an interrupted
    one counted to its last saved chunk, see :func:`earlier_training`), ``train_processes`` says
    how many; ``eval_seconds`` are the last process's, ``wall_seconds`` the sum of the two."""
    cfg = cell.cfg
    base = {"schema": SCHEMA, "cell": cell.name, "tier": plan.tier, "method": cfg.label,
            "config_path": cell.config_path, "config": cfg.to_dict(), "git_commit": RUNNING_COMMIT,
            "hardware": hardware(), "env_steps": cell.env_steps}
    run_dir = os.path.join(cfg.run.run_dir, cfg.run.name)
    before, processes = earlier_training(run_dir)
    t0 = time.perf_counter()

    def chunk(done, rows):
        if distribute.is_main():
            with atomic_write(os.path.join(run_dir, CLOCK_FILE)) as f:
                json.dump({"train_seconds": before + time.perf_counter() - t0, "processes": processes + 1}, f)
        if on_chunk is not None:
            on_chunk(done, rows)

    with PeakMemory() as mem:
        try:
            result = train(cfg, resume=True, quiet=quiet, on_chunk=chunk)
        except FloatingPointError as e:
            spent = before + time.perf_counter() - t0
            summary = {**base, "status": "failed", "error": str(e), "train_seconds": spent,
                       "train_processes": processes + 1, "wall_seconds": spent, "peak_rss_mib": mem.peak}
            _write(results_dir, cell.name, summary)
            return summary
        t_train = time.perf_counter() - t0
        evals = {}
        for test in cell.tests:
            table = evaluate(result, episodes=plan.episodes, p_aggressive=list(test.p_aggressive),
                             layout=test.layout, pedestrians=test.pedestrians, manipulate=test.manipulate)
            evals[test.name] = [_row(r) for r in table.rows]
        figure = _figure(result, cell.name, results_dir) if cell.name in plan.render else None
    t_eval = time.perf_counter() - t0 - t_train
    summary = {**base, "status": "done", "error": None, "train_seconds": before + t_train,
               "train_processes": processes + 1, "figure": figure, "eval_seconds": t_eval,
               "wall_seconds": before + t_train + t_eval,
               "peak_rss_mib": mem.peak, "curve": _curve(result.metrics, cfg.run.num_seeds), "eval": evals}
    _write(results_dir, cell.name, summary)
    return summary


PAIRED_AGAINST = "planner_motion"
PAIRED_P = (0.5, 0.9)


def paired_summary(result, episodes: int) -> dict:
    """A trained cell's episodes paired with :data:`PAIRED_AGAINST`'s on ``episodes`` fixed
    scenarios at each p(Aggressive) of :data:`PAIRED_P` (:func:`jaxnav.evaluate.paired.paired`,
    every seed): ``{"against", "0.5": tables, "0.9": tables}``, where the learner loses."""
    out = {"against": PAIRED_AGAINST}
    for p in PAIRED_P:
        out[f"{p:g}"] = paired(result, against=PAIRED_AGAINST, episodes=episodes, p_aggressive=p).tables()
    return out


def add_paired(cell: Cell, plan: Plan, results_dir: str) -> dict:
    """Add :func:`paired_summary` to the finished summary of ``cell`` from its run directory
    (which must still be on this machine); returns the summary. Raises ``FileNotFoundError`` for a
    cell without a finished summary or a run directory."""
    summary = read_summary(results_dir, cell.name)
    if summary is None or summary.get("status") != "done":
        raise FileNotFoundError(f"cell {cell.name!r} has no finished summary in {results_dir}")
    run_dir = os.path.join(cell.cfg.run.run_dir, cell.cfg.run.name)
    if not checkpoint.all_steps(os.path.join(run_dir, "checkpoints")):
        raise FileNotFoundError(f"cell {cell.name!r}: no run directory with checkpoints at {run_dir}")
    summary = {**summary, "paired": paired_summary(run_dir, plan.episodes)}
    _write(results_dir, cell.name, summary)
    return summary


def _figure(result, name: str, results_dir: str) -> str:
    """Four frames of the first fixed test scenario as the cell's first seed drives it, with the
    inferred states and interactivity it read (:func:`jaxnav.evaluate.render`), copied to
    ``results_dir/figures/<cell>_four_frames.png``; returns that path relative to ``results_dir``."""
    rel = os.path.join("figures", f"{name}_four_frames.png")
    with tempfile.TemporaryDirectory() as tmp:
        out = render(result, k=1, out_dir=tmp)
        os.makedirs(os.path.join(results_dir, "figures"), exist_ok=True)
        shutil.copyfile(out["figure"], os.path.join(results_dir, rel))
    return rel


BASELINES = "baselines"


def partial_path(results_dir: str, name: str) -> str:
    """Where an unfinished summary keeps what it has done so far (outside ``cells/``, which the
    report reads)."""
    return os.path.join(results_dir, "partial", f"{name}.json")


def reusable_baselines(plan: Plan, results_dir: str) -> tuple[dict, dict | None]:
    """What the tier named by ``plan.baselines_from`` has finished of the baselines, when its
    summary (``results/<that tier>/cells/baselines.json``, beside ``results_dir``) ran the same
    number of scenarios: ``(eval rows by policy and test condition, {"tier", "git_commit"})``;
    ``({}, None)`` when there is none to take. Test conditions are the spec's, shared by its
    tiers, and every tier evaluates on the same fixed scenarios, so the rows are the ones this
    tier would compute with that commit's code."""
    if plan.baselines_from is None:
        return {}, None
    other = read_summary(os.path.join(os.path.dirname(os.path.abspath(results_dir)), plan.baselines_from), BASELINES)
    if other is None or other.get("status") != "done" or other.get("episodes") != plan.episodes:
        return {}, None
    return other["eval"], {"tier": plan.baselines_from, "git_commit": other.get("git_commit")}


def baseline_tests(plan: Plan, name: str) -> list:
    """The plan's test conditions scripted policy ``name`` is evaluated on: every one without a
    manipulation, and the intention flips for the planners told the intentions."""
    return [t for t in plan.tests
            if t.manipulate == "none" or (t.manipulate in INTENTION_FLIPS and name in MANIPULABLE)]


def missing_baselines(plan: Plan, results_dir: str) -> list[str]:
    """``policy/test`` pairs the plan asks for that this tier's finished baselines summary lacks
    (all of them when there is none), or holds for other p(Aggressive) values: a policy or a test
    condition added to the spec, or a changed one."""
    done = read_summary(results_dir, BASELINES)
    rows = done["eval"] if done is not None and done.get("status") == "done" else {}
    have = lambda name, t: [r["p_aggressive"] for r in rows.get(name, {}).get(t.name, [])] == list(t.p_aggressive)
    return [f"{name}/{t.name}" for name in plan.baselines for t in baseline_tests(plan, name) if not have(name, t)]


def run_baselines(plan: Plan, results_dir: str, fresh: bool = False) -> dict:
    """The plan's scripted policies and planners on the test conditions that apply to a
    scripted ego (no manipulation; an intention flip for the planners told the intentions,
    :data:`jaxnav.policies.MANIPULABLE`), on the fixed scenarios; written as the ``baselines`` summary.
    Each finished (policy, test condition) is kept in :func:`partial_path` as it ends, so an
    interrupted run resumes after the last one (the partial file is removed at the end). With
    ``plan.baselines_from``, the rows that tier finished on as many scenarios are taken over
    (:func:`reusable_baselines`; the summary's ``reused_from`` names the tier and its commit).
    Unless ``fresh``, the rows of this tier's own finished summary are kept and only what it
    lacks (:func:`missing_baselines`) is computed; ``kept_from`` names the commit they came from."""
    t0 = time.perf_counter()
    partial = partial_path(results_dir, BASELINES)
    reused, reused_from = reusable_baselines(plan, results_dir)
    own: dict = {}
    kept, kept_from = {}, None
    finished = None if fresh else read_summary(results_dir, BASELINES)
    if finished is not None and finished.get("status") == "done" and finished.get("episodes") == plan.episodes:
        kept, kept_from = finished["eval"], finished.get("kept_from") or {"git_commit": finished.get("git_commit")}
    if os.path.exists(partial):
        with open(partial) as f:
            saved = json.load(f)
        if saved.get("episodes") == plan.episodes:
            own = saved["eval"]
    os.makedirs(os.path.dirname(partial), exist_ok=True)
    evals: dict = {}
    taken, kept_rows = [], []
    with PeakMemory() as mem:
        for name in plan.baselines:
            evals[name] = {}
            for test in baseline_tests(plan, name):
                flip = test.manipulate != "none"
                rows = kept.get(name, {}).get(test.name)
                if rows is not None and [r["p_aggressive"] for r in rows] == list(test.p_aggressive):
                    evals[name][test.name] = rows
                    kept_rows.append(f"{name}/{test.name}")
                    continue
                if test.name in own.get(name, {}):
                    evals[name][test.name] = own[name][test.name]
                    continue
                rows = reused.get(name, {}).get(test.name)
                if rows is not None and [r["p_aggressive"] for r in rows] == list(test.p_aggressive):
                    evals[name][test.name] = rows
                    taken.append(f"{name}/{test.name}")
                    continue
                table = evaluate_policy(name, episodes=plan.episodes, p_aggressive=list(test.p_aggressive),
                                        layout=test.layout or "four_way", pedestrians=test.pedestrians,
                                        options=PolicyOptions(manipulate=test.manipulate if flip else "none"))
                evals[name][test.name] = own.setdefault(name, {})[test.name] = [_row(r) for r in table.rows]
                with atomic_write(partial) as f:       # only what this tier computed
                    json.dump({"episodes": plan.episodes, "eval": own}, f, indent=1, sort_keys=True)
    summary = {"schema": SCHEMA, "cell": BASELINES, "tier": plan.tier, "status": "done", "error": None,
               "git_commit": RUNNING_COMMIT, "hardware": hardware(), "episodes": plan.episodes,
               "wall_seconds": time.perf_counter() - t0, "peak_rss_mib": mem.peak, "eval": evals,
               "reused_from": {**reused_from, "rows": sorted(taken)} if taken else None,
               "kept_from": {"git_commit": kept_from["git_commit"], "rows": sorted(kept_rows)} if kept_rows else None}
    _write(results_dir, BASELINES, summary)
    if os.path.exists(partial):
        os.remove(partial)
    if not os.listdir(os.path.dirname(partial)):
        os.rmdir(os.path.dirname(partial))
    return summary
