"""Typed training configuration in sections, loaded from YAML with ``key=value`` overrides.

A config is ten sections, each a frozen dataclass that checks its own keys; the
:class:`TrainConfig` that holds them checks the combinations. Every key is checked before
anything is compiled: an unknown key, a value of the wrong type or out of range, or an
inconsistent combination is a ``ConfigError`` naming the key (``ppo.lr_policy``).

=====================  ==========================================================================
section                what it sets
=====================  ==========================================================================
``run``                name, seeds, devices, chunking, run directory, closing evaluation, loggers
``method``             the compared method: ``algo``, ``isi``, ``tp``, ``interactivity``
``world``              layout, slot counts, ``env`` (:class:`~jaxnav.EnvParams` overrides)
``encoder``            the graph encoder (also the supervised inference pre-trainer's)
``policy``             the policy's input and how often it decides
``ppo``                the RL optimiser: budget, batch, discounting, clipping, rates, entropy
``auxiliary``          the supervised heads (ISI, TP) and their optimiser
``counterfactual``     pre-training of the frozen w/o-ego predictor
``inference_pretrain`` optional supervised pre-training of the inference network
``distill``            on-policy distillation of a planner (``method.algo: distill``)
=====================  ==========================================================================

Keys marked *research* (field metadata ``research=True``, listed by :func:`research_keys`) are
jaxnav's extensions beyond the paper, off by default. ``TrainConfig`` is frozen and hashable,
so it can be a static argument of compiled code; the numbers that a sweep may vary per
environment live in :class:`jaxnav.EnvParams` instead. Old flat configs and run directories
load through :mod:`jaxnav.config_compat`.
"""

from __future__ import annotations

import dataclasses
import os

import yaml

from jaxnav import config_compat as compat
from jaxnav.config_sections import (  # noqa: F401 (re-exported: every section is importable from here)
    LOGGER_NAMES, SECTION_TYPES, AuxiliaryConfig, ConfigError, CounterfactualConfig, DistillConfig, EncoderConfig,
    InferencePretrainConfig, IsiChoice, MethodConfig, PolicyConfig, PPOConfig, RunConfig, TpChoice, WorldConfig,
    coerce_env, coerce_value, research, section_from)
