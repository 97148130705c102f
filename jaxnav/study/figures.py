"""The report's figure: the training curves as small multiples, one panel per family of methods."""

from __future__ import annotations

import numpy as np

from jaxnav.plots import learning_panels
from jaxnav.study.results import Results

FAMILIES = (
    ("Base and the ISI configurations", ("base", "base_a2c", "isi_a", "isi_b", "isi_c", "isi_d", "isi_e")),
    ("ISI(a) with TP and IS", ("isi_a", "isi_a_lstm", "isi_a_tp", "isi_a_tpe_is", "tp_is", "full")),
    ("told the true states", ("base", "isi_gt", "isi_gt_tp_is")),
    ("the GNN variants", ("full", "full_gcn", "full_sage")),
    ("the paper's protocol (0.1 s decisions, flat input)", ("paper_base", "paper_isi_gt", "paper_isi_a",
                                                            "paper_full", "paper_tp_is")),
    ("distilled from planner_informed", ("distill_informed", "distill_informed_isi_a")),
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
