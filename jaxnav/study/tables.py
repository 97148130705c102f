"""The report's tables, each a list of markdown lines (header, rule, one line per row).

The rows are the finished four-way cells in the report's method order
(:func:`~jaxnav.study.results.method_cells`), then the scripted policies and planners where the
table compares with them; a cell or policy that lacks a table's test condition has no row there.
"""

from __future__ import annotations

import numpy as np

from jaxnav.study.results import (LEARN_LEVEL, P_LEVELS, STUCK_BELOW, Results, baseline_cells, fmt, label,
                                  method_cells, same_training, steps_to, stuck, table)

IDEAL = "planner_motion"
"""The ideal observer each row's completion gap is measured to: the label-free Bayes-filter planner."""

INTENTION_TESTS = (("Yield to Not Yield", "yield2not"), ("Not Yield to Yield", "not2yield"))
"""The intention flips the intention table shows (label, test condition)."""
INTENTION_REFERENCE = "planner_informed"
"""The planner whose rows beside the methods' show a policy that reads the states perfectly."""


def headline(res: Results) -> list[str]:
    """Completion at p(Aggressive) 0.5 / 0.7 / 0.9, every method and baseline, and each row's
    gap to :data:`IDEAL` (mean completion minus its, per p) where the tier evaluated it."""
    ideal = [res.values(IDEAL, "p_sweep", p, "completion_rate") for p in P_LEVELS]
    with_gap = all(ideal)
    rows = []
    for n in method_cells(res) + baseline_cells(res):
        values = [res.values(n, "p_sweep", p, "completion_rate") for p in P_LEVELS]
        row = [label(res, n)] + [fmt(v) for v in values]
        if with_gap:
            row.append(" / ".join("–" if not v else f"{np.mean(v) - np.mean(i):+.3f}" for v, i in zip(values, ideal)))
        rows.append(row)
    gap = [f"gap to *{IDEAL}*, p {' / '.join(str(p) for p in P_LEVELS)}"] if with_gap else []
    return table(["method", *(f"completion, p(Aggr.) {p}" for p in P_LEVELS), *gap], rows)


def outcomes_table(res: Results, p: float = 0.5) -> list[str]:
    """Every metric at p(Aggressive) ``p``: rates, time to completion, inference accuracy."""
    cols = [("completion", "completion_rate"), ("collision", "collision_rate"), ("timeout", "timeout_rate"),
            ("time to completion s", "time_to_completion"), ("trait acc", "trait_acc"),
            ("intention acc", "intention_acc"), ("trait acc 30 m", "trait_acc_near"),
            ("intention acc 30 m", "intention_acc_near")]
    rows = []
    for n in method_cells(res) + baseline_cells(res):
        rows.append([label(res, n)] + [fmt(res.values(n, "p_sweep", p, m), 2 if m == "time_to_completion" else 3)
                                       for _, m in cols])
    return table(["method", *(c for c, _ in cols)], rows)


def robustness_table(res: Results) -> list[str]:
    """Collision and time-out rates at each p(Aggressive)."""
    rows = []
    for n in method_cells(res) + baseline_cells(res):
        cells = []
        for p in P_LEVELS:
            cells += [fmt(res.values(n, "p_sweep", p, m)) for m in ("collision_rate", "timeout_rate")]
        rows.append([label(res, n)] + cells)
    head = ["method"] + [f"{k} {p}" for p in P_LEVELS for k in ("collision", "timeout")]
    return table(head, rows)


def shared_text(res: Results) -> str:
    """The learning section's words on cells that trained the same policy; empty if none did."""
    groups = same_training(res)
    if not groups:
        return ""
    names = "; ".join(", ".join(f"`{n}`" for n in g) for g in groups)
    return (". Cells with identical training curves, seed by seed, trained the same policy: " + names +
            " (configuration (a) trains the policy on the true internal states, and an inference network "
            "that never acts on the rollouts leaves that training unchanged); they differ only in the "
            "states the policy is given at test time, so their completion gaps measure inference alone")


def learning_table(res: Results) -> list[str]:
    """Per cell: seeds reaching :data:`LEARN_LEVEL`, the median env-steps to it, stuck seeds."""
    rows = []
    for n in method_cells(res):
        c = res.trained[n].get("curve")
        if not c or not c["env_steps"]:
            continue
        hits = steps_to(c)
        reached = [h for h in hits if h is not None]
        st = stuck(c)
        rows.append([f"{res.method(n)} (`{n}`)", f"{len(reached)}/{len(hits)}",
                     f"{np.median(reached) / 1e6:.2f}" if reached else "–", f"{sum(st)}/{len(st)}",
                     fmt([s[-1] for s in c["per_seed"]])])
    return table(["method", f"seeds reaching {LEARN_LEVEL}", "median env-steps to it (10⁶)",
                  f"seeds stuck (< {STUCK_BELOW} at the end)", "final training completion"], rows)


def manipulation_table(res: Results) -> list[str]:
    """Completion / collision / time-out at p 0.5 unchanged and under each trait flip."""
    rows = []
    for n in method_cells(res):
        if res.row(n, "cons2aggr", 0.5) is None:
            continue
        for what, test in (("no change", "p_sweep"), ("Cons. to Aggr.", "cons2aggr"), ("Aggr. to Cons.", "aggr2cons")):
            rows.append([f"{res.method(n)} (`{n}`)", what]
                        + [fmt(res.values(n, test, 0.5, m)) for m in ("completion_rate", "collision_rate", "timeout_rate")])
    return table(["method", "manipulation", "completion", "collision", "timeout"], rows)


