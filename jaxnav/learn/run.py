"""``jaxnav.train(cfg)``: the training driver around the compiled chunks.

Creates ``runs/<name>/`` with ``config.yaml``, ``metrics.csv``, ``checkpoints/``,
``counterfactual/`` (the frozen pre-trained w/o-ego predictor) and ``learning_curve.png``;
shows a progress bar; checkpoints after every chunk and hands its metrics rows to the live
loggers of ``run.loggers`` (:mod:`jaxnav.learn.loggers`); resumes from the newest checkpoint (or
from an older one: ``train(cfg, from_step=N)``).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import checkpoint
from jaxnav.config import ConfigError, TrainConfig, from_dict, save_config
from jaxnav.learn import distribute, loggers
from jaxnav.learn.identify import IdentifyConfig, restore_isi, train_isi, world_differences
from jaxnav.learn.pretrain import pretrain_counterfactual
from jaxnav.learn.rundir import (RESUMABLE_CHANGES, TrainResult, check_resume, check_step,  # noqa: F401 (re-exported)
                                 compiled_config, get_pretrainer, get_trainer, load_run, load_run_config,
                                 read_metrics, restore_counterfactual, use_older_hint, write_metrics,
                                 zeros_template)
from jaxnav.learn.trainer import Trainer
from jaxnav.sim import make as make_env
from jaxnav.plots import learning_curve

def _progress(total, desc, disable):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", unit_scale=True, disable=disable, dynamic_ncols=True,
                file=sys.stderr)


def _counterfactual(cfg: TrainConfig, run_dir: str, key, quiet: bool):
    """Load the run's pre-trained counterfactual predictor, or pre-train and save it."""
    cf_dir = os.path.join(run_dir, "counterfactual")
    pt = get_pretrainer(cfg)
    if checkpoint.latest_step(cf_dir) is not None:
        return restore_counterfactual(cfg, run_dir, key)
    distribute.barrier("jaxnav_before_pretrain")      # nobody reads a half-written one
    steps_per_it = cfg.counterfactual.num_envs * cfg.counterfactual.rollout_len * cfg.policy.decision_interval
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


def _isi_pretrained(cfg: TrainConfig, run_dir: str, env, quiet: bool):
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


def _isi_from(cfg: TrainConfig, env):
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


