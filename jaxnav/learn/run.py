"""``jaxnav.train(cfg)``: the training driver around the compiled chunks.

Creates ``runs/<name>/`` with ``config.yaml``, ``metrics.csv``, ``checkpoints/``,
``counterfactual/`` (the frozen pre-trained w/o-ego predictor) and ``learning_curve.png``;
shows a progress bar; checkpoints after every chunk and hands its metrics rows to the live
loggers of ``run.loggers`` (:mod:`jaxnav.learn.loggers`); resumes from the newest checkpoint (or
from an older one: ``train(cfg, from_step=N)``).
"""

from __future__ import annotations

import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import checkpoint
from jaxnav.config import ConfigError, TrainConfig, from_dict, save_config
from jaxnav.learn import distribute, loggers, warmstart
from jaxnav.learn.pretrain import pretrain_counterfactual
from jaxnav.learn.reader import (isi_from_run, isi_pretrain_config, pretrained_isi, reader_dir,  # noqa: F401 (re-exported)
                                 train_reader, with_pretrained_isi)
from jaxnav.learn.rundir import (RESUMABLE_CHANGES, TrainResult, check_resume, check_step,  # noqa: F401 (re-exported)
                                 compiled_config, get_pretrainer, get_trainer, load_run, load_run_config,
                                 read_metrics, restore_counterfactual, use_older_hint, write_metrics,
                                 zeros_template)
from jaxnav.learn.trainer import Trainer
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
    compiled in); with several the lanes' :class:`EnvParams` are stacked and vmapped.

    The stages: check the groups, prepare their run directories, build the runner (pre-training
    what the method needs), restore the checkpoint to resume from, train chunk by chunk, draw
    the learning curves, and hand back one :class:`TrainResult` per group."""
    _check_groups(cfgs)
    cfg0 = cfgs[0]
    run_dirs = [os.path.join(c.run.run_dir, c.run.name) for c in cfgs]
    ckpt_dirs = [os.path.join(d, "checkpoints") for d in run_dirs]
    trainer = get_trainer(cfg0)
    trainer.placement(cfg0.run.num_seeds * len(cfgs))   # a batch that does not divide over the devices fails here
    main = distribute.is_main()
    quiet = quiet or not main
    _prepare_run_dirs(cfgs, run_dirs, ckpt_dirs, resume, from_step, main)
    start = _start_step(ckpt_dirs, from_step) if resume else None
    runner, lane_worlds, cf_params = _initial_runner(trainer, cfgs, run_dirs, start, quiet)
    metrics_paths = [os.path.join(d, "metrics.csv") for d in run_dirs]
    runner, done, rows = _restore(trainer, runner, cfgs, ckpt_dirs, run_dirs, metrics_paths, start, resume,
                                  from_step, main)
    runner, done = _train_chunks(trainer, runner, lane_worlds, cfgs, run_dirs, ckpt_dirs, metrics_paths, rows, done,
                                 quiet, main, on_chunk)
    if main:
        _draw_learning_curves(cfgs, run_dirs, rows)
    S, G = cfg0.run.num_seeds, len(cfgs)
    params = distribute.to_host(runner.params)
    return [TrainResult(cfg=c, params=params if G == 1 else _lanes(params, g, S), cf_params=cf_params[g],
                        metrics=rows[g], run_dir=d, step=done)
            for g, (c, d) in enumerate(zip(cfgs, run_dirs))]


def _check_groups(cfgs: list[TrainConfig]) -> None:
    """A ``ConfigError`` unless the groups differ only in ``env`` and name, or a logger of
    ``run.loggers`` lacks its package (before any work)."""
    cfg0 = cfgs[0]
    S = cfg0.run.num_seeds
    for c in cfgs[1:]:
        if _without_env(compiled_config(c)) != _without_env(compiled_config(cfg0)) \
                or c.run.seed != cfg0.run.seed \
                or c.run.num_seeds != S or c.ppo.total_env_steps != cfg0.ppo.total_env_steps \
                or c.inference_pretrain != cfg0.inference_pretrain:
            raise ConfigError(f"the groups of a sweep may differ only in env and name ({c.run.name} vs {cfg0.run.name})")
    for c in cfgs:
        loggers.check_available(c.run.loggers)    # a missing package, before any work


def _prepare_run_dirs(cfgs, run_dirs, ckpt_dirs, resume: bool, from_step, main: bool) -> None:
    """Check ``from_step`` and that each run directory may be resumed (or delete it for a fresh
    run), then write each group's ``config.yaml``."""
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


