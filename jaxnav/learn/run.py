"""``jaxnav.train(cfg)``: the training driver around the compiled chunks.

Creates ``runs/<name>/`` with ``config.yaml``, ``metrics.csv``, ``checkpoints/``,
``counterfactual/`` (the frozen pre-trained w/o-ego predictor) and ``learning_curve.png``;
shows a progress bar; checkpoints after every chunk; resumes from the newest checkpoint (or
from an older one: ``train(cfg, from_step=N)``).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import os
import re
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from jaxnav import checkpoint
from jaxnav.config import ConfigError, TrainConfig, save_config
from jaxnav.learn import distribute
from jaxnav.learn.pretrain import pretrain_counterfactual
from jaxnav.learn.trainer import Trainer

# config keys that may change between a run and its resumption
RESUMABLE_CHANGES = {"total_env_steps", "eval_episodes", "updates_per_chunk", "devices"}


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns. ``params`` are stacked over seeds (leading axis ``num_seeds``)."""

    cfg: TrainConfig
    params: dict
    cf_params: dict
    metrics: list[dict]
    run_dir: str
    #: the checkpoint (update count) ``params`` come from
    step: int | None = None

    def seed_params(self, seed: int = 0) -> dict:
        return jax.tree.map(lambda x: x[seed], self.params)


# keys that do not change what is computed inside a compiled chunk
_NOT_COMPILED = dict(name="_", run_dir="_", total_env_steps=1, eval_episodes=0, seed=0, num_seeds=1)


def compiled_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the keys that do not change compiled code normalised, so configs that
    compute the same share one :class:`Trainer` / compiled evaluation."""
    keep = {}
    if cfg.lr_schedule == "linear" or cfg.ent_schedule == "linear":
        keep["total_env_steps"] = cfg.total_env_steps        # the schedules' length is compiled in
    return cfg.replace(**{**_NOT_COMPILED, **keep})


def get_trainer(cfg: TrainConfig) -> Trainer:
    """One :class:`Trainer` per computation per process, so repeated runs (other names, run
    directories, lengths or seeds) reuse the compiled chunks."""
    return _trainer(compiled_config(cfg))


def get_pretrainer(cfg: TrainConfig):
    return _pretrainer(compiled_config(cfg))


@functools.lru_cache(maxsize=16)
def _trainer(cfg: TrainConfig) -> Trainer:
    return Trainer(cfg)


@functools.lru_cache(maxsize=16)
def _pretrainer(cfg: TrainConfig):
    from jaxnav.learn.pretrain import Pretrainer

    return Pretrainer(cfg)


def _progress(total, desc, disable):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", unit_scale=True, disable=disable, dynamic_ncols=True,
                file=sys.stderr)


def _check_resume(cfg: TrainConfig, run_dir: str):
    path = os.path.join(run_dir, "config.yaml")
    if not os.path.exists(path):
        return
    from jaxnav.config import upgrade_legacy

    with open(path) as f:
        old = upgrade_legacy(yaml.safe_load(f) or {})
    new = cfg.to_dict()
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k) and k not in RESUMABLE_CHANGES)
    if diff:
        raise ConfigError(f"{run_dir} holds a run with a different config (keys {diff}); pick another "
                          f"'name' or delete the directory to start over")


def _zeros_template(fn, *args):
    """Zero arrays shaped like ``fn(*args)``'s outputs, without running it (restore templates)."""
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(fn, *args))


def _restore_counterfactual(cfg: TrainConfig, run_dir: str, key):
    """The run's saved counterfactual params (raises ``CheckpointError`` if there are none)."""
    template = _zeros_template(lambda k: get_pretrainer(cfg).init(k).params, key)
    return jax.tree.map(jnp.asarray, checkpoint.restore(os.path.join(run_dir, "counterfactual"), template))


