"""The study's report, generated from the committed cell summaries alone.

:func:`write_report` reads ``results/<tier>/cells/*.json`` and writes ``RESULTS.md`` (tables of
every experiment of the paper's Section VIII that the tier has cells for, with the scripted
policies and planners as rows of the same tables, and a verdict on each claim of the paper)
and ``learning_curves.png``. The text depends on the summaries only, so it regenerates byte
for byte.

Statistics: every figure is the mean ± standard deviation over a cell's seeds (each seed
evaluated on the same fixed scenarios). A comparison of two cells is Welch's t-test on the
per-seed values (two-sided; with 3 seeds per cell it detects only large differences); a
difference counts as shown at p < 0.05.
"""

from __future__ import annotations

import glob
import json
import math
import os

import numpy as np
from scipy import stats

from jaxnav.files import atomic_write
from jaxnav.plots import learning_panels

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
    """Look-ups into the summaries: ``values(cell, test, p, metric)`` is the per-seed list."""

    def __init__(self, cells: dict[str, dict]):
        self.cells = cells
        self.baselines = cells.get("baselines", {}).get("eval", {})
        self.trained = {k: v for k, v in cells.items() if k != "baselines" and v.get("status") == "done"}
        self.failed = {k: v for k, v in cells.items() if k != "baselines" and v.get("status") != "done"}

    def row(self, cell: str, test: str, p: float) -> dict | None:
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
        return self.trained[cell]["method"] if cell in self.trained else cell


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
    return "n/a" if math.isnan(p) else (f"{p:.3f}" if p >= 0.001 else "<0.001")


def shown(d: float, p: float, sign: int) -> bool:
    """The difference ``d`` is in direction ``sign`` and significant."""
    return not math.isnan(p) and p < ALPHA and d * sign > 0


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


FAMILIES = (
    ("Base and the ISI configurations", ("base", "base_a2c", "isi_a", "isi_b", "isi_c", "isi_d", "isi_e")),
    ("ISI(a) with TP and IS", ("isi_a", "isi_a_lstm", "isi_a_tp", "isi_a_tpe_is", "tp_is", "full")),
    ("told the true states", ("base", "isi_gt", "isi_gt_tp_is")),
    ("the GNN variants", ("full", "full_gcn", "full_sage")),
    ("the paper's protocol (0.1 s decisions, flat input)", ("paper_base", "paper_isi_gt", "paper_isi_a",
                                                            "paper_full", "paper_tp_is")),
)
"""The panels of the learning-curve figure: a family of methods each (a cell may be in several;
a trained cell in none gets an ``other cells`` panel)."""


def learning_figure(res: Results, path: str) -> str | None:
    """Small multiples, one panel per family (:data:`FAMILIES`) of trained four-way cells: a band
    (seed mean ± std of the training completion) per cell, the planners' completion at p 0.5 as
    dashed lines in every panel."""
    runs = {}
    for name, s in res.trained.items():
        c = s.get("curve")
        if not c or not c["env_steps"] or s["config"]["world"]["layout"] != "four_way":
            continue
        rows = [{"env_steps": st, **{f"completion_rate_seed{i}": seed[j] for i, seed in enumerate(c["per_seed"])}}
                for j, st in enumerate(c["env_steps"])]
        runs[f"{name}"] = rows
    if not runs:
        return None
    panels = {title: {n: runs[n] for n in names if n in runs} for title, names in FAMILIES}
    placed = {n for _, names in FAMILIES for n in names}
    panels["other cells"] = {n: r for n, r in sorted(runs.items()) if n not in placed}
    refs = {}
    for b in ("planner_motion", "planner_blind"):
        v = res.values(b, "p_sweep", 0.5, "completion_rate")
        if v:
            refs[b] = float(np.mean(v))
    learning_panels(panels, path, title="training completion (p(Aggressive) 0.5)", references=refs)
    return path


# ================================================================================================
# TABLES
# ================================================================================================

METHOD_ORDER = ("base", "base_a2c", "isi_a", "isi_b", "isi_c", "isi_d", "isi_e", "isi_a_lstm", "isi_a_tp",
                "isi_a_tpe_is", "tp_is", "full", "isi_gt", "isi_gt_tp_is", "full_gcn", "full_sage",
                "paper_base", "paper_isi_gt", "paper_isi_a", "paper_full", "paper_tp_is")
BASELINE_ORDER = ("always_go", "always_wait", "gap", "planner_blind", "planner_knows_trait",
                  "planner_knows_intention", "planner_motion", "planner_motion_prior", "planner_informed")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _cells(res: Results, names=METHOD_ORDER) -> list[str]:
    return [n for n in names if n in res.trained and res.trained[n]["config"]["world"]["layout"] == "four_way"]


def _bases(res: Results) -> list[str]:
    return [b for b in BASELINE_ORDER if b in res.baselines]


IDEAL = "planner_motion"
"""The ideal observer each row's completion gap is measured to: the label-free Bayes-filter planner."""


def headline(res: Results) -> list[str]:
    """Completion at p(Aggressive) 0.5 / 0.7 / 0.9, every method and baseline, and each row's
    gap to :data:`IDEAL` (mean completion minus its, per p) where the tier evaluated it."""
    ideal = [res.values(IDEAL, "p_sweep", p, "completion_rate") for p in P_LEVELS]
    with_gap = all(ideal)
    rows = []
    for n in _cells(res) + _bases(res):
        values = [res.values(n, "p_sweep", p, "completion_rate") for p in P_LEVELS]
        row = [f"{res.method(n)} (`{n}`)" if n in res.trained else f"*{n}*"] + [fmt(v) for v in values]
        if with_gap:
            row.append(" / ".join("–" if not v else f"{np.mean(v) - np.mean(i):+.3f}" for v, i in zip(values, ideal)))
        rows.append(row)
    gap = [f"gap to *{IDEAL}*, p {' / '.join(str(p) for p in P_LEVELS)}"] if with_gap else []
    return _table(["method", *(f"completion, p(Aggr.) {p}" for p in P_LEVELS), *gap], rows)


