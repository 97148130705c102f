"""Training throughput on a device mesh of 1, 2, 4 ... devices (jaxnav.learn.distribute).

    python bench/mesh_throughput.py [--devices 1 2 4] [--methods base full] [--updates 3]
                                    [--config configs/default.yaml] [key=value ...]

On a CPU the devices are simulated (``XLA_FLAGS=--xla_force_host_platform_device_count=D``, one
fresh process per count): they share the same cores, so the table shows the overhead of the
split (partitioned program, all-reduces), not a speed-up. On a machine with several GPUs pass
``--real`` to use the real devices (``devices=D`` of those present). The environments of one seed
are split over the devices (the ``envs`` layout); ``--seeds S`` trains S seeds instead (the
``seeds`` layout when S is a multiple of D).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

METHODS = {
    "base": dict(isi="none", tp="none", interactivity=False),
    "full": dict(isi="a", tp="weighted", interactivity=True),
}


def _child(args):
    import jax

    from jaxnav.config import load_config
    from jaxnav.learn.pretrain import Pretrainer
    from jaxnav.learn.trainer import Trainer

    name, d = args.child[0], int(args.child[1])
    cfg = load_config(args.config, overrides=args.overrides).replace(
        method=METHODS[name], run={"devices": str(d), "updates_per_chunk": 1})
    tr = Trainer(cfg)
    cf = jax.jit(Pretrainer(cfg).init)(jax.random.PRNGKey(1)).params if cfg.spec.counterfactual else None
    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
    runner = tr.init_placed(keys, cf)
    t0 = time.perf_counter()
    runner, _ = tr.chunk_placed(runner)                 # compile + first update
    jax.block_until_ready(runner.params)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.updates):
        runner, _ = tr.chunk_placed(runner)
    jax.block_until_ready(runner.params)
    dt = time.perf_counter() - t0
    sps = args.updates * cfg.steps_per_update * args.seeds / dt
    print(f"RESULT {tr.placement(args.seeds).mode} {sps} {t_first - dt / args.updates}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--methods", nargs="+", default=["base", "full"], choices=sorted(METHODS))
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--real", action="store_true", help="use the real devices present (GPUs)")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = ap.parse_args()
    if args.child:
        return _child(args)
    print(f"{'method':6s} {'devices':>7s} {'layout':>6s} {'sim steps/s':>12s} {'compile s':>10s}")
    for name in args.methods:
        for d in args.devices:
            env = dict(os.environ)
            if not args.real:
                env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={d}"
            cmd = [sys.executable, __file__, "--config", args.config, "--updates", str(args.updates),
                   "--seeds", str(args.seeds), "--child", name, str(d), *args.overrides]
            out = subprocess.run(cmd, capture_output=True, text=True, env=env)
            line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
            if out.returncode or not line:
                print(f"{name:6s} {d:7d}  failed:\n{out.stderr[-2000:]}")
                continue
            mode, sps, tc = line[-1].split()[1:]
            print(f"{name:6s} {d:7d} {mode:>6s} {float(sps):12,.0f} {float(tc):10.1f}", flush=True)


if __name__ == "__main__":
    main()
