#!/usr/bin/env python
"""Run the paper's study: ``python study.py --spec studies/paper.yaml [--tier smoke|default|paper]``.

Prints the plan first (cells, simulator steps, the wall time it expects from the spec's measured
throughputs), then trains each cell that has no finished summary (an interrupted one resumes from
its checkpoint under ``runs/study/<tier>/``), evaluates it on its test conditions, writes
``results/<tier>/cells/<cell>.json`` and regenerates ``results/<tier>/RESULTS.md``. The scripted
policies and planners are the ``baselines`` cell. A cell whose training goes non-finite is
recorded as failed (the error names the updates) and the study goes on.

  --only CELL ...   run (or retrain, with --fresh) just these cells (``baselines`` included)
  --dry-run         print the plan and stop
  --report          regenerate the report from the summaries and stop
  --fresh           retrain the --only cells even if they have finished summaries
  --loggers NAME .. every cell's run.loggers: csv (always on), tensorboard, wandb (live curves
                    of each cell under its run directory; docs/loggers.md)
  --paired          for the --only cells (finished, their run directories still here): pair each
                    seed's episodes with planner_motion's at p(Aggressive) 0.5 and 0.9 and add
                    where the learner loses to the cell's summary (jaxnav.evaluate.paired)
  --compare DIR     compare the summaries in DIR (a retraining, e.g. ``--only CELL --results DIR``)
                    with those of the tier (or ``--results``): every figure against twice the
                    pooled seed std; exit status 1 when one is outside it

Exit status 2 on bad input (a spec, tier or cell that does not exist), 1 when a cell failed
(or, with ``--compare``, did not reproduce).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="study.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", default="studies/paper.yaml")
    ap.add_argument("--tier", default="default")
    ap.add_argument("--only", nargs="+", default=None, metavar="CELL")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--paired", action="store_true", help="add the paired comparison with planner_motion to "
                    "the --only cells' finished summaries")
    ap.add_argument("--compare", default=None, metavar="DIR", help="a results directory to compare with the tier's")
    ap.add_argument("--results", default=None, help="summaries and report (default: results/<tier>)")
    ap.add_argument("--runs", default="runs/study", help="run directories (default: runs/study)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    ap.add_argument("--loggers", nargs="+", default=None, metavar="NAME",
                    help="every cell's run.loggers (csv, tensorboard, wandb)")
    args = ap.parse_args(argv)
    if args.fresh and not args.only:
        ap.error("--fresh retrains the cells named by --only")
    if args.paired and not args.only:
        ap.error("--paired adds the paired comparison to the cells named by --only")
    return args


def print_plan(p, results_dir: str, fresh: bool = False) -> None:
    """The plan as a table: each cell's expected training hours and its state (done, done on
    another config than its entry loads today, to run, or where an interrupted cell's training
    resumes; with ``fresh`` every cell is retrained); the hours
    still to run count only the updates that remain."""
    from jaxnav.study.cells import BASELINES, is_finished, missing_baselines, resume_update, reusable_baselines
    from jaxnav.study.compare import stale_cells

    print(f"study {p.spec_path}, tier {p.tier}: {len(p.cells)} cell(s), {p.episodes} scenarios per test condition")
    mw = max([len("method")] + [len(c.cfg.label) for c in p.cells])
    print(f"{'cell':18s} {'method':{mw}s} {'seeds':>5s} {'all steps':>10s} {'expected h':>10s}  tests  state")
    todo, stale = 0.0, stale_cells(p, results_dir)
    for c in p.cells:
        seconds = c.env_steps / c.steps_per_s
        if fresh:
            state = "to retrain"
            todo += seconds
        elif c.name in stale:
            state = f"done on another config ({', '.join(stale[c.name])}): --only {c.name} --fresh retrains it"
        elif is_finished(results_dir, c.name):
            state = "done"
        else:
            done = min(resume_update(c), c.cfg.num_updates)
            state = ("to run" if not done else "trained, to evaluate" if done == c.cfg.num_updates
                     else f"resumes at update {done} of {c.cfg.num_updates}")
            todo += seconds * (1 - done / c.cfg.num_updates)
        print(f"{c.name:18s} {c.cfg.label:{mw}s} {c.cfg.run.num_seeds:5d} {c.env_steps:10.3g} "
              f"{seconds / 3600:10.2f}  {','.join(t.name for t in c.tests)}  {state}")
    if p.baselines:
        missing = missing_baselines(p, results_dir)
        state = ("done" if not missing else f"to run ({len(missing)} policy/test pair(s) missing)"
                 if is_finished(results_dir, BASELINES) else "to run")
        if state == "to run" and reusable_baselines(p, results_dir)[1] is not None:
            state = f"to take over from tier {p.baselines_from} where it finished them"
        print(f"{BASELINES:18s} {', '.join(p.baselines)}  {state}")
    print(f"expected training time: {p.expected_seconds / 3600:.1f} h in all, {todo / 3600:.1f} h still to run "
          f"(evaluation extra)")


def main(argv=None) -> int:
    args = parse_args(argv)
    from jaxnav.study import SpecError, plan
    from jaxnav.study.cells import BASELINES, cell_path, is_finished, missing_baselines, run_baselines, run_cell
    from jaxnav.study.report import write_report

    results_dir = args.results or os.path.join("results", args.tier)
    only = [c for c in (args.only or []) if c != BASELINES] or None
    if args.compare:
        from jaxnav.study.compare import compare_dirs, comparison_text
        try:
            result = compare_dirs(results_dir, args.compare, only=only)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(comparison_text(result), end="")
        return 0 if result["within"] else 1
    try:
        p = plan(args.spec, args.tier, only=only, run_dir=args.runs, loggers=args.loggers)
    except (SpecError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.report:
        print(f"-> {write_report(results_dir, args.spec, args.tier)}")
        return 0
    # the cells to act on: --only names them (--only baselines alone names none)
    cells = [] if args.only and only is None else list(p.cells)
    if args.paired:
        from jaxnav.study.cells import add_paired
        try:
            for c in cells:
                add_paired(c, p, results_dir)
                print(f"{c.name}: paired with planner_motion -> {cell_path(results_dir, c.name)}", flush=True)
        except FileNotFoundError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"-> {write_report(results_dir, args.spec, args.tier)}")
        return 0
    print_plan(p, results_dir, fresh=args.fresh)
    if args.dry_run:
        return 0
    from jaxnav.config import ConfigError
    from jaxnav.learn.loggers import check_available

    try:
        for c in cells:
            check_available(c.cfg.run.loggers)        # before the baselines and the first cell
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    failed = []
    try:
        want_baselines = p.baselines and (args.only is None or BASELINES in args.only)
        if want_baselines and (args.fresh or missing_baselines(p, results_dir)):
            print(f"\n== {BASELINES}: {', '.join(p.baselines)}", flush=True)
            run_baselines(p, results_dir, fresh=args.fresh)
            write_report(results_dir, args.spec, args.tier)
        for c in cells:
            if is_finished(results_dir, c.name) and not args.fresh:
                continue
            if args.fresh:
                shutil.rmtree(os.path.join(c.cfg.run.run_dir, c.cfg.run.name), ignore_errors=True)
            print(f"\n== {c.name}: {c.cfg.label}, {c.cfg.run.num_seeds} seed(s) x {c.cfg.ppo.total_env_steps:.3g} "
                  f"steps", flush=True)
            s = run_cell(c, p, results_dir, quiet=args.quiet)
            if s["status"] != "done":
                failed.append(c.name)
                print(f"cell {c.name} failed: {s['error']}", file=sys.stderr)
            print(f"-> {cell_path(results_dir, c.name)}; report {write_report(results_dir, args.spec, args.tier)}",
                  flush=True)
    except KeyboardInterrupt:
        print("interrupted: run the same command again to resume", file=sys.stderr)
        return 130
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