def outcomes_table(res: Results, p: float = 0.5) -> list[str]:
    cols = [("completion", "completion_rate"), ("collision", "collision_rate"), ("timeout", "timeout_rate"),
            ("time to completion s", "time_to_completion"), ("trait acc", "trait_acc"),
            ("intention acc", "intention_acc"), ("trait acc 30 m", "trait_acc_near"),
            ("intention acc 30 m", "intention_acc_near")]
    rows = []
    for n in _cells(res) + _bases(res):
        label = f"{res.method(n)} (`{n}`)" if n in res.trained else f"*{n}*"
        rows.append([label] + [fmt(res.values(n, "p_sweep", p, m), 2 if m == "time_to_completion" else 3)
                               for _, m in cols])
    return _table(["method", *(c for c, _ in cols)], rows)


def robustness_table(res: Results) -> list[str]:
    rows = []
    for n in _cells(res) + _bases(res):
        label = f"{res.method(n)} (`{n}`)" if n in res.trained else f"*{n}*"
        cells = []
        for p in P_LEVELS:
            cells += [fmt(res.values(n, "p_sweep", p, m)) for m in ("collision_rate", "timeout_rate")]
        rows.append([label] + cells)
    head = ["method"] + [f"{k} {p}" for p in P_LEVELS for k in ("collision", "timeout")]
    return _table(head, rows)


def _shared_text(res: Results) -> str:
    groups = same_training(res)
    if not groups:
        return ""
    names = "; ".join(", ".join(f"`{n}`" for n in g) for g in groups)
    return (". Cells with identical training curves, seed by seed, trained the same policy: " + names +
            " (configuration (a) trains the policy on the true internal states, and an inference network "
            "that never acts on the rollouts leaves that training unchanged); they differ only in the "
            "states the policy is given at test time, so their completion gaps measure inference alone")


def learning_table(res: Results) -> list[str]:
    rows = []
    for n in _cells(res):
        c = res.trained[n].get("curve")
        if not c or not c["env_steps"]:
            continue
        hits = steps_to(c)
        reached = [h for h in hits if h is not None]
        st = stuck(c)
        rows.append([f"{res.method(n)} (`{n}`)", f"{len(reached)}/{len(hits)}",
                     f"{np.median(reached) / 1e6:.2f}" if reached else "–", f"{sum(st)}/{len(st)}",
                     fmt([s[-1] for s in c["per_seed"]])])
    return _table(["method", f"seeds reaching {LEARN_LEVEL}", "median env-steps to it (10⁶)",
                   f"seeds stuck (< {STUCK_BELOW} at the end)", "final training completion"], rows)


def manipulation_table(res: Results) -> list[str]:
    rows = []
    for n in _cells(res):
        if res.row(n, "cons2aggr", 0.5) is None:
            continue
        for label, test in (("no change", "p_sweep"), ("Cons. to Aggr.", "cons2aggr"), ("Aggr. to Cons.", "aggr2cons")):
            rows.append([f"{res.method(n)} (`{n}`)", label]
                        + [fmt(res.values(n, test, 0.5, m)) for m in ("completion_rate", "collision_rate", "timeout_rate")])
    return _table(["method", "manipulation", "completion", "collision", "timeout"], rows)


INTENTION_TESTS = (("Yield to Not Yield", "yield2not", (-1, +1)), ("Not Yield to Yield", "not2yield", (+1, -1)))
"""The intention flips (label, test condition, expected sign of the collision and timeout shifts)."""
INTENTION_REFERENCE = "planner_informed"


def intention_table(res: Results) -> list[str]:
    """Completion / collision / time-out at p 0.5 unchanged and under each intention flip, for
    every cell and planner that has them."""
    rows = []
    for n in _cells(res) + [INTENTION_REFERENCE]:
        if not any(res.row(n, test, 0.5) is not None for _, test, _ in INTENTION_TESTS):
            continue
        label = f"{res.method(n)} (`{n}`)" if n in res.trained else f"*{n}*"
        for what, test in (("no change", "p_sweep"),) + tuple((a, b) for a, b, _ in INTENTION_TESTS):
            rows.append([label, what] + [fmt(res.values(n, test, 0.5, m))
                                         for m in ("completion_rate", "collision_rate", "timeout_rate")])
    return _table(["method", "manipulation", "completion", "collision", "timeout"], rows)


