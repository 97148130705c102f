"""End-to-end training throughput: simulator steps and policy decisions per second of whole
updates (rollout + auxiliary update + PPO update), compile time, peak memory; for Base and the
full method (and Base+ISI(GT), ``--methods isi_gt``), at one or several decision intervals and
policy inputs (``--inputs flat ego_attention``).

    python bench/train_throughput.py [--config configs/default.yaml] [--updates 3] [--methods base full]
                                     [--intervals 1 3] [--inputs flat ego_attention] [--breakdown | --profile]
                                     [--cpus 0] [key=value ...]

``--breakdown`` times the phases of one update instead, each jitted alone: the rollout (collect
and targets), the auxiliary update and the PPO update (seconds per update and their shares).
``--profile`` traces one compiled update with ``jax.profiler`` and attributes each operation's
time to its phase (the update's named scopes) and network part (the operation's name), so the
shares are those of the whole program, not of phases compiled alone.

Each (method, interval, input) runs in its own process, so its peak memory (max RSS) is its own.
``--cpus 0`` pins each of those processes to the listed CPUs (``os.sched_setaffinity``, before
XLA sizes its thread pools): the update's work on one core against the same on all of them
shows how much of the machine the update uses.

Also counts the network work: encoder FLOPs per graph-step measured by XLA's cost analysis, and
reports the encoder's arithmetic rate against the CPU's matmul ceiling (measured on a 1024^2
float32 product, or given by --peak-gflops).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp

from jaxnav import nets
from jaxnav.config import load_config
from jaxnav.learn.pretrain import Pretrainer
from jaxnav.learn.trainer import Trainer

METHODS = {
    "base": dict(isi="none", tp="none", interactivity=False),
    "full": dict(isi="a", tp="weighted", interactivity=True),
    "isi_a": dict(isi="a", tp="none", interactivity=False),
    "isi_gt": dict(isi="gt", tp="none", interactivity=False),
}


def encoder_flops(cfg, with_ego=True):
    enc = nets.Encoder(kind=cfg.encoder.kind, hidden=cfg.encoder.hidden, with_ego=with_ego,
                       slot_layout=(cfg.world.n_vehicles, cfg.world.n_pedestrians))     # as in training
    a = 1 + cfg.world.n_vehicles + cfg.world.n_pedestrians
    obs = jnp.zeros((a, 7)).at[:, 6].set(1.0).at[:, 4].set(1.0)
    carry = enc.initial_carry(a)
    v = enc.init(jax.random.PRNGKey(0), carry, obs, jnp.zeros(a, bool))
    f = jax.jit(lambda v, c, o: enc.apply(v, c, o, jnp.zeros(a, bool)))
    cost = f.lower(v, carry, obs).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost.get("flops", 0.0))


def _trainer_and_runner(cfg):
    """A :class:`Trainer` for ``cfg`` and its initial runner (fresh counterfactual params if the
    method has them)."""
    tr = Trainer(cfg)
    cf = None
    if cfg.spec.counterfactual:
        cf = jax.jit(Pretrainer(cfg).init)(jax.random.PRNGKey(1)).params
    return tr, jax.jit(lambda k: tr.init(k, cf))(jax.random.PRNGKey(0))


def matmul_ceiling(n=1024, repeats=10):
    """Measured GFLOP/s of one jitted ``[n, n] @ [n, n]`` float32 product on this machine (the
    ceiling the update's arithmetic rate is compared against)."""
    a = jnp.ones((n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = f(a)
    jax.block_until_ready(out)
    return 2 * n ** 3 * repeats / (time.perf_counter() - t0) / 1e9


def bench(cfg, updates):
    """(simulator steps/s of whole updates, compile seconds of the update program)."""
    tr, runner = _trainer_and_runner(cfg)
    upd = tr.update_fn()
    t0 = time.perf_counter()
    compiled = upd.lower(runner).compile()
    t_compile = time.perf_counter() - t0
    runner, _ = compiled(runner)
    jax.block_until_ready(runner.params)
    t0 = time.perf_counter()
    for _ in range(updates):
        runner, m = compiled(runner)
    jax.block_until_ready(runner.params)
    dt = time.perf_counter() - t0
    sps = updates * cfg.steps_per_update / dt
    return sps, t_compile


def breakdown(cfg, repeats):
    """Seconds per update of each phase, each jitted alone: the rollout (collect + targets), the
    auxiliary update and the PPO update. Returns ``{phase: seconds}``."""
    tr, runner = _trainer_and_runner(cfg)
    k = jax.random.split(jax.random.PRNGKey(2), 3)

    def collect(r):
        env_out, traj = tr._collect(r, k[0])
        return tr._targets(r, env_out, traj, k[1])

    data = jax.jit(collect)(runner)
    carry0 = runner.env["carry"]
    phases = {"rollout": (jax.jit(collect), (runner,))}
    if tr.spec.separate_aux_update:
        phases["auxiliary update"] = (jax.jit(lambda p, o, d: tr._update_auxiliary(p, o, carry0, d, k[2])),
                                      (runner.params, runner.opt_state, data))
    ent_coef = tr.ent_coef(runner.update)
    phases["PPO update"] = (jax.jit(lambda p, o, d: tr._update_policy(p, o, carry0, d, k[2], ent_coef)),
                            (runner.params, runner.opt_state, data))
    out = {}
    for name, (fn, fargs) in phases.items():
        jax.block_until_ready(fn(*fargs))          # compile + one warm call
        t0 = time.perf_counter()
        for _ in range(repeats):
            res = fn(*fargs)
        jax.block_until_ready(res)
        out[name] = (time.perf_counter() - t0) / repeats
    return out


#: the phases of an update: the named scopes of :meth:`jaxnav.learn.trainer.Trainer.update`
PROFILE_PHASES = ("rollout", "auxiliary_update", "ppo_update")
#: the network parts an operation is placed in, by a substring of its name (first match wins)
PROFILE_PARTS = (("policy inputs (ego attention)", "Policy.inputs"), ("policy LSTMs and heads", "Policy"),
                 ("encoder bottom LSTMs", "bottom_lstm"), ("encoder message passing", "graph"),
                 ("encoder top LSTMs", "top_lstm"), ("ISI and TP heads", "Head"))


def _op_names(hlo_text: str) -> dict:
    """``{instruction name: op_name metadata}`` of a compiled program's text."""
    names = {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{[^}]*op_name=\"([^\"]*)\"", line)
        if m:
            names[m.group(1)] = m.group(2)
    return names


def profile(cfg):
    """Seconds of one traced update by (phase, network part): ``({(phase, part): s}, wall s of the
    traced update)``. Loops and conditionals are left out (their time is their bodies'), so the
    sum is the time the operations ran, on either core."""
    tr, runner = _trainer_and_runner(cfg)
    compiled = tr.update_fn().lower(runner).compile()
    names = _op_names(compiled.as_text())
    runner, _ = compiled(runner)
    jax.block_until_ready(runner.params)
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            t0 = time.perf_counter()
            runner, _ = compiled(runner)
            jax.block_until_ready(runner.params)
            wall = time.perf_counter() - t0
        with gzip.open(sorted(glob.glob(f"{d}/**/*.trace.json.gz", recursive=True))[-1]) as f:
            trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    out = collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name not in names or name.startswith(("while", "cond")):
            continue
        op = names[name]
        phase = next((p for p in PROFILE_PHASES if p in op), "other")
        part = next((label for label, key in PROFILE_PARTS if key in op), "the rest")
        out[(phase, part)] += e.get("dur", 0) / 1e6
    return dict(out), wall


def _child(args):
    """One (method, interval) measurement; prints one machine-readable line."""
    if args.cpus:
        os.sched_setaffinity(0, args.cpus)
    cfg = load_config(args.config, overrides=args.overrides).replace(
        method=METHODS[args.child[0]], policy={"decision_interval": int(args.child[1]), "input": args.child[2]})
    if args.profile:
        parts, wall = profile(cfg)
        print("PROFILE " + json.dumps({"wall": wall, "parts": [[p, q, v] for (p, q), v in parts.items()]}), flush=True)
        return
    if args.breakdown:
        parts = breakdown(cfg, args.updates)
        print("PHASES " + " ".join(f"{k.replace(' ', '_')}={v}" for k, v in parts.items()), flush=True)
        return
    sps, tc = bench(cfg, args.updates)
    fl = encoder_flops(cfg)
    # encoder passes per decision: rollout forward (aux + cf) + aux update fwd+bwd (~3x) per aux epoch
    # (XLA's cost analysis counts a loop body once, so the whole program's count is no use here)
    n_fwd = (1 if cfg.spec.aux_encoder else 0) + (1 if cfg.spec.counterfactual else 0)
    n_fwd += 3 * cfg.auxiliary.epochs * (1 if cfg.spec.aux_encoder else 0)
    gflops = sps / cfg.policy.decision_interval * n_fwd * fl / 1e9
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 / 1024
    print(f"RESULT {sps} {sps / cfg.policy.decision_interval} {tc} {peak} {gflops}", flush=True)


def _print_profile(title, result):
    parts = result["parts"]
    total = sum(v for _, _, v in parts)
    print(f"{title}: one traced update {result['wall']:.2f} s wall, operations {total:.2f} s")
    for phase in PROFILE_PHASES + ("other",):
        rows = sorted([(v, q) for p, q, v in parts if p == phase], reverse=True)
        s = sum(v for v, _ in rows)
        if s < 0.005:
            continue
        print(f"  {phase.replace('_', ' '):18s} {s:6.2f} s ({s / total:4.0%}): "
              + ", ".join(f"{q} {v:.2f} s ({v / total:.0%})" for v, q in rows), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--methods", nargs="+", default=["base", "full"], choices=sorted(METHODS))
    ap.add_argument("--intervals", type=int, nargs="+", default=None,
                    help="decision intervals to measure (default: the config's)")
    ap.add_argument("--peak-gflops", type=float, default=None,
                    help="matmul ceiling for the ratio (default: measured, a 1024^2 float32 product)")
    ap.add_argument("--inputs", nargs="+", default=None, choices=["flat", "ego_attention"],
                    help="policy inputs to measure (default: the config's policy.input)")
    ap.add_argument("--breakdown", action="store_true",
                    help="instead: seconds per update of the rollout, the auxiliary and the PPO update, each alone")
    ap.add_argument("--profile", action="store_true",
                    help="instead: one traced update's operation time by phase and network part")
    ap.add_argument("--cpus", type=int, nargs="+", default=None,
                    help="pin each measurement's process to these CPUs (e.g. 0: one core)")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = ap.parse_args()
    if args.child:
        return _child(args)
    base_cfg = load_config(args.config, overrides=args.overrides)
    print(f"config {args.config}: num_envs={base_cfg.ppo.num_envs} rollout_len={base_cfg.ppo.rollout_len} "
          f"epochs={base_cfg.ppo.update_epochs}x{base_cfg.ppo.num_minibatches} hidden={base_cfg.encoder.hidden} devices={jax.devices()}")
    fl = encoder_flops(base_cfg)
    print(f"encoder ({base_cfg.encoder.kind}, A={1 + base_cfg.world.n_vehicles + base_cfg.world.n_pedestrians}): "
          f"{fl / 1e6:.2f} MFLOP per graph-step forward (XLA cost analysis)")
    intervals = args.intervals or [base_cfg.policy.decision_interval]
    inputs = args.inputs or [base_cfg.policy.input]
    peak_gflops = args.peak_gflops or matmul_ceiling()
    print(f"matmul ceiling: {peak_gflops:.0f} GFLOP/s ({'given' if args.peak_gflops else 'measured, 1024^2 float32'})")
    print(f"{'method':6s} {'k':>2s} {'policy input':>13s} {'sim steps/s':>12s} {'decisions/s':>12s} {'compile s':>10s} "
          f"{'peak RSS GB':>12s} {'encoder GFLOP/s':>16s}")
    for name in args.methods:
        for k in intervals:
            for inp in inputs:
                cmd = [sys.executable, __file__, "--config", args.config, "--updates", str(args.updates),
                       "--child", name, str(k), inp, *(["--breakdown"] if args.breakdown else []),
                       *(["--profile"] if args.profile else []),
                       *(["--cpus", *map(str, args.cpus)] if args.cpus else []), *args.overrides]
                out = subprocess.run(cmd, capture_output=True, text=True)
                prof = [x for x in out.stdout.splitlines() if x.startswith("PROFILE ")]
                if prof:
                    _print_profile(f"{name} k={k} {inp}", json.loads(prof[-1][len("PROFILE "):]))
                    continue
                phases = [x for x in out.stdout.splitlines() if x.startswith("PHASES ")]
                if phases:
                    parts = dict(x.split("=") for x in phases[-1].split()[1:])
                    total = sum(float(v) for v in parts.values())
                    print(f"{name:6s} {k:2d} {inp:>13s}  per update: "
                          + ", ".join(f"{p.replace('_', ' ')} {float(v):.2f} s ({float(v) / total:.0%})"
                                      for p, v in parts.items()) + f"; sum {total:.2f} s", flush=True)
                    continue
                line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
                if out.returncode or not line:
                    print(f"{name:6s} {k:2d} {inp:>13s}  failed:\n{out.stderr[-2000:]}")
                    continue
                sps, dps, tc, peak, gflops = map(float, line[-1].split()[1:])
                print(f"{name:6s} {k:2d} {inp:>13s} {sps:12,.0f} {dps:12,.0f} {tc:10.1f} {peak:12.2f} "
                      f"{gflops:7.1f} ({100 * gflops / peak_gflops:4.1f}%)", flush=True)


if __name__ == "__main__":
    main()
