"""Reading the committed cell summaries, and the numbers and tests the report is made of.

:class:`Results` looks up a cell's per-seed values (``values(cell, test, p, metric)``), for a
trained cell or a scripted policy of the ``baselines`` summary alike. :func:`fmt` writes them as
``mean ± std``; :func:`welch` compares two cells (Welch's two-sided t-test on the per-seed values)
and :func:`shown` says whether a difference counts (p < :data:`ALPHA`, in the expected direction).
The learning measures (:func:`steps_to`, :func:`stuck`, :func:`same_training`) read a cell's
training curve. :func:`table` writes a markdown table.
"""

from __future__ import annotations

import glob
import json
import math
import os

import numpy as np
from scipy import stats

ALPHA = 0.05
P_LEVELS = (0.5, 0.7, 0.9)
LEARN_LEVEL = 0.80        # the completion rate whose first crossing measures learning speed
STUCK_BELOW = 0.5         # a seed whose training completion ends below this stayed stuck



# ================================================================================================
# READING THE SUMMARIES
# ================================================================================================

def load_cells(results_dir: str) -> dict[str, dict]:
    """Every summary under ``results_dir/cells`` by cell name (sorted)."""
    out = {}
    for path in sorted(glob.glob(os.path.join(results_dir, "cells", "*.json"))):
        with open(path) as f:
            s = json.load(f)
        out[s["cell"]] = s
    return out


class Results:
    """Look-ups into the summaries: ``values(cell, test, p, metric)`` is the per-seed list.

    ``order`` is the report's method order, the spec's ``cells`` (its cell names in the order of
    the spec), and ``baseline_order`` that of the scripted policies, the spec's ``baselines``; a
    finished cell or a policy they do not name comes after them, by name, so none is left out."""

    def __init__(self, cells: dict[str, dict], order=(), baseline_order=()):
        self.cells = cells
        self.baselines = cells.get("baselines", {}).get("eval", {})
        self.trained = {k: v for k, v in cells.items() if k != "baselines" and v.get("status") == "done"}
        self.failed = {k: v for k, v in cells.items() if k != "baselines" and v.get("status") != "done"}
        self.order = tuple(order) + tuple(sorted(n for n in self.trained if n not in set(order)))
        self.baseline_order = tuple(baseline_order) + tuple(sorted(b for b in self.baselines
                                                                   if b not in set(baseline_order)))

    def row(self, cell: str, test: str, p: float) -> dict | None:
        """The summary's row of ``cell`` under ``test`` at p(Aggressive) ``p``, or None."""
        if cell in self.trained:
            rows = self.trained[cell].get("eval", {}).get(test, [])
        elif cell in self.baselines:
            rows = self.baselines[cell].get(test, [])
        else:
            return None
        for r in rows:
            if abs(r["p_aggressive"] - p) < 1e-9:
                return r
        return None

    def values(self, cell: str, test: str, p: float, metric: str) -> list[float] | None:
        """Per-seed values of ``metric`` (one value for a scripted policy), or None."""
        r = self.row(cell, test, p)
        if r is None:
            return None
        per = (r.get("per_seed") or {}).get(metric)
        if per:
            vals = [v for v in per if v is not None]
            return vals or None
        v = r.get(f"{metric}_mean")
        return None if v is None else [v]

    def method(self, cell: str) -> str:
        """A trained cell's method name; a scripted policy's own name."""
        return self.trained[cell]["method"] if cell in self.trained else cell


def method_cells(res: Results) -> list[str]:
    """The finished four-way cells in the report's method order (``res.order``): the rows of its tables."""
    return [n for n in res.order if n in res.trained and res.trained[n]["config"]["world"]["layout"] == "four_way"]


def baseline_cells(res: Results) -> list[str]:
    """The scripted policies and planners the summaries hold, in ``res.baseline_order``."""
    return [b for b in res.baseline_order if b in res.baselines]


def label(res: Results, name: str) -> str:
    """A table row's name: ``method (`cell`)`` for a trained cell, ``*policy*`` for a scripted one."""
    return f"{res.method(name)} (`{name}`)" if name in res.trained else f"*{name}*"


# ================================================================================================
# NUMBERS AND TESTS
# ================================================================================================