def intention_verdicts(res: Results) -> list[dict]:
    """One verdict per intention flip: does the method's policy shift as a driver told the
    flipped intention would (told yielders do not yield: fewer collisions, more time-outs; the
    reverse: more collisions, fewer time-outs)? Judged on the full method (else the first cell
    that has the flip), with ``planner_informed``'s shift under the same flip beside it."""
    out = []
    for what, test, signs in INTENTION_TESTS:
        claim = f"{what}: {'fewer' if signs[0] < 0 else 'more'} collisions, {'more' if signs[1] > 0 else 'fewer'} time-outs"
        told = "a driver told the flipped intentions would shift so"
        n = "full" if res.row("full", test, 0.5) is not None else next(
            (c for c in _cells(res) if res.row(c, test, 0.5) is not None), None)
        if n is None:
            out.append(dict(claim=claim, paper=told, measured=f"no finished cell was evaluated under `{test}`",
                            verdict=UNMEASURED, reason="the cells' summaries predate the test condition"))
            continue
        col = (res.values(n, test, 0.5, "collision_rate"), res.values(n, "p_sweep", 0.5, "collision_rate"))
        tmo = (res.values(n, test, 0.5, "timeout_rate"), res.values(n, "p_sweep", 0.5, "timeout_rate"))
        dc, pc = welch(*col)
        dt, pt = welch(*tmo)
        text = (f"{res.method(n)}: collision {fmt(col[1])} → {fmt(col[0])} (p = {fmt_p(pc)}), timeout "
                f"{fmt(tmo[1])} → {fmt(tmo[0])} (p = {fmt_p(pt)})")
        ref = [res.values(INTENTION_REFERENCE, t, 0.5, m) for t in ("p_sweep", test)
               for m in ("collision_rate", "timeout_rate")]
        if all(ref):
            text += (f"; *{INTENTION_REFERENCE}*: collision {fmt(ref[0])} → {fmt(ref[2])}, timeout "
                     f"{fmt(ref[1])} → {fmt(ref[3])}")
        ok = (shown(dc, pc, signs[0]), shown(dt, pt, signs[1]))
        v = HOLDS if all(ok) else (PARTLY if any(ok) else NOT)
        out.append(dict(claim=claim, paper=told, measured=text, verdict=v,
                        reason="" if v == HOLDS else "a shift not shown beyond the seed noise, or the other way"))
    return out


def pedestrians_table(res: Results) -> list[str]:
    rows = []
    for n in _cells(res) + _bases(res):
        if res.row(n, "no_pedestrians", 0.5) is None:
            continue
        label = f"{res.method(n)} (`{n}`)" if n in res.trained else f"*{n}*"
        cells = []
        for p in P_LEVELS:
            cells += [fmt(res.values(n, "p_sweep", p, "completion_rate")),
                      fmt(res.values(n, "no_pedestrians", p, "completion_rate"))]
        rows.append([label] + cells)
    return _table(["method"] + [f"{k} {p}" for p in P_LEVELS for k in ("with peds", "without")], rows)


def t_junction_table(res: Results) -> list[str]:
    rows = []
    pairs = [("full", "full_t_junction"), ("base", "base_t_junction")]
    for four, tj in pairs:
        for name, test, how in ((tj, "p_sweep", "trained on the T-junction"), (four, "t_junction", "transferred")):
            if res.row(name, test, 0.5) is None:
                continue
            rows.append([f"{res.method(name)} (`{name}`)", how]
                        + [fmt(res.values(name, test, p, m)) for p in P_LEVELS for m in ("completion_rate",)]
                        + [fmt(res.values(name, test, 0.5, m)) for m in ("collision_rate", "timeout_rate")])
    for b in _bases(res):
        if res.row(b, "t_junction", 0.5) is not None:
            rows.append([f"*{b}*", "scripted"] + [fmt(res.values(b, "t_junction", p, "completion_rate")) for p in P_LEVELS]
                        + [fmt(res.values(b, "t_junction", 0.5, m)) for m in ("collision_rate", "timeout_rate")])
    return _table(["method", "how", *(f"completion {p}" for p in P_LEVELS), "collision 0.5", "timeout 0.5"], rows)


def gnn_table(res: Results) -> list[str]:
    rows = []
    for n in ("full", "full_gcn", "full_sage"):
        if n in res.trained:
            rows.append([f"{res.method(n)} (`{n}`, {res.trained[n]['config']['encoder']['kind']})"]
                        + [fmt(res.values(n, "p_sweep", p, "completion_rate")) for p in P_LEVELS]
                        + [fmt(res.values(n, "p_sweep", 0.5, m)) for m in ("trait_acc", "intention_acc")])
    return _table(["method (encoder)", *(f"completion {p}" for p in P_LEVELS), "trait acc 0.5", "intention acc 0.5"], rows)


# ================================================================================================
# VERDICTS
# ================================================================================================

HOLDS, PARTLY, NOT, UNMEASURED = "holds", "partly", "does not hold", "not measurable here"
NOISE = "the difference is inside the seed noise"
# why a learned gap stays small in this world (results/measurements.md: a Bayes filter on the motion
# alone, planner_motion, drives as well as the planner told the true internal states)
OBSERVABLE = ("in this world the observed motion reveals the internal states (planner_motion, a Bayes "
              "filter on the motion, drives about as well as planner_informed), so labels speed learning "
              "more than they inform the policy")


def _pair(res, a, b, test="p_sweep", p=0.5, metric="completion_rate"):
    va, vb = res.values(a, test, p, metric), res.values(b, test, p, metric)
    if not va or not vb:
        return None
    d, pv = welch(va, vb)
    return {"a": va, "b": vb, "d": d, "p": pv}


def _cmp_text(res, a, b, c, metric="completion") -> str:
    return (f"{metric} {res.method(a)} {fmt(c['a'])} vs {res.method(b)} {fmt(c['b'])}: "
            f"Δ = {c['d']:+.3f}, Welch p = {fmt_p(c['p'])}")


