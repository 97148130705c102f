"""Study specs: cells (method x world x budget x seeds) and test conditions, per tier.

A spec (``studies/paper.yaml``) names ``tiers`` (budget, seeds, scenarios, which cells),
``cells`` (a config file plus overrides), ``tests`` (evaluation conditions), ``baselines``
(scripted policies and planners) and ``claims`` (the paper's claims, each a kind of comparison
of :data:`jaxnav.study.claims.KINDS` that the report judges). :func:`load_spec` checks it and
:func:`plan` resolves one tier into :class:`Cell` objects with their validated training
configs, before any work.
"""

from __future__ import annotations

import dataclasses
import os

import yaml

from jaxnav.config import ConfigError, TrainConfig, load_config
from jaxnav.evaluate.metrics import METRICS
from jaxnav.policies import INTENTION_FLIPS, POLICIES
from jaxnav.sim.scenarios import DEFAULT_EVAL_KEY
from jaxnav.study.claims import COMMON, COMPARISON, DEFAULTS, EXPECT, KINDS, SECTIONS, SIGN

TEST_KEYS = {"p_aggressive", "manipulate", "pedestrians", "layout"}
#: a cell's keys: its config, overrides, throughput key, the fraction of its tier's budget it
#: trains (``budget``) and the cell whose finished run starts its networks (``start_from``)
CELL_KEYS = {"config", "overrides", "throughput", "budget", "start_from"}
TIER_KEYS = {"base", "overrides", "total_env_steps", "seeds", "episodes", "cells", "exclude", "tests", "baselines",
             "baselines_from", "render"}


class SpecError(ValueError):
    """A study spec is malformed: the message names the entry."""


@dataclasses.dataclass(frozen=True)
class TestCondition:
    """One evaluation condition: a p(Aggressive) sweep, optionally manipulated, without
    pedestrians or on another layout (``None``: the cell's training world's)."""

    name: str
    p_aggressive: tuple[float, ...]
    manipulate: str = "none"
    pedestrians: bool | None = None
    layout: str | None = None

    def applies_to(self, cfg: TrainConfig) -> bool:
        """Whether the condition tests ``cfg``'s method: a trait flip needs inferred test states,
        an intention flip any states the policy reads (true or inferred); a T-junction-trained
        cell is tested on its own layout only (its transfer is the four-way cell's test on the
        T-junction)."""
        source = cfg.spec.states("test")
        if self.manipulate in INTENTION_FLIPS and source not in ("gt", "inferred"):
            return False
        if self.manipulate != "none" and self.manipulate not in INTENTION_FLIPS and source != "inferred":
            return False
        if cfg.world.layout != "four_way" and (self.layout is not None or self.pedestrians is False):
            return False
        return True


@dataclasses.dataclass(frozen=True)
class Cell:
    """One trained configuration of a tier: ``name``, its config and the expected throughput."""

    name: str
    config_path: str
    cfg: TrainConfig
    tests: tuple[TestCondition, ...]
    steps_per_s: float

    @property
    def env_steps(self) -> int:
        """Simulator steps the cell trains, all seeds together."""
        return self.cfg.num_updates * self.cfg.steps_per_update * self.cfg.run.num_seeds


@dataclasses.dataclass(frozen=True)
class Plan:
    """A tier resolved: its cells, the baselines' names, episodes per test condition."""

    spec_path: str
    tier: str
    cells: tuple[Cell, ...]
    baselines: tuple[str, ...]
    tests: tuple[TestCondition, ...]
    episodes: int
    render: tuple[str, ...] = ()          # cells whose first test scenario is drawn (four frames)
    eval_key: int = DEFAULT_EVAL_KEY
    baselines_from: str | None = None     # a tier whose finished baselines this one takes over

    @property
    def expected_seconds(self) -> float:
        """Training time the plan expects from the spec's measured throughputs."""
        return sum(c.env_steps / c.steps_per_s for c in self.cells)


