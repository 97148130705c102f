"""The sections of the training configuration: one frozen dataclass per section, each checking
its own keys (``check``), :data:`SECTION_TYPES` naming them, and :func:`section_from`, which
builds one from a mapping with every value coerced to its field's type (:func:`coerce_value`).

:mod:`jaxnav.config` builds a :class:`~jaxnav.config.TrainConfig` of these sections from YAML
and overrides and checks the combinations; its module docstring lists what each section sets.
An unknown key, a value of the wrong type or out of range is a :class:`ConfigError` naming the
key (``ppo.lr_policy``).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Literal, get_args, get_origin

from jaxnav import config_compat as compat
from jaxnav.methods import ISI_VARIANTS, TP_MODES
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
    start_from: str = research("", "a finished run of the same networks whose parameters start every seed")

    def check(self):
        _positive(self, "num_seeds", "updates_per_chunk")
        _nonnegative(self, "eval_episodes")


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    """Which compared method: a row of the methods table (:mod:`jaxnav.methods`), which sets
    what the policy reads, what is shared and which optimisers step."""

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
    # the critic (never the actor) reads the true internal states beside the history it remembers
    privileged_critic: bool = research(False, "the value function also reads the true internal states")
    # each vehicle's distance and time to the ego's path, and the ego's distance to it (nets.conflict)
    conflict_inputs: bool = research(False, "the policy also reads each vehicle's timing against the ego's path")
    # the seconds since the episode began over the 25 s time limit, beside the LSTM's input
    time_input: bool = research(False, "the policy reads the time elapsed in its episode (a time-aware agent)")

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
    # a collision budget (reward-constrained PPO, Tessler et al. 2019): a collision's reward also
    # pays lambda, which rises by lagrange_lr x (collisions per episode - budget) after each update
    lagrangian: bool = research(False, "a collision budget: a Lagrange multiplier priced into the reward of a collision")
    collision_budget: float = 0.02    # collisions per training episode the multiplier holds the policy to
    lagrange_lr: float = 1.0          # the multiplier's step per unit of excess collisions per episode

    def check(self):
        _positive(self, "total_env_steps", "num_envs", "rollout_len", "update_epochs", "num_minibatches")
        _nonnegative(self, "collision_budget")
        _above_zero(self, "lagrange_lr")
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
    first ``beta_fraction`` of the updates.

    ``imitation_coef`` > 0 with ``method.algo: ppo`` is PPO with an imitation term instead: the
    teacher labels every training decision, the student's own action is always executed (PPO
    stays on-policy), and the actor loss gains ``imitation_coef`` x the cross-entropy to the
    teacher's labels, falling linearly to 0 over the first ``imitation_fraction`` of the
    updates.

    ``critical_weight`` weights the cross-entropy of the teacher's critical decisions (exactly
    one of going and holding safe in its lookahead, :func:`jaxnav.learn.distill.critical`)
    against 1 for the rest: a cost-sensitive imitation of the decisions that decide a collision
    (1: every decision alike)."""

    SECTION: typing.ClassVar[str] = "distill"
    teacher: Literal["planner_informed", "planner_knows_intention", "planner_blind", "planner_motion"] = "planner_informed"
    horizon_s: float = 6.0
    beta0: float = 1.0
    beta_fraction: float = 0.25
    imitation_coef: float = 0.0
    imitation_fraction: float = 0.5
    critical_weight: float = 1.0
    # DAgger's aggregated data set: each update also fits the labelled segments of the last
    # replay_segments - 1 updates (a ring kept in the runner); 1: the current segment alone
    replay_segments: int = research(1, "the student also fits its last updates' labelled segments (DAgger's aggregation)")

    def check(self):
        _above_zero(self, "horizon_s", "critical_weight")
        _positive(self, "replay_segments")
        if not self.imitation_coef >= 0.0:
            raise ConfigError(f"config key 'distill.imitation_coef' must be >= 0, got {self.imitation_coef!r}")
        for k in ("beta0", "beta_fraction", "imitation_fraction"):
            if not 0.0 <= getattr(self, k) <= 1.0:
                raise ConfigError(f"config key 'distill.{k}' must lie in [0, 1], got {getattr(self, k)!r}")


SECTION_TYPES = {t.SECTION: t for t in (RunConfig, MethodConfig, WorldConfig, EncoderConfig, PolicyConfig, PPOConfig,
                                        AuxiliaryConfig, CounterfactualConfig, InferencePretrainConfig, DistillConfig)}
assert tuple(SECTION_TYPES) == compat.SECTIONS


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


def coerce_env(env: dict, where: str = "world.env") -> dict:
    """``env`` as checked :class:`EnvParams` field values (each coerced to its field's type, the
    whole range-checked by :func:`jaxnav.sim.params.validate_params`); an unknown field or a bad
    value is a ``ConfigError`` naming ``where.field``."""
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
            kwargs[k] = coerce_env(v)
        else:
            kwargs[k] = coerce_value(key, v, hints[k])
    section = t(**kwargs)
    section.check()
    return section