def _with_isi_pretrained(trainer: Trainer, runner, pretrained: list, seeds: int):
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
      jaxnav.ConfigError: ``runs/<name>`` holds a run of a different config, or a logger of
        ``run.loggers`` lacks its package (before any work).
    """
    cb = None if on_chunk is None else (lambda done, rows: on_chunk(done, rows[0]))
    return _train_groups([cfg], resume, quiet, cb, from_step)[0]


def sweep_configs(cfg: TrainConfig, p_aggressive) -> list[TrainConfig]:
    """One config per p(Aggressive) of a sweep: ``cfg`` with ``env.p_aggressive = p`` and the
    name ``<name>_p<p>`` (e.g. ``default_p0.7``), each exactly what ``train.py`` would run
    alone. A ``ConfigError`` for an empty or repeated list or a value outside [0, 1]."""
    values = [float(p) for p in p_aggressive]
    if not values:
        raise ConfigError("a p(Aggressive) sweep needs at least one value")
    if len(set(values)) != len(values):
        raise ConfigError(f"a p(Aggressive) sweep lists a value twice: {values}")
    out = []
    for p in values:
        d = cfg.to_dict()
        d["run"]["name"] = f"{cfg.run.name}_p{p:g}"
        d["world"]["env"] = {**d["world"]["env"], "p_aggressive": p}
        out.append(from_dict(d))          # validates p like a config file would
    return out


def train_sweep(cfg: TrainConfig, p_aggressive, resume: bool = True, quiet: bool = False, on_chunk=None,
                from_step: int | None = None) -> list[TrainResult]:
    """Train ``cfg``'s seeds at each p(Aggressive) of ``p_aggressive``, all side by side in one
    compiled program: ``len(p_aggressive) x num_seeds`` lanes, each lane a seed in its own world,
    spread over the device mesh like seeds (``cfg.run.devices``). Each value gets its own ordinary
    run directory (:func:`sweep_configs`: ``runs/<name>_p<p>/``, its own counterfactual
    pre-training, checkpoints and metrics, the same seed keys as a run of it alone), so
    ``eval.py --compare`` and :func:`load_run` read them unchanged. Resumes from the newest
    checkpoint every group has. Arguments as :func:`train` (``on_chunk`` gets
    ``(updates_done, [rows of each group])``); returns one :class:`TrainResult` per value."""
    return _train_groups(sweep_configs(cfg, p_aggressive), resume, quiet, on_chunk, from_step)


def _without_env(cfg: TrainConfig) -> dict:
    """``cfg`` as a mapping without its ``world.env`` (what the groups of a sweep may differ in)."""
    d = cfg.to_dict()
    d["world"] = {k: v for k, v in d["world"].items() if k != "env"}
    return d


def _stack(trees):
    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *trees)


def _lanes(tree, g: int, num_seeds: int):
    return jax.tree.map(lambda x: x[g * num_seeds:(g + 1) * num_seeds], tree)


def _start_step(ckpt_dirs: list[str], from_step: int | None) -> int | None:
    """The checkpoint to resume every group from: ``from_step``, or the newest step all groups
    have (a kill between two groups' saves leaves one a chunk ahead; its later steps are
    discarded on resume). ``None``: start afresh."""
    if from_step is not None:
        return from_step
    steps = [set(checkpoint.all_steps(d)) for d in ckpt_dirs]
    if not all(steps):
        return None
    common = set.intersection(*steps)
    if not common:
        raise checkpoint.CheckpointError(
            f"the sweep's run directories have no checkpoint step in common ({[sorted(s) for s in steps]}); "
            f"train them again with --fresh")
    return max(common)


def _train_groups(cfgs: list[TrainConfig], resume: bool, quiet: bool, on_chunk, from_step) -> list[TrainResult]:
    """Train groups of seed lanes that differ only in their world (``env``) and name, side by
    side; one run directory per group. With one group this is the plain program (the world is
    compiled in); with several the lanes' :class:`EnvParams` are stacked and vmapped."""
    cfg0 = cfgs[0]
    S, G = cfg0.run.num_seeds, len(cfgs)
    for c in cfgs[1:]:
        if _without_env(compiled_config(c)) != _without_env(compiled_config(cfg0)) \
                or c.run.seed != cfg0.run.seed \
                or c.run.num_seeds != S or c.ppo.total_env_steps != cfg0.ppo.total_env_steps \
                or c.inference_pretrain != cfg0.inference_pretrain:
            raise ConfigError(f"the groups of a sweep may differ only in env and name ({c.run.name} vs {cfg0.run.name})")
    for c in cfgs:
        loggers.check_available(c.run.loggers)    # a missing package, before any work
    run_dirs = [os.path.join(c.run.run_dir, c.run.name) for c in cfgs]
    ckpt_dirs = [os.path.join(d, "checkpoints") for d in run_dirs]
    trainer = get_trainer(cfg0)
    trainer.placement(S * G)                  # a batch that does not divide over the devices fails here
    main = distribute.is_main()
    quiet = quiet or not main
    if from_step is not None:
        check_step("from_step", from_step)
        if not resume:
            raise ValueError("from_step resumes from a checkpoint; it cannot be combined with resume=False")
        for d in ckpt_dirs:
            if not checkpoint.all_steps(d):
                raise checkpoint.CheckpointError(f"from_step={from_step}: there are no checkpoints in {d}")
    for c, d in zip(cfgs, run_dirs):
        if resume:
            check_resume(c, d)
        elif os.path.exists(d) and main:
            import shutil

            shutil.rmtree(d)
    distribute.barrier("jaxnav_run_dir")
    if main:
        for c, d in zip(cfgs, run_dirs):
            os.makedirs(d, exist_ok=True)
            save_config(c, os.path.join(d, "config.yaml"))

    start = _start_step(ckpt_dirs, from_step) if resume else None
    # a resumed run restores its inference network with the rest (the source is not read again);
    # a fresh one reads it here, refused before the counterfactual pre-training if it does not fit
    # (the groups of a sweep share inference_pretrain.from_run, so one restore serves them all)
    saved_isi = _isi_from(cfg0, trainer.env)[0] if cfg0.inference_pretrain.from_run and start is None else None
    cf_params, seed_keys = [], []
    for c, d in zip(cfgs, run_dirs):
        k_cf, k_train = jax.random.split(jax.random.PRNGKey(c.run.seed))
        cf_params.append(_counterfactual(c, d, k_cf, quiet) if c.spec.counterfactual else None)
        seed_keys.append(jax.random.split(k_train, S))
    if G == 1:
        lane_worlds = None
        runner = trainer.init_placed(seed_keys[0], cf_params[0])
    else:
        worlds = [c.env_params() for c in cfgs]
        lane_worlds = _stack([jax.tree.map(lambda x: np.repeat(np.asarray(x)[None], S, 0), w) for w in worlds])
        runner = trainer.place_runner(_stack([distribute.to_host(trainer.init_seeds(k, cf, w))
                                              for k, cf, w in zip(seed_keys, cf_params, worlds)]))
    if saved_isi is not None:
        runner = _with_isi_pretrained(trainer, runner, [saved_isi] * G, S)
    elif cfg0.inference_pretrain.env_steps:
        runner = _with_isi_pretrained(trainer, runner, [_isi_pretrained(c, d, trainer.env, quiet) for c, d in zip(cfgs, run_dirs)],
                                      S)
    metrics_paths = [os.path.join(d, "metrics.csv") for d in run_dirs]
    rows: list[list[dict]] = [[] for _ in cfgs]
    done = 0
    distribute.barrier("jaxnav_before_restore")
    if start is not None:
        template = zeros_template(lambda r: _lanes(r, 0, S), runner)
        parts = []
        for g, (d, rd) in enumerate(zip(ckpt_dirs, run_dirs)):
            try:
                parts.append(checkpoint.restore(d, template, step=start if (from_step is not None or G > 1) else None))
            except checkpoint.CheckpointError as e:
                raise use_older_hint(e, rd) from e.__cause__
        restored = parts[0] if G == 1 else _stack(parts)
        runner = trainer.place_runner(restored)
        done = int(np.asarray(restored.update).reshape(-1)[0])
        rows = [[r for r in read_metrics(p) if r["update"] <= done] for p in metrics_paths]
        distribute.barrier("jaxnav_after_restore")
        if main:
            for d, p, r in zip(ckpt_dirs, metrics_paths, rows):
                # the run goes on from here: what came after is dropped before anything new is
                # saved (a checkpoint step cannot be overwritten); each later step is removed
                # atomically and the metrics file replaced atomically
                if checkpoint.discard_after(d, done) or from_step is not None:
                    write_metrics(p, r)
    elif resume and main:
        # some groups of a sweep had checkpoints, others none: all start afresh
        for d in ckpt_dirs:
            checkpoint.discard_after(d, -1)

    total = cfg0.num_updates
    lanes = S * G
    name = cfg0.run.name if G == 1 else f"sweep {', '.join(c.run.name for c in cfgs)}"
    bar = _progress(total * cfg0.steps_per_update * lanes, f"train {name}", quiet)
    bar.update(done * cfg0.steps_per_update * lanes)
    # the main process logs, when there is training to do
    live = [loggers.Loggers(c.run.loggers if main and done < total else ()) for c in cfgs]
    try:
        for lg, c, d in zip(live, cfgs, run_dirs):
            lg.open(d, c.to_dict(), done)
        while done < total:
            t0 = time.perf_counter()
            runner, m = trainer.chunk_placed(runner, lane_worlds)
            jax.block_until_ready(runner.params)
            dt = time.perf_counter() - t0
            k = cfg0.run.updates_per_chunk
            m = distribute.to_host(m)
            new_rows = [_rows(c, _lanes(m, g, S), done) for g, c in enumerate(cfgs)]
            bad = sorted({key for nr in new_rows for r in nr for key, v in r.items() if not np.isfinite(v)})
            if bad:
                raise FloatingPointError(
                    f"non-finite training metrics {bad} in updates {done + 1}..{done + k}; nothing of this "
                    f"chunk was saved (the newest good checkpoints are in {', '.join(ckpt_dirs)})")
            done += k
            for r, nr in zip(rows, new_rows):
                r.extend(nr)
            host_runner = distribute.to_host(runner)
            if main:
                for g, (d, p) in enumerate(zip(ckpt_dirs, metrics_paths)):
                    checkpoint.save(d, done, host_runner if G == 1 else _lanes(host_runner, g, S))
                    write_metrics(p, rows[g])
                    live[g].log(new_rows[g])
            distribute.barrier("jaxnav_chunk")
            steps = k * cfg0.steps_per_update * lanes
            last = {key: float(np.mean([nr[-1][key] for nr in new_rows])) for key in new_rows[0][-1]}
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
        print(f"\ninterrupted after {done} updates; the newest checkpoints are in {', '.join(ckpt_dirs)} "
              f"(run the same command again to resume)", file=sys.stderr)
        raise
    finally:
        bar.close()
        for lg in live:                      # after the bar: a logger may print as it closes
            lg.close()
    if main:
        try:
            for c, d, r in zip(cfgs, run_dirs, rows):
                learning_curve(r, os.path.join(d, "learning_curve.png"), title=c.run.name)
        except Exception as e:  # plotting must never lose a finished run
            print(f"warning: could not draw the learning curve: {e}", file=sys.stderr)
    params = distribute.to_host(runner.params)
    return [TrainResult(cfg=c, params=params if G == 1 else _lanes(params, g, S), cf_params=cf_params[g],
                        metrics=rows[g], run_dir=d, step=done)
            for g, (c, d) in enumerate(zip(cfgs, run_dirs))]


