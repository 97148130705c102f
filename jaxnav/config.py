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
import typing
from typing import Any, Literal, get_args, get_origin

import yaml

from jaxnav import config_compat as compat
from jaxnav.files import atomic_write
from jaxnav.methods import ISI_VARIANTS, TP_MODES, MethodSpec, method_spec
from jaxnav.sim import make
from jaxnav.sim.layout import DT
from jaxnav.sim.params import EnvParams, validate_params

# the method choices come from the methods table (one row per ISI variant)
IsiChoice = Literal[tuple(ISI_VARIANTS)]
TpChoice = Literal[TP_MODES]


class ConfigError(ValueError):
    """A configuration key is unknown, mistyped, out of range, or inconsistent with another."""


#: the values ``run.loggers`` may list (``csv`` is always on; :mod:`jaxnav.learn.loggers`)
LOGGER_NAMES = ("csv", "tensorboard", "wandb")


def research(default, doc: str = ""):
    """A field that is a jaxnav research toggle (beyond the paper; off by default)."""
    return dataclasses.field(default=default, metadata={"research": True, "doc": doc})


def _positive(section, *names):
    for k in names:
        if getattr(section, k) < 1:
            raise ConfigError(f"config key '{section.SECTION}.{k}' must be >= 1, got {getattr(section, k)!r}")


def _nonnegative(section, *names):
    for k in names:
        if getattr(section, k) < 0:
            raise ConfigError(f"config key '{section.SECTION}.{k}' must be >= 0, got {getattr(section, k)!r}")


