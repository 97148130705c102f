"""A retrained cell against its committed summary: is every difference inside the seed noise?

    python study.py --spec studies/paper.yaml --tier default --only base --results /tmp/again --runs /tmp/runs
    python study.py --spec studies/paper.yaml --tier default --compare /tmp/again

:func:`compare_dirs` reads the summaries of two results directories. For every trained cell
finished in both, every test condition and p(Aggressive) evaluated in both, and each metric of
:data:`METRICS` that both report, it compares the per-seed values: the difference of the means
against twice the pooled seed standard deviation, √((s₁² + s₂²)/2) with each s over its seeds
(ddof 1) — the margin within which two trainings of one configuration count as the same
learning. A row with one seed a side has no spread to measure; it is within the noise only if
the two values are equal. The configurations are compared too (the run directory and the
loggers aside): a retraining under another configuration is no reproduction, and its differing
keys are named. :func:`stale_cells` names the finished cells of a plan trained on another
configuration than their spec entries load today (the dry run marks them).
"""

from __future__ import annotations

import math

import numpy as np

from jaxnav.config import load_saved_config
from jaxnav.learn import rundir
from jaxnav.study.results import Results, load_cells

METRICS = ("completion_rate", "collision_rate", "timeout_rate", "trait_acc", "intention_acc")
NOISE_FACTOR = 2.0        # |Δ| within this many pooled seed stds counts as the same learning
IGNORED_KEYS = ("run.run_dir", "run.loggers")       # where a run is and where it logs: not what it learns


def config_differences(a: dict, b: dict) -> list[str]:
    """Dotted keys whose values differ between two sectioned configs (``run.run_dir`` and
    ``run.loggers`` aside; :func:`jaxnav.learn.rundir.config_differences`, which checks a resumed
    run the same way)."""
    return rundir.config_differences(a, b, ignore=IGNORED_KEYS)


def compare_values(a: list[float], b: list[float]) -> dict:
    """One metric's per-seed values ``a`` (committed) and ``b`` (retrained): their means, the
    difference ``b - a``, the margin ``NOISE_FACTOR`` x pooled std (nan with one seed a side) and
    whether the difference is within it (with one seed a side: whether the values are equal)."""
    ma, mb = float(np.mean(a)), float(np.mean(b))
    d = mb - ma
    if len(a) > 1 and len(b) > 1:
        pooled = math.sqrt((float(np.var(a, ddof=1)) + float(np.var(b, ddof=1))) / 2)
        margin = NOISE_FACTOR * pooled
        within = abs(d) <= margin + 1e-12
    else:
        margin = math.nan
        within = bool(np.allclose(a, b, rtol=0, atol=1e-12)) if len(a) == len(b) else False
    return {"committed": ma, "retrained": mb, "diff": d, "margin": margin, "within": within,
            "identical": list(a) == list(b)}


def compare_dirs(committed_dir: str, retrained_dir: str, only: list[str] | None = None) -> dict:
    """Compare every trained cell finished in both results directories (``only``: these cells).
    Returns ``{"cells": {cell: {"config_diff": [...], "rows": [...]}}, "within": bool}``; each row
    is :func:`compare_values`'s dict plus ``test``, ``p`` and ``metric``. ``within`` is whether
    every row of every cell is inside the noise and every config matches. Raises ``ValueError``
    when no cell is finished in both (nothing to compare)."""
    a, b = Results(load_cells(committed_dir)), Results(load_cells(retrained_dir))
    names = sorted(set(a.trained) & set(b.trained))
    if only is not None:
        missing = [n for n in only if n not in names]
        if missing:
            raise ValueError(f"cells not finished in both {committed_dir!r} and {retrained_dir!r}: {missing}")
        names = [n for n in names if n in only]
    if not names:
        raise ValueError(f"no trained cell is finished in both {committed_dir!r} and {retrained_dir!r}")
    out, ok = {}, True
    for name in names:
        rows = []
        tests = sorted(set(a.trained[name].get("eval", {})) & set(b.trained[name].get("eval", {})))
        for test in tests:
            ps = sorted({r["p_aggressive"] for r in a.trained[name]["eval"][test]}
                        & {r["p_aggressive"] for r in b.trained[name]["eval"][test]})
            for p in ps:
                for metric in METRICS:
                    va, vb = a.values(name, test, p, metric), b.values(name, test, p, metric)
                    if va and vb:
                        rows.append({"test": test, "p": p, "metric": metric, **compare_values(va, vb)})
        diff = config_differences(a.trained[name]["config"], b.trained[name]["config"])
        ok = ok and not diff and all(r["within"] for r in rows)
        out[name] = {"config_diff": diff, "rows": rows}
    return {"cells": out, "within": ok}


def stale_cells(plan, results_dir: str) -> dict[str, list[str]]:
    """The plan's finished cells whose summary was trained on another configuration than its spec
    entry loads today (the summary's config read as a saved run's: keys added since take their
    defaults): cell name -> the differing dotted keys (the run directory and the loggers aside).
    A cell missing from the dict is unfinished or current."""
    finished = Results(load_cells(results_dir)).trained
    out = {}
    for c in plan.cells:
        if c.name in finished:
            diff = config_differences(load_saved_config(finished[c.name]["config"]).to_dict(), c.cfg.to_dict())
            if diff:
                out[c.name] = diff
    return out


def comparison_text(result: dict) -> str:
    """The comparison as text: per cell, one line per row and a closing count."""
    lines = []
    for name, c in result["cells"].items():
        rows = c["rows"]
        lines.append(f"== {name}: {len(rows)} figures compared (margin: {NOISE_FACTOR:g} x pooled seed std)")
        if c["config_diff"]:
            lines.append(f"   configs differ in: {', '.join(c['config_diff'])}")
        lines.append(f"   {'test':15s} {'p':>4s} {'metric':16s} {'committed':>9s} {'retrained':>9s} "
                     f"{'diff':>7s} {'margin':>7s}  verdict")
        for r in rows:
            verdict = "identical" if r["identical"] else ("within" if r["within"] else "OUTSIDE")
            margin = "n/a" if math.isnan(r["margin"]) else f"{r['margin']:.3f}"
            lines.append(f"   {r['test']:15s} {r['p']:4.1f} {r['metric']:16s} {r['committed']:9.3f} "
                         f"{r['retrained']:9.3f} {r['diff']:+7.3f} {margin:>7s}  {verdict}")
        n_in = sum(r["within"] for r in rows)
        n_same = sum(r["identical"] for r in rows)
        lines.append(f"   {n_in} of {len(rows)} within the noise ({n_same} identical)")
    lines.append("reproduced: every figure within the seed noise" if result["within"]
                 else "NOT reproduced: some figure or the config differs (above)")
    return "\n".join(lines) + "\n"
