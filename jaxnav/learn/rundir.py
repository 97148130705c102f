"""Run directories: what a training run leaves behind, and reading it back.

A run directory holds ``config.yaml``, ``metrics.csv`` (one row per update), ``checkpoints/``
(Orbax, atomic), ``counterfactual/`` (the frozen w/o-ego predictor), with live loggers
``loggers.json`` and ``tensorboard/`` or ``wandb/`` (:mod:`jaxnav.learn.loggers`) and, after
training, ``learning_curve.png`` and ``eval.json``. :func:`load_run` restores a
:class:`TrainResult` from one; :func:`read_metrics` / :func:`write_metrics` are the CSV's reader
and atomic writer; :func:`compiled_config` and :func:`get_trainer` share compiled programs
between configs that compute the same.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from jaxnav import checkpoint
from jaxnav.config import ConfigError, InferencePretrainConfig, TrainConfig, load_saved_config
from jaxnav.files import atomic_write
from jaxnav.learn.pretrain import Pretrainer
from jaxnav.learn.trainer import Trainer


# config keys that may change between a run and its resumption
# (run_dir: a run directory moved elsewhere resumes where it now is)
RESUMABLE_CHANGES = {"ppo.total_env_steps", "run.eval_episodes", "run.updates_per_chunk", "run.devices", "run.run_dir",
                     "run.loggers"}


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
_NOT_COMPILED = {"run.name": "_", "run.run_dir": "_", "ppo.total_env_steps": 1, "run.eval_episodes": 0, "run.seed": 0,
                 "run.num_seeds": 1, "run.loggers": ["csv"], "run.start_from": "",
                 # the inference network's pre-training runs before the trainer (its own compile)
                 **{f"inference_pretrain.{f.name}": f.default for f in dataclasses.fields(InferencePretrainConfig)}}


def compiled_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the keys that do not change compiled code normalised, so configs that
    compute the same share one :class:`Trainer` / compiled evaluation."""
    keep = {}
    if cfg.ppo.lr_schedule == "linear" or cfg.ppo.ent_schedule == "linear" or cfg.method.algo == "distill" \
            or cfg.distill.imitation_coef:
        keep["ppo.total_env_steps"] = cfg.ppo.total_env_steps        # the schedules' length is compiled in
    return cfg.override({**_NOT_COMPILED, **keep})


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
    return Pretrainer(cfg)


def _flatten(d: dict, prefix: str = "") -> dict:
    """``{"ppo": {"lr_policy": x}}`` -> ``{"ppo.lr_policy": x}`` (``world.env`` kept whole)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "env":
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(a: dict, b: dict, ignore=()) -> list[str]:
    """Dotted keys (``world.env`` whole) whose values differ between two sectioned config dicts
    (``TrainConfig.to_dict()``), those in ``ignore`` aside; sorted."""
    fa, fb = _flatten(a), _flatten(b)
    return sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k) and k not in ignore)


def check_resume(cfg: TrainConfig, run_dir: str):
    path = os.path.join(run_dir, "config.yaml")
    if not os.path.exists(path):
        return
    with open(path) as f:
        old = load_saved_config(yaml.safe_load(f) or {}).to_dict()
    diff = config_differences(old, cfg.to_dict(), ignore=RESUMABLE_CHANGES)
    if diff:
        raise ConfigError(f"{run_dir} holds a run with a different config (keys {diff}); pick another "
                          f"'name' or delete the directory to start over")


def zeros_template(fn, *args):
    """Zero arrays shaped like ``fn(*args)``'s outputs, without running it (restore templates)."""
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(fn, *args))


def restore_counterfactual(cfg: TrainConfig, run_dir: str, key):
    """The run's saved counterfactual params (raises ``CheckpointError`` if there are none)."""
    template = zeros_template(lambda k: get_pretrainer(cfg).init(k).params, key)
    return jax.tree.map(jnp.asarray, checkpoint.restore(os.path.join(run_dir, "counterfactual"), template))


def write_metrics(path: str, rows: list[dict]):
    if not rows:
        return
    keys = list(rows[0].keys())
    with atomic_write(path, newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)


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


def use_older_hint(e: checkpoint.CheckpointError, run_dir: str) -> checkpoint.CheckpointError:
    """``e`` (the newest checkpoint is damaged) with how to use the older intact ones."""
    if not e.intact_steps:
        return e
    n = e.intact_steps[0]
    return checkpoint.CheckpointError(
        f"{e}. To resume training from checkpoint {n}: train.py with the same config and --from-step {n} "
        f"(jaxnav.train(cfg, from_step={n})); the later checkpoints and their metrics rows are discarded. "
        f"To evaluate it: eval.py --run {run_dir} --from-step {n} (jaxnav.learn.run.load_run(run_dir, step={n})).",
        step=e.step, intact_steps=e.intact_steps)


def check_step(name: str, step) -> None:
    if step is not None and (isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0):
        raise ValueError(f"{name} must be a checkpoint step (an update count >= 0) or None, got {step!r}")


def load_run_config(run_dir: str) -> TrainConfig:
    """The config of the run in ``run_dir``; a ``CheckpointError`` naming the path if there is
    no such run directory or its ``config.yaml`` is missing or invalid."""
    cfg_path = os.path.join(run_dir, "config.yaml")
    if not os.path.isdir(run_dir):
        raise checkpoint.CheckpointError(f"no run directory at {run_dir}")
    if not os.path.exists(cfg_path):
        raise checkpoint.CheckpointError(f"{run_dir} has no config.yaml: not a jaxnav run directory")
    try:
        with open(cfg_path) as f:
            return load_saved_config(yaml.safe_load(f) or {})
    except (ConfigError, yaml.YAMLError) as e:
        raise checkpoint.CheckpointError(f"{cfg_path} is not a valid config: {e}") from e


def load_run(run_dir: str, step: int | None = None) -> TrainResult:
    """Load a trained run: config, checkpoint ``step`` (default: the newest), counterfactual
    params and the metrics rows up to that checkpoint.

    Raises :class:`jaxnav.checkpoint.CheckpointError` naming the path when the directory, its
    config or the checkpoint is missing or damaged; for a damaged newest checkpoint the message
    names the older intact ones (load one with ``step=N``)."""
    check_step("step", step)
    cfg = load_run_config(run_dir)
    trainer = get_trainer(cfg)
    key = jax.random.PRNGKey(cfg.run.seed)
    k_cf, k_train = jax.random.split(key)
    cf_params = restore_counterfactual(cfg, run_dir, k_cf) if cfg.spec.counterfactual else None
    seed_keys = jax.random.split(k_train, cfg.run.num_seeds)
    template = zeros_template(trainer.init_seeds, seed_keys, cf_params)
    try:
        restored = checkpoint.restore(os.path.join(run_dir, "checkpoints"), template, step=step)
    except checkpoint.CheckpointError as e:
        raise use_older_hint(e, run_dir) from e.__cause__
    done = int(np.asarray(restored.update).reshape(-1)[0])
    metrics = [r for r in read_metrics(os.path.join(run_dir, "metrics.csv")) if r["update"] <= done]
    return TrainResult(cfg=cfg, params=restored.params, cf_params=cf_params, metrics=metrics, run_dir=run_dir,
                       step=done)
