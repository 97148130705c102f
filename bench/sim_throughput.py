"""Simulator throughput: env-steps per second of one jitted ``lax.scan`` of 250 random-action
steps over a batch of intersections, and the compile time. Prints figures; asserts nothing.

    python bench/sim_throughput.py [--batches 256 1024 4096 16384] [--layout four_way] [--chunk 0]

Every step's whole observation, reward and done flags are consumed (summed into the carry), so
XLA cannot skip any of the work a learner needs; a last line at the largest batch also consumes
the supervision labels of ``info`` (traits, intentions, noise-free states, new-agent flags).

``--chunk K`` (default: 0 = whole batch at once) processes the batch as ``lax.map`` over chunks of
K environments, which keeps each chunk's working set in cache. When highway-env is installed its
``intersection-v0`` is timed in the same run, in simulated seconds per wall-clock second.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

import jaxnav
from jaxnav.sim import layout as L
from jaxnav.sim import rng

STEPS = 250


def make_rollout(env, params, batch, chunk, labels=False):
    def one(key):
        k0, k1 = jax.random.split(key)
        obs, st = env.reset(k0, params)

        def body(carry, k):
            st, acc = carry
            a = (rng.bits(k, (), stream=99) % 3).astype(jnp.int32)
            obs, st, r, te, tr, info = env.step(k, st, a, params)
            acc = acc + r + obs.sum() + te + tr
            if labels:
                acc = acc + info["true_agents"].sum() + info["trait"].sum() + info["intention"].sum() \
                    + info["new_agent"].sum()
            return (st, acc), None

        # per-step keys from the cheap counter-based generator (threefry would dominate here)
        step_keys = rng.bits(k1, (STEPS, 2), stream=98)
        (st, acc), _ = jax.lax.scan(body, (st, jnp.float32(0)), step_keys)
        return acc

    many = jax.vmap(one)
    if chunk and chunk < batch:
        def run(keys):
            return jax.lax.map(many, keys.reshape(batch // chunk, chunk)).reshape(batch)
    else:
        run = many
    return jax.jit(run)


def bench_jaxnav(layout, batches, chunk, repeats=2, labels=False):
    env = jaxnav.make(layout)
    params = env.default_params
    rows = []
    for b in batches:
        fn = make_rollout(env, params, b, chunk, labels)
        keys = jax.random.split(jax.random.key(0), b)
        t0 = time.perf_counter()
        compiled = fn.lower(keys).compile()
        t_compile = time.perf_counter() - t0
        compiled(keys).block_until_ready()               # warm-up
        best = float("inf")
        for r in range(repeats):
            keys = jax.random.split(jax.random.key(r + 1), b)
            t0 = time.perf_counter()
            compiled(keys).block_until_ready()
            best = min(best, time.perf_counter() - t0)
        sps = b * STEPS / best
        rows.append((b, sps, t_compile))
        what = " + labels" if labels else ""
        print(f"  batch {b:6d}{what}: {sps / 1e6:6.3f} M env-steps/s  ({sps * L.DT:,.0f} simulated s per s)   compile {t_compile:5.2f} s")
    return rows


def bench_highway(seconds=10.0):
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401
    except ImportError:
        print("  highway-env not installed: skipped (pip install highway-env)")
        return None
    env = gym.make("intersection-v0")
    env.reset(seed=0)
    freq = env.unwrapped.config["policy_frequency"]
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, te, tr, _ = env.step(env.action_space.sample())
        steps += 1
        if te or tr:
            env.reset()
    wall = time.perf_counter() - t0
    sim_s = steps / freq
    print(f"  highway-env intersection-v0: {steps / wall:,.1f} steps/s = {sim_s / wall:,.1f} simulated s per s")
    return sim_s / wall


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 1024, 4096, 16384])
    ap.add_argument("--layout", default="four_way")
    ap.add_argument("--chunk", type=int, default=0)
    args = ap.parse_args()
    print(f"jaxnav {args.layout} (N=8 vehicles, M=4 pedestrians), {STEPS}-step scan, random actions, "
          f"chunk={args.chunk or 'none'}, devices={jax.devices()}")
    rows = bench_jaxnav(args.layout, args.batches, args.chunk)
    bench_jaxnav(args.layout, [max(args.batches)], args.chunk, labels=True)
    hw = bench_highway()
    if hw:
        best = max(r[1] for r in rows) * L.DT
        print(f"  speed-up over highway-env (simulated seconds per second): {best / hw:,.0f}x")


if __name__ == "__main__":
    main()