def _counterfactual(cfg: TrainConfig, run_dir: str, key, quiet: bool):
    """Load the run's pre-trained counterfactual predictor, or pre-train and save it."""
    cf_dir = os.path.join(run_dir, "counterfactual")
    pt = get_pretrainer(cfg)
    if checkpoint.latest_step(cf_dir) is not None:
        return _restore_counterfactual(cfg, run_dir, key)
    distribute.barrier("jaxnav_before_pretrain")      # nobody reads a half-written one
    steps_per_it = cfg.pretrain_num_envs * cfg.pretrain_rollout_len * cfg.decision_interval
    bar = _progress(pt.num_iterations * steps_per_it, "pretrain w/o-ego predictor", quiet)
    last = {"done": 0}

    def progress(done, total, m):
        bar.update((done - last["done"]) * steps_per_it)
        last["done"] = done
        bar.set_postfix(ade=f"{m['cf_ade']:.2f}m", loss=f"{m['cf_tp_loss']:.2f}")

    params, history = pretrain_counterfactual(cfg, key, progress, pretrainer=pt)
    bar.close()
    if not all(np.isfinite(v) for m in history for v in m.values()):
        raise FloatingPointError("counterfactual pre-training produced non-finite losses; not saved")
    # every process pre-trains the same (same key, same program) on its own first device;
    # process 0 keeps it
    params = distribute.to_host(params)
    if distribute.is_main():
        checkpoint.save(cf_dir, 0, params)
    distribute.barrier("jaxnav_after_pretrain")
    return jax.tree.map(jnp.asarray, params)


def _write_metrics(path: str, rows: list[dict]):
    if not rows:
        return
    keys = list(rows[0].keys())
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    os.replace(tmp, path)


_INT = re.compile(r"[+-]?[0-9]+")


def _number(text: str) -> int | float:
    # ints were written by str(int) (update, env_steps); floats by repr(float), which always has
    # a '.', an exponent, 'nan' or 'inf': both read back to values that write the same text
    return int(text) if _INT.fullmatch(text) else float(text)


