"""Headroom: does the world pose the paper's problem? Scripted policies, privileged planners, the
value of internal states, and how identifiable those states are.

    python bench/headroom.py [--episodes 1000] [--p-aggressive 0.5 0.7 0.9]
                             [--layouts four_way t_junction] [--no-identify] [--json out.json]
                             [--env FIELD=VALUE ...] [--identify FIELD=VALUE ...]

For each layout and p(Aggressive), on the fixed evaluation scenarios
(:func:`jaxnav.evaluate.scenario_keys`): completion / collision / timeout of ``always_go``,
``always_wait``, ``gap``, ``planner_blind`` and ``planner_informed``
(:mod:`jaxnav.policies`), and the *value of internal states* = informed − blind
completion; with ``--policies ... planner_knows_intention planner_knows_trait`` also the value of
each state alone (knowing it − blind). Then *identifiability* (:mod:`jaxnav.learn.identify`): the
ISI network trained purely supervised on rollouts of a scripted ego (``mixed``: per episode
always-go or the gap rule), its trait / intention accuracy on held-out scenarios, overall and
within 30 m of the intersection centre (that split again into the crossing lanes and the opposing
stop-sign lane). Prints tables and the seconds each took (the planners' cost per scenario
included).

``--env`` changes the world on top of each layout's defaults (any :class:`jaxnav.EnvParams`
field, e.g. ``--env vehicle_spawn_rate=0.4``: the same world for the policies and the
identifiability run), so the headroom of a variant world is one command. ``--identify`` sets
fields of :class:`jaxnav.learn.identify.IdentifyConfig` (checked): by default the paper's encoder
at 4.8·10⁵ supervised steps (about 6 min here); the best reading found (results/measurements.md) is
``--identify motion_inputs=true relative_edges=true epochs=8 lr=2e-3 lr_schedule=cosine
iterations=1800 observe_every=3 rollout_len=99`` (about 50 min: the encoder looks every 0.3 s,
as the RL encoders do). The run shows a progress bar; ``--identify-checkpoint DIR``
writes an atomic checkpoint after every ``--identify-chunk`` iterations (25) and a rerun of the
same command resumes where it stopped, to the same figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from jaxnav.cli_args import env_field  # noqa: E402

ORDER = ("always_go", "always_wait", "gap", "planner_blind", "planner_informed")
# (planner, JSON key, printed name) of each "value over the blind planner"
VALUES = (("planner_informed", "value_of_internal_states", "value of internal states (informed - blind completion)"),
          ("planner_knows_intention", "value_of_intention",
           "value of the intention alone (planner_knows_intention - blind completion)"),
          ("planner_knows_trait", "value_of_trait", "value of the trait alone (planner_knows_trait - blind completion)"))


def _parse(argv):
    """The command line, checked: ``(parser, args, IdentifyConfig)``."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--p-aggressive", type=float, nargs="+", default=[0.5, 0.7, 0.9])
    ap.add_argument("--layouts", nargs="+", default=["four_way", "t_junction"])
    ap.add_argument("--policies", nargs="+", default=list(ORDER))
    ap.add_argument("--no-identify", action="store_true", help="skip the supervised identifiability run")
    ap.add_argument("--identify-iterations", type=int, default=None)
    ap.add_argument("--identify", nargs="+", default=[], metavar="FIELD=VALUE",
                    help="IdentifyConfig overrides for the identifiability run, e.g. motion_inputs=true "
                         "relative_edges=true epochs=8 lr=2e-3")
    ap.add_argument("--identify-checkpoint", default=None, metavar="DIR",
                    help="checkpoint the identifiability run here after every chunk and resume from it "
                         "(one directory per layout and run: DIR/LAYOUT)")
    ap.add_argument("--identify-chunk", type=int, default=25, metavar="N",
                    help="identifiability iterations per compiled call (progress bar, checkpoints); default 25")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    ap.add_argument("--env", nargs="+", type=env_field, default=[], metavar="FIELD=VALUE",
                    help="EnvParams overrides on top of each layout's defaults, e.g. vehicle_spawn_rate=0.4")
    args = ap.parse_args(argv)
    from jaxnav.learn.identify import identify_config, parse_fields
    try:
        ident = parse_fields(args.identify)                    # "field=value" strings, values as YAML
        if args.identify_iterations is not None:
            ident["iterations"] = args.identify_iterations
        identify_cfg = identify_config(ident)
    except ValueError as e:                                     # ConfigError is one
        ap.error(str(e))
    if args.identify_chunk < 1:
        ap.error(f"--identify-chunk must be >= 1, got {args.identify_chunk}")
    return ap, args, identify_cfg


def _check_checkpoints(ap, args, identify_cfg, overrides):
    """Another run's identifiability checkpoint directory is refused before any work."""
    if args.identify_checkpoint is None or args.no_identify:
        return
    import jaxnav
    from jaxnav.learn.identify import check_checkpoint

    for layout in args.layouts:
        env = jaxnav.make(layout)
        try:
            check_checkpoint(env, env.default_params.replace(**overrides), identify_cfg,
                             os.path.join(args.identify_checkpoint, layout))
        except ValueError as e:
            ap.error(str(e))


