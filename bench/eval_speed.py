"""Evaluation speed: ``jaxnav.evaluate`` of 1000 fixed scenarios at three p(Aggressive) values
(one compiled call) for the default full method, on freshly initialised (untrained) params.

    python bench/eval_speed.py [--config configs/default.yaml] [--episodes 1000] [--batch-size B]

Untrained params drive differently from trained ones, but every scenario is simulated for all
250 steps either way (finished episodes are masked, not skipped), so the cost is the same.
Prints compile + first run, a second (compiled) run, and env steps per second.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from jaxnav.config import load_config  # noqa: E402
from jaxnav.evaluate import evaluate  # noqa: E402
from jaxnav.learn.pretrain import Pretrainer  # noqa: E402
from jaxnav.learn.run import TrainResult  # noqa: E402
from jaxnav.learn.trainer import Trainer  # noqa: E402


def untrained_result(cfg, num_seeds: int = 1) -> TrainResult:
    cf = None
    if cfg.spec.counterfactual:
        cf = jax.jit(Pretrainer(cfg).init)(jax.random.PRNGKey(1)).params
    tr = Trainer(cfg)
    runner = tr.init_seeds(jax.random.split(jax.random.PRNGKey(0), num_seeds), cf)
    params = jax.tree.map(np.asarray, runner.params)
    return TrainResult(cfg=cfg, params=params, cf_params=cf, metrics=[], run_dir="")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--p-aggressive", type=float, nargs="+", default=[0.5, 0.7, 0.9])
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    result = untrained_result(cfg)
    print(f"{cfg.run.name}: isi={cfg.method.isi} encoder={cfg.encoder.kind} tp={cfg.method.tp} interactivity={cfg.method.interactivity} "
          f"hidden={cfg.encoder.hidden} N={cfg.world.n_vehicles} M={cfg.world.n_pedestrians}; devices {jax.devices()}")
    kw = dict(episodes=args.episodes, p_aggressive=args.p_aggressive, batch_size=args.batch_size)
    t0 = time.perf_counter()
    evaluate(result, **kw)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    table = evaluate(result, **kw)
    run = time.perf_counter() - t0
    steps = args.episodes * len(args.p_aggressive) * 250
    print(table)
    print(f"compile + first run: {first:.1f} s   (compile ~ {first - run:.1f} s)")
    print(f"compiled run:        {run:.1f} s   ({steps:,} env steps, {steps / run:,.0f} steps/s incl. networks)")


if __name__ == "__main__":
    main()