def read_metrics(path: str) -> list[dict]:
    """Rows of a run's ``metrics.csv`` as dicts of numbers: ints for the integer columns
    (``update``, ``env_steps``), floats for the rest, so rewriting them gives the same text."""
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return [{k: _number(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _rows(cfg: TrainConfig, metrics, first_update: int) -> list[dict]:
    """Per-update CSV rows from chunk metrics ``{name: [S, K]}``: seed means and per-seed rates."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    S, K = m["episodes"].shape
    rows = []
    for j in range(K):
        u = first_update + j + 1
        row = {"update": u, "env_steps": u * cfg.steps_per_update}
        eps = np.maximum(m["episodes"][:, j], 1)
        comp = m["goals"][:, j] / eps
        row["completion_rate"] = float(comp.mean())
        row["collision_rate"] = float((m["collisions"][:, j] / eps).mean())
        row["timeout_rate"] = float((m["timeouts"][:, j] / eps).mean())
        for s in range(S):
            row[f"completion_rate_seed{s}"] = float(comp[s])
        for k, v in m.items():
            row[k] = float(v[:, j].mean())
        rows.append(row)
    return rows


def _use_older_hint(e: checkpoint.CheckpointError, run_dir: str) -> checkpoint.CheckpointError:
    """``e`` (the newest checkpoint is damaged) with how to use the older intact ones."""
    if not e.intact_steps:
        return e
    n = e.intact_steps[0]
    return checkpoint.CheckpointError(
        f"{e}. To resume training from checkpoint {n}: train.py with the same config and --from-step {n} "
        f"(jaxnav.train(cfg, from_step={n})); the later checkpoints and their metrics rows are discarded. "
        f"To evaluate it: eval.py --run {run_dir} --from-step {n} (jaxnav.learn.run.load_run(run_dir, step={n})).",
        step=e.step, intact_steps=e.intact_steps)


def _check_step(name: str, step) -> None:
    if step is not None and (isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0):
        raise ValueError(f"{name} must be a checkpoint step (an update count >= 0) or None, got {step!r}")


def train(cfg: TrainConfig, resume: bool = True, quiet: bool = False, on_chunk=None,
          from_step: int | None = None) -> TrainResult:
    """Train ``cfg`` (all seeds side by side), writing ``runs/<name>/``; resumes if possible.

    Args:
      cfg: a validated :class:`TrainConfig` (see :func:`jaxnav.load_config`).
      resume: continue from the newest checkpoint of ``runs/<name>`` when there is one.
      quiet: no progress bar.
      on_chunk: optional callback ``(updates_done, rows)`` after each chunk (e.g. to stop early
        by raising ``KeyboardInterrupt`` in tests).
      from_step: resume from this checkpoint instead of the newest (e.g. when the newest is
        damaged): once it is restored, the later checkpoints are deleted and the metrics rows
        after it dropped, and training goes on from it. Needs ``resume``.

    Raises:
      jaxnav.checkpoint.CheckpointError: the checkpoint to resume from is missing or damaged
        (for a damaged newest one, the message names the older intact checkpoints).
      jaxnav.ConfigError: ``runs/<name>`` holds a run of a different config.
    """
    run_dir = os.path.join(cfg.run_dir, cfg.name)
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    trainer = get_trainer(cfg)
    trainer.placement(cfg.num_seeds)          # a batch that does not divide over the devices fails here
    main = distribute.is_main()
    quiet = quiet or not main
    if from_step is not None:
        _check_step("from_step", from_step)
        if not resume:
            raise ValueError("from_step resumes from a checkpoint; it cannot be combined with resume=False")
        if not checkpoint.all_steps(ckpt_dir):
            raise checkpoint.CheckpointError(f"from_step={from_step}: there are no checkpoints in {ckpt_dir}")
    if resume:
        _check_resume(cfg, run_dir)
    elif os.path.exists(run_dir) and main:
        import shutil

        shutil.rmtree(run_dir)
    distribute.barrier("jaxnav_run_dir")
    if main:
        os.makedirs(run_dir, exist_ok=True)
        save_config(cfg, os.path.join(run_dir, "config.yaml"))

    key = jax.random.PRNGKey(cfg.seed)
    k_cf, k_train = jax.random.split(key)
    cf_params = _counterfactual(cfg, run_dir, k_cf, quiet) if cfg.method.counterfactual else None

    seed_keys = jax.random.split(k_train, cfg.num_seeds)
    runner = trainer.init_placed(seed_keys, cf_params)
    metrics_path = os.path.join(run_dir, "metrics.csv")
    rows: list[dict] = []
    done = 0
    distribute.barrier("jaxnav_before_restore")
    if resume and checkpoint.latest_step(ckpt_dir) is not None:
        try:
            restored = checkpoint.restore(ckpt_dir, _zeros_template(lambda r: r, runner), step=from_step)
        except checkpoint.CheckpointError as e:
            raise _use_older_hint(e, run_dir) from e.__cause__
        runner = distribute.place(restored, trainer.runner_shardings(runner))
        done = int(np.asarray(restored.update).reshape(-1)[0])
        rows = [r for r in read_metrics(metrics_path) if r["update"] <= done]
        distribute.barrier("jaxnav_after_restore")
        if from_step is not None and main:
            # the run goes on from here: what came after is dropped before anything new is saved
            # (a checkpoint step cannot be overwritten); each later step is removed atomically
            # and the metrics file replaced atomically
            checkpoint.discard_after(ckpt_dir, from_step)
            _write_metrics(metrics_path, rows)

    total = cfg.num_updates
    bar = _progress(total * cfg.steps_per_update * cfg.num_seeds, f"train {cfg.name}", quiet)
    bar.update(done * cfg.steps_per_update * cfg.num_seeds)
    try:
        while done < total:
            t0 = time.perf_counter()
            runner, m = trainer.chunk_placed(runner)
            jax.block_until_ready(runner.params)
            dt = time.perf_counter() - t0
            k = cfg.updates_per_chunk
            new_rows = _rows(cfg, distribute.to_host(m), done)
            bad = sorted({key for r in new_rows for key, v in r.items() if not np.isfinite(v)})
            if bad:
                raise FloatingPointError(
                    f"non-finite training metrics {bad} in updates {done + 1}..{done + k}; nothing of this "
                    f"chunk was saved (the newest good checkpoint is in {ckpt_dir})")
            done += k
            rows.extend(new_rows)
            host_runner = distribute.to_host(runner)
            if main:
                checkpoint.save(ckpt_dir, done, host_runner)
                _write_metrics(metrics_path, rows)
            distribute.barrier("jaxnav_chunk")
            steps = k * cfg.steps_per_update * cfg.num_seeds
            last = new_rows[-1]
            post = {"sps": f"{steps / dt:,.0f}", "done": f"{last['completion_rate']:.2f}",
                    "coll": f"{last['collision_rate']:.2f}", "v_loss": f"{last['value_loss']:.3f}"}
            if "trait_acc" in last:
                post["trait"] = f"{last['trait_acc']:.2f}"
            if "ade" in last:
                post["ade"] = f"{last['ade']:.2f}"
            bar.set_postfix(post)
            bar.update(steps)
            if on_chunk is not None:
                on_chunk(done, rows)
    except KeyboardInterrupt:
        bar.close()
        print(f"\ninterrupted after {done} updates; the newest checkpoint is in {ckpt_dir} "
              f"(run the same command again to resume)", file=sys.stderr)
        raise
    bar.close()
    if main:
        try:
            from jaxnav.plots import learning_curve

            learning_curve(rows, os.path.join(run_dir, "learning_curve.png"), title=cfg.name)
        except Exception as e:  # plotting must never lose a finished run
            print(f"warning: could not draw the learning curve: {e}", file=sys.stderr)
    params = distribute.to_host(runner.params)
    return TrainResult(cfg=cfg, params=params, cf_params=cf_params, metrics=rows, run_dir=run_dir, step=done)


def load_run_config(run_dir: str) -> TrainConfig:
    """The config of the run in ``run_dir``; a ``CheckpointError`` naming the path if there is
    no such run directory or its ``config.yaml`` is missing or invalid."""
    from jaxnav.config import from_dict, upgrade_legacy

    cfg_path = os.path.join(run_dir, "config.yaml")
    if not os.path.isdir(run_dir):
        raise checkpoint.CheckpointError(f"no run directory at {run_dir}")
    if not os.path.exists(cfg_path):
        raise checkpoint.CheckpointError(f"{run_dir} has no config.yaml: not a jaxnav run directory")
    try:
        with open(cfg_path) as f:
            return from_dict(upgrade_legacy(yaml.safe_load(f) or {}))
    except (ConfigError, yaml.YAMLError) as e:
        raise checkpoint.CheckpointError(f"{cfg_path} is not a valid config: {e}") from e


def load_run(run_dir: str, step: int | None = None) -> TrainResult:
    """Load a trained run: config, checkpoint ``step`` (default: the newest), counterfactual
    params and the metrics rows up to that checkpoint.

    Raises :class:`jaxnav.checkpoint.CheckpointError` naming the path when the directory, its
    config or the checkpoint is missing or damaged; for a damaged newest checkpoint the message
    names the older intact ones (load one with ``step=N``)."""
    _check_step("step", step)
    cfg = load_run_config(run_dir)
    trainer = get_trainer(cfg)
    key = jax.random.PRNGKey(cfg.seed)
    k_cf, k_train = jax.random.split(key)
    cf_params = _restore_counterfactual(cfg, run_dir, k_cf) if cfg.method.counterfactual else None
    seed_keys = jax.random.split(k_train, cfg.num_seeds)
    template = _zeros_template(trainer.init_seeds, seed_keys, cf_params)
    try:
        restored = checkpoint.restore(os.path.join(run_dir, "checkpoints"), template, step=step)
    except checkpoint.CheckpointError as e:
        raise _use_older_hint(e, run_dir) from e.__cause__
    done = int(np.asarray(restored.update).reshape(-1)[0])
    metrics = [r for r in read_metrics(os.path.join(run_dir, "metrics.csv")) if r["update"] <= done]
    return TrainResult(cfg=cfg, params=restored.params, cf_params=cf_params, metrics=metrics, run_dir=run_dir,
                       step=done)

