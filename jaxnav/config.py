"""Typed training configuration, loaded from YAML with ``key=value`` overrides.

Every key is checked against the schema before anything is compiled: an unknown key, a value of
the wrong type or out of range, or an inconsistent combination is a ``ConfigError`` naming the
key. ``TrainConfig`` is frozen and hashable, so it can be a static argument of compiled code;
the numbers that a sweep may vary per environment live in :class:`jaxnav.EnvParams` instead.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from typing import Any, Literal, get_args, get_origin

import yaml

from jaxnav.files import atomic_write
from jaxnav.methods import ISI_VARIANTS, TP_MODES, MethodSpec, method_spec
from jaxnav.sim.params import EnvParams, validate_params

# the method choices come from the methods table (one row per ISI variant)
IsiChoice = Literal[tuple(ISI_VARIANTS)]
TpChoice = Literal[TP_MODES]


class ConfigError(ValueError):
    """A configuration key is unknown, mistyped, out of range, or inconsistent with another."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run. See ``configs/*.yaml`` and the README's table.

    Shapes (``num_envs``, ``rollout_len``, slot counts, ``hidden``, ``horizon``) are static: a
    change recompiles. ``env`` holds :class:`EnvParams` overrides (numbers, vmappable).
    """

    name: str = "default"
    # --- method (design §4: variants are config values) ---------------------------------------
    algo: Literal["ppo", "a2c"] = "ppo"
    isi: IsiChoice = "a"
    encoder: Literal["st_gat", "st_gcn", "st_sage", "lstm"] = "st_gat"
    tp: TpChoice = "weighted"
    interactivity: bool = True
    # --- environment ----------------------------------------------------------------------------
    layout: Literal["four_way", "t_junction"] = "four_way"
    n_vehicles: int = 8
    n_pedestrians: int = 4
    env: dict = dataclasses.field(default_factory=dict)
    train_p_aggressive_spread: float = 0.0   # RL envs at p(Aggressive) p .. p + spread, one per slot (jaxnav's; paper: 0)
    # --- networks -------------------------------------------------------------------------------
    hidden: int = 64
    horizon: int = 10                 # T_f, predicted future points, one per decision interval
    policy_input: Literal["flat", "ego_attention"] = "flat"   # how the policy reads the rows (nets.policy)
    encoder_motion_inputs: bool = False   # encoders also read each slot's change of velocity (nets.Encoder)
    encoder_relative_edges: bool = False  # st_gat with relational messages, dynamic attention (nets.Encoder)
    # --- RL -------------------------------------------------------------------------------------
    total_env_steps: int = 2_000_000  # simulator steps (0.1 s) per seed
    decision_interval: int = 1        # simulator steps per policy decision (the action is held)
    num_envs: int = 64
    rollout_len: int = 128            # decisions per environment per update
    update_epochs: int = 4
    num_minibatches: int = 4
    gamma_per_s: float = 0.99 ** 10   # discount per second of simulated time
    gae_lambda_per_s: float = 0.95 ** 10  # GAE trace decay per second of simulated time
    bootstrap_truncation: bool = True # a time-limited episode bootstraps from V(final observation)
    clip_eps: float = 0.2
    ent_coef: float = 0.01
    ent_schedule: Literal["constant", "linear"] = "constant"   # linear: ent_coef -> ent_coef_end
    ent_coef_end: float = 0.0
    lr_schedule: Literal["constant", "linear"] = "constant"    # linear: every rate -> 0 at the end
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    lr_policy: float = 1e-4           # paper §VIII-A
    lr_value: float = 1e-3            # paper §VIII-A
    lr_aux: float = 1e-3              # supervised heads and encoder, paper §VIII-A
    aux_epochs: int = 1               # passes of the supervised update per rollout (separate encoder)
    coupled_aux_weight: float = 0.1   # ISI(e): weight of the supervised losses in the coupled loss
    tp_loss_weight: float = 1.0       # weight of the TP loss beside the ISI cross-entropy (paper: unstated)
    # --- counterfactual pre-training (w/o ego predictor) ----------------------------------------
    pretrain_env_steps: int = 300_000
    pretrain_num_envs: int = 64
    pretrain_rollout_len: int = 64
    pretrain_epochs: int = 2
    # --- supervised pre-training of the inference network (jaxnav's, off in the paper) ----------
    isi_pretrain_env_steps: int = 0   # simulator steps of scripted-ego rollouts (0: none)
    isi_pretrain_num_envs: int = 32
    isi_pretrain_rollout_len: int = 33  # encoder observations (one per decision) per training sequence
    isi_pretrain_epochs: int = 8      # Adam steps per rollout segment
    isi_pretrain_lr: float = 2e-3     # cosine-annealed to 0 over the pre-training
    # or: a finished supervised run's checkpoint directory (bench/headroom.py --identify-checkpoint
    # DIR writes DIR/<layout>) whose inference network starts the run's ("": none)
    isi_pretrain_from: str = ""
    # --- run ------------------------------------------------------------------------------------
    seed: int = 0
    num_seeds: int = 1
    devices: str = "all"              # "all" or a number: the device mesh (jaxnav.learn.distribute)
    updates_per_chunk: int = 10       # updates per compiled chunk (progress/checkpoint granularity)
    run_dir: str = "runs"
    eval_episodes: int = 256          # quick evaluation at the end of training (0: skip)

    # -- derived -------------------------------------------------------------------------------
    @property
    def steps_per_update(self) -> int:
        """Simulator steps per update (``num_envs x rollout_len x decision_interval``)."""
        return self.num_envs * self.rollout_len * self.decision_interval

    @property
    def decision_seconds(self) -> float:
        """Simulated seconds per decision (``decision_interval x`` the simulator's 0.1 s)."""
        from jaxnav.sim.layout import DT

        return self.decision_interval * DT

    @property
    def gamma(self) -> float:
        """Discount per decision, ``gamma_per_s ** decision_seconds``."""
        return self.gamma_per_s ** self.decision_seconds

    @property
    def gamma_step(self) -> float:
        """Discount per simulator step (within a decision's held steps)."""
        from jaxnav.sim.layout import DT

        return self.gamma_per_s ** DT

    @property
    def gae_lambda(self) -> float:
        """GAE lambda per decision, ``gae_lambda_per_s ** decision_seconds``."""
        return self.gae_lambda_per_s ** self.decision_seconds

    @property
    def num_updates(self) -> int:
        return max(1, self.total_env_steps // self.steps_per_update)

    @property
    def method(self) -> MethodSpec:
        """The method's wiring (:mod:`jaxnav.methods`): what the policy reads, what is shared,
        which optimisers step, the auxiliary weight."""
        return method_spec(self.isi, self.tp, self.interactivity, self.coupled_aux_weight)

    def env_params(self) -> EnvParams:
        """The training world's :class:`EnvParams` (layout defaults + ``env`` overrides)."""
        from jaxnav.sim import make

        base = make(self.layout, n_vehicles=self.n_vehicles, n_pedestrians=self.n_pedestrians).default_params
        return validate_params(base.replace(**self.env))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **kw) -> "TrainConfig":
        return from_dict({**self.to_dict(), **kw})

    def __hash__(self):
        return hash(yaml.safe_dump(self.to_dict(), sort_keys=True))


_FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}
# keys of older configs and what replaced them (for a clear error, and to read old run dirs)
_RENAMED = {"gamma": "gamma_per_s", "gae_lambda": "gae_lambda_per_s"}
_LEGACY_VALUES = {"decision_interval": 1, "bootstrap_truncation": False, "ent_schedule": "constant", "ent_coef_end": 0.0, "lr_schedule": "constant"}
# keys added later, with the value that reproduces what runs written before them did
_ADDED_KEYS = {"policy_input": "flat"}
_HINTS = typing.get_type_hints(TrainConfig)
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
    """``devices``: ``"all"`` or a positive integer (kept as its string)."""
    if isinstance(value, str) and value == "all":
        return value
    if not isinstance(value, bool):
        try:
            n = int(value)
            if n >= 1 and float(value) == n:
                return str(n)
        except (TypeError, ValueError):
            pass
    raise ConfigError(f"config key 'devices' must be 'all' or a positive integer, got {value!r}")