def fmt(vals, digits: int = 3) -> str:
    """``mean ± std`` over seeds (``mean`` alone for one value), ``–`` for none."""
    if not vals:
        return "–"
    m = float(np.mean(vals))
    if len(vals) == 1:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} ± {float(np.std(vals, ddof=1)):.{digits}f}"


def welch(a, b) -> tuple[float, float]:
    """``(mean(a) - mean(b), two-sided Welch p)``; p is nan with fewer than two seeds a side or
    no spread at all (then no difference can be shown)."""
    d = float(np.mean(a) - np.mean(b))
    if len(a) < 2 or len(b) < 2:
        return d, math.nan
    if np.std(a) == 0 and np.std(b) == 0:
        return d, 0.0 if d != 0 else 1.0
    return d, float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def fmt_p(p: float) -> str:
    """A p value as the report writes it: ``n/a``, three decimals, or ``<0.001``."""
    return "n/a" if math.isnan(p) else (f"{p:.3f}" if p >= 0.001 else "<0.001")


def shown(d: float, p: float, sign: int) -> bool:
    """The difference ``d`` is in direction ``sign`` and significant."""
    return not math.isnan(p) and p < ALPHA and d * sign > 0


def pair(res: Results, a: str, b: str, test: str = "p_sweep", p: float = 0.5,
         metric: str = "completion_rate") -> dict | None:
    """Cells ``a`` and ``b`` compared on ``metric``: ``{"a", "b"}`` per-seed values, ``"d"`` the
    difference of the means, ``"p"`` Welch's p; None where either lacks the values."""
    va, vb = res.values(a, test, p, metric), res.values(b, test, p, metric)
    if not va or not vb:
        return None
    d, pv = welch(va, vb)
    return {"a": va, "b": vb, "d": d, "p": pv}


def p_average(res: Results, cell: str, test: str = "p_sweep", metric: str = "completion_rate"):
    """Per-seed ``metric`` averaged over the p(Aggressive) levels of ``test`` (:data:`P_LEVELS`
    that the cell has), or None where it has none."""
    per_p = [v for v in (res.values(cell, test, p, metric) for p in P_LEVELS) if v]
    if not per_p or len({len(v) for v in per_p}) != 1:
        return None
    return [float(x) for x in np.mean(per_p, axis=0)]


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A markdown table's lines."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


# ================================================================================================
# LEARNING CURVES
# ================================================================================================

def steps_to(curve: dict, level: float = LEARN_LEVEL, smooth: int = 5) -> list[float | None]:
    """Per seed: the first training env-step count at which the seed's completion rate (moving
    average over ``smooth`` curve points) reaches ``level``; ``None`` if it never does."""
    out = []
    steps = np.asarray(curve["env_steps"], float)
    for seed in curve["per_seed"]:
        x = np.asarray(seed, float)
        k = min(smooth, len(x))
        sm = np.convolve(x, np.ones(k) / k, mode="valid") if k > 1 else x
        hit = np.nonzero(sm >= level)[0]
        out.append(float(steps[hit[0] + k - 1]) if hit.size else None)
    return out


def stuck(curve: dict) -> list[bool]:
    """Per seed: its completion over the last tenth of the curve stays below :data:`STUCK_BELOW`."""
    out = []
    for seed in curve["per_seed"]:
        x = np.asarray(seed, float)
        tail = x[-max(1, len(x) // 10):]
        out.append(bool(np.mean(tail) < STUCK_BELOW))
    return out


def same_training(res: Results) -> list[list[str]]:
    """Groups (two or more, in report order) of finished cells whose training curves are equal
    seed by seed and point by point: they trained the same policy. Under configuration (a) the
    policy trains on the true internal states and the inference network never acts on the
    rollouts, so Base+ISI(GT), Base+ISI(a), its -LSTM encoder and +TP(E) share one training
    (same keys, same arithmetic) and differ only in the states their policy is given at test."""
    groups: dict[str, list[str]] = {}
    for n in method_cells(res):
        c = res.trained[n].get("curve")
        if c and c.get("per_seed") and c.get("env_steps"):
            key = repr((c["env_steps"], c["per_seed"], c.get("collision_rate"), c.get("timeout_rate")))
            groups.setdefault(key, []).append(n)
    return [g for g in groups.values() if len(g) > 1]
