"""Evaluation results: :class:`EvalTable` (rows of metrics, printable, JSON round trip) and
a run directory's ``eval.json`` cache (rows keyed by their setting; a cached row is reused only
while it was computed from the run's newest checkpoint)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Sequence

import numpy as np

from jaxnav import checkpoint
from jaxnav.evaluate.metrics import HIT_RATES, METRICS
from jaxnav.evaluate.scenarios import DEFAULT_EVAL_KEY
from jaxnav.files import atomic_write

_COLUMNS = (  # (header, metric, format)
    ("completion", "completion_rate", "{:.3f}"), ("collision", "collision_rate", "{:.3f}"),
    ("timeout", "timeout_rate", "{:.3f}"), ("TTC s", "time_to_completion", "{:.2f}"),
    ("trait acc", "trait_acc", "{:.3f}"), ("int acc", "intention_acc", "{:.3f}"),
    ("trait 30m", "trait_acc_near", "{:.3f}"), ("int 30m", "intention_acc_near", "{:.3f}"),
    ("ADE m", "ade", "{:.2f}"), ("FDE m", "fde", "{:.2f}"), ("aggr frac", "aggr_frac", "{:.2f}"),
    ("flip frac", "flip_frac", "{:.2f}"), ("return", "discounted_return", "{:.3f}"),
)
_HIT_COLUMNS = (("collision", "collision_rate", "{:.3f}"),) + tuple(  # EvalTable.collisions
    (head, rate, "{:.3f}") for head, rate in zip(("pedestrian", "stop-sign lane", "yielder", "non-yielder"), HIT_RATES))


def json_safe(x):
    """JSON-safe: nan/inf -> None, numpy scalars -> Python."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


@dataclasses.dataclass
class EvalTable:
    """Evaluation results: one row (a dict) per method and setting. ``print(table)`` shows an
    aligned text table (mean ± std over seeds); ``seconds`` is the evaluation wall time."""

    rows: list[dict]
    seconds: float = float("nan")
    #: per-episode accumulators ``{name: [P, S, E]}`` (rows x seeds x scenarios) of the call
    #: that made the table; not serialised
    episode_stats: dict | None = dataclasses.field(default=None, repr=False, compare=False)

    def __len__(self):
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def __getitem__(self, i):
        return self.rows[i]

    def column(self, metric: str, stat: str = "mean") -> list:
        """``[row[f"{metric}_{stat}"] for row in rows]``, e.g. ``column("completion_rate")``."""
        return [r.get(f"{metric}_{stat}") for r in self.rows]

    def to_dict(self) -> dict:
        return json_safe({"seconds": self.seconds, "rows": self.rows})

    def to_json(self, path: str) -> str:
        """Write :meth:`to_dict` as JSON to ``path`` (atomically); returns ``path``."""
        with atomic_write(path) as f:
            json.dump(self.to_dict(), f, indent=2)
        return path

    @classmethod
    def from_dict(cls, d: dict) -> "EvalTable":
        """Inverse of :meth:`to_dict` (JSON ``null`` -> ``nan`` for metrics a method has)."""
        rows = [restore_row(r) for r in d["rows"]]
        secs = d.get("seconds")
        return cls(rows=rows, seconds=float("nan") if secs is None else float(secs))

    @classmethod
    def concat(cls, tables: Sequence["EvalTable"]) -> "EvalTable":
        rows = [r for t in tables for r in t.rows]
        secs = [t.seconds for t in tables if t.seconds is not None and np.isfinite(t.seconds)]
        return cls(rows=rows, seconds=float(sum(secs)) if secs else float("nan"))

    def __str__(self) -> str:
        return self._format(_COLUMNS, "rates sum to one; TTC over completed episodes")

    def collisions(self) -> str:
        """What the ego hit: the collision rate split by partner (a pedestrian, a vehicle of the
        opposing stop-sign lane, a crossing-lane yielder / non-yielder), one row per setting;
        the parts may sum to more than the collision rate (two hit at once). Empty string when
        no row has the split (rows cached before it existed)."""
        if not any(r.get(f"{rate}_mean") is not None for r in self.rows for rate in HIT_RATES):
            return ""
        return self._format(_HIT_COLUMNS, "fractions of all episodes; what the ego's footprint overlapped "
                                          "on the colliding step")

    def _format(self, columns, what: str) -> str:
        if not self.rows:
            return "(empty evaluation table)"
        multi = any(r.get("seeds", 1) > 1 for r in self.rows)
        cols = [c for c in columns if any(r.get(f"{c[1]}_mean") is not None for r in self.rows)]
        head = ["method", "p(aggr)", "layout", "peds", "manip"] + [c[0] for c in cols] + ["episodes"]
        body = []
        for r in self.rows:
            line = [str(r["method"]), f"{r['p_aggressive']:.2f}", r["layout"], "yes" if r["pedestrians"] else "no",
                    r["manipulate"]]
            for _, m, fmt in cols:
                mean, std = r.get(f"{m}_mean"), r.get(f"{m}_std")
                if mean is None:
                    line.append("-")
                elif not np.isfinite(mean):
                    line.append("nan")
                else:
                    line.append(fmt.format(mean) + (("±" + fmt.format(std)) if multi and std is not None
                                                    and np.isfinite(std) else ""))
            line.append(f"{r['episodes']}x{r.get('seeds', 1)}")
            body.append(line)
        widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
        fmt_line = lambda cells: "  ".join(c.ljust(w) if i < 5 else c.rjust(w) for i, (c, w) in
                                            enumerate(zip(cells, widths)))
        lines = [fmt_line(head), "  ".join("-" * w for w in widths)] + [fmt_line(b) for b in body]
        seeds = sorted({r.get("seeds", 1) for r in self.rows})
        note = (f"{'/'.join(map(str, seeds))} seed(s) per method" + (" (mean ± std over seeds)" if multi else "")
                + f"; {what}")
        if self.seconds is not None and np.isfinite(self.seconds):
            note += f"; evaluated in {self.seconds:.1f} s"
        return "\n".join(lines + [note])

    __repr__ = __str__