def _better(res, claim, paper, a, b, metric="completion_rate", test="p_sweep", p=0.5, why_not=OBSERVABLE):
    c = _pair(res, a, b, test, p, metric)
    if c is None:
        return _unmeasured(res, claim, paper, [a, b])
    text = _cmp_text(res, a, b, c, metric.replace("_rate", "").replace("_", " "))
    if shown(c["d"], c["p"], +1):
        return dict(claim=claim, paper=paper, measured=text, verdict=HOLDS, reason="")
    if shown(c["d"], c["p"], -1):
        return dict(claim=claim, paper=paper, measured=text, verdict=NOT, reason=f"the opposite is shown; {why_not}")
    stuck_seeds = _stuck_note(res, a, b)
    noise = f"{NOISE}, widened by {stuck_seeds}" if stuck_seeds else NOISE
    return dict(claim=claim, paper=paper, measured=text, verdict=NOT,
                reason=f"{noise}; {_shared_note(res, a, b)}{why_not}")


def same_training(res: Results) -> list[list[str]]:
    """Groups (two or more, in report order) of finished cells whose training curves are equal
    seed by seed and point by point: they trained the same policy. Under configuration (a) the
    policy trains on the true internal states and the inference network never acts on the
    rollouts, so Base+ISI(GT), Base+ISI(a), its -LSTM encoder and +TP(E) share one training
    (same keys, same arithmetic) and differ only in the states their policy is given at test."""
    groups: dict[str, list[str]] = {}
    for n in _cells(res):
        c = res.trained[n].get("curve")
        if c and c.get("per_seed") and c.get("env_steps"):
            key = repr((c["env_steps"], c["per_seed"], c.get("collision_rate"), c.get("timeout_rate")))
            groups.setdefault(key, []).append(n)
    return [g for g in groups.values() if len(g) > 1]


def _shared_note(res, a, b) -> str:
    """Words for the case that cells ``a`` and ``b`` trained the same policy; empty otherwise."""
    if any(a in g and b in g for g in same_training(res)):
        return (f"`{a}` and `{b}` train the same policy (identical training curves), so they differ only "
                "in the inferred states it is given at test time; ")
    return ""


def _stuck_note(res, *cells) -> str:
    """Which of ``cells`` have seeds that stayed stuck in training (:func:`stuck`), in words
    ("1 of 3 seeds of `isi_c` stuck ..."); empty when none did."""
    notes = []
    for n in cells:
        curve = res.trained.get(n, {}).get("curve")
        st = stuck(curve) if curve and curve.get("per_seed") else []
        if any(st):
            notes.append(f"{sum(st)} of {len(st)} seeds of `{n}`")
    return (" and ".join(notes) + f" stuck in training (completion < {STUCK_BELOW} at the end)") if notes else ""


def _unmeasured(res, claim, paper, cells):
    """The verdict of a claim the tier cannot judge yet: the claim needs ``cells``; those of them
    without a finished summary in ``res`` are named (all of them where none is a cell name)."""
    missing = [c for c in cells if c not in res.trained] or cells
    return dict(claim=claim, paper=paper, measured=f"cells missing: {', '.join(f'`{c}`' for c in missing)}",
                verdict=UNMEASURED, reason="the tier has not run them")


