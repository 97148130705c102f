"""End-to-end training throughput: environment steps per second of whole updates (rollout +
auxiliary update + PPO update), compile time, peak memory; for Base and the full method.

    python bench/train_throughput.py [--config configs/default.yaml] [--updates 3] [--methods base full]

Also counts the network work: encoder FLOPs per graph-step measured by XLA's cost analysis, and
reports how close the pipeline comes to the CPU's matmul ceiling (given by --peak-gflops).
"""

from __future__ import annotations

import argparse
import resource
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
}


def encoder_flops(cfg, with_ego=True):
    enc = nets.Encoder(kind=cfg.encoder, hidden=cfg.hidden, with_ego=with_ego,
                       slot_layout=(cfg.n_vehicles, cfg.n_pedestrians))     # as in training
    a = 1 + cfg.n_vehicles + cfg.n_pedestrians
    obs = jnp.zeros((a, 7)).at[:, 6].set(1.0).at[:, 4].set(1.0)
    carry = enc.initial_carry(a)
    v = enc.init(jax.random.PRNGKey(0), carry, obs, jnp.zeros(a, bool))
    f = jax.jit(lambda v, c, o: enc.apply(v, c, o, jnp.zeros(a, bool)))
    cost = f.lower(v, carry, obs).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost.get("flops", 0.0))


def bench(cfg, updates):
    tr = Trainer(cfg)
    cf = None
    if cfg.method.counterfactual:
        cf = jax.jit(Pretrainer(cfg).init)(jax.random.PRNGKey(1)).params
    runner = jax.jit(lambda k: tr.init(k, cf))(jax.random.PRNGKey(0))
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


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--methods", nargs="+", default=["base", "full"], choices=sorted(METHODS))
    ap.add_argument("--peak-gflops", type=float, default=170.0, help="CPU matmul ceiling for the ratio")
    ap.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = ap.parse_args()
    base_cfg = load_config(args.config, overrides=args.overrides)
    print(f"config {args.config}: num_envs={base_cfg.num_envs} rollout_len={base_cfg.rollout_len} "
          f"epochs={base_cfg.update_epochs}x{base_cfg.num_minibatches} hidden={base_cfg.hidden} devices={jax.devices()}")
    fl = encoder_flops(base_cfg)
    print(f"encoder ({base_cfg.encoder}, A={1 + base_cfg.n_vehicles + base_cfg.n_pedestrians}): "
          f"{fl / 1e6:.2f} MFLOP per graph-step forward (XLA cost analysis)")
    for name in args.methods:
        cfg = base_cfg.replace(**METHODS[name])
        sps, tc = bench(cfg, args.updates)
        # encoder passes per env-step: rollout forward (aux + cf) + aux update fwd+bwd (~3x) per aux epoch
        n_fwd = (1 if cfg.method.aux_encoder else 0) + (1 if cfg.method.counterfactual else 0)
        n_fwd += 3 * cfg.aux_epochs * (1 if cfg.method.aux_encoder else 0)
        gflops = sps * n_fwd * fl / 1e9
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 / 1024
        print(f"  {name:5s}: {sps:8,.0f} env-steps/s   compile {tc:5.1f} s   peak RSS so far {peak:.2f} GB   "
              f"encoder work {gflops:5.1f} GFLOP/s = {100 * gflops / args.peak_gflops:4.1f}% of {args.peak_gflops:.0f}")


if __name__ == "__main__":
    main()