def load_spec(path: str) -> dict:
    """The spec at ``path`` as a mapping, its structure checked (``SpecError`` names the entry)."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"study spec not found: {path}")
    with open(path) as f:
        spec = yaml.safe_load(f) or {}
    for key in ("tiers", "cells", "tests"):
        if not isinstance(spec.get(key), dict) or not spec[key]:
            raise SpecError(f"{path}: '{key}' must be a non-empty mapping")
    unknown = set(spec) - {"tiers", "cells", "tests", "baselines", "throughput", "claims"}
    if unknown:
        raise SpecError(f"{path}: unknown top-level key(s) {sorted(unknown)}")
    for name, tier in spec["tiers"].items():
        bad = set(tier or {}) - TIER_KEYS
        if bad:
            raise SpecError(f"{path}: tier {name!r} has unknown key(s) {sorted(bad)}; allowed {sorted(TIER_KEYS)}")
        for ref in ("cells", "exclude", "render"):
            missing = [c for c in (tier or {}).get(ref, []) if c not in spec["cells"]]
            if missing:
                raise SpecError(f"{path}: tier {name!r} {ref} names unknown cell(s) {missing}")
        missing = [t for t in (tier or {}).get("tests", []) if t not in spec["tests"]]
        if missing:
            raise SpecError(f"{path}: tier {name!r} tests names unknown test(s) {missing}")
        src = (tier or {}).get("baselines_from")
        if src is not None and (src not in spec["tiers"] or src == name):
            raise SpecError(f"{path}: tier {name!r} baselines_from must name another tier, got {src!r}")
    for name, test in spec["tests"].items():
        bad = set(test or {}) - TEST_KEYS
        if bad or "p_aggressive" not in (test or {}):
            raise SpecError(f"{path}: test {name!r} needs p_aggressive and only {sorted(TEST_KEYS)}")
    order = list(spec["cells"])
    for name, cell in spec["cells"].items():
        if not isinstance(cell, dict) or "config" not in cell or set(cell) - CELL_KEYS:
            raise SpecError(f"{path}: cell {name!r} needs 'config' (and optionally {sorted(CELL_KEYS - {'config'})})")
        budget = cell.get("budget", 1.0)
        if isinstance(budget, bool) or not isinstance(budget, (int, float)) or not 0.0 < budget <= 1.0:
            raise SpecError(f"{path}: cell {name!r} budget must be a fraction in (0, 1] of its tier's "
                            f"total_env_steps, got {budget!r}")
        src = cell.get("start_from")
        if src is not None and (src not in spec["cells"] or order.index(src) >= order.index(name)):
            raise SpecError(f"{path}: cell {name!r} start_from must name a cell listed before it, got {src!r}")
        key = cell.get("throughput")
        if key is not None and key not in (spec.get("throughput") or {}):
            raise SpecError(f"{path}: cell {name!r} names throughput {key!r}, which the spec's throughput "
                            f"table does not have ({sorted(spec.get('throughput') or {})})")
    bad = [b for b in spec.get("baselines", []) if b not in POLICIES]
    if bad:
        raise SpecError(f"{path}: unknown baseline(s) {bad}; choose from {list(POLICIES)}")
    _check_claims(path, spec)
    return spec


def _is_text(v, ctx):
    return None if isinstance(v, str) and v else "must be a non-empty string"


def _is_number(v, ctx):
    return None if isinstance(v, (int, float)) and not isinstance(v, bool) else "must be a number"


def _is_flag(v, ctx):
    return None if isinstance(v, bool) else "must be true or false"


def _is_p(v, ctx):
    return None if _is_number(v, ctx) is None and 0 <= v <= 1 else "must be a p(Aggressive) in [0, 1]"


def _is_p_pair(v, ctx):
    ok = isinstance(v, list) and len(v) == 2 and not any(_is_p(x, ctx) for x in v)
    return None if ok else "must be two p(Aggressive) values [from, to]"


def _is_cell(v, ctx):
    return None if isinstance(v, str) and v in ctx["cells"] else \
        f"names unknown cell {v!r} (neither a cell nor a baseline of the spec)"


def _is_cells(v, ctx):
    if not isinstance(v, (list, dict)) or not v:
        return "must be a non-empty list of cells"
    return next((err for c in v if (err := _is_cell(c, ctx))), None)


def _is_named_cells(v, ctx):
    if not isinstance(v, dict) or not all(isinstance(x, str) for x in v.values()):
        return "must map each cell to the name the text gives it"
    return _is_cells(v, ctx)


def _is_cell_pairs(v, ctx):
    if not isinstance(v, list) or not v or not all(isinstance(x, list) and len(x) == 2 for x in v):
        return "must be a list of [cell, cell] pairs"
    return _is_cells([c for x in v for c in x], ctx)


def _is_test(v, ctx):
    return None if isinstance(v, str) and v in ctx["tests"] else \
        f"names unknown test {v!r} (the spec's tests: {sorted(ctx['tests'])})"


def _is_metric(v, ctx):
    return None if v in METRICS else f"names unknown metric {v!r} (choose from {list(METRICS)})"


def _one_of(choices):
    return lambda v, ctx: None if v in choices else f"must be one of {list(choices)}, got {v!r}"


def _is_directions(v, ctx):
    if not isinstance(v, dict) or not v:
        return "must map metrics to higher / lower"
    return next((err for m, d in v.items() if (err := _is_metric(m, ctx) or _one_of(SIGN)(d, ctx))), None)


def _is_comparisons(v, ctx):
    if not isinstance(v, list) or not v:
        return "must be a non-empty list of comparisons {a, b, expect, ...}"
    return next((f"comparison {i}: {err}" for i, x in enumerate(v)
                 if (err := _key_problems(x, COMPARISON.required, COMPARISON.optional, ctx))), None)


VALUE_CHECKS = {"text": _is_text, "number": _is_number, "flag": _is_flag, "p": _is_p, "p_pair": _is_p_pair,
                "cell": _is_cell, "cells": _is_cells, "named_cells": _is_named_cells, "cell_pairs": _is_cell_pairs,
                "test": _is_test, "metric": _is_metric, "direction": _one_of(SIGN), "directions": _is_directions,
                "expect": _one_of(EXPECT), "comparisons": _is_comparisons, "section": _one_of(SECTIONS)}
"""How each type of value a claim's key may have (:class:`jaxnav.study.claims.Kind`) is checked:
None, or what is wrong."""


def _key_problems(entry, required: dict, optional: dict, ctx: dict) -> str | None:
    """What is wrong with ``entry``'s keys: one missing or unknown, or a value of the wrong type."""
    if not isinstance(entry, dict):
        return "must be a mapping"
    missing = [k for k in required if k not in entry]
    if missing:
        return f"missing key(s) {missing}"
    unknown = sorted(set(entry) - set(required) - set(optional))
    if unknown:
        return f"unknown key(s) {unknown}; allowed {sorted({*required, *optional})}"
    for key, kind in {**required, **optional}.items():
        err = VALUE_CHECKS[kind](entry[key], ctx) if key in entry else None
        if err:
            return f"{key!r} {err}"
    return None


