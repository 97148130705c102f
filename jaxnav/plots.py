"""Plots: learning curves (completion rate during training) and evaluation bar charts."""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _smooth(x, k):
    x = np.asarray(x, float)
    if k <= 1 or len(x) < k:
        return x
    return np.convolve(x, np.ones(k) / k, mode="valid")


def _seed_band(rows, k):
    """(steps, seed mean, seed std, seed count) of the smoothed per-seed completion rates."""
    steps = np.array([r["env_steps"] for r in rows], float)[k - 1:]
    seeds = sorted(c for c in rows[0] if c.startswith("completion_rate_seed"))
    per_seed = np.stack([_smooth([r[c] for r in rows], k) for c in seeds], 1)     # [U', S]
    return steps, per_seed.mean(1), per_seed.std(1), len(seeds)


def _save_rates(plt, fig, ax, path, title, ylabel, legend_loc, legend_size):
    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc=legend_loc, fontsize=legend_size)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def learning_curve(rows, path: str, title: str = "", smooth: int = 5):
    """Completion rate vs environment steps: seed mean (line) and seed std (band), moving
    average over ``smooth`` updates; collision rate for reference. ``rows`` are
    ``metrics.csv`` rows (dicts)."""
    plt = _plt()
    k = smooth if len(rows) >= smooth else 1
    steps, mean, std, n = _seed_band(rows, k)
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    ax.plot(steps, mean, color="#1f5fd6", lw=1.8, label=f"completion rate ({n} seed(s))")
    ax.fill_between(steps, mean - std, mean + std, color="#1f5fd6", alpha=0.2)
    ax.plot(steps, _smooth([r["collision_rate"] for r in rows], k), color="#d62728", lw=1.2, alpha=0.8,
            label="collision rate")
    return _save_rates(plt, fig, ax, path, title, "rate (training episodes)", "upper left", 8)


