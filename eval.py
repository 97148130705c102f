#!/usr/bin/env python
"""Evaluate trained methods on the fixed test scenarios: ``python eval.py --run runs/<name>``.

    python eval.py --run runs/<name> [--episodes 1000] [--p-aggressive 0.5 0.7 0.9]
                   [--layout t_junction] [--pedestrians | --no-pedestrians]
                   [--manipulate cons2aggr|aggr2cons|yield2not|not2yield|hide_intention|hide_trait|true_states]
                   [--render K] [--compare RUN ...] [--batch-size B] [--out DIR] [--from-step N]
                   [--policy always_go always_wait gap planner_informed planner_blind planner_knows_intention ...]
                   [--against planner_motion]

Prints a table (one row per p(Aggressive); mean ± std over the run's seeds) and merges the
results into ``<run>/eval.json`` under one key per setting (``four_way|p=0.5|peds|none|n=1000``),
so evaluations of other settings are kept. ``--render K`` also writes K scenarios as PNG frames
and GIFs plus a four-frame figure to ``<run>/frames/<setting>/``. ``--compare RUN ...`` puts
several runs (and ``--run``, if given) side by side, reusing their ``eval.json`` entries when
the setting and checkpoint match, and draws ``outcomes.png`` (and ``robustness.png`` for several
p values) into ``--out`` (default: ``comparison/`` next to the first run). ``--from-step N``
evaluates checkpoint ``N`` of ``--run`` instead of the newest (e.g. the older one an error names
when the newest is damaged); its ``eval.json`` rows record ``checkpoint_step`` ``N``.
``--policy NAME ...`` adds scripted policies and privileged planners
(:mod:`jaxnav.policies`) as rows on the same scenarios (an intention flip of ``--manipulate`` is
told to those that read intentions), in the world of the first run
(or the layout's defaults without one); ``--horizon``, ``--copies``, ``--quorum`` and ``--critical-gap`` set
their parameters.
``--against NAME`` pairs each episode of ``--run`` with policy NAME's on the same scenario (one
p(Aggressive) at a time): the table of outcome pairs, what the learner hit and what it waited
for where NAME completed, and a losing scenario side by side (:mod:`jaxnav.evaluate.paired`),
written to ``<run>/paired/<NAME>__<setting>.md`` / ``.json`` / ``.png``.

Exit status 2 on bad input (unknown option or value, probability outside [0, 1], a missing or
damaged run directory).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys


def parser() -> argparse.ArgumentParser:
    from jaxnav.cli_args import checkpoint_step, positive_int, probability

    ap = argparse.ArgumentParser(prog="eval.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", help="run directory (runs/<name>) to evaluate")
    ap.add_argument("--episodes", type=positive_int, default=1000, help="fixed test scenarios (default 1000)")
    ap.add_argument("--p-aggressive", type=probability, nargs="+", default=None, metavar="P",
                    help="p(Aggressive) values, all evaluated in one vmapped call (default: the training value)")
    ap.add_argument("--layout", choices=["four_way", "t_junction"], default=None,
                    help="test layout (default: the training layout); t_junction is the transfer test")
    peds = ap.add_mutually_exclusive_group()
    peds.add_argument("--pedestrians", dest="pedestrians", action="store_const", const=True, default=None,
                      help="test with pedestrians (default: as the test world has it; the T-junction has none)")
    peds.add_argument("--no-pedestrians", dest="pedestrians", action="store_const", const=False,
                      help="test without pedestrians")
    from jaxnav.evaluate.scenarios import MANIPULATIONS

    ap.add_argument("--manipulate", choices=list(MANIPULATIONS), default="none",
                    help="cons2aggr / aggr2cons: flip inferred traits with probability 0.5 (paper §VIII-C); "
                         "yield2not / not2yield: the same for the intention the policy reads (true or inferred; "
                         "given to --policy planner_informed / planner_knows_intention too); "
                         "hide_intention / hide_trait: redraw that state of what the policy reads from "
                         "its conditional given the other (ISI(GT) too); true_states: a policy that "
                         "reads inferred states reads the true ones (its driving with a perfect inference)")
    ap.add_argument("--render", type=int, default=0, metavar="K", help="render K scenarios (PNG frames + GIFs)")
    ap.add_argument("--compare", nargs="+", default=None, metavar="RUN", help="runs to compare side by side")
    ap.add_argument("--batch-size", type=positive_int, default=None, metavar="B",
                    help="scenarios per compiled call (default: all; results do not depend on it)")
    ap.add_argument("--out", default=None, help="where --compare writes its charts")
    ap.add_argument("--devices", default="1", metavar="N|all",
                    help="split the scenarios over N devices (or all); the metrics are one device's")
    ap.add_argument("--from-step", type=checkpoint_step, default=None, metavar="N",
                    help="evaluate checkpoint N of --run instead of the newest (e.g. when the newest is damaged)")
    from jaxnav.policies import POLICIES, PolicyOptions

    defaults = PolicyOptions()
    ap.add_argument("--policy", nargs="+", choices=POLICIES, default=None, metavar="NAME",
                    help=f"scripted policies / planners to add as rows: {', '.join(POLICIES)}")
    ap.add_argument("--horizon", type=float, default=defaults.horizon_s, metavar="S",
                    help=f"planner lookahead in seconds (default {defaults.horizon_s})")
    ap.add_argument("--copies", type=positive_int, default=defaults.copies, metavar="K",
                    help="planner_blind, planner_knows_*: copies with redrawn internal states "
                         f"(default {defaults.copies})")
    ap.add_argument("--quorum", type=float, default=defaults.quorum, metavar="Q",
                    help="planners: fraction of copies in which a plan must survive "
                         f"(default {defaults.quorum}: all; lower is a risk-taking planner)")
    ap.add_argument("--critical-gap", type=float, default=defaults.critical_gap_s, metavar="S",
                    help=f"gap policy: critical time gap in seconds (default {defaults.critical_gap_s})")
    ap.add_argument("--against", choices=POLICIES, default=None, metavar="NAME",
                    help="pair each episode of --run with policy NAME's on the same scenario and say where "
                         "the learner loses (outcome pairs, what it hit, what it waited for) in <run>/paired/")
    return ap


def _slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", key.replace("|", "__"))


def _settings(run_dir, args):
    """The rows (setting fields) an evaluation of ``run_dir`` with ``args`` will produce."""
    from jaxnav.evaluate import DEFAULT_EVAL_KEY, eval_env_params
    from jaxnav.learn.run import load_run_config

    cfg = load_run_config(run_dir)
    layout = args.layout or cfg.world.layout
    world = eval_env_params(cfg, layout, args.pedestrians)
    ps = args.p_aggressive or [float(world.p_aggressive)]
    return [dict(layout=layout, p_aggressive=float(p), pedestrians=bool(world.pedestrians),
                 manipulate=args.manipulate, episodes=args.episodes, greedy=True, eval_key=DEFAULT_EVAL_KEY)
            for p in ps]


def _load(run_dir, step):
    """The run in ``run_dir`` at checkpoint ``step``; anything wrong is a ``CheckpointError``
    naming the path (as ``jaxnav.evaluate`` does for the newest checkpoint)."""
    from jaxnav.checkpoint import CheckpointError
    from jaxnav.learn.run import load_run

    try:
        return load_run(run_dir, step=step)
    except (CheckpointError, ValueError):
        raise
    except Exception as e:  # orbax and friends raise many types for damaged directories
        raise CheckpointError(f"could not load the run in {run_dir}: {type(e).__name__}: {e}") from e


def _evaluate(run_dir, args, use_cache, source=None):
    """Evaluate ``source`` (a loaded TrainResult; default: the newest checkpoint of ``run_dir``)."""
    from jaxnav.evaluate import EvalTable, cached_rows, evaluate, write_eval_json

    if use_cache and source is None:
        rows = cached_rows(run_dir, _settings(run_dir, args))
        if rows is not None:
            print(f"{run_dir}: using {os.path.join(run_dir, 'eval.json')}", file=sys.stderr)
            return EvalTable(rows=rows), False
    table = evaluate(run_dir if source is None else source, episodes=args.episodes, p_aggressive=args.p_aggressive,
                     layout=args.layout, pedestrians=args.pedestrians, manipulate=args.manipulate,
                     batch_size=args.batch_size, devices=args.devices)
    path = write_eval_json(table, run_dir)
    print(f"{run_dir}: evaluated {args.episodes} scenarios x {len(table.rows)} setting(s) in "
          f"{table.seconds:.1f} s -> {path}", file=sys.stderr)
    return table, True


def _render(run_dir, args, table, source=None):
    from jaxnav.evaluate import render, setting_key

    row = table.rows[0]
    out_dir = os.path.join(run_dir, "frames", _slug(setting_key(row)))
    out = render(run_dir if source is None else source, args.render, out_dir=out_dir,
                 p_aggressive=row["p_aggressive"], layout=args.layout, pedestrians=args.pedestrians,
                 manipulate=args.manipulate)
    print(f"{run_dir}: rendered {len(out['gifs'])} scenario(s) ({len(out['frames'])} frames) -> {out_dir}; "
          f"figure {out['figure']}", file=sys.stderr)
    for o in out["outcomes"]:
        print(f"  scenario {o['scenario']}: {o['outcome']} after {o['seconds']:.1f} s", file=sys.stderr)
    return out


def _policies(run_dir, args):
    """Tables of the scripted policies of ``args.policy`` on the same scenarios, in the world of
    ``run_dir`` (its evaluation world and slot counts) or the layout's defaults."""
    from jaxnav.evaluate import eval_env_params
    from jaxnav.evaluate.baselines import evaluate_policy
    from jaxnav.policies import PolicyOptions
    from jaxnav.learn.run import load_run_config
    from jaxnav.sim import make

    from jaxnav.policies import INTENTION_FLIPS, MANIPULABLE

    flip = args.manipulate if args.manipulate in INTENTION_FLIPS else "none"
    options = PolicyOptions(critical_gap_s=args.critical_gap, horizon_s=args.horizon, copies=args.copies,
                            quorum=args.quorum)
    if run_dir is not None:
        cfg = load_run_config(run_dir)
        layout = args.layout or cfg.world.layout
        env_params, n, m = eval_env_params(cfg, layout, args.pedestrians), cfg.world.n_vehicles, cfg.world.n_pedestrians
    else:
        layout = args.layout or "four_way"
        n, m = 8, 4
        env_params = make(layout, n_vehicles=n, n_pedestrians=m).default_params
    tables = []
    for name in args.policy:
        t = evaluate_policy(name, episodes=args.episodes, p_aggressive=args.p_aggressive, layout=layout,
                            pedestrians=args.pedestrians, env_params=env_params, batch_size=args.batch_size,
                            n_vehicles=n, n_pedestrians=m, devices=args.devices,
                            options=dataclasses.replace(options, manipulate=flip) if name in MANIPULABLE else options)
        print(f"{name}: {args.episodes} scenarios x {len(t.rows)} setting(s) in {t.seconds:.1f} s", file=sys.stderr)
        tables.append(t)
    return tables


