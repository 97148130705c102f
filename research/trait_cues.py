"""How often do the drivers' traits show in their motion? A diagnostic for identifiability.

    python research/trait_cues.py [--batch 256] [--env FIELD=VALUE ...] [--action 0|1|2]

Rolls ``--batch`` worlds for 250 steps with a fixed ego action (0, the default: the ego waits
near its start, so one episode; with 2 it drives through and the worlds auto-reset) and reads
the true state of every present vehicle at every step. Prints, overall and for vehicles within 30 m of the intersection centre (split into the
crossing lanes and the stop-sign lane):

* how often a vehicle drives within 0.3 m/s of its desired speed v* (where v* shows);
* the trait accuracy of simple rules: the *oracle* "aggressive iff v* > 8.7 m/s" (what v* alone
  would tell if it were seen), and the best threshold on the vehicle's current speed and on the
  highest speed it has shown since it entered (what a reader of the speeds alone gets);
* the intention accuracy of knowing the trait (intention = "not yield" iff aggressive);
* for the stop-sign lane, the share of conservative vehicle-steps (what guessing the majority
  gets) and the best *standing rule* "conservative iff it has stood still for at least tau s"
  (an aggressive driver crosses at its first chance, a conservative one waits for the ego to be
  gone: how long a driver has stood at its line is a cue of its own motion that the class
  parameters do not count), the share of those steps at the stop line and the median time the
  drivers there have stood, by trait.

These are the cues the paper's classes offer through speed (desired speeds 8.4-9.0 m/s,
std 0.2 m/s); the minimum gaps and the yield behaviour are further cues, not counted in the
table. Last, the trait accuracy of a Bayes reader that sees the class parameters themselves
(desired speed, minimum gap, intention; :func:`jaxnav.evaluate.identifiability.trait_bayes_ceiling`):
the ceiling of a reader of each driver's own motion.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from jaxnav.cli_args import env_field  # noqa: E402

NEAR_M = 30.0
AT_DESIRED = 0.3      # m/s
STAND_V = 0.1         # m/s, "standing still"
AT_LINE_M = 1.5       # m, "at its stop line"
V_SPLIT = 8.7         # m/s, between the conservative (8.4 / 8.6) and aggressive (8.8 / 9.0) means


def standing_rule(stood_s, conservative, mask, taus=np.arange(0.0, 25.01, 0.5)):
    """The best rule "conservative iff it has stood still for at least tau s" over ``taus``.

    ``stood_s``: seconds each vehicle-step's vehicle has stood still without a break;
    ``conservative``: its true trait is conservative; ``mask``: the vehicle-steps counted (same
    shapes). Returns ``(accuracy, tau)``, the first best tau on ties."""
    rules = [(float(((stood_s >= tau) == conservative)[mask].mean()), float(tau)) for tau in taus]
    return max(rules, key=lambda r: r[0])


def _median(x):
    return float(np.median(x)) if x.size else float("nan")


def _mean(x):
    return float(x.mean()) if x.size else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--layout", default="four_way", choices=["four_way", "t_junction"])
    ap.add_argument("--action", type=int, default=0, choices=[0, 1, 2], help="the ego's fixed action")
    ap.add_argument("--env", nargs="+", type=env_field, default=[], metavar="FIELD=VALUE", help="EnvParams overrides")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    overrides = dict(args.env)

    import jax
    import jax.numpy as jnp

    import jaxnav
    from jaxnav.sim import layout as L
    from jaxnav.sim.layout import lane_arrays

    env = jaxnav.make(args.layout)
    params = env.default_params.replace(**overrides)
    steps, n = int(params.max_steps), env.n_vehicles

    def roll(key):
        k0, k1 = jax.random.split(key)
        _, state, labels = env.reset_with_labels(k0, params)

        def body(c, k):
            state, pos, vmax, stood = c       # pos: the noise-free positions of the vehicle rows (labels)
            veh = state.vehicles
            vmax = jnp.where(veh.active, jnp.maximum(vmax, veh.v), 0.0)
            stood = jnp.where(veh.active & (veh.v < STAND_V), stood + 1, 0)   # consecutive steps
            out = (veh.v, vmax, stood, veh.s, veh.v_des, veh.trait, veh.intention, veh.active, pos)
            _, state, _, _, _, info = env.step(k, state, args.action, params)
            fresh = info["new_agent"][1:1 + n]
            vmax = jnp.where(fresh, 0.0, vmax)
            stood = jnp.where(fresh, 0, stood)
            return (state, info["true_agents"][1:1 + n, :2], vmax, stood), out

        c0 = (state, labels["true_agents"][1:1 + n, :2], jnp.zeros(n), jnp.zeros(n, jnp.int32))
        return jax.lax.scan(body, c0, jax.random.split(k1, steps))[1]

    v, vmax, stood, s_lane, vdes, trait, intention, active, pos = (np.asarray(x) for x in jax.jit(jax.vmap(roll))(
        jax.random.split(jax.random.key(args.seed), args.batch)))
    present = active.astype(bool)
    near = present & (np.linalg.norm(pos, axis=-1) < NEAR_M)
    vertical = np.broadcast_to(lane_arrays(env.layout, n)["vertical"], present.shape)
    groups = {"all": present, f"within {NEAR_M:.0f} m": near, "  crossing lanes": near & ~vertical,
              "  stop-sign lane": near & vertical}
    changed = "".join(f", {k}={val}" for k, val in overrides.items())
    print(f"{args.layout}, {args.batch} worlds x {steps} steps, ego action {args.action}{changed}")
    print(f"{'vehicle-steps':18s} {'count':>9s} {'share':>6s} {'at v*':>6s} {'oracle v*':>9s} "
          f"{'speed rule':>15s} {'max-speed rule':>15s} {'int. | trait':>12s}")

    def best_rule(x, mask):
        return max(((float((((x > th) == (trait == 1)))[mask].mean()), th)
                    for th in np.arange(6.0, 9.2, 0.05)), key=lambda r: r[0])

    for name, m in groups.items():
        if not m.any():
            print(f"{name:18s} {0:9d}")
            continue
        at = float((np.abs(v - vdes) < AT_DESIRED)[m].mean())
        oracle = float(((vdes > V_SPLIT) == (trait == 1))[m].mean())
        sp, sp_th = best_rule(v, m)
        mx, mx_th = best_rule(vmax, m)
        it = float(((trait == 1) == (intention == 1))[m].mean())
        print(f"{name:18s} {int(m.sum()):9d} {m.sum() / present.sum():6.2f} {at:6.3f} {oracle:9.3f} "
              f"{sp:7.3f} (>{sp_th:.2f}) {mx:7.3f} (>{mx_th:.2f}) {it:12.3f}")

    stop_lane = groups["  stop-sign lane"]
    if stop_lane.any():
        conservative = float((trait == 0)[stop_lane].mean())
        stood_s = stood * L.DT
        best, tau = standing_rule(stood_s, trait == 0, stop_lane)
        standing = float((stood > 0)[stop_lane].mean())
        print(f"stop-sign lane within {NEAR_M:.0f} m: conservative share {conservative:.3f} (majority guess "
              f"{max(conservative, 1 - conservative):.3f}); standing still {standing:.3f}; standing rule "
              f"'conservative iff stood >= {tau:.1f} s' {best:.3f}")
        at_line = stop_lane & (np.abs(s_lane + L.VEHICLE_LENGTH / 2 - L.VERTICAL_STOP_S) < AT_LINE_M)
        if at_line.any():
            med = [_median(stood_s[at_line & (trait == k)]) for k in (0, 1)]
            print(f"  at its stop line (front within {AT_LINE_M} m): {at_line.sum() / stop_lane.sum():.3f} of these "
                  f"steps; stood still so far, median: conservative {med[0]:.1f} s, aggressive {med[1]:.1f} s; "
                  f"the others' mean speed {_mean(v[stop_lane & ~at_line]):.2f} m/s")

    from jaxnav.evaluate.identifiability import trait_bayes_ceiling

    cues = (("desired_speed",), ("min_gap",), ("intention",), ("desired_speed", "min_gap"),
            ("desired_speed", "min_gap", "intention"))
    print("trait accuracy of a Bayes reader that sees a driver's class parameters exactly (the most a "
          "reader of its own motion can reach): " + ", ".join(f"{'+'.join(c)} {trait_bayes_ceiling(params, c):.3f}"
                                                            for c in cues))


if __name__ == "__main__":
    main()
