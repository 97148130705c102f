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


def learning_curve(rows, path: str, title: str = "", smooth: int = 5):
    """Completion rate vs environment steps: seed mean (line) and seed std (band), moving
    average over ``smooth`` updates; collision rate for reference. ``rows`` are
    ``metrics.csv`` rows (dicts)."""
    plt = _plt()
    k = smooth if len(rows) >= smooth else 1
    steps = np.array([r["env_steps"] for r in rows], float)[k - 1:]
    seeds = sorted(c for c in rows[0] if c.startswith("completion_rate_seed"))
    per_seed = np.stack([_smooth([r[c] for r in rows], k) for c in seeds], 1)     # [U', S]
    mean, std = per_seed.mean(1), per_seed.std(1)
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    ax.plot(steps, mean, color="#1f5fd6", lw=1.8, label=f"completion rate ({len(seeds)} seed(s))")
    ax.fill_between(steps, mean - std, mean + std, color="#1f5fd6", alpha=0.2)
    ax.plot(steps, _smooth([r["collision_rate"] for r in rows], k), color="#d62728", lw=1.2, alpha=0.8,
            label="collision rate")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("rate (training episodes)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