def claims(res: Results) -> list[dict]:
    out = []
    # 1. ISI(a) +76.9 % over Base
    c = _pair(res, "isi_a", "base")
    paper = "Base+ISI(a) improves the average completion rate by 76.9 % over Base"
    if c is None:
        out.append(_unmeasured(res, "ISI(a) +76.9 % over Base", paper, ["isi_a", "base"]))
    else:
        rel = c["d"] / max(float(np.mean(c["b"])), 1e-9)
        text = _cmp_text(res, "isi_a", "base", c) + f"; relative {rel:+.1%}"
        if shown(c["d"], c["p"], +1):
            v, why = (HOLDS, "") if rel >= 0.769 / 2 else (PARTLY, f"the gain is shown but far below 76.9 %; {OBSERVABLE}")
        else:
            v, why = NOT, (NOISE if not shown(c["d"], c["p"], -1) else "Base is better") + f"; {OBSERVABLE}"
        out.append(dict(claim="ISI(a) +76.9 % over Base", paper=paper, measured=text, verdict=v, reason=why))
    # 2. (a) best of the five variants
    variants = [v for v in ("isi_b", "isi_c", "isi_d", "isi_e") if v in res.trained]
    if "isi_a" not in res.trained or len(variants) < 4:
        out.append(_unmeasured(res, "ISI(a) best of the five variants", "Base+ISI(a) performs the best among the five "
                               "variants", ["isi_a", "isi_b", "isi_c", "isi_d", "isi_e"]))
    else:
        pairs = {v: _pair(res, "isi_a", v) for v in variants}
        worse = [v for v, c in pairs.items() if shown(c["d"], c["p"], -1)]
        better = [v for v, c in pairs.items() if shown(c["d"], c["p"], +1)]
        text = "; ".join(f"vs {res.method(v)} Δ = {c['d']:+.3f} (p = {fmt_p(c['p'])})" for v, c in pairs.items())
        if worse:
            v, why = NOT, f"{', '.join(res.method(w) for w in worse)} is better"
        elif len(better) == len(variants):
            v, why = HOLDS, ""
        else:
            v, why = (PARTLY if better else NOT), f"no shown difference to {', '.join(res.method(x) for x in variants if x not in better)}; {OBSERVABLE}"
        out.append(dict(claim="ISI(a) best of the five variants", paper="Base+ISI(a) performs the best among "
                        "the five variants", measured=text, verdict=v, reason=why))
    out.append(_better(res, "ISI(a) beats ISI(a)-LSTM", "Base+ISI(a) outperforms Base+ISI(a)-LSTM by a large "
                       "margin (completion and inference)", "isi_a", "isi_a_lstm"))
    out.append(_better(res, "ISI(a) infers better than ISI(a)-LSTM", "... and in internal state inference",
                       "isi_a", "isi_a_lstm", metric="trait_acc", why_not="a per-agent LSTM reads a driver's own "
                       "motion, which carries most of the trait's evidence here"))
    out.append(_better(res, "ISI(a) beats ISI(b)", "a separate ISI encoder (a) performs better than one shared "
                       "with the policy (b)", "isi_a", "isi_b"))
    out.append(_better(res, "ISI(c) beats ISI(d)", "the same holds for (c) against (d)", "isi_c", "isi_d"))
    out.append(_better(res, "ISI(a) beats ISI(c)", "ground-truth states as the policy's training input (a) beat "
                       "inferred ones (c), at comparable ISI accuracy", "isi_a", "isi_c"))
    # (e): better than Base, but minor, and much worse inference
    c_base, c_inf = _pair(res, "isi_e", "base"), _pair(res, "isi_e", "isi_a", metric="trait_acc")
    paper = "Base+ISI(e) outperforms Base only slightly, and its ISI accuracy is much worse than the others'"
    if c_base is None or c_inf is None:
        out.append(_unmeasured(res, "ISI(e) minor", paper, ["isi_e", "base", "isi_a"]))
    else:
        text = _cmp_text(res, "isi_e", "base", c_base) + "; " + _cmp_text(res, "isi_e", "isi_a", c_inf, "trait acc")
        worse_inf = shown(c_inf["d"], c_inf["p"], -1)
        v = HOLDS if worse_inf and not shown(c_base["d"], c_base["p"], -1) else (PARTLY if worse_inf else NOT)
        out.append(dict(claim="ISI(e) minor", paper=paper, measured=text, verdict=v,
                        reason="" if v == HOLDS else "the coupled loss's inference is not shown worse" if not worse_inf
                        else "ISI(e) is worse than Base"))
    out.append(_better(res, "TP adds to ISI(a)", "adding TP to Base+ISI(a) increases completion", "isi_a_tp", "isi_a"))
    out.append(_better(res, "TP improves inference", "TP enhances trait and intention inference", "isi_a_tp", "isi_a",
                       metric="trait_acc", why_not="the trait shows in a driver's own speed and gap, which the ISI "
                       "loss alone already reads"))
    out.append(_better(res, "IS adds", "adding interactivity estimation leads to further improvement", "full", "isi_a_tp"))
    out.append(_better(res, "Interactivity weighting beats TP(E)", "the interactivity-weighted TP loss beats the "
                       "equally weighted one", "full", "isi_a_tpe_is"))
    out.append(_better(res, "ISI adds beside TP+IS", "Base+ISI(a)+TP+IS beats Base+TP+IS", "full", "tp_is"))
    out.append(_learning_claim(res))
    out.append(_growth_claim(res))
    out.append(_timeout_claim(res))
    out += _manipulation_claims(res)
    out.append(_pedestrian_claim(res))
    out.append(_gnn_claim(res))
    out.append(_transfer_claim(res))
    return out


def _learning_claim(res):
    paper = "policy learning is faster and more stable with internal state inference"
    isi = [n for n in ("isi_a", "full") if n in res.trained and res.trained[n].get("curve")]
    non = [n for n in ("base", "tp_is") if n in res.trained and res.trained[n].get("curve")]
    if not isi or not non:
        return _unmeasured(res, "Learning faster and more stable with ISI", paper, ["isi_a", "full", "base", "tp_is"])
    budget = max(max(res.trained[n]["curve"]["env_steps"]) for n in isi + non)

    def speed(names):           # steps to the level per seed; a seed that never gets there counts as the budget
        return [h if h is not None else budget for n in names for h in steps_to(res.trained[n]["curve"])]

    a, b = speed(isi), speed(non)
    d, pv = welch(a, b)
    st_a = sum(sum(stuck(res.trained[n]["curve"])) for n in isi)
    st_b = sum(sum(stuck(res.trained[n]["curve"])) for n in non)
    text = (f"env-steps to training completion {LEARN_LEVEL}: ISI {np.mean(a) / 1e6:.2f}·10⁶ vs without "
            f"{np.mean(b) / 1e6:.2f}·10⁶ (Δ = {d / 1e6:+.2f}·10⁶, Welch p = {fmt_p(pv)}); stuck seeds "
            f"{st_a}/{len(a)} vs {st_b}/{len(b)}")
    if shown(d, pv, -1):
        return dict(claim="Learning faster and more stable with ISI", paper=paper, measured=text, verdict=HOLDS, reason="")
    return dict(claim="Learning faster and more stable with ISI", paper=paper, measured=text, verdict=NOT,
                reason=(NOISE if not shown(d, pv, +1) else "the non-ISI methods learn faster"))