def _against(run_dir, args, source=None):
    """:func:`jaxnav.evaluate.paired.paired` of ``run_dir`` with ``args.against``, one report per
    p(Aggressive), written to ``<run>/paired/``; returns the paths written."""
    from jaxnav.evaluate import paired as P
    from jaxnav.evaluate import setting_key
    from jaxnav.policies import PolicyOptions

    options = PolicyOptions(critical_gap_s=args.critical_gap, horizon_s=args.horizon, copies=args.copies,
                            quorum=args.quorum)
    written = []
    for setting in _settings(run_dir, args):
        result = P.paired(run_dir if source is None else source, against=args.against, episodes=args.episodes,
                          p_aggressive=setting["p_aggressive"], layout=args.layout, pedestrians=args.pedestrians,
                          batch_size=args.batch_size or 250, options=options)
        stem = os.path.join(run_dir, "paired", f"{args.against}__{_slug(setting_key(setting))}")
        text = P.to_markdown(result)
        os.makedirs(os.path.dirname(stem), exist_ok=True)
        with open(stem + ".md", "w") as fh:
            fh.write(text)
        written += [stem + ".md", result.to_json(stem + ".json")]
        picture = P.picture(result, stem + ".png")
        if picture:
            written.append(picture)
        print(text)
    print(f"{run_dir}: paired with {args.against} -> {', '.join(written)}", file=sys.stderr)
    return written


