#!/usr/bin/env python
"""Train a method: ``python train.py --config configs/default.yaml [key=value ...]``.

Writes ``runs/<name>/`` (config.yaml, metrics.csv, checkpoints/, counterfactual/,
learning_curve.png) and resumes from the newest checkpoint when run again with the same config.
``--fresh`` deletes an existing run directory of the same name first.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/default.yaml",
                    help="YAML config (default: configs/default.yaml, the full method sized for a 2-core CPU)")
    ap.add_argument("--fresh", action="store_true", help="start over instead of resuming")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--no-eval", action="store_true", help="skip the short evaluation at the end")
    ap.add_argument("overrides", nargs="*", help="config overrides, e.g. lr_policy=3e-4 env.p_aggressive=0.7")
    args = ap.parse_args(argv)

    from jaxnav.config import ConfigError, load_config

    try:
        cfg = load_config(args.config, overrides=args.overrides)
    except (ConfigError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import jaxnav

    try:
        result = jaxnav.train(cfg, resume=not args.fresh, quiet=args.quiet)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    last = result.metrics[-1]
    print(f"finished {cfg.name}: {int(last['env_steps']):,} env steps x {cfg.num_seeds} seed(s); "
          f"training completion rate {last['completion_rate']:.3f}, collision {last['collision_rate']:.3f} "
          f"-> {result.run_dir}")
    if cfg.eval_episodes and not args.no_eval:
        from jaxnav.evaluate import write_eval_json

        table = jaxnav.evaluate(result, episodes=cfg.eval_episodes)
        print(table)
        print(f"-> {write_eval_json(table, result.run_dir)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