def _growth_claim(res):
    paper = "the ISI gain is largest in environments with more aggressive drivers"
    lo, hi = _pair(res, "isi_a", "base", p=0.5), _pair(res, "isi_a", "base", p=0.9)
    if lo is None or hi is None:
        return _unmeasured(res, "ISI gain grows with p(Aggressive)", paper, ["isi_a", "base"])
    # the gain per seed pair (same seed index) at each p, then the growth across seeds
    ga = np.asarray(lo["a"]) - np.asarray(lo["b"])
    gb = np.asarray(hi["a"]) - np.asarray(hi["b"])
    d, pv = welch(list(gb), list(ga))
    text = f"ISI(a) − Base at p 0.5: {fmt(list(ga))}; at p 0.9: {fmt(list(gb))} (growth {d:+.3f}, Welch p = {fmt_p(pv)})"
    v = HOLDS if shown(d, pv, +1) else NOT
    return dict(claim="ISI gain grows with p(Aggressive)", paper=paper, measured=text, verdict=v,
                reason="" if v == HOLDS else f"{NOISE if not shown(d, pv, -1) else 'the gain shrinks'}; {OBSERVABLE}")


def _timeout_claim(res):
    paper = "at p(Aggressive) 0.9 most failures of the methods without ISI(a) are time-outs"
    names = [n for n in ("base", "base_a2c", "tp_is") if n in res.trained]
    if not names:
        return _unmeasured(res, "Time-outs dominate the non-ISI failures at p 0.9", paper, ["base", "tp_is"])
    parts, ok = [], []
    for n in names:
        t, c = res.values(n, "p_sweep", 0.9, "timeout_rate"), res.values(n, "p_sweep", 0.9, "collision_rate")
        if not t or not c:
            continue
        parts.append(f"{res.method(n)}: timeout {fmt(t)}, collision {fmt(c)}")
        ok.append(np.mean(t) > np.mean(c))
    if not ok:
        return _unmeasured(res, "Time-outs dominate the non-ISI failures at p 0.9", paper, names)
    v = HOLDS if all(ok) else (PARTLY if any(ok) else NOT)
    return dict(claim="Time-outs dominate the non-ISI failures at p 0.9", paper=paper, measured="; ".join(parts),
                verdict=v, reason="" if v == HOLDS else "collisions are the larger share for some of them")


def _manipulation_claims(res):
    out = []
    n = "full" if res.row("full", "cons2aggr", 0.5) is not None else next(
        (c for c in _cells(res) if res.row(c, "cons2aggr", 0.5) is not None), None)
    for claim, test, paper, signs in (
            ("Cons→Aggr: fewer collisions, more time-outs", "cons2aggr",
             "Cons. to Aggr. lowers the collision rate and raises the timeout rate", (-1, +1)),
            ("Aggr→Cons: more collisions, fewer time-outs", "aggr2cons",
             "Aggr. to Cons. raises the collision rate and slightly lowers the timeout rate", (+1, -1))):
        if n is None:
            out.append(_unmeasured(res, claim, paper, ["full"]))
            continue
        col = (res.values(n, test, 0.5, "collision_rate"), res.values(n, "p_sweep", 0.5, "collision_rate"))
        tmo = (res.values(n, test, 0.5, "timeout_rate"), res.values(n, "p_sweep", 0.5, "timeout_rate"))
        dc, pc = welch(*col)
        dt, pt = welch(*tmo)
        text = (f"{res.method(n)}: collision {fmt(col[1])} → {fmt(col[0])} (p = {fmt_p(pc)}), timeout "
                f"{fmt(tmo[1])} → {fmt(tmo[0])} (p = {fmt_p(pt)})")
        ok = (shown(dc, pc, signs[0]), shown(dt, pt, signs[1]))
        v = HOLDS if all(ok) else (PARTLY if any(ok) else NOT)
        out.append(dict(claim=claim, paper=paper, measured=text, verdict=v,
                        reason="" if v == HOLDS else "a shift not shown beyond the seed noise, or the other way"))
    return out


def _pedestrian_claim(res):
    paper = "without pedestrians the completion rate is higher for every method"
    names = [n for n in _cells(res) + _bases(res) if res.row(n, "no_pedestrians", 0.5) is not None]
    if not names:
        return _unmeasured(res, "No pedestrians → higher completion for every method", paper, ["any"])
    higher, lower = [], []
    for n in names:
        w, wo = res.values(n, "p_sweep", 0.5, "completion_rate"), res.values(n, "no_pedestrians", 0.5, "completion_rate")
        (higher if np.mean(wo) > np.mean(w) else lower).append(n)
    text = (f"higher without pedestrians at p 0.5 for {len(higher)} of {len(names)}"
            + (f"; not for {', '.join(f'`{x}`' for x in lower)}" if lower else ""))
    v = HOLDS if not lower else (PARTLY if higher else NOT)
    return dict(claim="No pedestrians → higher completion for every method", paper=paper, measured=text, verdict=v,
                reason="" if v == HOLDS else "pedestrians here cross once per episode and rarely block the turn")


def _p_average(res, cell, test="p_sweep", metric="completion_rate"):
    """Per-seed ``metric`` averaged over the p(Aggressive) levels of ``test`` (:data:`P_LEVELS`
    that the cell has), or None where it has none."""
    per_p = [v for v in (res.values(cell, test, p, metric) for p in P_LEVELS) if v]
    if not per_p or len({len(v) for v in per_p}) != 1:
        return None
    return [float(x) for x in np.mean(per_p, axis=0)]


