"""The verdicts on the paper's claims: what the paper says, what the summaries show, and why.

Each verdict is a dict with ``claim`` (a short name), ``paper`` (the paper's words),
``measured`` (the numbers: means ± std over seeds, the difference, Welch's p), ``verdict``
(:data:`HOLDS`, :data:`PARTLY`, :data:`NOT` or :data:`UNMEASURED`) and ``reason``.
"""

from __future__ import annotations

import math

import numpy as np

from jaxnav.study.results import (ALPHA, LEARN_LEVEL, P_LEVELS, STUCK_BELOW, Results, baseline_cells, fmt, fmt_p,
                                  method_cells, p_average, pair, same_training, shown, steps_to, stuck, welch)
from jaxnav.study.tables import INTENTION_REFERENCE

INTENTION_TESTS = (("Yield to Not Yield", "yield2not", (-1, +1)), ("Not Yield to Yield", "not2yield", (+1, -1)))
"""The intention flips (label, test condition, expected sign of the collision and timeout shifts)."""


HOLDS, PARTLY, NOT, UNMEASURED = "holds", "partly", "does not hold", "not measurable here"
NOISE = "the difference is inside the seed noise"
# why a learned gap stays small in this world (results/measurements.md: a Bayes filter on the motion
# alone, planner_motion, drives as well as the planner told the true internal states)
OBSERVABLE = ("in this world the observed motion reveals the internal states (planner_motion, a Bayes "
              "filter on the motion, drives about as well as planner_informed), so labels speed learning "
              "more than they inform the policy")


def _cmp_text(res, a, b, c, metric="completion") -> str:
    return (f"{metric} {res.method(a)} {fmt(c['a'])} vs {res.method(b)} {fmt(c['b'])}: "
            f"Δ = {c['d']:+.3f}, Welch p = {fmt_p(c['p'])}")


def _better(res, claim, paper, a, b, metric="completion_rate", test="p_sweep", p=0.5, why_not=OBSERVABLE):
    c = pair(res, a, b, test, p, metric)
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
    c = pair(res, "isi_a", "base")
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
        pairs = {v: pair(res, "isi_a", v) for v in variants}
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
    c_base, c_inf = pair(res, "isi_e", "base"), pair(res, "isi_e", "isi_a", metric="trait_acc")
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
    lo, hi = pair(res, "isi_a", "base", p=0.5), pair(res, "isi_a", "base", p=0.9)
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
        (c for c in method_cells(res) if res.row(c, "cons2aggr", 0.5) is not None), None)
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
    names = [n for n in method_cells(res) + baseline_cells(res) if res.row(n, "no_pedestrians", 0.5) is not None]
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


def _gnn_claim(res):
    """ST-GAT against ST-GCN and ST-SAGE (the full method with each encoder): the paper compares
    average completion rates (Fig. 11), so the verdict tests the per-seed completion averaged over
    p(Aggressive) 0.5 / 0.7 / 0.9, one test per pair; the text gives each level's Δ as well."""
    claim = "GAT beats GCN / SAGE"
    paper = "ST-GAT achieves the best performance (no significant gap between the GNNs)"
    others = (("full_gcn", "GCN"), ("full_sage", "SAGE"))
    avg = {c: p_average(res, c) for c in ("full", "full_gcn", "full_sage")}
    if any(v is None for v in avg.values()):
        return _unmeasured(res, claim, paper, list(avg))
    texts, worse, best = [], [], True
    for cell, name in others:
        d, pv = welch(avg["full"], avg[cell])
        pairs = [(p, pair(res, "full", cell, p=p)) for p in P_LEVELS]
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
            (c for c in method_cells(res) if res.row(c, test, 0.5) is not None), None)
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
