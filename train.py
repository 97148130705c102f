#!/usr/bin/env python
"""Train a method: ``python train.py --config configs/default.yaml [key=value ...]``.

Writes ``runs/<name>/`` (config.yaml, metrics.csv, checkpoints/, counterfactual/,
learning_curve.png) and resumes from the newest checkpoint when run again with the same config.
``--fresh`` deletes an existing run directory of the same name first. ``--from-step N`` resumes
from the older checkpoint ``N`` instead (e.g. the one an error names when the newest is damaged):
the later checkpoints and the metrics rows after ``N`` are discarded. The ``key=value``
overrides may stand anywhere among the options.

``--reader`` trains the method's inference network alone instead, supervised on scripted-ego
rollouts (the ``encoder`` and ``inference_pretrain`` sections; ``inference_pretrain.env_steps``
sets its budget), into ``runs/<name>_reader/`` with a progress bar, checkpoints and resume, and
prints its held-out accuracy on ``run.eval_episodes`` fixed scenarios; an RL run then starts
from it with ``inference_pretrain.from_run=runs/<name>_reader``.

``--sweep-p-aggressive 0.5 0.7 0.9`` trains the config's seeds at each p(Aggressive) side by
side in one compiled program (spread over the device mesh like seeds) and writes one ordinary
run directory per value, ``runs/<name>_p0.5/`` ... (``eval.py --compare`` reads them).

Exit status 2 on bad input (unknown option, config key or value, a run directory of another
config, a missing or damaged checkpoint to resume from).
"""

from __future__ import annotations

import argparse
import sys


def parser() -> argparse.ArgumentParser:
    from jaxnav.cli_args import checkpoint_step, probability

    ap = argparse.ArgumentParser(prog="train.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/default.yaml",
                    help="YAML config (default: configs/default.yaml, the full method sized for a 2-core CPU)")
    ap.add_argument("--fresh", action="store_true", help="start over instead of resuming")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--no-eval", action="store_true", help="skip the short evaluation at the end")
    ap.add_argument("--from-step", type=checkpoint_step, default=None, metavar="N",
                    help="resume from checkpoint N instead of the newest; the later checkpoints and metrics "
                         "rows are discarded")
    ap.add_argument("--sweep-p-aggressive", type=probability, nargs="+", default=None, metavar="P",
                    help="train the seeds at each of these p(Aggressive) side by side; one run directory "
                         "per value, runs/<name>_p<P>/")
    ap.add_argument("--reader", action="store_true",
                    help="train the inference network alone (supervised), into runs/<name>_reader/")
    ap.add_argument("overrides", nargs="*", help="config overrides, e.g. ppo.lr_policy=3e-4 world.env.p_aggressive=0.7")
    return ap


def parse_args(argv=None) -> argparse.Namespace:
    """The command line; the ``key=value`` overrides may stand before, between or after the
    options (``--quiet lr_policy=3e-4 --fresh total_env_steps=1e5``). Exits 2 on bad input."""
    ap = parser()
    args = ap.parse_intermixed_args(argv)
    if args.reader and (args.from_step is not None or args.sweep_p_aggressive is not None):
        ap.error("--reader trains the inference network alone; it takes neither --from-step nor --sweep-p-aggressive")
    if args.from_step is not None and args.fresh:
        ap.error("--from-step resumes from a checkpoint; it cannot be combined with --fresh")
    return args


def main(argv=None):
    args = parse_args(argv)

    from jaxnav.checkpoint import CheckpointError
    from jaxnav.config import ConfigError, load_config

    try:
        cfg = load_config(args.config, overrides=args.overrides)
    except (ConfigError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import jaxnav
    from jaxnav.learn.run import train, train_sweep

    if args.reader:
        return _reader(cfg, args)

    try:
        if args.sweep_p_aggressive is not None:
            results = train_sweep(cfg, args.sweep_p_aggressive, resume=not args.fresh, quiet=args.quiet,
                                  from_step=args.from_step)
        else:
            results = [train(cfg, resume=not args.fresh, quiet=args.quiet, from_step=args.from_step)]
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    for result in results:
        last = result.metrics[-1]
        print(f"finished {result.cfg.run.name}: {int(last['env_steps']):,} env steps x {cfg.run.num_seeds} seed(s); "
              f"training completion rate {last['completion_rate']:.3f}, collision {last['collision_rate']:.3f} "
              f"-> {result.run_dir}")
    if cfg.run.eval_episodes and not args.no_eval:
        from jaxnav.evaluate import write_eval_json

        from jaxnav.learn import loggers

        for result in results:
            table = jaxnav.evaluate(result, episodes=cfg.run.eval_episodes)
            print(table)
            print(f"-> {write_eval_json(table, result.run_dir)}")
            loggers.log_evaluation(result.cfg.run.loggers, result.run_dir, result.cfg.to_dict(), result.step,
                                   int(result.metrics[-1]["env_steps"]), loggers.eval_scalars(table.rows),
                                   tag=f"update {result.step}, {cfg.run.eval_episodes} scenarios")
    return 0


def _reader(cfg, args) -> int:
    """``--reader``: the supervised inference network alone, then its held-out accuracy."""
    from jaxnav.config import ConfigError
    from jaxnav.evaluate.identifiability import heldout_accuracy
    from jaxnav.learn.run import isi_pretrain_config, train_reader
    from jaxnav.sim.scenarios import scenario_keys

    try:
        params, hist, directory, env = train_reader(cfg, resume=not args.fresh, quiet=args.quiet)
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(f"finished reader {directory}: {len(hist[0])} iterations; training trait accuracy {hist[1][-1]:.3f}, "
          f"intention {hist[2][-1]:.3f}")
    if cfg.run.eval_episodes and not args.no_eval:
        acc = heldout_accuracy(env, cfg.env_params(), params, scenario_keys(cfg.run.eval_episodes),
                               isi_pretrain_config(cfg))
        print(f"held-out ({cfg.run.eval_episodes} fixed scenarios): trait {acc['trait_acc']:.3f} "
              f"(within 30 m {acc['trait_acc_near']:.3f}), intention {acc['intention_acc']:.3f} "
              f"(within 30 m {acc['intention_acc_near']:.3f})")
    print(f"start a run from it: python train.py --config {args.config} inference_pretrain.from_run={directory}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