def _gnn_claim(res):
    """ST-GAT against ST-GCN and ST-SAGE (the full method with each encoder): the paper compares
    average completion rates (Fig. 11), so the verdict tests the per-seed completion averaged over
    p(Aggressive) 0.5 / 0.7 / 0.9, one test per pair; the text gives each level's Δ as well."""
    claim = "GAT beats GCN / SAGE"
    paper = "ST-GAT achieves the best performance (no significant gap between the GNNs)"
    others = (("full_gcn", "GCN"), ("full_sage", "SAGE"))
    avg = {c: _p_average(res, c) for c in ("full", "full_gcn", "full_sage")}
    if any(v is None for v in avg.values()):
        return _unmeasured(res, claim, paper, list(avg))
    texts, worse, best = [], [], True
    for cell, name in others:
        d, pv = welch(avg["full"], avg[cell])
        pairs = [(p, _pair(res, "full", cell, p=p)) for p in P_LEVELS]
        levels = ", ".join(f"{p}: {c['d']:+.3f}" for p, c in pairs if c)
        texts.append(f"vs {name} Δ = {d:+.3f} (Welch p = {fmt_p(pv)}; at p(Aggr) {levels})")
        best &= d >= 0
        if shown(d, pv, -1):
            worse.append(f"ST-{name}")
    text = "completion averaged over p(Aggr) 0.5 / 0.7 / 0.9: " + "; ".join(texts)
    v = NOT if worse else (HOLDS if best else PARTLY)
    reason = {HOLDS: "", PARTLY: "GAT is not the best by mean; the paper too saw no significant gap",
              NOT: f"{' and '.join(worse)} shown better"}[v]
    return dict(claim=claim, paper=paper, measured=text, verdict=v, reason=reason)


def _transfer_claim(res):
    """The paper's method (``full``) transferred to the T-junction against the same method trained
    there; where only Base has both cells, Base's pair is measured and the verdict is at most
    ``partly`` (the claim is the paper's method's)."""
    claim = "Transfer ≈ trained on the T-junction"
    paper = "the policy trained on the four-way and tested on the T-junction is comparable to one trained there"
    texts, verdicts = [], {}
    for four_way, there in (("full", "full_t_junction"), ("base", "base_t_junction")):
        a = res.values(four_way, "t_junction", 0.5, "completion_rate")
        b = res.values(there, "p_sweep", 0.5, "completion_rate")
        if not a or not b:
            continue
        d, pv = welch(a, b)
        texts.append(f"{res.method(four_way)}: transferred {fmt(a)} vs trained there {fmt(b)}: Δ = {d:+.3f}, "
                     f"Welch p = {fmt_p(pv)}")
        verdicts[four_way] = (math.isnan(pv) and abs(d) < 0.05) or (not math.isnan(pv) and pv >= ALPHA) or d > 0
    if not verdicts:
        return _unmeasured(res, claim, paper, ["full", "full_t_junction"])
    text = "; ".join(texts)
    if "full" in verdicts:
        v = HOLDS if verdicts["full"] else NOT
        reason = "" if v == HOLDS else "the transferred policy is shown worse"
    else:
        v = PARTLY if verdicts["base"] else NOT
        reason = ("shown for Base only: `full_t_junction` has not run" if verdicts["base"]
                  else "the transferred Base is shown worse")
    return dict(claim=claim, paper=paper, measured=text, verdict=v, reason=reason)


# ================================================================================================
# THE REPORT
# ================================================================================================

def machine_lines(res: Results) -> list[str]:
    """One "Measured on" line per machine as the report describes it (processor, cores,
    devices, jax; not the kernel build, which names the virtual machine), naming the cells
    measured on each when there are several."""
    machines: dict[str, list[str]] = {}
    for name in sorted(res.cells):
        d = res.cells[name].get("hardware", {})
        machines.setdefault(f"{d.get('processor', '?')}, {d.get('cpu_count', '?')} cores, "
                            f"{'/'.join(d.get('devices', []))}, jax {d.get('jax', '?')}", []).append(name)
    return [f"Measured on: {m}" + (f" (`{'`, `'.join(names)}`)" if len(machines) > 1 else "") + "."
            for m, names in sorted(machines.items())]


def wall_hours(summary: dict) -> str:
    """A cell's wall time in hours: ``1.52``, ``1.52 (2)`` when two processes trained it,
    ``0.78*`` for a summary that holds its last process's time only (no ``train_processes``)."""
    text = f"{summary['wall_seconds'] / 3600:.2f}"
    n = summary.get("train_processes")
    return text + "*" if n is None else text + (f" ({n})" if n > 1 else "")


def verdict_count(verdicts: list[dict]) -> str:
    """One line: how many claims there are and how many got each verdict."""
    n = {v: sum(c["verdict"] == v for c in verdicts) for v in (HOLDS, PARTLY, NOT, UNMEASURED)}
    return (f"{len(verdicts)} claims, {len(verdicts) - n[UNMEASURED]} measured: {HOLDS} {n[HOLDS]}, "
            f"{PARTLY} {n[PARTLY]}, {NOT} {n[NOT]}; {UNMEASURED} {n[UNMEASURED]}.")


