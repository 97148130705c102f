"""The supervised inference reader: the inference network (graph encoder + internal-state head)
trained alone on scripted-ego rollouts, and how an RL run starts from one.

:func:`train_reader` trains ``cfg``'s reader into :func:`reader_dir` (``train.py --reader``);
``inference_pretrain.env_steps`` pre-trains one inside a run's directory
(:func:`pretrained_isi`), ``inference_pretrain.from_run`` reads a finished one
(:func:`isi_from_run`), and :func:`with_pretrained_isi` puts either into every seed lane of the
run's runner.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import numpy as np

from jaxnav.config import ConfigError, TrainConfig
from jaxnav.learn import distribute
from jaxnav.learn.identify import IdentifyConfig, restore_isi, train_isi, world_differences
from jaxnav.learn.trainer import Trainer
from jaxnav.sim import make as make_env


def isi_pretrain_config(cfg: TrainConfig):
    """The :class:`jaxnav.learn.identify.IdentifyConfig` of ``cfg``'s supervised pre-training of
    the inference network: the method's encoder (kind, width, extensions), looking once per
    decision (``observe_every = decision_interval``), ``inference_pretrain.num_envs`` environments x
    ``inference_pretrain.rollout_len`` decisions per segment, ``inference_pretrain.epochs`` Adam steps per
    segment at ``inference_pretrain.lr`` cosine-annealed to 0, for ``inference_pretrain.env_steps`` simulator
    steps (whole segments, at least one), the mixed scripted ego, the run's seed."""
    k = cfg.policy.decision_interval
    rollout = cfg.inference_pretrain.rollout_len * k
    return IdentifyConfig(encoder=cfg.encoder, num_envs=cfg.inference_pretrain.num_envs, rollout_len=rollout,
                          iterations=max(1, cfg.inference_pretrain.env_steps // (cfg.inference_pretrain.num_envs * rollout)),
                          epochs=cfg.inference_pretrain.epochs, lr=cfg.inference_pretrain.lr, lr_schedule="cosine",
                          seed=cfg.run.seed, observe_every=k)


def _supervised(cfg: TrainConfig, env, checkpoint_dir: str | None, quiet: bool):
    """``cfg``'s inference network trained supervised (:func:`isi_pretrain_config`) in ``env``,
    checkpointed every 25 iterations in ``checkpoint_dir`` and resumed from it: ``(params
    {"encoder", "isi"}, history)``; non-finite losses are a ``FloatingPointError``."""
    params, hist = train_isi(env, cfg.env_params(), isi_pretrain_config(cfg), chunk_iterations=25,
                             checkpoint_dir=checkpoint_dir, progress=not quiet)
    if not np.all(np.isfinite(np.asarray(hist[0]))):
        raise FloatingPointError("the inference network's supervised pre-training produced non-finite losses")
    return params, hist


def pretrained_isi(cfg: TrainConfig, run_dir: str, env, quiet: bool):
    """The run's supervised pre-trained inference network ``{"encoder", "isi"}`` in ``env`` (the
    trainer's; trained and checkpointed under ``run_dir/isi_pretrain``, or restored from there;
    resumable)."""
    ckpt = os.path.join(run_dir, "isi_pretrain") if distribute.is_main() else None
    return _supervised(cfg, env, ckpt, quiet)[0]


def reader_dir(cfg: TrainConfig) -> str:
    """Where :func:`train_reader` writes ``cfg``'s supervised inference reader:
    ``<run.run_dir>/<run.name>_reader``."""
    return os.path.join(cfg.run.run_dir, f"{cfg.run.name}_reader")


def train_reader(cfg: TrainConfig, resume: bool = True, quiet: bool = False):
    """Train ``cfg``'s inference network (graph encoder + internal-state head) alone, supervised
    on scripted-ego rollouts (:func:`jaxnav.learn.identify.train_isi` with
    :func:`isi_pretrain_config`: the ``encoder`` section, one observation per decision, the
    ``inference_pretrain`` section's sizes for ``inference_pretrain.env_steps`` simulator steps),
    into :func:`reader_dir`, with a progress bar and a checkpoint after every 25 iterations;
    an interrupted run resumes there. A later RL run starts from it with
    ``inference_pretrain.from_run=<that directory>``.

    Returns ``(params {"encoder", "isi"}, history (loss, trait_acc, intention_acc), directory,
    env)``.
    Raises ``ConfigError`` when ``inference_pretrain.env_steps`` is 0 or the method has no
    inference head, ``ValueError`` when the directory holds another reader's checkpoints."""
    if not cfg.spec.isi_head:
        raise ConfigError(f"a reader is the inference network of an ISI method; method.isi {cfg.method.isi!r} has none "
                          f"(use isi: a, b, c, d or e)")
    if not cfg.inference_pretrain.env_steps:
        raise ConfigError("config key 'inference_pretrain.env_steps' is 0: set the reader's budget, e.g. "
                          "inference_pretrain.env_steps=2000000")
    directory = reader_dir(cfg)
    if not resume and os.path.isdir(directory):
        import shutil

        shutil.rmtree(directory)
    env = make_env(cfg.world.layout, n_vehicles=cfg.world.n_vehicles, n_pedestrians=cfg.world.n_pedestrians)
    params, hist = _supervised(cfg, env, directory, quiet)
    return params, hist, directory, env


def isi_from_run(cfg: TrainConfig, env):
    """The inference network of the finished supervised run ``cfg.inference_pretrain.from_run`` and its
    :class:`~jaxnav.learn.identify.IdentifyConfig`; a ``ConfigError`` names what does not fit
    the run (no finished run there, another layout, encoder, width, extension or view than the
    method's encoder at one observation per decision). A reader trained on another world than
    the run's (another ``p_aggressive``, yielding probabilities, ...; or any world when the run
    trains over a range, ``world.p_aggressive_spread`` > 0) is allowed — starting from it is a
    transfer the user may want — but named in a ``UserWarning``."""
    import warnings

    world = cfg.env_params()
    try:
        params, icfg = restore_isi(env, world, cfg.inference_pretrain.from_run)
    except ValueError as e:
        raise ConfigError(f"config key 'inference_pretrain.from_run': {e}") from None
    want = {**{f"encoder.{k}": v for k, v in dataclasses.asdict(cfg.encoder).items()},
            "observe_every": cfg.policy.decision_interval}
    have = {**{f"encoder.{k}": v for k, v in dataclasses.asdict(icfg.encoder).items()},
            "observe_every": icfg.observe_every}
    diff = [f"{k}: saved {have[k]!r}, the run's {v!r}" for k, v in want.items() if have[k] != v]
    if diff:
        raise ConfigError(f"config key 'inference_pretrain.from_run': the network in {cfg.inference_pretrain.from_run} "
                          f"does not fit this run's encoder ({'; '.join(diff)}; observe_every is the run's "
                          f"policy.decision_interval)")
    worlds = world_differences(cfg.inference_pretrain.from_run, world)
    if cfg.world.p_aggressive_spread > 0:
        lo = float(world.p_aggressive)
        worlds.append(f"the run trains over p_aggressive {lo:g} .. {lo + cfg.world.p_aggressive_spread:g} "
                      f"(world.p_aggressive_spread), the reader on one world")
    if worlds:
        warnings.warn(f"config key 'inference_pretrain.from_run': the network in {cfg.inference_pretrain.from_run} was trained on "
                      f"another world than this run's ({'; '.join(worlds)}); it starts the run all the same",
                      UserWarning, stacklevel=2)
    return params, icfg


def with_pretrained_isi(trainer: Trainer, runner, pretrained: list, seeds: int):
    """``runner`` (lanes stacked group by group, ``seeds`` per group) with each group's lanes'
    auxiliary encoder and inference head replaced by its pre-trained ones (Adam's state starts
    at zero either way, so it is unchanged)."""
    host = distribute.to_host(runner)
    aux = dict(host.params["aux"])
    for part in ("encoder", "isi"):
        stacked = jax.tree.map(lambda *xs: np.concatenate([np.repeat(np.asarray(x)[None], seeds, 0) for x in xs]),
                               *[p[part] for p in pretrained])
        aux[part] = jax.tree.map(lambda old, new: new.astype(np.asarray(old).dtype), aux[part], stacked)
    return trainer.place_runner(host.replace(params={**host.params, "aux": aux}))