def claim_problem(entry, cells, tests) -> str | None:
    """What is wrong with one claim entry, or None: its kind unknown, a key missing or unknown, a
    cell, test or metric the spec or the evaluation does not have (defaults included)."""
    ctx = {"cells": set(cells), "tests": set(tests)}
    if not isinstance(entry, dict):
        return "must be a mapping"
    kind = KINDS.get(entry.get("kind"))
    if kind is None:
        return f"unknown kind {entry.get('kind')!r}; choose from {list(KINDS)}"
    err = _key_problems(entry, {**COMMON, **kind.required}, {"section": "section", **kind.optional}, ctx)
    if err:
        return err
    used = {k: DEFAULTS[k] for k in kind.optional if k in DEFAULTS and k not in entry}
    return next((f"{k!r} (default {v!r}) {err}" for k, v in used.items()
                 if (err := VALUE_CHECKS[kind.optional[k]](v, ctx))), None)


def _check_claims(path: str, spec: dict) -> None:
    """The spec's ``claims`` list, each entry checked (``SpecError`` names the entry)."""
    entries = spec.get("claims", [])
    if not isinstance(entries, list):
        raise SpecError(f"{path}: 'claims' must be a list of claim entries")
    cells = {*spec["cells"], *spec.get("baselines", [])}
    names = set()
    for i, entry in enumerate(entries):
        label = f"claim {i}" + (f" {entry['name']!r}" if isinstance(entry, dict) and "name" in entry else "")
        err = claim_problem(entry, cells, spec["tests"])
        if err is None and entry["name"] in names:
            err = "the name is used twice"
        if err:
            raise SpecError(f"{path}: {label}: {err}")
        names.add(entry["name"])