def restore_row(row: dict) -> dict:
    """A JSON row back to Python: a metric the method has (it has per-seed values) but that was
    ``nan`` comes back as ``nan``; metrics the method does not have stay ``None``."""
    out = dict(row)
    per_seed = out.get("per_seed") or {}
    out["per_seed"] = {m: [float("nan") if v is None else v for v in vals] for m, vals in per_seed.items()}
    for m in METRICS:
        for stat in ("mean", "std"):
            k = f"{m}_{stat}"
            if out.get(k) is None and m in per_seed:
                out[k] = float("nan")
    return out


# -- eval.json: the run directory's cache of evaluated settings --------------------------------

def setting_key(row: dict) -> str:
    """Where a row lives in ``eval.json``, e.g. ``"four_way|p=0.5|peds|none|n=1000"``."""
    parts = [row["layout"], f"p={row['p_aggressive']:g}", "peds" if row["pedestrians"] else "no_peds",
             row["manipulate"], f"n={row['episodes']}"]
    if not row.get("greedy", True):
        parts.append("sampled")
    if row.get("eval_key", DEFAULT_EVAL_KEY) != DEFAULT_EVAL_KEY:
        parts.append(f"key={row['eval_key']}")
    if row.get("action_override") is not None:
        parts.append(f"action={row['action_override']}")
    return "|".join(parts)


def eval_json_path(run_dir: str) -> str:
    return os.path.join(run_dir, "eval.json")


def read_eval_json(run_dir: str) -> dict:
    """``{setting_key: row}`` stored in ``<run_dir>/eval.json`` (empty if none or unreadable)."""
    path = eval_json_path(run_dir)
    if not os.path.exists(path):
        return {}
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def write_eval_json(table: EvalTable, run_dir: str) -> str:
    """Merge ``table``'s rows into ``<run_dir>/eval.json`` under their :func:`setting_key`s, so
    evaluations of other settings are kept; written atomically."""
    data = read_eval_json(run_dir)
    for r in table.rows:
        data[setting_key(r)] = json_safe({**r, "seconds": table.seconds})
    path = eval_json_path(run_dir)
    with atomic_write(path) as f:
        json.dump(data, f, indent=2, sort_keys=True)
    return path


def cached_rows(run_dir: str, settings: Sequence[dict]) -> list[dict] | None:
    """Rows of ``eval.json`` for all ``settings`` (dicts with the :func:`setting_key` fields),
    or ``None`` when one is missing, was computed from an older checkpoint, or lacks a metric of
    :data:`METRICS` (written before jaxnav computed it)."""
    data = read_eval_json(run_dir)
    try:
        step = checkpoint.latest_step(os.path.join(run_dir, "checkpoints"))
    except Exception:
        return None
    rows = []
    for s in settings:
        r = data.get(setting_key(s))
        if r is None or r.get("checkpoint_step") != step or any(f"{m}_mean" not in r for m in METRICS):
            return None
        rows.append({**restore_row(r), "method": os.path.basename(os.path.normpath(run_dir))})
    return rows