def _above_zero(section, *names):
    for k in names:
        if getattr(section, k) <= 0:
            raise ConfigError(f"config key '{section.SECTION}.{k}' must be > 0, got {getattr(section, k)!r}")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Bookkeeping: what the run is called, its seeds, devices and chunks."""

    SECTION: typing.ClassVar[str] = "run"
    name: str = "default"
    seed: int = 0
    num_seeds: int = 1                # seeds trained side by side (vmapped)
    devices: str = "all"              # "all" or a number: the device mesh (jaxnav.learn.distribute)
    updates_per_chunk: int = 10       # updates per compiled chunk (progress/checkpoint granularity)
    run_dir: str = "runs"
    eval_episodes: int = 256          # quick evaluation at the end of training (0: skip)
    loggers: tuple = ("csv",)         # where the metrics go: csv (always), tensorboard, wandb

    def check(self):
        _positive(self, "num_seeds", "updates_per_chunk")
        _nonnegative(self, "eval_episodes")


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    """Which compared method (a row of :mod:`jaxnav.methods`; DESIGN §4)."""

    SECTION: typing.ClassVar[str] = "method"
    algo: Literal["ppo", "a2c", "distill"] = "ppo"
    isi: IsiChoice = "a"
    tp: TpChoice = "weighted"
    interactivity: bool = True

    def check(self):
        if self.tp == "weighted" and not self.interactivity:
            raise ConfigError("config key 'method.tp': 'weighted' needs method.interactivity: true (the weights are "
                              "the interactivity scores); use tp: equal for an unweighted predictor")
        if self.interactivity and self.tp == "none":
            raise ConfigError("config key 'method.interactivity': true needs a with-ego trajectory predictor "
                              "(method.tp: weighted or equal)")


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """The training world: static shapes, and :class:`EnvParams` overrides (numbers)."""

    SECTION: typing.ClassVar[str] = "world"
    layout: Literal["four_way", "t_junction"] = "four_way"
    n_vehicles: int = 8
    n_pedestrians: int = 4
    env: dict = dataclasses.field(default_factory=dict)
    # RL envs at p(Aggressive) p .. p + spread, one per slot (paper: 0)
    p_aggressive_spread: float = research(0.0, "RL environments over a range of p(Aggressive)")

    def check(self):
        _nonnegative(self, "n_vehicles", "n_pedestrians")

    def __hash__(self):
        return hash((self.layout, self.n_vehicles, self.n_pedestrians, tuple(sorted(self.env.items())),
                     self.p_aggressive_spread))


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """The spatio-temporal graph encoder (:class:`jaxnav.nets.Encoder`); ``hidden`` is the width
    of every network (encoder, heads, policy). Shared by the RL trainer and the supervised
    inference pre-trainer (:class:`jaxnav.learn.identify.IdentifyConfig`)."""

    SECTION: typing.ClassVar[str] = "encoder"
    kind: Literal["st_gat", "st_gcn", "st_sage", "lstm"] = "st_gat"
    hidden: int = 64
    motion_inputs: bool = research(False, "encoders also read each slot's change of velocity")
    relative_edges: bool = research(False, "st_gat with relational messages, dynamic attention")

    def check(self):
        _positive(self, "hidden")
        if self.relative_edges and self.kind != "st_gat":
            raise ConfigError(f"config key 'encoder.relative_edges' needs encoder.kind 'st_gat', got {self.kind!r}")


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The policy network's input (:class:`jaxnav.nets.Policy`) and its decision interval."""

    SECTION: typing.ClassVar[str] = "policy"
    input: Literal["flat", "ego_attention"] = "flat"   # how the policy reads the rows (nets.policy)
    decision_interval: int = 1        # simulator steps per policy decision (the action is held)

    def check(self):
        _positive(self, "decision_interval")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """The RL optimiser (PPO, or A2C with ``method.algo: a2c``): budget, batch, returns, rates."""

    SECTION: typing.ClassVar[str] = "ppo"
    total_env_steps: int = 2_000_000  # simulator steps (0.1 s) per seed
    num_envs: int = 64
    rollout_len: int = 128            # decisions per environment per update
    update_epochs: int = 4
    num_minibatches: int = 4
    gamma_per_s: float = 0.99 ** 10   # discount per second of simulated time
    gae_lambda_per_s: float = 0.95 ** 10  # GAE trace decay per second of simulated time
    bootstrap_truncation: bool = True # a time-limited episode bootstraps from V(final observation)
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    lr_policy: float = 1e-4           # paper §VIII-A
    lr_value: float = 1e-3            # paper §VIII-A
    lr_schedule: Literal["constant", "linear"] = "constant"    # linear: every rate -> 0 at the end
    ent_coef: float = 0.01
    ent_schedule: Literal["constant", "linear"] = "constant"   # linear: ent_coef -> ent_coef_end
    ent_coef_end: float = 0.0

    def check(self):
        _positive(self, "total_env_steps", "num_envs", "rollout_len", "update_epochs", "num_minibatches")
        for k in ("gamma_per_s", "gae_lambda_per_s"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ConfigError(f"config key 'ppo.{k}' must lie in [0, 1], got {getattr(self, k)!r}")
        _above_zero(self, "lr_policy", "lr_value", "clip_eps", "max_grad_norm")
        _nonnegative(self, "ent_coef", "ent_coef_end", "vf_coef")
        if self.num_envs % self.num_minibatches:
            raise ConfigError(f"config key 'ppo.num_minibatches' ({self.num_minibatches}) must divide "
                              f"'ppo.num_envs' ({self.num_envs})")


@dataclasses.dataclass(frozen=True)
class AuxiliaryConfig:
    """The supervised heads (internal-state inference, trajectory prediction) and their step."""

    SECTION: typing.ClassVar[str] = "auxiliary"
    horizon: int = 10                 # T_f, predicted future points, one per decision interval
    lr: float = 1e-3                  # supervised heads and encoder, paper §VIII-A
    epochs: int = 1                   # passes of the supervised update per rollout (separate encoder)
    coupled_weight: float = 0.1       # ISI(e): weight of the supervised losses in the coupled loss
    tp_loss_weight: float = 1.0       # weight of the TP loss beside the ISI cross-entropy (paper: unstated)

    def check(self):
        _positive(self, "horizon", "epochs")
        _above_zero(self, "lr")
        _nonnegative(self, "coupled_weight", "tp_loss_weight")


@dataclasses.dataclass(frozen=True)
class CounterfactualConfig:
    """Pre-training of the frozen w/o-ego trajectory predictor (in the world without the ego)."""

    SECTION: typing.ClassVar[str] = "counterfactual"
    env_steps: int = 300_000
    num_envs: int = 64
    rollout_len: int = 64
    epochs: int = 2

    def check(self):
        _positive(self, "num_envs", "rollout_len", "epochs")
        _nonnegative(self, "env_steps")


@dataclasses.dataclass(frozen=True)
class InferencePretrainConfig:
    """Optional supervised pre-training of the inference network before RL (jaxnav's; off in the
    paper): scripted-ego rollouts (``env_steps``), or a finished supervised run's directory
    (``from_run``, written by ``train.py --reader``) whose inference network starts the run's."""

    SECTION: typing.ClassVar[str] = "inference_pretrain"
    env_steps: int = research(0, "simulator steps of scripted-ego rollouts (0: none)")
    num_envs: int = 32
    rollout_len: int = 33             # encoder observations (one per decision) per training sequence
    epochs: int = 8                   # Adam steps per rollout segment
    lr: float = 2e-3                  # cosine-annealed to 0 over the pre-training
    from_run: str = research("", "a supervised reader's directory (train.py --reader) to start from")

    def check(self):
        _positive(self, "num_envs", "rollout_len", "epochs")
        _nonnegative(self, "env_steps")
        _above_zero(self, "lr")


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """On-policy distillation of a planner (``method.algo: distill``, :mod:`jaxnav.learn.distill`;
    jaxnav's, beyond the paper): the teacher, its lookahead, and the probability ``beta`` that a
    training decision executes the teacher's action, falling linearly from ``beta0`` to 0 over the
    first ``beta_fraction`` of the updates."""

    SECTION: typing.ClassVar[str] = "distill"
    teacher: Literal["planner_informed", "planner_knows_intention", "planner_blind"] = "planner_informed"
    horizon_s: float = 6.0
    beta0: float = 1.0
    beta_fraction: float = 0.25

    def check(self):
        _above_zero(self, "horizon_s")
        for k in ("beta0", "beta_fraction"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ConfigError(f"config key 'distill.{k}' must lie in [0, 1], got {getattr(self, k)!r}")


SECTION_TYPES = {t.SECTION: t for t in (RunConfig, MethodConfig, WorldConfig, EncoderConfig, PolicyConfig, PPOConfig,
                                        AuxiliaryConfig, CounterfactualConfig, InferencePretrainConfig, DistillConfig)}
assert tuple(SECTION_TYPES) == compat.SECTIONS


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
        another training layout (``[t_junction]``)."""
        label = self.spec.label
        if self.method.algo == "a2c":
            label = label.replace("Base", "Base(A2C)", 1)
        elif self.method.algo == "distill":
            label = f"{label} distilled from {self.distill.teacher}"
        kind = self.encoder.kind
        if kind == "lstm":
            label += "-LSTM"
        elif kind != "st_gat" and self.spec.aux_encoder:
            label += f" ({kind.upper().replace('_', '-')})"
        if self.world.layout != "four_way":
            label += f" [{self.world.layout}]"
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


_ENV_FIELDS = {f.name: f for f in dataclasses.fields(EnvParams)}


def coerce_value(key: str, value: Any, hint) -> Any:
    """``value`` as type ``hint`` (a ``Literal``, bool, int, float, str or dict; strings such as
    ``"true"`` or ``"300"`` converted), else a ``ConfigError`` naming ``key``. Shared by the
    training config and the other checked configs (``jaxnav.learn.identify.identify_config``)."""
    origin = get_origin(hint)
    if origin is Literal:
        choices = get_args(hint)
        if value not in choices:
            raise ConfigError(f"config key {key!r} must be one of {list(choices)}, got {value!r}")
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"config key {key!r} must be a bool, got {value!r}")
    if hint is int:
        if isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be an int, got {value!r}")
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, int):
            return value
        if isinstance(value, str):
            try:
                f = float(value)
                if f.is_integer():
                    return int(f)
            except ValueError:
                pass
        raise ConfigError(f"config key {key!r} must be an int, got {value!r}")
    if hint is float:
        if isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"config key {key!r} must be a number, got {value!r}") from None
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r} must be a string, got {value!r}")
        return value
    if hint is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config key {key!r} must be a mapping, got {value!r}")
        return value
    raise ConfigError(f"config key {key!r}: unsupported type {hint}")


def _coerce_devices(value) -> str:
    """``run.devices``: ``"all"`` or a positive integer (kept as its string)."""
    if isinstance(value, str) and value == "all":
        return value
    if not isinstance(value, bool):
        try:
            n = int(value)
            if n >= 1 and float(value) == n:
                return str(n)
        except (TypeError, ValueError):
            pass
    raise ConfigError(f"config key 'run.devices' must be 'all' or a positive integer, got {value!r}")


def _coerce_loggers(value) -> tuple:
    """``run.loggers``: a list of :data:`LOGGER_NAMES` (or one name, or names separated by
    commas) as a tuple in that order, ``csv`` always first and each name once."""
    items = value.split(",") if isinstance(value, str) else value
    if not isinstance(items, (list, tuple)) or not all(isinstance(v, str) for v in items):
        raise ConfigError(f"config key 'run.loggers' must be a list of names from {list(LOGGER_NAMES)}, "
                          f"got {value!r}")
    names = {v.strip() for v in items} - {""}
    unknown = sorted(names - set(LOGGER_NAMES))
    if unknown:
        raise ConfigError(f"config key 'run.loggers' names unknown logger(s) {unknown}; the loggers are "
                          f"{', '.join(LOGGER_NAMES)}")
    return tuple(n for n in LOGGER_NAMES if n in names or n == "csv")


def _coerce_env(env: dict, where: str = "world.env") -> dict:
    out = {}
    defaults = EnvParams()
    if not isinstance(env, dict):
        raise ConfigError(f"config key {where!r} must be a mapping, got {env!r}")
    for k, v in env.items():
        if k not in _ENV_FIELDS:
            raise ConfigError(f"unknown config key '{where}.{k}'; EnvParams fields are {sorted(_ENV_FIELDS)}")
        default = getattr(defaults, k)
        hint = bool if isinstance(default, bool) else int if isinstance(default, int) else float
        out[k] = coerce_value(f"{where}.{k}", v, hint)
    try:
        validate_params(defaults.replace(**out))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return out


def section_from(name: str, values) -> Any:
    """Section ``name`` from a mapping, every key checked and coerced, then its own checks."""
    t = SECTION_TYPES[name]
    if dataclasses.is_dataclass(values):
        values = dataclasses.asdict(values)
    if not isinstance(values, dict):
        raise ConfigError(f"config section {name!r} must be a mapping, got {values!r}")
    hints = typing.get_type_hints(t)
    fields = {f.name for f in dataclasses.fields(t)}
    kwargs = {}
    for k, v in values.items():
        key = f"{name}.{k}"
        if k in compat.RENAMED and name == "ppo":
            raise ConfigError(f"config key {key!r} was replaced by 'ppo.{compat.RENAMED[k]}', stated per second "
                              f"of simulated time (the old per-step value g is g ** 10 per second at dt = 0.1 s)")
        if k not in fields:
            raise ConfigError(f"unknown config key {key!r}; section {name!r} has {', '.join(sorted(fields))}")
        if key == "run.devices":
            kwargs[k] = _coerce_devices(v)
        elif key == "run.loggers":
            kwargs[k] = _coerce_loggers(v)
        elif key == "world.env":
            kwargs[k] = _coerce_env(v)
        else:
            kwargs[k] = coerce_value(key, v, hints[k])
    section = t(**kwargs)
    section.check()
    return section


def _check(cfg: TrainConfig) -> None:
    """The checks that span sections (each section has checked its own keys)."""
    spec, ip = cfg.spec, cfg.inference_pretrain
    p_top = float(cfg.env_params().p_aggressive) + cfg.world.p_aggressive_spread
    if not 0.0 <= p_top <= 1.0:
        raise ConfigError(f"config key 'world.p_aggressive_spread' ({cfg.world.p_aggressive_spread}) takes the "
                          f"training worlds' p(Aggressive) to {p_top:.3g}, outside [0, 1] (the world's "
                          f"world.env.p_aggressive plus the spread)")
    if cfg.method.algo == "distill" and cfg.world.p_aggressive_spread:
        raise ConfigError("config key 'method.algo': distill labels the rollouts with a planner of one world; "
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
    return _coerce_env(env, where="env")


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