def report_text(results_dir: str, spec_path: str, tier: str) -> str:
    """``RESULTS.md``'s text from the summaries in ``results_dir`` (deterministic)."""
    res = Results(load_cells(results_dir))
    spec = os.path.relpath(spec_path) if os.path.isabs(spec_path) else spec_path
    base = f"python study.py --spec {spec} --tier {tier}"
    lines = [f"# Results: the paper's Section VIII on this world (tier `{tier}`)", "",
             f"Generated by `{base} --report` from the cell summaries in `cells/` alone; a cell is "
             f"retrained and re-evaluated by `{base} --only CELL`. Every figure is the mean ± std over the "
             f"cell's seeds, each evaluated on the same fixed scenarios (evaluation key 2024); a comparison is "
             f"Welch's t-test on the per-seed values, shown at p < {ALPHA}. Scripted policies and planners "
             f"(in italics) are exact on the same scenarios (one value, no seeds).", ""]
    done = sorted(res.trained)
    failed = "; ".join(f"`{c}` ({(res.failed[c].get('error') or '')[:80]})" for c in sorted(res.failed))
    lines += [f"Cells finished: {len(done)} ({', '.join(f'`{c}`' for c in done) or 'none'})"
              + (f"; failed: {failed}" if failed else "") + ".", ""]
    lines += machine_lines(res)
    if done:
        sec = [(n, res.trained[n]) for n in done]
        lines += ["", "| cell | method | seeds | env-steps per seed | wall h | peak memory GiB | commit |",
                  "|---|---|---|---|---|---|---|"]
        for n, s in sec:
            cfg = s["config"]
            lines.append(f"| `{n}` | {s['method']} | {cfg['run']['num_seeds']} | {cfg['ppo']['total_env_steps']:,} | "
                         f"{wall_hours(s)} | {(s.get('peak_rss_mib') or 0) / 1024:.2f} | "
                         f"{s['git_commit'][:10]} |")
        note = "wall h: the cell's training over every process that ran it, then its evaluation; (n): n processes"
        if any("train_processes" not in s for _, s in sec):
            note += "; *: the summary holds the last process's time only, a lower bound if the cell was resumed"
        lines += ["", note + "."]
    sections = [
        ("Completion at p(Aggressive) 0.5 / 0.7 / 0.9", "the paper's Figs. 7–9 and Table III", headline(res)),
        ("Every metric at p(Aggressive) 0.5", "Figs. 7(a)–(b): rates, time to completion, trait and intention "
         "accuracy overall and within 30 m of the intersection centre", outcomes_table(res)),
        ("Collisions and time-outs over p(Aggressive)", "Fig. 9", robustness_table(res)),
        ("Learning speed and stability", f"Fig. 8, from the logged training curves: env-steps until a seed's "
         f"training completion (moving average of 5 points) first reaches {LEARN_LEVEL}, and seeds whose "
         f"completion over the last tenth of training stays below {STUCK_BELOW}; figure: "
         f"`learning_curves.png`" + _shared_text(res), learning_table(res)),
        ("Internal-state manipulation", "Fig. 6, p(Aggressive) 0.5: the inferred trait of conservative "
         "(aggressive) vehicles flipped with probability 0.5, one draw per vehicle slot", manipulation_table(res)),
        ("With and without pedestrians", "Fig. 10: trained with pedestrians, tested without", pedestrians_table(res)),
        ("The GNN variants", "Fig. 11", gnn_table(res)),
        ("The T-junction", "Fig. 12: trained there, and transferred from the four-way", t_junction_table(res)),
    ]
    for title, what, table in sections:
        lines += ["", f"## {title}", "", what + ".", ""]
        lines += table if len(table) > 2 else ["(no finished cell of this tier measures it)"]
    figures = [(n, res.trained[n]["figure"]) for n in done if res.trained[n].get("figure")]
    lines += ["", "## A scenario as the agent read it", "",
              "Fig. 13: four frames of the first fixed test scenario (p(Aggressive) of training), vehicles "
              "coloured by their true trait (green conservative, red aggressive) and labelled with the "
              "inferred probability of being conservative and the interactivity score; drawn when the cell "
              "finishes (`jaxnav.evaluate.render`).", ""]
    lines += [f"![{res.method(n)}]({path})" for n, path in figures] or ["(no finished cell of this tier draws one)"]
    lines += ["", "## Verdicts on the paper's claims", "",
              "`holds`: shown in the claimed direction (and size, where the paper gives one); `partly`: part "
              "of it is shown; `does not hold`: not shown, or the opposite shown; `not measurable here`: the "
              "tier lacks the cells.", ""]
    verdicts = claims(res)
    lines += [verdict_count(verdicts), ""]
    rows = [[c["claim"], c["paper"], c["measured"], f"**{c['verdict']}**", c["reason"]] for c in verdicts]
    lines += _table(["claim", "the paper says", "jaxnav measured", "verdict", "likely reason"], rows)
    lines += ["", "## Manipulating the intention (beyond the paper)", "",
              "p(Aggressive) 0.5: the intention a policy reads (the true one for ISI(GT), else the inferred "
              "one) of yielding (not yielding) vehicles flipped with probability 0.5, one draw per vehicle "
              "slot; the same flips told to the informed planner show what a policy that reads the states "
              "perfectly does with them. In this world a driver's decision turns on the intention, not the "
              "trait.", ""]
    table = intention_table(res)
    lines += table if len(table) > 2 else ["(no finished cell of this tier measures it)"]
    rows = [[c["claim"], c["paper"], c["measured"], f"**{c['verdict']}**", c["reason"]] for c in intention_verdicts(res)]
    lines += [""] + _table(["expectation", "because", "jaxnav measured", "verdict", "likely reason"], rows)
    return "\n".join(lines) + "\n"


def write_report(results_dir: str, spec_path: str, tier: str, figures: bool = True) -> str:
    """Write ``RESULTS.md`` (and, with ``figures``, ``learning_curves.png``) into ``results_dir``;
    returns the report's path."""
    os.makedirs(results_dir, exist_ok=True)
    text = report_text(results_dir, spec_path, tier)
    path = os.path.join(results_dir, "RESULTS.md")
    with atomic_write(path) as f:
        f.write(text)
    if figures:
        learning_figure(Results(load_cells(results_dir)), os.path.join(results_dir, "learning_curves.png"))
    return path