def _root(spec_path: str) -> str:
    """The repository root a spec's relative config paths start from (the spec's folder's parent)."""
    return os.path.dirname(os.path.dirname(os.path.abspath(spec_path)))


def _run_name(tier: str, cell: str) -> str:
    """A cell's ``run.name``: its run directory under ``<run_dir>/<tier>/``."""
    return f"{tier}_{cell}"


def plan(spec_path: str, tier: str, only: list[str] | None = None, run_dir: str = "runs/study",
         loggers: list[str] | None = None) -> Plan:
    """Resolve ``tier`` of the spec at ``spec_path`` (optionally ``only`` some cells) into a
    :class:`Plan`; every cell's config is loaded and validated here, before any training.
    ``loggers``, when given, is every cell's ``run.loggers`` (else the spec's or the config's)."""
    spec = load_spec(spec_path)
    if tier not in spec["tiers"]:
        raise SpecError(f"{spec_path}: no tier {tier!r}; tiers are {list(spec['tiers'])}")
    t = spec["tiers"][tier] or {}
    names = list(t.get("cells", spec["cells"]))
    names = [n for n in names if n not in set(t.get("exclude", []))]
    tier_names = list(names)
    if only:
        unknown = [n for n in only if n not in names]
        if unknown:
            raise SpecError(f"--only names cell(s) {unknown} not in tier {tier!r} (its cells: {names})")
        names = [n for n in names if n in only]
    tests = tuple(TestCondition(name=k, p_aggressive=tuple(float(p) for p in v["p_aggressive"]),
                                manipulate=v.get("manipulate", "none"), pedestrians=v.get("pedestrians"),
                                layout=v.get("layout"))
                  for k, v in spec["tests"].items() if k in t.get("tests", spec["tests"]))
    root = _root(spec_path)
    throughput = spec.get("throughput", {})
    cells = []
    for name in names:
        c = spec["cells"][name]
        over = {**(t.get("overrides") or {}), **(c.get("overrides") or {}),
                "run.name": _run_name(tier, name), "run.run_dir": os.path.join(run_dir, tier),
                "run.eval_episodes": 0}
        if loggers is not None:
            over["run.loggers"] = list(loggers)
        for key, value in (("ppo.total_env_steps", t.get("total_env_steps")), ("run.num_seeds", t.get("seeds"))):
            if value is not None:
                over[key] = value
        if "budget" in c and t.get("total_env_steps") is not None:
            over["ppo.total_env_steps"] = max(1, int(round(t["total_env_steps"] * float(c["budget"]))))
        if c.get("start_from") is not None:
            if c["start_from"] not in tier_names:
                raise SpecError(f"{spec_path}: cell {name!r} starts from cell {c['start_from']!r}, which tier "
                                f"{tier!r} does not train")
            over["run.start_from"] = os.path.join(run_dir, tier, _run_name(tier, c["start_from"]))
        path = c["config"] if os.path.isabs(c["config"]) else os.path.join(root, c["config"])
        try:
            base = t.get("base")
            cfg = load_config(path, overrides=over)
            if base is not None:           # the tier's base sizes under the cell's method choices
                method = {f"method.{k}": v for k, v in cfg.to_dict()["method"].items()}
                enc = {"encoder.kind": cfg.encoder.kind}
                cfg = load_config(os.path.join(root, base), overrides={**over, **method, **enc,
                                                                       **(c.get("overrides") or {})})
        except (ConfigError, FileNotFoundError) as e:
            raise SpecError(f"{spec_path}: cell {name!r}: {e}") from None
        sps = throughput.get(c.get("throughput", name), throughput.get("default", 5000.0))
        cells.append(Cell(name=name, config_path=c["config"], cfg=cfg,
                          tests=tuple(x for x in tests if x.applies_to(cfg)), steps_per_s=float(sps)))
    baselines = tuple(t.get("baselines", spec.get("baselines", [])))
    return Plan(spec_path=spec_path, tier=tier, cells=tuple(cells), baselines=baselines, tests=tests,
                episodes=int(t.get("episodes", 1000)), render=tuple(t.get("render", ())),
                baselines_from=t.get("baselines_from"))