def _initial_runner(trainer: Trainer, cfgs, run_dirs, start, quiet: bool):
    """``(runner, lane_worlds, cf_params)``: every group's seed lanes initialised (the
    counterfactual predictor pre-trained or restored, the inference network started from
    ``inference_pretrain``'s reader, every network from ``run.start_from``'s run), the stacked
    worlds of a sweep (``None`` for one group) and each group's counterfactual parameters."""
    cfg0 = cfgs[0]
    S, G = cfg0.run.num_seeds, len(cfgs)
    # a resumed run restores its inference network with the rest (the source is not read again);
    # a fresh one reads it here, refused before the counterfactual pre-training if it does not fit
    # (the groups of a sweep share inference_pretrain.from_run, so one restore serves them all)
    saved_isi = isi_from_run(cfg0, trainer.env)[0] if cfg0.inference_pretrain.from_run and start is None else None
    started = warmstart.load_source(trainer, cfg0, S) if cfg0.run.start_from and start is None else None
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
        runner = with_pretrained_isi(trainer, runner, [saved_isi] * G, S)
    elif cfg0.inference_pretrain.env_steps:
        runner = with_pretrained_isi(trainer, runner, [pretrained_isi(c, d, trainer.env, quiet)
                                                       for c, d in zip(cfgs, run_dirs)], S)
    if started is not None:
        runner = warmstart.started_runner(trainer, runner, started, G)
    return runner, lane_worlds, cf_params


def _restore(trainer: Trainer, runner, cfgs, ckpt_dirs, run_dirs, metrics_paths, start, resume: bool, from_step,
             main: bool):
    """``(runner, updates done, metrics rows per group)``: the runner restored from checkpoint
    ``start`` with the rows up to it (what came after is dropped), or as given with no rows."""
    S, G = cfgs[0].run.num_seeds, len(cfgs)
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
    return runner, done, rows


def _train_chunks(trainer: Trainer, runner, lane_worlds, cfgs, run_dirs, ckpt_dirs, metrics_paths, rows, done: int,
                  quiet: bool, main: bool, on_chunk):
    """Compiled chunks until ``cfg.num_updates``: after each, its rows are checked (finite),
    kept in ``rows``, checkpointed and written with the metrics (main process), handed to the
    live loggers and to ``on_chunk``; a progress bar shows the speed. Returns ``(runner,
    updates done)``."""
    cfg0 = cfgs[0]
    S, G = cfg0.run.num_seeds, len(cfgs)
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
            new_rows = _chunk_rows(cfgs, distribute.to_host(m), done, ckpt_dirs)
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
            bar.set_postfix(_postfix(new_rows, steps / dt))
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
    return runner, done


def _chunk_rows(cfgs, m, done: int, ckpt_dirs) -> list[list[dict]]:
    """Each group's metrics rows of a chunk (host metrics ``m``, lanes stacked group by group)
    after ``done`` updates; a ``FloatingPointError`` if any is not finite (nothing saved)."""
    S, k = cfgs[0].run.num_seeds, cfgs[0].run.updates_per_chunk
    new_rows = [_rows(c, _lanes(m, g, S), done) for g, c in enumerate(cfgs)]
    bad = sorted({key for nr in new_rows for r in nr for key, v in r.items() if not np.isfinite(v)})
    if bad:
        raise FloatingPointError(
            f"non-finite training metrics {bad} in updates {done + 1}..{done + k}; nothing of this "
            f"chunk was saved (the newest good checkpoints are in {', '.join(ckpt_dirs)})")
    return new_rows


def _postfix(new_rows, sps: float) -> dict:
    """The progress bar's figures: speed, and the groups' mean completion, collision, value loss
    (and trait accuracy, ADE where the method has them) over the chunk's last update."""
    last = {key: float(np.mean([nr[-1][key] for nr in new_rows])) for key in new_rows[0][-1]}
    post = {"sps": f"{sps:,.0f}", "done": f"{last['completion_rate']:.2f}",
            "coll": f"{last['collision_rate']:.2f}", "v_loss": f"{last['value_loss']:.3f}"}
    if "trait_acc" in last:
        post["trait"] = f"{last['trait_acc']:.2f}"
    if "ade" in last:
        post["ade"] = f"{last['ade']:.2f}"
    return post


def _draw_learning_curves(cfgs, run_dirs, rows) -> None:
    """Each group's ``learning_curve.png``; a failure is a warning (plotting must never lose a
    finished run)."""
    try:
        for c, d, r in zip(cfgs, run_dirs, rows):
            learning_curve(r, os.path.join(d, "learning_curve.png"), title=c.run.name)
    except Exception as e:  # plotting must never lose a finished run
        print(f"warning: could not draw the learning curve: {e}", file=sys.stderr)