def _coerce_env(env: dict) -> dict:
    out = {}
    defaults = EnvParams()
    for k, v in env.items():
        if k not in _ENV_FIELDS:
            raise ConfigError(f"unknown config key 'env.{k}'; EnvParams fields are {sorted(_ENV_FIELDS)}")
        default = getattr(defaults, k)
        hint = bool if isinstance(default, bool) else int if isinstance(default, int) else float
        out[k] = coerce_value(f"env.{k}", v, hint)
    try:
        validate_params(defaults.replace(**out))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return out


def _check(cfg: TrainConfig) -> None:
    positive = ("total_env_steps", "num_envs", "rollout_len", "update_epochs", "num_minibatches",
                "hidden", "horizon", "num_seeds", "updates_per_chunk", "pretrain_num_envs", "decision_interval",
                "pretrain_rollout_len", "pretrain_epochs", "aux_epochs", "isi_pretrain_num_envs",
                "isi_pretrain_rollout_len", "isi_pretrain_epochs")
    for k in positive:
        if getattr(cfg, k) < 1:
            raise ConfigError(f"config key {k!r} must be >= 1, got {getattr(cfg, k)!r}")
    for k in ("n_vehicles", "n_pedestrians", "pretrain_env_steps", "eval_episodes", "isi_pretrain_env_steps"):
        if getattr(cfg, k) < 0:
            raise ConfigError(f"config key {k!r} must be >= 0, got {getattr(cfg, k)!r}")
    for k in ("gamma_per_s", "gae_lambda_per_s"):
        if not 0.0 <= getattr(cfg, k) <= 1.0:
            raise ConfigError(f"config key {k!r} must lie in [0, 1], got {getattr(cfg, k)!r}")
    for k in ("lr_policy", "lr_value", "lr_aux", "clip_eps", "max_grad_norm", "isi_pretrain_lr"):
        if getattr(cfg, k) <= 0:
            raise ConfigError(f"config key {k!r} must be > 0, got {getattr(cfg, k)!r}")
    for k in ("ent_coef", "ent_coef_end", "vf_coef", "coupled_aux_weight", "tp_loss_weight"):
        if getattr(cfg, k) < 0:
            raise ConfigError(f"config key {k!r} must be >= 0, got {getattr(cfg, k)!r}")
    p_top = float(cfg.env_params().p_aggressive) + cfg.train_p_aggressive_spread
    if not 0.0 <= p_top <= 1.0:
        raise ConfigError(f"config key 'train_p_aggressive_spread' ({cfg.train_p_aggressive_spread}) takes the "
                          f"training worlds' p(Aggressive) to {p_top:.3g}, outside [0, 1] (the world's "
                          f"env.p_aggressive plus the spread)")
    if cfg.isi_pretrain_env_steps and not cfg.method.isi_head:
        raise ConfigError(f"config key 'isi_pretrain_env_steps' pre-trains the inferred-state head; isi "
                          f"{cfg.isi!r} has none (use isi: a, b, c, d or e)")
    if cfg.isi_pretrain_from and not cfg.method.isi_head:
        raise ConfigError(f"config key 'isi_pretrain_from' initialises the inferred-state head; isi "
                          f"{cfg.isi!r} has none (use isi: a, b, c, d or e)")
    if cfg.isi_pretrain_from and cfg.isi_pretrain_env_steps:
        raise ConfigError("config keys 'isi_pretrain_from' and 'isi_pretrain_env_steps' both set the inference "
                          "network's start: give one (isi_pretrain_env_steps: 0 to start from the saved run)")
    if cfg.isi_pretrain_env_steps and cfg.isi_pretrain_env_steps < cfg.isi_pretrain_num_envs * cfg.isi_pretrain_rollout_len * cfg.decision_interval:
        raise ConfigError(f"config key 'isi_pretrain_env_steps' ({cfg.isi_pretrain_env_steps}) is less than one "
                          f"pre-training iteration (isi_pretrain_num_envs x isi_pretrain_rollout_len x "
                          f"decision_interval = {cfg.isi_pretrain_num_envs * cfg.isi_pretrain_rollout_len * cfg.decision_interval})")
    if cfg.encoder_relative_edges and cfg.encoder != "st_gat":
        raise ConfigError(f"config key 'encoder_relative_edges' needs encoder 'st_gat', got {cfg.encoder!r}")
    if cfg.num_envs % cfg.num_minibatches:
        raise ConfigError(f"config key 'num_minibatches' ({cfg.num_minibatches}) must divide 'num_envs' ({cfg.num_envs})")
    # future-trajectory targets need t + horizon inside the segment (jaxnav.learn.targets)
    if cfg.horizon >= cfg.rollout_len:
        raise ConfigError(f"config key 'rollout_len' ({cfg.rollout_len}) must exceed 'horizon' "
                          f"({cfg.horizon}): the trajectory targets reach 'horizon' decisions ahead "
                          f"inside each rollout segment")
    if cfg.interactivity and cfg.horizon >= cfg.pretrain_rollout_len:
        raise ConfigError(f"config key 'pretrain_rollout_len' ({cfg.pretrain_rollout_len}) must exceed "
                          f"'horizon' ({cfg.horizon}): the w/o-ego predictor's targets reach 'horizon' "
                          f"decisions ahead inside each pre-training segment")
    if cfg.tp == "weighted" and not cfg.interactivity:
        raise ConfigError("config key 'tp': 'weighted' needs interactivity: true (the weights are the "
                          "interactivity scores); use tp: equal for an unweighted predictor")
    if cfg.interactivity and cfg.tp == "none":
        raise ConfigError("config key 'interactivity': true needs a with-ego trajectory predictor "
                          "(tp: weighted or equal)")