from jaxnav.files import atomic_write
from jaxnav.methods import MethodSpec, method_spec
from jaxnav.sim import make
from jaxnav.sim.layout import DT
from jaxnav.sim.params import EnvParams, validate_params


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run: ten sections (see the module docstring, the
    config-key table of docs/training.md and ``configs/*.yaml``).

    Shapes (``ppo.num_envs``, ``ppo.rollout_len``, slot counts, ``encoder.hidden``,
    ``auxiliary.horizon``) are static: a change recompiles.
    """

    run: RunConfig = RunConfig()
    method: MethodConfig = MethodConfig()
    world: WorldConfig = WorldConfig()
    encoder: EncoderConfig = EncoderConfig()
    policy: PolicyConfig = PolicyConfig()
    ppo: PPOConfig = PPOConfig()
    auxiliary: AuxiliaryConfig = AuxiliaryConfig()
    counterfactual: CounterfactualConfig = CounterfactualConfig()
    inference_pretrain: InferencePretrainConfig = InferencePretrainConfig()
    distill: DistillConfig = DistillConfig()

    # -- derived -------------------------------------------------------------------------------
    @property
    def steps_per_update(self) -> int:
        """Simulator steps per update (``num_envs x rollout_len x decision_interval``)."""
        return self.ppo.num_envs * self.ppo.rollout_len * self.policy.decision_interval

    @property
    def decision_seconds(self) -> float:
        """Simulated seconds per decision (``decision_interval x`` the simulator's 0.1 s)."""
        return self.policy.decision_interval * DT

    @property
    def gamma(self) -> float:
        """Discount per decision, ``gamma_per_s ** decision_seconds``."""
        return self.ppo.gamma_per_s ** self.decision_seconds

    @property
    def gamma_step(self) -> float:
        """Discount per simulator step (within a decision's held steps)."""
        return self.ppo.gamma_per_s ** DT

    @property
    def gae_lambda(self) -> float:
        """GAE lambda per decision, ``gae_lambda_per_s ** decision_seconds``."""
        return self.ppo.gae_lambda_per_s ** self.decision_seconds

    @property
    def num_updates(self) -> int:
        """Updates of the run: ``total_env_steps // steps_per_update``, at least one."""
        return max(1, self.ppo.total_env_steps // self.steps_per_update)

    @property
    def spec(self) -> MethodSpec:
        """The method's wiring (:mod:`jaxnav.methods`): what the policy reads, what is shared,
        which optimisers step, the auxiliary weight."""
        m = self.method
        return method_spec(m.isi, m.tp, m.interactivity, self.auxiliary.coupled_weight)

    @property
    def label(self) -> str:
        """The method's name as the paper writes it, with what sets this run apart: the
        algorithm (``Base(A2C)``), a non-graph or other graph encoder (``-LSTM``, ``(ST-GCN)``),
        another training layout (``[t_junction]``), a training world's p(Aggressive) set by
        ``world.env`` (``[p(Aggressive) 0.9]``), a critic told the true states, the policy's timing
        columns, an imitation term."""
        label = self.spec.label
        if self.method.algo == "a2c":
            label = label.replace("Base", "Base(A2C)", 1)
        elif self.method.algo == "distill":
            label = f"{label} distilled from {self.distill.teacher}"
        elif self.distill.imitation_coef:
            label = f"{label} (PPO + imitation of {self.distill.teacher})"
        kind = self.encoder.kind
        if kind == "lstm":
            label += "-LSTM"
        elif kind != "st_gat" and self.spec.aux_encoder:
            label += f" ({kind.upper().replace('_', '-')})"
        if self.world.layout != "four_way":
            label += f" [{self.world.layout}]"
        if "p_aggressive" in self.world.env:
            label += f" [p(Aggressive) {self.world.env['p_aggressive']:g}]"
        if self.policy.privileged_critic:
            label += " (privileged critic)"
        if self.policy.conflict_inputs:
            label += " (timing inputs)"
        if self.policy.time_input:
            label += " (time-aware)"
        if self.ppo.lagrangian:
            label += f" (collision budget {self.ppo.collision_budget:g})"
        if self.run.start_from:
            label += f" started from {os.path.basename(os.path.normpath(self.run.start_from))}"
        return label

    def env_params(self) -> EnvParams:
        """The training world's :class:`EnvParams` (layout defaults + ``world.env`` overrides)."""
        w = self.world
        base = make(w.layout, n_vehicles=w.n_vehicles, n_pedestrians=w.n_pedestrians).default_params
        return validate_params(base.replace(**w.env))

    def to_dict(self) -> dict:
        """Nested plain mapping, one entry per section (what ``config.yaml`` holds; the one
        sequence, ``run.loggers``, as a list)."""
        d = dataclasses.asdict(self)
        d["run"]["loggers"] = list(d["run"]["loggers"])
        return d

    def override(self, overrides: dict | list[str]) -> "TrainConfig":
        """A validated copy with ``overrides`` applied: dotted keys (``{"ppo.lr_policy": 2e-3}``),
        ``key=value`` strings, or nested section mappings (``{"ppo": {"lr_policy": 2e-3}}``)."""
        over = parse_overrides(overrides) if isinstance(overrides, list) else _nest(overrides)
        return from_dict(_merge(self.to_dict(), over))

    def replace(self, **sections) -> "TrainConfig":
        """A validated copy with whole sections or section mappings replaced or merged
        (``cfg.replace(ppo={"lr_policy": 2e-3})``); see also :meth:`override`."""
        over = {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v) for k, v in sections.items()}
        return self.override(over)

    def __hash__(self):
        return hash(yaml.safe_dump(self.to_dict(), sort_keys=True))


def research_keys(cfg: TrainConfig | None = None) -> list[str]:
    """The research toggles as dotted keys; with ``cfg``, only those it sets away from their default."""
    out = []
    for name, t in SECTION_TYPES.items():
        for f in dataclasses.fields(t):
            if f.metadata.get("research"):
                if cfg is None or getattr(getattr(cfg, name), f.name) != f.default:
                    out.append(f"{name}.{f.name}")
    return out


def _check(cfg: TrainConfig) -> None:
    """The checks that span sections (each section has checked its own keys)."""
    spec, ip = cfg.spec, cfg.inference_pretrain
    p_top = float(cfg.env_params().p_aggressive) + cfg.world.p_aggressive_spread
    if not 0.0 <= p_top <= 1.0:
        raise ConfigError(f"config key 'world.p_aggressive_spread' ({cfg.world.p_aggressive_spread}) takes the "
                          f"training worlds' p(Aggressive) to {p_top:.3g}, outside [0, 1] (the world's "
                          f"world.env.p_aggressive plus the spread)")
    if cfg.distill.imitation_coef and cfg.method.algo != "ppo":
        raise ConfigError(f"config key 'distill.imitation_coef' adds an imitation term to PPO; method.algo is "
                          f"{cfg.method.algo!r} (use ppo, or imitation_coef: 0)")
    if cfg.distill.replay_segments > 1 and cfg.method.algo != "distill":
        raise ConfigError(f"config key 'distill.replay_segments' keeps a student's labelled segments; method.algo "
                          f"is {cfg.method.algo!r} (use distill, or replay_segments: 1)")
    labelled_by = ("method.algo': distill" if cfg.method.algo == "distill"
                   else "distill.imitation_coef'" if cfg.distill.imitation_coef else None)
    if labelled_by and cfg.world.p_aggressive_spread:
        raise ConfigError(f"config key '{labelled_by} labels the rollouts with a planner of one world; "
                          "set world.p_aggressive_spread: 0")
    if ip.env_steps and not spec.isi_head:
        raise ConfigError(f"config key 'inference_pretrain.env_steps' pre-trains the inferred-state head; method.isi "
                          f"{cfg.method.isi!r} has none (use isi: a, b, c, d or e)")
    if ip.from_run and not spec.isi_head:
        raise ConfigError(f"config key 'inference_pretrain.from_run' initialises the inferred-state head; method.isi "
                          f"{cfg.method.isi!r} has none (use isi: a, b, c, d or e)")
    if ip.from_run and ip.env_steps:
        raise ConfigError("config keys 'inference_pretrain.from_run' and 'inference_pretrain.env_steps' both set the "
                          "inference network's start: give one (env_steps: 0 to start from the saved run)")
    one = ip.num_envs * ip.rollout_len * cfg.policy.decision_interval
    if ip.env_steps and ip.env_steps < one:
        raise ConfigError(f"config key 'inference_pretrain.env_steps' ({ip.env_steps}) is less than one "
                          f"pre-training iteration (inference_pretrain.num_envs x rollout_len x "
                          f"policy.decision_interval = {one})")
    # future-trajectory targets need t + horizon inside the segment (jaxnav.learn.targets)
    if cfg.auxiliary.horizon >= cfg.ppo.rollout_len:
        raise ConfigError(f"config key 'ppo.rollout_len' ({cfg.ppo.rollout_len}) must exceed 'auxiliary.horizon' "
                          f"({cfg.auxiliary.horizon}): the trajectory targets reach 'horizon' decisions ahead "
                          f"inside each rollout segment")
    if cfg.method.interactivity and cfg.auxiliary.horizon >= cfg.counterfactual.rollout_len:
        raise ConfigError(f"config key 'counterfactual.rollout_len' ({cfg.counterfactual.rollout_len}) must exceed "
                          f"'auxiliary.horizon' ({cfg.auxiliary.horizon}): the w/o-ego predictor's targets reach "
                          f"'horizon' decisions ahead inside each pre-training segment")


def from_dict(d: dict, *, saved_run: bool = False, where: str = "config") -> TrainConfig:
    """Build a validated :class:`TrainConfig` from a mapping of sections (unknown keys are
    errors). Old flat keys are mapped by :mod:`jaxnav.config_compat` (with a
    :class:`~jaxnav.config_compat.FlatKeyWarning` unless ``saved_run``)."""
    if not isinstance(d, dict):
        raise ConfigError(f"a config must be a mapping, got {type(d).__name__}")
    d = compat.sectioned(d, saved_run=saved_run, where=where)
    for k in d:
        if k in compat.RENAMED:
            raise ConfigError(f"config key {k!r} was replaced by 'ppo.{compat.RENAMED[k]}', stated per second of "
                              f"simulated time (the old per-step value g is g ** 10 per second at dt = 0.1 s)")
        if k not in SECTION_TYPES:
            raise ConfigError(f"unknown config key {k!r}; a config has the sections {', '.join(SECTION_TYPES)}")
    cfg = TrainConfig(**{k: section_from(k, v) for k, v in d.items()})
    _check(cfg)
    return cfg


def _set(tree: dict, path: tuple[str, ...], value) -> None:
    for p in path[:-1]:
        nxt = tree.get(p)
        if not isinstance(nxt, dict):
            nxt = tree[p] = {}
        tree = nxt
    tree[path[-1]] = value


def _nest(mapping: dict) -> dict:
    """Dotted keys (``"ppo.lr_policy"``) and old flat names as nested sections."""
    out: dict = {}
    for k, v in mapping.items():
        if "." in k or compat.is_flat_key(k, v):
            _set(out, compat.dotted(k, v), v)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def parse_overrides(items: list[str]) -> dict:
    """``["ppo.lr_policy=3e-4", "world.env.p_aggressive=0.7"]`` -> nested sections (values
    parsed as YAML). Old flat names (``lr_policy=3e-4``, ``env.p_aggressive=0.7``) are mapped,
    with a :class:`~jaxnav.config_compat.FlatKeyWarning`."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw) if raw != "" else ""
        _set(out, compat.dotted(key, value), value)
    return out


def env_overrides(items: list[str]) -> dict:
    """``["vehicle_spawn_rate=0.4", "pedestrians=false"]`` -> checked :class:`EnvParams` field
    values, ready for ``params.replace(**...)``; an unknown field, a bad value or a missing ``=``
    is a ``ConfigError`` naming it (the ``world.env`` keys of a training config, for the scripts
    that take a world without a training config, e.g. ``bench/headroom.py --env``)."""
    env = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"environment override {item!r} must look like field=value")
        key, raw = item.split("=", 1)
        env[key] = yaml.safe_load(raw) if raw != "" else ""
    return coerce_env(env, where="env")


def _merge(base: dict, over: dict) -> dict:
    """``over`` merged into ``base`` section by section (and ``world.env`` field by field)."""
    merged = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            merged[k] = _merge(base[k], v)
        else:
            merged[k] = v
    return merged


def load_config(path: str | os.PathLike | None = None, overrides: dict | list[str] | None = None) -> TrainConfig:
    """Load ``path`` (YAML; ``None`` = the built-in defaults, i.e. the full method) and apply
    ``overrides`` (a mapping of sections or dotted keys, or ``key=value`` strings). A YAML file
    may name a ``base:`` file (relative to itself) whose sections it extends."""
    data: dict = {}
    where = "config"
    if path is not None:
        data = _read_yaml(path)
        where = os.fspath(path)
    if overrides:
        over = parse_overrides(overrides) if isinstance(overrides, list) else _nest(dict(overrides))
        data = _merge(data, over)
    return from_dict(data, where=where)


def _read_yaml(path) -> dict:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"config file not found: {path}")
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file must hold a mapping")
    base = data.pop("base", None)
    dotted = {k: data.pop(k) for k in [k for k in data if "." in k]}
    data = compat.sectioned(data, where=path)
    for k, v in dotted.items():                      # "ppo.lr_policy: 1e-3" in a file reads as its section
        _set(data, tuple(k.split(".")), v)
    if base is not None:
        data = _merge(_read_yaml(os.path.join(os.path.dirname(path), base)), data)
    return data


def load_saved_config(data: dict) -> TrainConfig:
    """A run directory's saved config (today's sections, or any older flat form) as a
    :class:`TrainConfig` (:func:`jaxnav.config_compat.sectioned` with ``saved_run``)."""
    return from_dict(data, saved_run=True)


def save_config(cfg: TrainConfig, path: str) -> None:
    """Write ``cfg`` as YAML to ``path`` atomically (:func:`jaxnav.files.atomic_write`), so a
    process reading the run's ``config.yaml`` meanwhile (``eval.py`` beside a resumed run)
    never sees it half written."""
    with atomic_write(path) as f:
        yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
