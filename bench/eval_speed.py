"""Evaluation speed: ``jaxnav.evaluate`` of 1000 fixed scenarios at three p(Aggressive) values
(one compiled call) with and without the work queue.

    python bench/eval_speed.py [--config configs/default.yaml | --run runs/NAME] [--episodes 1000]
                               [--batch-size B] [--slots none auto]

``--run`` evaluates a trained run's first seed; without it the config's method runs on freshly
initialised (untrained) params. Without a queue (``--slots none``) every scenario is simulated
for all 250 steps (finished episodes masked), so the cost does not depend on the params; the
work queue (``auto``: an eighth as many environments as scenarios, one queue for the three
worlds, each environment taking the next scenario when its episode ends) costs what the
episodes take, so time it on a trained run: untrained params drive episodes of other lengths.
Prints, per setting, compile + first run, a second (compiled) run, the simulator steps the
episodes took and per second, and checks that every setting gave the same per-episode
statistics (counts and outcomes exactly, float sums to 1e-5 relative).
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
from jaxnav.evaluate.api import load  # noqa: E402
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
    ap.add_argument("--run", default=None, help="a trained run directory (its first seed)")
    ap.add_argument("--slots", nargs="+", default=["none", "auto"], help="none, auto or a number, each timed")
    args = ap.parse_args(argv)
    if args.run:
        result = load(args.run)
        cfg = result.cfg
    else:
        cfg = load_config(args.config)
        result = untrained_result(cfg)
    print(f"{cfg.run.name}: isi={cfg.method.isi} encoder={cfg.encoder.kind} tp={cfg.method.tp} interactivity={cfg.method.interactivity} "
          f"hidden={cfg.encoder.hidden} N={cfg.world.n_vehicles} M={cfg.world.n_pedestrians}; devices {jax.devices()}")
    ref = None
    for name in args.slots:
        slots = None if name == "none" else (name if name == "auto" else int(name))
        kw = dict(episodes=args.episodes, p_aggressive=args.p_aggressive, batch_size=args.batch_size, seeds=[0],
                  slots=slots)
        t0 = time.perf_counter()
        evaluate(result, **kw)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        table = evaluate(result, **kw)
        run = time.perf_counter() - t0
        stats = table.episode_stats
        taken = int(np.asarray(stats["steps"]).sum())
        if ref is None:
            ref = stats
            print(table)
            print(f"the episodes take {taken / np.asarray(stats['steps']).size:.1f} of "
                  f"{int(np.asarray(result.cfg.env_params().max_steps))} steps on average")
        # counts and outcomes exactly; float sums (ADE / FDE) up to the rounding of batched products
        same = all(np.allclose(np.asarray(ref[k]), np.asarray(stats[k]), rtol=1e-5, atol=0)
                   if np.issubdtype(np.asarray(ref[k]).dtype, np.floating)
                   else np.array_equal(np.asarray(ref[k]), np.asarray(stats[k])) for k in ref)
        print(f"slots={name:>5}: compile + first run {first:6.1f} s (compile ~ {first - run:5.1f} s)   "
              f"compiled run {run:6.1f} s   {taken / run:10,.0f} steps/s   same stats: {same}")


if __name__ == "__main__":
    main()