_PALETTE = ("#1f5fd6", "#2ca02c", "#d62728", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


def _draw_bands(ax, runs: dict, references, smooth: int, lw: float, alpha: float, seeds: str, ref_lw: float = 1.0):
    """One line (seed mean) and band (seed std) per labelled run of ``metrics.csv`` rows, and
    each reference completion rate as a dashed line; ``seeds`` formats the seed count ``n`` in
    the legend."""
    for i, (label, rows) in enumerate(runs.items()):
        if not rows:
            continue
        steps, mean, std, n = _seed_band(rows, smooth if len(rows) >= smooth else 1)
        color = _PALETTE[i % len(_PALETTE)]
        ax.plot(steps, mean, color=color, lw=lw, label=f"{label} ({seeds.format(n=n)})")
        ax.fill_between(steps, mean - std, mean + std, color=color, alpha=alpha)
    for j, (label, rate) in enumerate((references or {}).items()):
        ax.axhline(rate, color="#444444", lw=ref_lw, ls=("--", ":", "-.")[j % 3], alpha=0.8, label=f"{label} {rate:.2f}")


def learning_curves(runs: dict, path: str, title: str = "", smooth: int = 5, references: dict | None = None):
    """Several methods' training completion vs environment steps, one line (seed mean) and band
    (seed std) per method, moving average over ``smooth`` updates. ``runs`` maps a label to its
    ``metrics.csv`` rows; ``references`` (optional) maps a label (a scripted policy or planner)
    to a completion rate drawn as a dashed horizontal line."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.6, 3.8), dpi=110)
    _draw_bands(ax, runs, references, smooth, lw=1.8, alpha=0.18, seeds="{n} seed(s)")
    return _save_rates(plt, fig, ax, path, title, "completion rate (training episodes)", "lower right", 7)


def learning_panels(panels: dict, path: str, title: str = "", smooth: int = 5, references: dict | None = None,
                    columns: int = 3):
    """Small multiples of :func:`learning_curves`: one panel per family of methods (``panels``
    maps a panel title to its ``{label: metrics.csv rows}``), the same axes in every panel, and
    the ``references`` (label -> completion rate) drawn as dashed lines in each."""
    plt = _plt()
    names = [k for k, runs in panels.items() if any(runs.values())]
    if not names:
        raise ValueError("learning_panels needs at least one panel with a curve")
    cols = min(int(columns), len(names))
    rows_n = -(-len(names) // cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.4 * cols, 3.3 * rows_n), dpi=100, sharex=True, sharey=True,
                             squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        _draw_bands(ax, panels[name], references, smooth, lw=1.6, alpha=0.16, seeds="{n}", ref_lw=0.9)
        ax.set_title(name, fontsize=9)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=6)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("environment steps")
    for ax in axes[:, 0]:
        ax.set_ylabel("training completion")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# --- evaluation charts ------------------------------------------------------------------------

_OUTCOMES = (("completion_rate", "completion", "#2ca02c"), ("collision_rate", "collision", "#d62728"),
             ("timeout_rate", "timeout", "#7f7f7f"))


def _eval_rows(tables):
    """Rows of one or several EvalTables (or plain lists of row dicts)."""
    if hasattr(tables, "rows"):
        tables = [tables]
    rows = []
    for t in tables:
        rows.extend(t.rows if hasattr(t, "rows") else t)
    return rows


def _num(x):
    return float("nan") if x is None else float(x)


def _setting_label(r):
    parts = [] if r["layout"] == "four_way" else [r["layout"]]
    if not r["pedestrians"]:
        parts.append("no peds")
    if r["manipulate"] != "none":
        parts.append(r["manipulate"])
    return r["method"] + (f" ({', '.join(parts)})" if parts else "")


def outcome_bars(tables, path: str, p_aggressive: float | None = None, title: str = ""):
    """Grouped bars of completion / collision / timeout rates per method (error bars: std over
    seeds), like the paper's Fig. 7(a). One group per method and setting; with several
    p(Aggressive) rows per method, the one at ``p_aggressive`` (default: the lowest) is shown."""
    plt = _plt()
    rows = _eval_rows(tables)
    if not rows:
        raise ValueError("outcome_bars needs at least one evaluation row")
    groups: dict[str, list] = {}
    for r in rows:
        groups.setdefault(_setting_label(r), []).append(r)
    picked = []
    for label, rs in groups.items():
        if p_aggressive is None:
            r = min(rs, key=lambda x: x["p_aggressive"])
        else:
            r = min(rs, key=lambda x: abs(x["p_aggressive"] - p_aggressive))
        picked.append((label, r))
    x = np.arange(len(picked))
    width = 0.8 / len(_OUTCOMES)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(picked) + 2), 3.8), dpi=110)
    for j, (m, name, colour) in enumerate(_OUTCOMES):
        means = [_num(r[f"{m}_mean"]) for _, r in picked]
        stds = [_num(r.get(f"{m}_std")) for _, r in picked]
        stds = [0.0 if not np.isfinite(s) else s for s in stds]
        bars = ax.bar(x + (j - 1) * width, means, width, yerr=stds, capsize=3, color=colour, label=name)
        for b, v in zip(bars, means):
            ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 0.01, f"{v:.2f}", ha="center",
                    va="bottom", fontsize=7)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{label}\np={r['p_aggressive']:g}" for label, r in picked], fontsize=8)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel(f"rate ({picked[0][1]['episodes']} test scenarios)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=3, loc="upper right")
    ax.set_title(title or "decision making outcomes", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def robustness_curve(tables, path: str, metric: str = "completion_rate", title: str = ""):
    """``metric`` (default completion rate) against p(Aggressive) per method (error bars: std
    over seeds), like the paper's Fig. 10. Needs rows at two or more p values."""
    plt = _plt()
    rows = _eval_rows(tables)
    groups: dict[str, list] = {}
    for r in rows:
        groups.setdefault(_setting_label(r), []).append(r)
    if not any(len({r["p_aggressive"] for r in rs}) > 1 for rs in groups.values()):
        raise ValueError("robustness_curve needs evaluations at two or more p_aggressive values")
    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=110)
    for label, rs in groups.items():
        rs = sorted(rs, key=lambda r: r["p_aggressive"])
        p = [r["p_aggressive"] for r in rs]
        mean = np.array([_num(r[f"{metric}_mean"]) for r in rs])
        std = np.nan_to_num(np.array([_num(r.get(f"{metric}_std")) for r in rs]))
        ax.errorbar(p, mean, yerr=std, marker="o", capsize=3, lw=1.6, label=label)
    ax.set_xlabel("p(Aggressive) at test time")
    ax.set_ylabel(metric.replace("_", " "))
    if metric.endswith("_rate") or metric.endswith("_acc"):
        ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or f"robustness to distribution shift: {metric.replace('_', ' ')}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