def _learning_curves(runs, combined, path):
    """Every compared run's training curve (band over its seeds), with the scripted policies'
    completion in the training world's p(Aggressive), where evaluated, as reference lines."""
    from jaxnav import plots
    from jaxnav.learn.run import load_run_config, read_metrics

    curves = {}
    p_train = peds_train = None
    for r in runs:
        cfg = load_run_config(r)
        if p_train is None:
            world = cfg.env_params()
            p_train, peds_train = world.p_aggressive, bool(world.pedestrians)
        curves[os.path.basename(os.path.normpath(r))] = read_metrics(os.path.join(r, "metrics.csv"))
    refs = {row["method"]: row["completion_rate_mean"] for row in combined.rows
            if "policy_options" in row and abs(float(row["p_aggressive"]) - float(p_train)) < 1e-6
            and bool(row.get("pedestrians", True)) == peds_train and row.get("manipulate", "none") == "none"}
    return plots.learning_curves(curves, path, references=refs)


def main(argv=None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    if not args.run and not args.compare and not args.policy:
        ap.error("give --run RUN, --compare RUN ... and/or --policy NAME ...")
    if args.horizon <= 0 or args.critical_gap <= 0:
        ap.error("--horizon and --critical-gap must be > 0")
    if args.render < 0:
        ap.error("--render K needs K >= 0")
    if args.devices != "all" and not (args.devices.isdigit() and int(args.devices) >= 1):
        ap.error(f"--devices must be 'all' or a positive integer, got {args.devices!r}")
    if args.from_step is not None and not args.run:
        ap.error("--from-step N evaluates a checkpoint of --run RUN; give --run")
    if args.against is not None and not args.run:
        ap.error("--against NAME pairs the episodes of --run RUN with NAME's; give --run")
    if args.against is not None and args.manipulate != "none":
        ap.error("--against compares the unmanipulated method; drop --manipulate")

    from jaxnav.checkpoint import CheckpointError
    from jaxnav.config import ConfigError

    runs = ([args.run] if args.run else []) + list(args.compare or [])
    runs = list(dict.fromkeys(os.path.normpath(r) for r in runs))
    try:
        for r in runs:          # every run directory is checked before anything is compiled
            _settings(r, args)
        # --from-step: --run's checkpoint N, loaded once here (the others: their newest checkpoint)
        chosen = {runs[0]: _load(runs[0], args.from_step)} if args.from_step is not None else {}
        if args.against is not None:
            _against(runs[0], args, source=chosen.get(runs[0]))
            if not args.compare and not args.policy and not args.render:
                return 0
        tables = []
        for r in runs:
            table, _ = _evaluate(r, args, use_cache=args.compare is not None, source=chosen.get(r))
            tables.append(table)
            if args.render:
                _render(r, args, table, source=chosen.get(r))
        if args.policy:
            tables.extend(_policies(runs[0] if runs else None, args))
    except (CheckpointError, ConfigError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130

    from jaxnav.evaluate import EvalTable

    combined = EvalTable.concat(tables)
    print(combined)
    hits = combined.collisions()
    if hits:
        print("\nwhat the ego hit:\n" + hits)
    if args.compare is not None:
        from jaxnav import plots

        out = args.out or os.path.join(os.path.dirname(os.path.abspath(runs[0])), "comparison")
        os.makedirs(out, exist_ok=True)
        written = [plots.outcome_bars(combined, os.path.join(out, "outcomes.png"))]
        written.append(_learning_curves(runs, combined, os.path.join(out, "learning_curves.png")))
        if len({r["p_aggressive"] for r in combined.rows}) > 1:
            written.append(plots.robustness_curve(combined, os.path.join(out, "robustness.png")))
        combined.to_json(os.path.join(out, "comparison.json"))
        print(f"charts: {', '.join(written)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
