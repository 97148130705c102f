"""How well the motion filter of ``planner_motion`` reads each lane's drivers.

    python research/motion_filter.py [--episodes 500] [--p-aggressive 0.5] [--layout four_way]
                                  [--ego planner_motion | mixed | always_go | gap]

Drives ``planner_motion`` (or, with ``--ego``, a scripted ego the filter only watches: ``mixed``
is the identifiability run's) on the fixed evaluation scenarios and prints the filter's trait and
intention accuracy (the posterior's most likely state, :mod:`jaxnav.policies.belief`) within
30 m of the centre, split into the crossing (horizontal) lanes and the stop-sign (vertical)
lane, beside the share of vehicle-steps each holds. The split is read through the evaluation's
own counters: one run scores ``correct & lane`` and ``lane`` in the two accuracy slots, so
``accuracy(lane) = their ratio``; a second run does the same for the intention.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxnav.policies import belief  # noqa: E402
from jaxnav import policies as Pol  # noqa: E402
from jaxnav.evaluate.metrics import reduce_metrics  # noqa: E402
from jaxnav.evaluate.scenarios import run_scenarios
from jaxnav.sim.scenarios import batched_params, scenario_keys  # noqa: E402
from jaxnav.sim import layout as L  # noqa: E402
from jaxnav.sim import make  # noqa: E402


def observed(env, params, ego: str):
    """``(policy, initial carry)``: scripted ``ego`` drives; the motion filter watches beside it
    (its extras are the filter's, as ``planner_motion``'s)."""
    drive, _ = Pol.make_policy(ego, env, params)
    parts = belief.particles()

    def policy(carry, ob, key):
        k_ego, k_filter = jax.random.split(key)
        log_w, extras = belief.observe(env, params, parts, carry["filter"], ob, k_filter)
        ego_carry, action, _ = drive(carry["ego"], ob, k_ego)
        return {"ego": ego_carry, "filter": belief.next_carry(ob, action, log_w)}, action, extras

    return policy, lambda b: {"ego": jnp.zeros((b,), jnp.int32), "filter": belief.initial_carry(env, params, b)}


def make_counter(env, params, ego: str = "planner_motion"):
    """``count(keys, in_lane bool [N], intention bool) -> ((correct & lane) / all, lane / all)``
    within 30 m: one compiled program for every lane and state."""
    def step_record(in_lane, intention):
        def rec(ob, action, ex, result):
            correct = jnp.where(intention, ex["intention_correct"], ex["trait_correct"])
            return {"trait_correct": correct & in_lane, "intention_correct": in_lane}
        return rec

    def run(env_params, k, in_lane, intention):
        if ego == "planner_motion":
            policy, _ = Pol.make_policy("planner_motion", env, env_params, Pol.PolicyOptions())
            carry0 = belief.initial_carry(env, env_params, k.shape[0])
        else:
            policy, init = observed(env, env_params, ego)
            carry0 = init(k.shape[0])
        return run_scenarios(env, policy, carry0, env_params, k, int(params.max_steps), horizon=1,
                             step_record=step_record(in_lane, intention), privileged=True)[0]

    fn = jax.jit(jax.vmap(run, in_axes=(0, None, None, None)))
    batched = batched_params(params, [float(params.p_aggressive)])

    def count(keys, in_lane, intention):
        stats = fn(batched, keys, jnp.asarray(in_lane), jnp.asarray(intention))
        m = reduce_metrics(jax.tree.map(lambda x: np.asarray(x)[:, None], stats))
        return float(np.asarray(m["trait_acc_near"]).ravel()[0]), float(np.asarray(m["intention_acc_near"]).ravel()[0])

    return count


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--p-aggressive", type=float, default=0.5)
    ap.add_argument("--layout", default="four_way", choices=("four_way", "t_junction"))
    ap.add_argument("--ego", default="planner_motion", choices=("planner_motion", "mixed", "always_go", "gap"),
                    help="who drives the ego (the filter only watches a scripted one; mixed: the "
                         "identifiability run's ego)")
    args = ap.parse_args(argv)
    env = make(args.layout)
    params = env.default_params.replace(p_aggressive=args.p_aggressive)
    keys = scenario_keys(args.episodes)
    t0 = time.perf_counter()
    print(f"{args.layout}, p(aggressive) {args.p_aggressive}, {args.episodes} scenarios, ego {args.ego}, within 30 m:")
    count = make_counter(env, params, args.ego)
    vertical = np.asarray(L.lane_arrays(env.layout, env.n_vehicles)["vertical"])
    for lane in ("horizontal", "vertical"):
        accs, share = [], None
        for intention in (False, True):
            correct, share = count(keys, vertical if lane == "vertical" else ~vertical, intention)
            accs.append(correct / share if share > 0 else float("nan"))
        print(f"  {lane:10s} lanes: {share:.3f} of the vehicle-steps, trait {accs[0]:.3f}, intention {accs[1]:.3f}")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