def from_dict(d: dict) -> TrainConfig:
    """Build a validated :class:`TrainConfig` from a plain mapping (unknown keys are errors)."""
    if not isinstance(d, dict):
        raise ConfigError(f"a config must be a mapping, got {type(d).__name__}")
    kwargs = {}
    for k, v in d.items():
        if k in _RENAMED:
            raise ConfigError(f"config key {k!r} was replaced by {_RENAMED[k]!r}, stated per second of simulated "
                              f"time (the old per-step value g is g ** 10 per second at dt = 0.1 s)")
        if k not in _FIELDS:
            raise ConfigError(f"unknown config key {k!r}; known keys: {', '.join(sorted(_FIELDS))}")
        if k == "devices":
            kwargs[k] = _coerce_devices(v)
            continue
        kwargs[k] = _coerce_env(v) if k == "env" else coerce_value(k, v, _HINTS[k])
    cfg = TrainConfig(**kwargs)
    _check(cfg)
    return cfg


def upgrade_legacy(d: dict) -> dict:
    """A config mapping written by an older jaxnav (per-step ``gamma`` / ``gae_lambda`` at one
    decision per 0.1 s step; no ``policy_input``) in today's keys, with the same meaning. For
    reading old run dirs."""
    from jaxnav.sim.layout import DT

    d = dict(d)
    for k, v in _ADDED_KEYS.items():
        d.setdefault(k, v)
    if not any(old in d for old in _RENAMED):
        return d
    for old, new in _RENAMED.items():
        if old in d:
            d[new] = float(d.pop(old)) ** (1.0 / DT)
    # what those versions did, whatever today's defaults are
    for k, v in _LEGACY_VALUES.items():
        d.setdefault(k, v)
    return d


