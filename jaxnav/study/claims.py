"""The verdicts on the paper's claims, from the spec's ``claims:`` entries.

Each entry of a study spec's ``claims`` list names a claim (``name``), gives the paper's words
(``paper``) and says how to judge it: a ``kind`` of comparison (:data:`KINDS`) with its cells,
metric, test condition and p(Aggressive). :func:`claims` judges every entry of one ``section``
on the summaries; each verdict is a dict with ``claim``, ``paper``, ``measured`` (the numbers:
means ± std over seeds, the difference, Welch's p), ``verdict`` (:data:`HOLDS`, :data:`PARTLY`,
:data:`NOT` or :data:`UNMEASURED`) and ``reason``. The kinds and their keys are described in
``docs/study.md`` (adding a claim or a kind: ``docs/extending.md``);
:func:`jaxnav.study.spec.load_spec` checks every entry against :data:`KINDS` and refuses a bad one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from jaxnav.study.results import (ALPHA, LEARN_LEVEL, P_LEVELS, STUCK_BELOW, Results, baseline_cells, fmt, fmt_p,
                                  method_cells, p_average, pair, same_training, shown, steps_to, stuck, welch)

HOLDS, PARTLY, NOT, UNMEASURED = "holds", "partly", "does not hold", "not measurable here"
NOISE = "the difference is inside the seed noise"
OPPOSITE = "the opposite is shown"
UNTESTED = "the cells' summaries predate the test condition"
SECTIONS = ("claims", "paper_protocol", "intention")
"""Where a verdict is shown: the claims table, the same claims under the paper's own protocol (a
table shown once one of its entries is measured), or the intention flips' section (beyond the
paper)."""
DEFAULTS = {"test": "p_sweep", "p": 0.5, "metric": "completion_rate", "against": "p_sweep"}
"""The value of a key an entry leaves out (where its kind has the key)."""
SIGN = {"higher": +1, "lower": -1}
"""The directions a ``shift`` or ``every`` entry expects."""
EXPECT = {"better": lambda c: shown(c["d"], c["p"], +1), "worse": lambda c: shown(c["d"], c["p"], -1),
          "not_worse": lambda c: not shown(c["d"], c["p"], -1), "not_better": lambda c: not shown(c["d"], c["p"], +1)}
"""What a comparison of ``conditions`` expects of ``a`` against ``b``."""


def _get(e: dict, key: str):
    return e.get(key, DEFAULTS.get(key))


def _label(metric: str) -> str:
    """A metric as the verdicts write it: ``completion_rate`` -> ``completion``, ``trait_acc`` -> ``trait acc``."""
    return metric.replace("_rate", "").replace("_", " ")


def _join(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


def _verdict(e: dict, measured: str, verdict: str, reason: str = "") -> dict:
    return dict(claim=e["name"], paper=e["paper"], measured=measured, verdict=verdict, reason=reason)


def _unmeasured(res: Results, e: dict, cells: list[str]) -> dict:
    """The verdict of a claim the tier cannot judge yet: the claim needs ``cells``; those of them
    without a finished summary (or baseline row) in ``res`` are named (all of them where all have one)."""
    missing = [c for c in cells if c not in res.trained and c not in res.baselines] or cells
    return _verdict(e, f"cells missing: {', '.join(f'`{c}`' for c in missing)}", UNMEASURED,
                    "the tier has not run them")


def _untested(e: dict, test: str) -> dict:
    return _verdict(e, f"no finished cell was evaluated under `{test}`", UNMEASURED, UNTESTED)


def _cmp_text(res: Results, a: str, b: str, c: dict, metric: str = "completion") -> str:
    return (f"{metric} {res.method(a)} {fmt(c['a'])} vs {res.method(b)} {fmt(c['b'])}: "
            f"Δ = {c['d']:+.3f}, Welch p = {fmt_p(c['p'])}")


def _shared_note(res: Results, a: str, b: str) -> str:
    """Words for the case that cells ``a`` and ``b`` trained the same policy; empty otherwise."""
    if any(a in g and b in g for g in same_training(res)):
        return (f"`{a}` and `{b}` train the same policy (identical training curves), so they differ only "
                "in the inferred states it is given at test time")
    return ""


def _stuck_note(res: Results, *cells: str) -> str:
    """Which of ``cells`` have seeds that stayed stuck in training (:func:`stuck`), in words
    ("1 of 3 seeds of `isi_c` stuck ..."); empty when none did."""
    notes = []
    for n in cells:
        curve = res.trained.get(n, {}).get("curve")
        st = stuck(curve) if curve and curve.get("per_seed") else []
        if any(st):
            notes.append(f"{sum(st)} of {len(st)} seeds of `{n}`")
    return (" and ".join(notes) + f" stuck in training (completion < {STUCK_BELOW} at the end)") if notes else ""


# ================================================================================================
# THE KINDS OF COMPARISON
# ================================================================================================

def _pair(res: Results, e: dict) -> dict:
    """``a`` beats ``b`` on ``metric`` (shown); with ``size``, by at least half that relative gain."""
    a, b, metric = e["a"], e["b"], _get(e, "metric")
    c = pair(res, a, b, _get(e, "test"), _get(e, "p"), metric)
    if c is None:
        return _unmeasured(res, e, [a, b])
    text = _cmp_text(res, a, b, c, _label(metric))
    why_not, opposite = e.get("why_not", ""), e.get("opposite", OPPOSITE)
    if "size" in e:
        base = float(np.mean(c["b"]))
        rel = c["d"] / base if base > 0 else (math.inf if c["d"] > 0 else 0.0)
        text += f"; relative {rel:+.1%}" if base > 0 else f"; relative: unbounded ({res.method(b)} {_label(metric)} 0)"
        if not shown(c["d"], c["p"], +1):
            return _verdict(e, text, NOT, _join(NOISE if not shown(c["d"], c["p"], -1) else opposite, why_not))
        if rel >= e["size"] / 2:
            return _verdict(e, text, HOLDS)
        return _verdict(e, text, PARTLY, _join(f"the gain is shown but far below {e['size'] * 100:.3g} %", why_not))
    if shown(c["d"], c["p"], +1):
        return _verdict(e, text, HOLDS)
    if shown(c["d"], c["p"], -1):
        return _verdict(e, text, NOT, _join(opposite, why_not))
    stuck_seeds = _stuck_note(res, a, b)
    noise = f"{NOISE}, widened by {stuck_seeds}" if stuck_seeds else NOISE
    return _verdict(e, text, NOT, _join(noise, _shared_note(res, a, b), why_not))


def _family(res: Results, e: dict) -> dict:
    """``a`` beats every one of ``others`` (each shown); one of them shown better: does not hold."""
    a, others = e["a"], list(e["others"])
    pairs = {v: pair(res, a, v, _get(e, "test"), _get(e, "p"), _get(e, "metric")) for v in others}
    if any(c is None for c in pairs.values()):
        return _unmeasured(res, e, [a, *others])
    worse = [v for v, c in pairs.items() if shown(c["d"], c["p"], -1)]
    better = [v for v, c in pairs.items() if shown(c["d"], c["p"], +1)]
    text = "; ".join(f"vs {res.method(v)} Δ = {c['d']:+.3f} (p = {fmt_p(c['p'])})" for v, c in pairs.items())
    if worse:
        return _verdict(e, text, NOT, f"{', '.join(res.method(w) for w in worse)} is better")
    if len(better) == len(others):
        return _verdict(e, text, HOLDS)
    rest = ", ".join(res.method(x) for x in others if x not in better)
    return _verdict(e, text, PARTLY if better else NOT, _join(f"no shown difference to {rest}", e.get("why_not", "")))


def _conditions(res: Results, e: dict) -> dict:
    """Every comparison of ``compare`` as it ``expect``s; a ``required`` one failing: does not hold,
    another failing: partly (the reason is the first failing one's ``otherwise``)."""
    comps = [(x, pair(res, x["a"], x["b"], _get(e, "test"), _get(e, "p"), _get(x, "metric"))) for x in e["compare"]]
    if any(c is None for _, c in comps):
        return _unmeasured(res, e, list(dict.fromkeys(n for x, _ in comps for n in (x["a"], x["b"]))))
    text = "; ".join(_cmp_text(res, x["a"], x["b"], c, _label(_get(x, "metric"))) for x, c in comps)
    failing = [x for x, c in comps if not EXPECT[x["expect"]](c)]
    if not failing:
        return _verdict(e, text, HOLDS)
    required = [x for x in failing if x.get("required")]
    return _verdict(e, text, NOT if required else PARTLY, (required or failing)[0].get("otherwise", ""))


def _learning(res: Results, e: dict) -> dict:
    """The cells of ``a`` reach :data:`~jaxnav.study.results.LEARN_LEVEL` in fewer env-steps than
    those of ``b`` (a seed that never does counts as the budget); stuck seeds are counted."""
    a = [n for n in e["a"] if n in res.trained and res.trained[n].get("curve")]
    b = [n for n in e["b"] if n in res.trained and res.trained[n].get("curve")]
    if not a or not b:
        return _unmeasured(res, e, [*e["a"], *e["b"]])
    budget = max(max(res.trained[n]["curve"]["env_steps"]) for n in a + b)

    def speed(names):
        return [h if h is not None else budget for n in names for h in steps_to(res.trained[n]["curve"])]

    sa, sb = speed(a), speed(b)
    d, pv = welch(sa, sb)
    st_a = sum(sum(stuck(res.trained[n]["curve"])) for n in a)
    st_b = sum(sum(stuck(res.trained[n]["curve"])) for n in b)
    text = (f"env-steps to training completion {LEARN_LEVEL}: {e['a_name']} {np.mean(sa) / 1e6:.2f}·10⁶ vs "
            f"{e['b_name']} {np.mean(sb) / 1e6:.2f}·10⁶ (Δ = {d / 1e6:+.2f}·10⁶, Welch p = {fmt_p(pv)}); stuck seeds "
            f"{st_a}/{len(sa)} vs {st_b}/{len(sb)}")
    if shown(d, pv, -1):
        return _verdict(e, text, HOLDS)
    return _verdict(e, text, NOT, NOISE if not shown(d, pv, +1) else e.get("opposite", OPPOSITE))


def _growth(res: Results, e: dict) -> dict:
    """The gain of ``a`` over ``b`` (seed by seed) grows from the first p of ``p`` to the second."""
    a, b, (p0, p1), metric = e["a"], e["b"], e["p"], _get(e, "metric")
    lo, hi = pair(res, a, b, _get(e, "test"), p0, metric), pair(res, a, b, _get(e, "test"), p1, metric)
    if lo is None or hi is None:
        return _unmeasured(res, e, [a, b])
    ga = np.asarray(lo["a"]) - np.asarray(lo["b"])
    gb = np.asarray(hi["a"]) - np.asarray(hi["b"])
    d, pv = welch(list(gb), list(ga))
    name = e.get("label", f"{res.method(a)} − {res.method(b)}")
    text = f"{name} at p {p0}: {fmt(list(ga))}; at p {p1}: {fmt(list(gb))} (growth {d:+.3f}, Welch p = {fmt_p(pv)})"
    if shown(d, pv, +1):
        return _verdict(e, text, HOLDS)
    return _verdict(e, text, NOT, _join(NOISE if not shown(d, pv, -1) else e.get("opposite", OPPOSITE),
                                        e.get("why_not", "")))


def _dominates(res: Results, e: dict) -> dict:
    """For each of ``cells``, the mean of ``metric`` exceeds that of ``over``: all: holds, some: partly."""
    names = [n for n in e["cells"] if n in res.trained or n in res.baselines]
    if not names:
        return _unmeasured(res, e, list(e["cells"]))
    parts, ok = [], []
    for n in names:
        t = res.values(n, _get(e, "test"), _get(e, "p"), e["metric"])
        c = res.values(n, _get(e, "test"), _get(e, "p"), e["over"])
        if not t or not c:
            continue
        parts.append(f"{res.method(n)}: {_label(e['metric'])} {fmt(t)}, {_label(e['over'])} {fmt(c)}")
        ok.append(np.mean(t) > np.mean(c))
    if not ok:
        return _unmeasured(res, e, names)
    v = HOLDS if all(ok) else (PARTLY if any(ok) else NOT)
    return _verdict(e, "; ".join(parts), v, "" if v == HOLDS else e.get("why_not", ""))


def _shift(res: Results, e: dict) -> dict:
    """Under ``test`` (against ``against``) each metric of ``expect`` moves ``higher`` / ``lower``
    (shown), judged on ``cell`` (else the first finished cell evaluated under ``test``); with
    ``reference``, that policy's shift is given beside it."""
    cell, test, against, p = e["cell"], e["test"], _get(e, "against"), _get(e, "p")
    n = cell if res.row(cell, test, p) is not None else next(
        (c for c in method_cells(res) if res.row(c, test, p) is not None), None)
    if n is None:
        return _unmeasured(res, e, [cell]) if cell not in res.trained else _untested(e, test)
    parts, ok, misses = [], [], []
    for metric, direction in e["expect"].items():
        after, before = res.values(n, test, p, metric), res.values(n, against, p, metric)
        if not after or not before:
            return _unmeasured(res, e, [n])
        d, pv = welch(after, before)
        parts.append(f"{_label(metric)} {fmt(before)} → {fmt(after)} (p = {fmt_p(pv)})")
        ok.append(shown(d, pv, SIGN[direction]))
        if not ok[-1]:
            misses.append((metric, direction, "moves the other way" if shown(d, pv, -SIGN[direction])
                           else f"moves inside the seed noise (p = {fmt_p(pv)})"))
    text = f"{res.method(n)}: " + ", ".join(parts)
    ref = e.get("reference")
    told = {}
    if ref:
        shifts = [(m, res.values(ref, against, p, m), res.values(ref, test, p, m)) for m in e["expect"]]
        if all(x and y for _, x, y in shifts):
            text += f"; *{ref}*: " + ", ".join(f"{_label(m)} {fmt(x)} → {fmt(y)}" for m, x, y in shifts)
            told = {m: float(np.mean(y) - np.mean(x)) for m, x, y in shifts}
    v = HOLDS if all(ok) else (PARTLY if any(ok) else NOT)
    return _verdict(e, text, v, "" if v == HOLDS else _join(_shift_reason(misses, told, ref), e.get("why_not", "")))


SHIFT_FLOOR = 0.01
"""A reference policy's change of a rate smaller than this in the expected direction counts as
none (the reason then gives the reference's change beside the learner's)."""


def _shift_reason(misses: list, told: dict, ref: str | None) -> str:
    """Why a ``shift`` is not shown, from the numbers: each expected metric that did not move as
    expected (inside the seed noise, or the other way), and where the reference policy (told the
    flipped states) does not move it the expected way either, by how much it moves it."""
    out = []
    for metric, direction, how in misses:
        part = f"the {_label(metric)} {how}"
        if metric in told and told[metric] * SIGN[direction] < SHIFT_FLOOR:
            part += f" (*{ref}*, told the flips, moves it {told[metric]:+.3f})"
        out.append(part)
    return "; ".join(out)


def _every(res: Results, e: dict) -> dict:
    """Every method and baseline evaluated under ``test`` has a ``higher`` (``lower``) mean
    ``metric`` there than under ``against``."""
    test, against, p, metric = e["test"], _get(e, "against"), _get(e, "p"), _get(e, "metric")
    expect = e.get("expect", "higher")
    names = [n for n in method_cells(res) + baseline_cells(res) if res.row(n, test, p) is not None]
    good, bad = [], []
    for n in names:
        under, usual = res.values(n, test, p, metric), res.values(n, against, p, metric)
        if under and usual:
            (good if (np.mean(under) - np.mean(usual)) * SIGN[expect] > 0 else bad).append(n)
    if not good and not bad:
        return _untested(e, test)
    text = (f"{expect} {e['phrase']} at p {p} for {len(good)} of {len(good) + len(bad)}"
            + (f"; not for {', '.join(f'`{x}`' for x in bad)}" if bad else ""))
    v = HOLDS if not bad else (PARTLY if good else NOT)
    return _verdict(e, text, v, "" if v == HOLDS else e.get("why_not", ""))


def _best(res: Results, e: dict) -> dict:
    """``cell`` is the best by mean against each of ``others`` on each seed's ``metric`` averaged
    over the p levels, none of them shown better (one test per pair; each level's Δ in the text)."""
    cell, others, test, metric = e["cell"], e["others"], _get(e, "test"), _get(e, "metric")
    avg = {c: p_average(res, c, test, metric) for c in (cell, *others)}
    if any(v is None for v in avg.values()):
        return _unmeasured(res, e, list(avg))
    texts, worse, best = [], [], True
    for other, name in others.items():
        d, pv = welch(avg[cell], avg[other])
        pairs = [(p, pair(res, cell, other, test, p, metric)) for p in P_LEVELS]
        levels = ", ".join(f"{p}: {c['d']:+.3f}" for p, c in pairs if c)
        texts.append(f"vs {name} Δ = {d:+.3f} (Welch p = {fmt_p(pv)}; at p(Aggr) {levels})")
        best &= d >= 0
        if shown(d, pv, -1):
            worse.append(e.get("winner", "{}").format(name))
    text = f"{_label(metric)} averaged over p(Aggr) {' / '.join(str(p) for p in P_LEVELS)}: " + "; ".join(texts)
    if worse:
        return _verdict(e, text, NOT, f"{' and '.join(worse)} shown better")
    return _verdict(e, text, HOLDS) if best else _verdict(e, text, PARTLY, e.get("why_not", ""))


def _transfer(res: Results, e: dict) -> dict:
    """Each pair ``[four-way cell, cell trained there]``: the four-way cell under ``test`` is
    comparable to the other under ``against`` (not shown worse; within ``margin`` where no test
    is possible). The first pair decides; a later pair alone gives at most ``partly``."""
    texts, ok = [], {}
    for four, there in e["pairs"]:
        a = res.values(four, e["test"], _get(e, "p"), _get(e, "metric"))
        b = res.values(there, _get(e, "against"), _get(e, "p"), _get(e, "metric"))
        if not a or not b:
            continue
        d, pv = welch(a, b)
        texts.append(f"{res.method(four)}: transferred {fmt(a)} vs trained there {fmt(b)}: Δ = {d:+.3f}, "
                     f"Welch p = {fmt_p(pv)}")
        ok[four] = (math.isnan(pv) and abs(d) < e.get("margin", 0.05)) or (not math.isnan(pv) and pv >= ALPHA) or d > 0
    (main, main_there), text = e["pairs"][0], "; ".join(texts)
    if not ok:
        return _unmeasured(res, e, [main, main_there])
    if main in ok:
        return _verdict(e, text, HOLDS) if ok[main] else _verdict(e, text, NOT, "the transferred policy is shown worse")
    other = next(four for four, _ in e["pairs"] if four in ok)
    if ok[other]:
        return _verdict(e, text, PARTLY, f"shown for {res.method(other)} only: `{main_there}` has not run")
    return _verdict(e, text, NOT, f"the transferred {res.method(other)} is shown worse")


# ================================================================================================
# THE KINDS AND THEIR KEYS
# ================================================================================================

@dataclasses.dataclass(frozen=True)
class Kind:
    """A kind of comparison: its judge, and the keys an entry of it needs and may have, each with
    the type of its value (``cell``, ``cells``, ``named_cells``, ``cell_pairs``, ``test``,
    ``metric``, ``directions``, ``direction``, ``comparisons``, ``p``, ``p_pair``, ``number``,
    ``text``), which :func:`jaxnav.study.spec.load_spec` checks."""

    judge: Callable[[Results, dict], dict]
    required: dict
    optional: dict


COMMON = {"name": "text", "paper": "text", "kind": "text"}
"""The keys every claim entry has; ``section`` (one of :data:`SECTIONS`) is optional."""
_WHERE = {"test": "test", "p": "p", "metric": "metric"}
KINDS = {
    "pair": Kind(_pair, {"a": "cell", "b": "cell"}, {**_WHERE, "size": "number", "opposite": "text", "why_not": "text"}),
    "family": Kind(_family, {"a": "cell", "others": "cells"}, {**_WHERE, "why_not": "text"}),
    "conditions": Kind(_conditions, {"compare": "comparisons"}, {"test": "test", "p": "p"}),
    "learning": Kind(_learning, {"a": "cells", "b": "cells", "a_name": "text", "b_name": "text"}, {"opposite": "text"}),
    "growth": Kind(_growth, {"a": "cell", "b": "cell", "p": "p_pair"},
                   {"test": "test", "metric": "metric", "label": "text", "opposite": "text", "why_not": "text"}),
    "dominates": Kind(_dominates, {"cells": "cells", "metric": "metric", "over": "metric"},
                      {"test": "test", "p": "p", "why_not": "text"}),
    "shift": Kind(_shift, {"cell": "cell", "test": "test", "expect": "directions"},
                  {"against": "test", "p": "p", "reference": "cell", "why_not": "text"}),
    "every": Kind(_every, {"test": "test", "phrase": "text"},
                  {"against": "test", "p": "p", "metric": "metric", "expect": "direction", "why_not": "text"}),
    "best": Kind(_best, {"cell": "cell", "others": "named_cells"},
                 {"test": "test", "metric": "metric", "winner": "text", "why_not": "text"}),
    "transfer": Kind(_transfer, {"pairs": "cell_pairs", "test": "test"},
                     {"against": "test", "p": "p", "metric": "metric", "margin": "number"}),
}
"""Every kind of comparison a claim entry can name (``docs/study.md`` describes each)."""
COMPARISON = Kind(None, {"a": "cell", "b": "cell", "expect": "expect"},
                  {"metric": "metric", "required": "flag", "otherwise": "text"})
"""The keys of one comparison in a ``conditions`` entry's ``compare`` list."""


def claims(res: Results, entries: list[dict], section: str = "claims") -> list[dict]:
    """The verdict on every entry of ``section`` among the spec's claim ``entries``, in order."""
    return [KINDS[e["kind"]].judge(res, e) for e in entries if e.get("section", "claims") == section]


def intention_verdicts(res: Results, entries: list[dict]) -> list[dict]:
    """The verdicts of the ``intention`` section: does a method's policy shift under an intention
    flip as a driver told the flipped intention would?"""
    return claims(res, entries, "intention")