def _policies(args, layout, env_params, overrides) -> dict:
    """Each policy's completion / collision / time-out on the fixed scenarios, and the values of
    the internal states over the blind planner; prints the table."""
    from jaxnav.evaluate.baselines import evaluate_policy

    res = {}
    changed = "".join(f", {k}={v}" for k, v in overrides.items())
    print(f"\n== {layout}: {args.episodes} fixed scenarios{changed} ==")
    print(f"{'policy':18s} " + "  ".join(f"p={p:.1f}: comp  coll  tout" for p in args.p_aggressive)
          + "   s/scenario")
    for name in args.policies:
        t0 = time.perf_counter()
        table = evaluate_policy(name, episodes=args.episodes, p_aggressive=args.p_aggressive, layout=layout,
                                env_params=env_params)
        secs = time.perf_counter() - t0
        rows = [{k: r[f"{k}_rate_mean"] for k in ("completion", "collision", "timeout")} for r in table.rows]
        res[name] = {"rows": rows, "seconds": secs}
        cells = "  ".join(f"     {r['completion']:.3f} {r['collision']:.3f} {r['timeout']:.3f}" for r in rows)
        per = secs / (args.episodes * len(args.p_aggressive))
        print(f"{name:18s} {cells}   {per * 1e3:.1f} ms", flush=True)
    for name, key, what in VALUES:
        if name in res and "planner_blind" in res:
            value = [k["completion"] - b["completion"] for k, b in
                     zip(res[name]["rows"], res["planner_blind"]["rows"])]
            res[key] = value
            print(f"{what}: "
                  + ", ".join(f"p={p:.1f}: {v:+.3f}" for p, v in zip(args.p_aggressive, value)))
    return res


def _identifiability(args, env, env_params, cfg, layout) -> dict:
    """The ISI network trained supervised, its held-out accuracy and the trait's Bayes ceilings;
    prints them."""
    import jax

    from jaxnav.evaluate import scenario_keys
    from jaxnav.evaluate.identifiability import heldout_accuracy, trait_bayes_ceiling
    from jaxnav.learn.identify import train_isi

    t0 = time.perf_counter()
    ckpt = None if args.identify_checkpoint is None else os.path.join(args.identify_checkpoint, layout)
    params, hist = train_isi(env, env_params, cfg, chunk_iterations=args.identify_chunk, checkpoint_dir=ckpt,
                             progress=True)
    jax.block_until_ready(params)                 # dispatch is asynchronous
    t_train = time.perf_counter() - t0
    acc = heldout_accuracy(env, env_params, params, scenario_keys(args.episodes), cfg)
    res = {**acc, "train_seconds": t_train, "train_env_steps": cfg.iterations * cfg.num_envs * cfg.rollout_len,
           "final_train_trait_acc": float(np.asarray(hist[1])[-1]),
           "final_train_intention_acc": float(np.asarray(hist[2])[-1])}
    print(f"identifiability (ISI trained supervised on {cfg.ego_policy}-ego rollouts, "
          f"{res['train_env_steps']:,} steps in {t_train:.0f} s; held-out, "
          f"p={float(env_params.p_aggressive):.1f}): "
          f"trait {acc['trait_acc']:.3f} (within {cfg.near_m:.0f} m: {acc['trait_acc_near']:.3f}), "
          f"intention {acc['intention_acc']:.3f} (within {cfg.near_m:.0f} m: {acc['intention_acc_near']:.3f})",
          flush=True)
    for g, what in (("horizontal", "the crossing lanes"), ("vertical", "the stop-sign lane")):
        share = acc[f"vehicle_steps_near_{g}"] / max(acc["vehicle_steps_near"], 1)
        print(f"  within {cfg.near_m:.0f} m, {what} ({share:.0%} of the vehicle-steps): "
              f"trait {acc[f'trait_acc_near_{g}']:.3f}, intention {acc[f'intention_acc_near_{g}']:.3f}",
              flush=True)
    seen = acc["vehicle_steps_near_horizontal_seen"] / max(acc["vehicle_steps_near_horizontal"], 1)
    print(f"  of those on the crossing lanes, observed for >= {cfg.seen_s:.0f} s ({seen:.0%}): "
          f"trait {acc['trait_acc_near_horizontal_seen']:.3f}, "
          f"intention {acc['intention_acc_near_horizontal_seen']:.3f}", flush=True)
    if acc["vehicle_steps_near_vertical"]:
        print("  the stop-sign lane by what its vehicles do: " + ", ".join(
            f"{what} {acc['vehicle_steps' + g] / acc['vehicle_steps_near_vertical']:.0%} "
            f"(trait {acc['trait_acc' + g]:.3f}, intention {acc['intention_acc' + g]:.3f})"
            for g, what in (("_near_vertical_front_standing", "front, standing"),
                            ("_near_vertical_queued_standing", "queued, standing"),
                            ("_near_vertical_moving", "moving"))), flush=True)
    ceil = {"+".join(c): trait_bayes_ceiling(env_params, c) for c in
            (("desired_speed",), ("intention",), ("desired_speed", "min_gap", "intention"))}
    res["trait_bayes_ceiling"] = ceil
    print("  trait ceiling of a Bayes reader seeing a driver's class parameters exactly: "
          + ", ".join(f"{k} {v:.3f}" for k, v in ceil.items()), flush=True)
    return res


def main(argv=None):
    ap, args, identify_cfg = _parse(argv)
    overrides = dict(args.env)
    import jaxnav

    _check_checkpoints(ap, args, identify_cfg, overrides)
    out = {"episodes": args.episodes, "env": overrides, "layouts": {}}
    for layout in args.layouts:
        env = jaxnav.make(layout)
        env_params = env.default_params.replace(**overrides)
        res = _policies(args, layout, env_params, overrides)
        if not args.no_identify:
            res["identifiability"] = _identifiability(args, env, env_params, identify_cfg, layout)
        out["layouts"][layout] = res
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
        print(f"-> {args.json}")


if __name__ == "__main__":
    main()