def parse_overrides(items: list[str]) -> dict:
    """``["lr_policy=3e-4", "env.p_aggressive=0.7"]`` -> nested dict (values parsed as YAML)."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw) if raw != "" else ""
        if key.startswith("env."):
            out.setdefault("env", {})[key[4:]] = value
        else:
            out[key] = value
    return out


def env_overrides(items: list[str]) -> dict:
    """``["vehicle_spawn_rate=0.4", "pedestrians=false"]`` -> checked :class:`EnvParams` field
    values, ready for ``params.replace(**...)``; an unknown field, a bad value or a missing ``=``
    is a ``ConfigError`` naming it (the ``env.`` keys of a training config, for the scripts that
    take a world without a training config, e.g. ``bench/headroom.py --env``)."""
    for item in items:
        if "=" not in item:
            raise ConfigError(f"environment override {item!r} must look like field=value")
    return _coerce_env(parse_overrides([f"env.{i}" for i in items]).get("env", {}))


def _merge(base: dict, over: dict) -> dict:
    merged = dict(base)
    for k, v in over.items():
        if k == "env" and isinstance(v, dict):
            merged["env"] = {**base.get("env", {}), **v}
        else:
            merged[k] = v
    return merged


def load_config(path: str | os.PathLike | None = None, overrides: dict | list[str] | None = None) -> TrainConfig:
    """Load ``path`` (YAML; ``None`` = the built-in defaults, i.e. the full method) and apply
    ``overrides`` (a dict, or ``key=value`` strings). A YAML file may name a ``base:`` file
    (relative to itself) whose keys it extends."""
    data: dict = {}
    if path is not None:
        data = _read_yaml(path)
    if overrides:
        over = parse_overrides(overrides) if isinstance(overrides, list) else dict(overrides)
        data = _merge(data, over)
    return from_dict(data)


def _read_yaml(path) -> dict:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"config file not found: {path}")
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file must hold a mapping")
    base = data.pop("base", None)
    if base is not None:
        data = _merge(_read_yaml(os.path.join(os.path.dirname(path), base)), data)
    return data


def save_config(cfg: TrainConfig, path: str) -> None:
    """Write ``cfg`` as YAML to ``path`` atomically (:func:`jaxnav.files.atomic_write`), so a
    process reading the run's ``config.yaml`` meanwhile (``eval.py`` beside a resumed run)
    never sees it half written."""
    with atomic_write(path) as f:
        yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
