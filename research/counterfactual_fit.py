"""How well the counterfactual ("w/o ego") predictor fits worlds of other p(Aggressive) than
it was pre-trained on: pre-train it (or read a run's), then its ADE on fresh ego-less rollouts
at each p.

    python research/counterfactual_fit.py [--config configs/default.yaml] [--spread 0 0.2]
                                       [--p-aggressive 0.5 0.7 0.9] [--segments 8] [key=value ...]
    python research/counterfactual_fit.py --run runs/NAME [--p-aggressive ...]

For each ``--spread`` S the config's counterfactual pre-training runs with
``world.p_aggressive_spread=S`` (its ``counterfactual.num_envs`` environments spread over p .. p + S,
as the RL environments are; S = 0 is the one world), and the predictor is then measured, with
no update, on ``--segments`` consecutive segments of fresh environments at each
``--p-aggressive`` (``Pretrainer.heldout_ade``: the encoder's memory carried over, as in
training; the first segment includes the warm-up from the reset). ``--run`` measures a trained
run's saved predictor instead (no pre-training). Prints the pre-training's wall time and last
training ADE, then the held-out ADE (m) per p; the evaluation key is the same for every row, so
the rows see the same scenarios.

With the default config (``--seed 0``, ``1``, ``2``): pre-trained on p = 0.5 the predictor's
held-out ADE is 0.650 / 0.614 / 0.569 m at p = 0.5 / 0.7 / 0.9 (seed std 0.03-0.04), over p
0.5-0.7 (``--spread 0.2``) 0.667 / 0.628 / 0.580 — the same within the seeds' spread
(results/measurements.md).
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

from jaxnav.checkpoint import CheckpointError
from jaxnav.config import ConfigError, load_config
from jaxnav.learn import run as RUN
from jaxnav.learn.pretrain import pretrain_counterfactual


def heldout_row(pretrainer, params, cfg, ps, key, segments: int) -> list[float]:
    """Held-out ADE (m) of ``params`` at each p(Aggressive) of ``ps`` (``cfg``'s world otherwise)."""
    world = cfg.env_params()
    return [float(pretrainer.heldout_ade(params, world.replace(p_aggressive=float(p)), key, segments)[0]) for p in ps]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/default.yaml", help="training config (its pre-training sizes)")
    ap.add_argument("--run", default=None, help="measure this run's saved predictor instead of pre-training")
    ap.add_argument("--spread", type=float, nargs="+", default=[0.0, 0.2],
                    help="world.p_aggressive_spread values to pre-train with")
    ap.add_argument("--p-aggressive", type=float, nargs="+", default=[0.5, 0.7, 0.9])
    ap.add_argument("--segments", type=int, default=8, help="held-out segments per p (counterfactual.rollout_len each)")
    ap.add_argument("--seed", type=int, default=0, help="PRNG seed of the pre-training")
    ap.add_argument("--key", type=int, default=11, help="PRNG seed of the held-out rollouts")
    ap.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = ap.parse_args(argv)
    if args.segments < 1:
        ap.error(f"--segments must be >= 1, got {args.segments}")
    bad = [p for p in args.p_aggressive if not 0.0 <= p <= 1.0]
    if bad:
        ap.error(f"--p-aggressive values must lie in [0, 1], got {bad}")
    key = jax.random.PRNGKey(args.key)
    ps = args.p_aggressive
    header = f"  {'predictor':34s} {'pre-training':>13s} {'train ADE':>9s} " + " ".join(f"{f'p={p:g}':>8s}" for p in ps)
    if args.run is not None:
        if args.overrides:
            ap.error("--run measures the run's own config: no key=value overrides")
        try:
            res = RUN.load_run(args.run)
        except CheckpointError as e:
            ap.error(str(e))
        if res.cf_params is None:
            ap.error(f"{args.run} has no counterfactual predictor (method {res.cfg.method.isi!r} / interactivity off)")
        pt = RUN.get_pretrainer(res.cfg)
        row = heldout_row(pt, res.cf_params, res.cfg, ps, key, args.segments)
        print(f"held-out ADE (m) of the counterfactual predictor, {args.segments} segments per p")
        print(header)
        print(f"  {args.run:34s} {'(saved)':>13s} {'-':>9s} " + " ".join(f"{a:8.3f}" for a in row))
        return 0
    try:
        cfgs = [load_config(args.config, overrides=list(args.overrides) + [f"world.p_aggressive_spread={s}"])
                for s in args.spread]
    except (ConfigError, FileNotFoundError) as e:
        ap.error(str(e))
    sizes = cfgs[0]                                   # the spread changes neither p nor the sizes
    p0 = float(sizes.env_params().p_aggressive)
    print(f"held-out ADE (m) of the counterfactual predictor ({args.config}, pre-trained at p {p0:g} + spread; "
          f"{sizes.counterfactual.env_steps:,} steps, {sizes.counterfactual.num_envs} envs), {args.segments} segments per p")
    print(header)
    for s, cfg in zip(args.spread, cfgs):
        pt = RUN.get_pretrainer(cfg)
        t0 = time.perf_counter()
        params, hist = pretrain_counterfactual(cfg, jax.random.PRNGKey(args.seed), pretrainer=pt)
        wall = time.perf_counter() - t0
        row = heldout_row(pt, params, cfg, ps, key, args.segments)
        name = f"spread {s:g} (p {p0:g}..{min(p0 + s, 1.0):g})"
        print(f"  {name:34s} {wall:11.1f} s {hist[-1]['cf_ade']:9.3f} " + " ".join(f"{a:8.3f}" for a in row),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