def intention_table(res: Results) -> list[str]:
    """Completion / collision / time-out at p 0.5 unchanged and under each intention flip, for
    every cell and planner that has them."""
    rows = []
    for n in method_cells(res) + [INTENTION_REFERENCE]:
        if not any(res.row(n, test, 0.5) is not None for _, test in INTENTION_TESTS):
            continue
        for what, test in (("no change", "p_sweep"),) + INTENTION_TESTS:
            rows.append([label(res, n), what] + [fmt(res.values(n, test, 0.5, m))
                                                 for m in ("completion_rate", "collision_rate", "timeout_rate")])
    return table(["method", "manipulation", "completion", "collision", "timeout"], rows)


def pedestrians_table(res: Results) -> list[str]:
    """Completion with and without pedestrians at each p(Aggressive)."""
    rows = []
    for n in method_cells(res) + baseline_cells(res):
        if res.row(n, "no_pedestrians", 0.5) is None:
            continue
        cells = []
        for p in P_LEVELS:
            cells += [fmt(res.values(n, "p_sweep", p, "completion_rate")),
                      fmt(res.values(n, "no_pedestrians", p, "completion_rate"))]
        rows.append([label(res, n)] + cells)
    return table(["method"] + [f"{k} {p}" for p in P_LEVELS for k in ("with peds", "without")], rows)


def t_junction_table(res: Results) -> list[str]:
    """The T-junction: Base and the full method trained there and transferred from the four-way,
    any other cell trained on another layout than the four-way, the baselines."""
    rows = []
    pairs = [("full", "full_t_junction"), ("base", "base_t_junction")]
    unpaired = [n for n in res.order if n in res.trained and n not in {c for p in pairs for c in p}
                and res.trained[n]["config"]["world"]["layout"] != "four_way"]
    there = {"t_junction": "trained on the T-junction"}
    listed = [(name, test, how) for four, tj in pairs
              for name, test, how in ((tj, "p_sweep", there["t_junction"]), (four, "t_junction", "transferred"))]
    for n in unpaired:
        layout = res.trained[n]["config"]["world"]["layout"]
        listed.append((n, "p_sweep", there.get(layout, f"trained on `{layout}`")))
    for name, test, how in listed:
        if res.row(name, test, 0.5) is None:
            continue
        rows.append([f"{res.method(name)} (`{name}`)", how]
                    + [fmt(res.values(name, test, p, m)) for p in P_LEVELS for m in ("completion_rate",)]
                    + [fmt(res.values(name, test, 0.5, m)) for m in ("collision_rate", "timeout_rate")])
    for b in baseline_cells(res):
        if res.row(b, "t_junction", 0.5) is not None:
            rows.append([f"*{b}*", "scripted"] + [fmt(res.values(b, "t_junction", p, "completion_rate")) for p in P_LEVELS]
                        + [fmt(res.values(b, "t_junction", 0.5, m)) for m in ("collision_rate", "timeout_rate")])
    return table(["method", "how", *(f"completion {p}" for p in P_LEVELS), "collision 0.5", "timeout 0.5"], rows)


def gnn_table(res: Results) -> list[str]:
    """The full method with each graph encoder: completion per p, inference accuracy at 0.5."""
    rows = []
    for n in ("full", "full_gcn", "full_sage"):
        if n in res.trained:
            rows.append([f"{res.method(n)} (`{n}`, {res.trained[n]['config']['encoder']['kind']})"]
                        + [fmt(res.values(n, "p_sweep", p, "completion_rate")) for p in P_LEVELS]
                        + [fmt(res.values(n, "p_sweep", 0.5, m)) for m in ("trait_acc", "intention_acc")])
    return table(["method (encoder)", *(f"completion {p}" for p in P_LEVELS), "trait acc 0.5", "intention acc 0.5"],
                 rows)


def paired_table(res: Results) -> list[str]:
    """Each cell with a paired comparison (its summary's ``paired``,
    :func:`jaxnav.study.cells.paired_summary`): per p(Aggressive), the share of paired episodes
    both complete, the learner times out or collides where the planner completes, the planner
    fails; what the learner hit most; of the vehicles it waited for (nearest its conflict point
    at the planner's go time) the share standing still and the share yielding; the median time
    it stood in those time-outs."""
    rows = []
    for n in method_cells(res):
        paired = res.trained[n].get("paired")
        if not paired:
            continue
        for p in sorted(k for k in paired if k != "against"):
            t = paired[p]
            pairs, hits, waits = t["pairs"], t["collisions"], t["timeouts"]
            kind = max(hits["kind"].items(), key=lambda kv: kv[1]) if hits["count"] else None
            wf = waits["waited_for"]
            rows.append([label(res, n), p, f"{pairs['goal|goal']:.3f}", f"{pairs['timeout|goal']:.3f}",
                         f"{pairs['collision|goal']:.3f}", f"{1.0 - t['reference']['goal']:.3f}",
                         f"{kind[0]} ({kind[1]:.0%})" if kind else "–",
                         f"{_share(wf.get('stopped'))} / {_share(wf['kind'].get('priority vehicle, yielding'))}"
                         if wf["count"] else "–",
                         "–" if waits["wait_s_median"] is None else f"{waits['wait_s_median']:.1f}"])
    return table(["method", "p(Aggr.)", "both complete", "times out, planner completes", "collides, planner completes",
                  "planner fails", "what it hit most", "waited for: standing / yielding", "median time stood s"], rows)


def _share(v) -> str:
    return "–" if v is None else f"{v:.0%}"
