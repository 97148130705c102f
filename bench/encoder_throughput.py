"""Throughput of the st_gat encoder: agent-graphs (one scene of A agents, one step) per second.

    PYTHONPATH=. python bench/encoder_throughput.py [--batch 1024] [--agents 13] [--hidden 64]
        [--chunks 32 128 1024] [--impls dense segment] [--repeats 5]

Forward = one encoder step for the whole batch; forward+backward = gradient of a scalar loss
of the embeddings w.r.t. the parameters. The batch is processed in chunks with
``jax.lax.map(..., batch_size=chunk)`` (a vmap per chunk; chunk = batch is one plain vmap).
Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import nets


def make_batch(batch: int, agents: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs = np.zeros((batch, agents, 7), np.float32)
    obs[..., :2] = rng.uniform(-60, 60, (batch, agents, 2))
    obs[..., 2:4] = rng.uniform(-10, 10, (batch, agents, 2))
    n_veh = (agents - 1) * 2 // 3
    obs[:, : 1 + n_veh, 4] = 1.0
    obs[:, 1 + n_veh :, 5] = 1.0
    obs[..., 6] = (rng.uniform(size=(batch, agents)) < 0.8).astype(np.float32)
    obs[:, 0, 6] = 1.0
    obs[..., :6] *= obs[..., 6:7]
    reset = rng.uniform(size=(batch, agents)) < 0.05
    return jnp.asarray(obs), jnp.asarray(reset)


def timed(fn, *args, repeats: int):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn(*args)
    jax.block_until_ready(out)
    return compile_s, (time.perf_counter() - t0) / repeats


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--agents", type=int, default=13)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--chunks", type=int, nargs="+", default=[32, 128, 1024])
    ap.add_argument("--impls", nargs="+", default=["layout", "dense", "segment"],
                    help="layout = dense graph + fixed slot layout (the training default)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    obs, reset = make_batch(args.batch, args.agents)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; st_gat hidden={args.hidden} "
          f"A={args.agents} batch={args.batch}")
    print(f"{'impl':8s} {'chunk':>6s} {'fwd graphs/s':>13s} {'fwd compile s':>14s} "
          f"{'f+b graphs/s':>13s} {'f+b compile s':>14s}")
    for impl in args.impls:
        n_veh = (args.agents - 1) * 2 // 3
        if impl == "layout":
            enc = nets.Encoder(kind="st_gat", hidden=args.hidden, graph_impl="dense",
                               slot_layout=(n_veh, args.agents - 1 - n_veh))
        else:
            enc = nets.Encoder(kind="st_gat", hidden=args.hidden, graph_impl=impl)
        carry1 = enc.initial_carry(args.agents)
        params = enc.init(jax.random.key(0), carry1, obs[0], reset[0])
        carry = jax.tree.map(lambda x: jnp.broadcast_to(x, (args.batch,) + x.shape), carry1)
        carry = jax.tree.map(lambda x: x + 0.1, carry)

        for chunk in args.chunks:
            def step(p, c, o, r):
                return enc.apply(p, c, o, r)

            def forward(p, c, o, r, chunk=chunk):
                return jax.lax.map(lambda xs: step(p, *xs), (c, o, r), batch_size=chunk)

            def loss(p, c, o, r, chunk=chunk):
                new_c, emb = forward(p, c, o, r, chunk)
                return jnp.mean(jnp.square(emb)) + jnp.mean(jnp.square(new_c["top"][1]))

            fwd = jax.jit(forward)
            fb = jax.jit(jax.value_and_grad(loss))
            c_f, t_f = timed(fwd, params, carry, obs, reset, repeats=args.repeats)
            c_b, t_b = timed(fb, params, carry, obs, reset, repeats=args.repeats)
            print(f"{impl:8s} {chunk:6d} {args.batch / t_f:13,.0f} {c_f:14.2f} "
                  f"{args.batch / t_b:13,.0f} {c_b:14.2f}", flush=True)


if __name__ == "__main__":
    main()
