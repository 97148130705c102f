"""What does a stop-sign driver show by where it stands? A diagnostic for the four-way's hardest
vehicles to read (the opposing stop-sign lane, a third of the vehicle-steps near the centre).

    python research/stop_lane_cues.py [--episodes 512] [--ego mixed] [--env FIELD=VALUE ...]

Drives the evaluation's fixed scenarios (first episode only, as the identifiability measure of
:mod:`jaxnav.learn.identify`) with a scripted ego (``mixed`` by default: the identifiability
run's), and splits the stop-sign lane's vehicle-steps within 30 m of the centre into

* *first, standing*: the lane's front vehicle, still (noise-free speed < 0.1 m/s);
* *queued, standing*: a still vehicle behind another one of the lane;
* *moving*: the rest.

For each it prints the share of the lane's steps, the majority-guess trait accuracy, how
tightly the standing positions cluster (share within 0.3 m of the median), the trait
percentiles of the position along the lane, and the accuracy of the best rule on the position
alone (the majority trait of each 0.25 m bin, fitted on the same steps: an optimistic bound for a
reader of where the vehicles stand). A first vehicle that stops at the same place whatever its
minimum gap shows nothing by standing; a queued one keeps its minimum gap to the one ahead.
Noise-free positions (the privileged labels), host-side numpy for the split.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from jaxnav.cli_args import env_field, positive_int  # noqa: E402

NEAR_M = 30.0
BIN_M = 0.25         # m


def best_bin_rule(position, label, width=BIN_M):
    """Accuracy of predicting ``label`` (0/1) by the majority of each ``width`` bin of
    ``position`` (both ``[K]``), fitted on the same data; ``nan`` for no data."""
    if len(label) == 0:
        return float("nan")
    idx = np.floor(position / width).astype(np.int64)
    _, inv = np.unique(idx, return_inverse=True)
    ones = np.bincount(inv, weights=label.astype(np.float64))
    count = np.bincount(inv)
    return float(np.maximum(ones, count - ones).sum() / len(label))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=positive_int, default=512)
    ap.add_argument("--ego", default="mixed", help="scripted ego policy (jaxnav.policies), or mixed")
    ap.add_argument("--env", nargs="+", type=env_field, default=[], metavar="FIELD=VALUE", help="EnvParams overrides")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import jaxnav
    from jaxnav.evaluate import scenario_keys
    from jaxnav.sim.scenarios import scenario_reset_keys, scenario_step_keys
    from jaxnav.policies import make_policy
    from jaxnav.sim import driver
    from jaxnav.evaluate.identifiability import standing_and_front
    from jaxnav.learn.identify import near_centre
    from jaxnav.sim.layout import lane_arrays

    env = jaxnav.make("four_way")
    params = env.default_params.replace(**dict(args.env))
    n, steps = env.n_vehicles, int(params.max_steps)
    vertical = np.asarray(lane_arrays(env.layout, n)["vertical"])
    policy, privileged = make_policy(args.ego, env, params)
    keys = scenario_keys(args.episodes)
    b = keys.shape[0]

    def run(keys):
        state, ob = driver.reset(env, scenario_reset_keys(keys), params)
        ks = scenario_step_keys(keys, steps)
        rec = lambda ob, act, ex, r: (ob.obs[1:1 + n, 6] > 0.5, ob.trait, ob.true_pos[1:1 + n], ob.new_agent[1:1 + n],
                                      r.done)
        _, out = driver.drive(env, policy, params, state, ob, jnp.zeros((b,), jnp.int32), ks, record=rec,
                              privileged=privileged)
        return out

    present, trait, pos, new, done = (np.asarray(x) for x in jax.jit(run)(keys))       # [T, B, N(, 2)]
    first_episode = (np.cumsum(done, 0) - done) == 0                                      # [T, B]
    prev_pos = np.concatenate([pos[:1], pos[:-1]], 0)                                     # the previous 0.1 s step
    fresh = new | np.concatenate([np.ones_like(new[:1]), ~present[:-1]], 0)
    standing, is_first = (np.asarray(x) for x in standing_and_front(pos, prev_pos, present, fresh, vertical))
    lane = present & np.asarray(near_centre(pos, NEAR_M)) & first_episode[..., None] & vertical[None, None, :]
    along = np.abs(pos[..., 1])                               # the lane runs along y toward the centre
    groups = (("first, standing", lane & standing & is_first), ("queued, standing", lane & standing & ~is_first),
              ("moving", lane & ~standing))
    total = lane.sum()
    print(f"four-way stop-sign lane within {NEAR_M:.0f} m, ego {args.ego}, {b} scenarios (first episode): "
          f"{int(total)} vehicle-steps")
    print(f"{'vehicle-steps':18s} {'share':>6s} {'majority':>8s} {'within 0.3 m':>12s} "
          f"{'position p10/p50/p90: conservative | aggressive (m from the centre)':>66s} {'best bin rule':>13s}")
    for name, m in groups:
        x, t = along[m], trait[m]
        if len(t) == 0:
            print(f"{name:18s} {0:6.3f}")
            continue
        med = np.median(x)
        pct = [np.percentile(x[t == k], [10, 50, 90]) if np.any(t == k) else [np.nan] * 3 for k in (0, 1)]
        cells = " | ".join("/".join(f"{v:5.1f}" for v in p) for p in pct)
        print(f"{name:18s} {m.sum() / total:6.3f} {max(t.mean(), 1 - t.mean()):8.3f} "
              f"{float((np.abs(x - med) < 0.3).mean()):12.3f} {cells:>66s} {best_bin_rule(x, t):13.3f}")


if __name__ == "__main__":
    main()
