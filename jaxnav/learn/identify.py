"""Identifiability: how well internal states can be inferred from behaviour, with no RL at all.

The paper's ISI network (graph encoder + :class:`~jaxnav.nets.InternalStateHead`) is trained
purely supervised on labelled rollouts in which a *scripted* ego drives (a policy of
:mod:`jaxnav.policies`; ``mixed`` by default: per episode always-go or the gap rule,
so the drivers meet both an ego that commits at once and one that approaches, waits and probes). Its trait and intention
accuracy on the held-out fixed evaluation scenarios says whether the world shows its internal
states at all, overall and for the vehicles that matter (within ``near_m`` of the ego's
conflict point, the intersection centre). ``bench/headroom.py`` reports it.

Training: ``iterations`` x (``rollout_len`` steps of ``num_envs`` environments, then
``epochs`` Adam steps of the ISI cross-entropy on whole sequences from the segment's initial
encoder carry); the carry is carried forward across segments. With ``observe_every = k`` the
encoder sees only every k-th observation (the last step of each k-step window, as the RL
trainer's encoders see one per decision at ``decision_interval = k``), in training and in the
held-out measure alike (:func:`encoder_view`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import typing

import jax
import jax.numpy as jnp
import numpy as np
import optax
import yaml

from jaxnav import checkpoint, nets
from jaxnav.config import ConfigError, EncoderConfig, coerce_value, section_from
from jaxnav.files import atomic_write
from jaxnav.learn import losses
from jaxnav.policies import POLICIES, make_policy
from jaxnav.sim import driver
from jaxnav.sim.observation import OBS_DIM, PRESENT


@dataclasses.dataclass(frozen=True)
class IdentifyConfig:
    """Sizes of the supervised identifiability run (hashable: compiled once per value). The
    network is the training config's :class:`~jaxnav.config.EncoderConfig` (kind, width,
    extensions) plus an internal-state head."""

    encoder: EncoderConfig = EncoderConfig()
    num_envs: int = 32
    rollout_len: int = 100
    iterations: int = 150
    epochs: int = 4
    lr: float = 1e-3
    ego_policy: str = "mixed"
    near_m: float = 30.0
    seen_s: float = 5.0
    seed: int = 0
    far_weight: float = 1.0
    lr_schedule: str = "constant"
    observe_every: int = 1


# the fields an IdentifyConfig had before its network became an EncoderConfig
_ENCODER_FIELDS = {"hidden": "hidden", "encoder": "kind", "motion_inputs": "motion_inputs",
                   "relative_edges": "relative_edges"}


def upgrade_saved(d: dict) -> dict:
    """IdentifyConfig fields in today's form: the flat ``hidden`` / ``encoder`` (a kind) /
    ``motion_inputs`` / ``relative_edges`` of older checkpoints and command lines moved into
    ``encoder`` (a mapping); dotted ``encoder.hidden`` keys nested; fields a checkpoint lacks
    (added after it was written) keep their defaults when built."""
    d = dict(d)
    enc = d.pop("encoder", {})
    enc = {"kind": enc} if isinstance(enc, str) else dict(enc)
    for old, new in _ENCODER_FIELDS.items():
        if old in d and old != "encoder":
            enc[new] = d.pop(old)
    for k in [k for k in d if k.startswith("encoder.")]:
        enc[k.split(".", 1)[1]] = d.pop(k)
    if enc:
        d["encoder"] = enc
    return d


def parse_fields(items: list[str]) -> dict:
    """``["epochs=8", "encoder.hidden=32"]`` -> ``{"epochs": 8, "encoder.hidden": 32}`` (values
    read as YAML), for :func:`identify_config`: IdentifyConfig's own field names, not the
    training config's (whose ``num_envs`` is ``ppo.num_envs``). A missing ``=`` is a
    ``ValueError``."""
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"IdentifyConfig override {item!r} must look like field=value")
        out[key] = yaml.safe_load(raw) if raw != "" else ""
    return out


def identify_config(overrides: dict | None = None) -> IdentifyConfig:
    """:class:`IdentifyConfig` with ``overrides`` (field -> value; strings such as ``"true"`` or
    ``"300"`` are converted to the field's type by :func:`jaxnav.config.coerce_value`, as for a
    training config). An unknown field, a value of the wrong kind, a size below 1, an unknown ego
    or an encoder combination :class:`~jaxnav.nets.Encoder` refuses is a ``ValueError`` naming it."""
    over = upgrade_saved(dict(overrides or {}))
    hints = typing.get_type_hints(IdentifyConfig)
    unknown = sorted(set(over) - set(hints))
    if unknown:
        raise ValueError(f"unknown IdentifyConfig field(s) {unknown}; choose from {sorted(hints)}")
    try:
        enc = section_from("encoder", over.pop("encoder", {}))
    except ConfigError as e:
        raise ValueError(str(e)) from None
    cfg = IdentifyConfig(encoder=enc, **{k: coerce_value(k, v, hints[k]) for k, v in over.items()})
    egos = POLICIES + ("mixed",)
    if cfg.ego_policy not in egos:
        raise ValueError(f"IdentifyConfig.ego_policy must be one of {egos}, got {cfg.ego_policy!r}")
    for name in ("num_envs", "rollout_len", "iterations", "epochs", "observe_every"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"IdentifyConfig.{name} must be >= 1, got {getattr(cfg, name)}")
    if cfg.rollout_len % cfg.observe_every:
        raise ValueError(f"IdentifyConfig.rollout_len ({cfg.rollout_len}) must be a multiple of observe_every "
                         f"({cfg.observe_every}): the encoder's observations tile each segment")
    if cfg.lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"IdentifyConfig.lr_schedule must be one of {LR_SCHEDULES}, got {cfg.lr_schedule!r}")
    if not 0.0 <= cfg.far_weight <= 1.0:
        raise ValueError(f"IdentifyConfig.far_weight must be in [0, 1], got {cfg.far_weight}")
    return cfg


LR_SCHEDULES = ("constant", "cosine")


def learning_rate(cfg: IdentifyConfig):
    """The Adam step size of the run: ``cfg.lr`` throughout (``"constant"``), or cosine-annealed
    from ``cfg.lr`` to 0 over the run's ``iterations * epochs`` Adam steps (``"cosine"``)."""
    if cfg.lr_schedule == "cosine":
        return optax.cosine_decay_schedule(cfg.lr, decay_steps=cfg.iterations * cfg.epochs)
    return cfg.lr


def near_centre(true_pos, near_m: float) -> jax.Array:
    """bool ``[..., N]``: within ``near_m`` (m) of the intersection centre (``true_pos`` ``[..., N, 2]``, m)."""
    return jnp.sqrt(jnp.sum(jnp.square(true_pos), -1)) < near_m


def encoder_view(k: int, obs, reset, *labels):
    """What an encoder that looks every ``k`` simulator steps sees of a recorded segment (the RL
    trainer's ``decision_interval``): ``obs`` ``[T, ...]``, ``reset`` bool ``[T, ..., A]`` and any
    ``labels`` ``[T, ...]`` at the last step of each ``k``-step window (``T`` a multiple of ``k``),
    the reset of a window set where it was set at any of its steps (a slot that took a new agent
    while the encoder did not look restarts). Returns ``(obs, reset, *labels)``, each ``[T // k, ...]``."""
    if k == 1:
        return (obs, reset, *labels)
    last = lambda x: x[k - 1::k]
    return (last(obs), reset.reshape(reset.shape[0] // k, k, *reset.shape[1:]).any(1), *map(last, labels))


def loss_weights(present, true_pos, cfg: IdentifyConfig) -> jax.Array:
    """Per vehicle-step weight of the supervised loss, float ``[..., N]``: 1 for present vehicles
    within ``cfg.near_m`` of the intersection centre (``true_pos`` ``[..., N, 2]``, m), ``cfg.far_weight``
    for present ones farther out, 0 for absent slots."""
    near = near_centre(true_pos, cfg.near_m)
    return jnp.where(present, jnp.where(near, 1.0, cfg.far_weight), 0.0).astype(jnp.float32)


def reader_modules(env, cfg: IdentifyConfig):
    """``(encoder, internal-state head)`` of the supervised reader ``cfg`` in ``env``: the
    :class:`jaxnav.nets.Encoder` of ``cfg.encoder`` with ``env``'s slot layout, and a
    :class:`jaxnav.nets.InternalStateHead` of the same width."""
    e = cfg.encoder
    enc = nets.Encoder(kind=e.kind, hidden=e.hidden, with_ego=True, slot_layout=(env.n_vehicles, env.n_pedestrians),
                       motion_inputs=e.motion_inputs, relative_edges=e.relative_edges)
    return enc, nets.InternalStateHead(hidden=e.hidden)


def _sequence_logits(enc, head, params, carry0, obs, reset, n):
    """Encoder + head over ``[T, B]`` observations from carry ``[B]``: (final carry, logits)."""

    def one(c, o, r):
        c, emb = enc.apply({"params": params["encoder"]}, c, o, r)
        return c, head.apply({"params": params["isi"]}, emb[1:1 + n])

    def body(c, x):
        return jax.vmap(one)(c, *x)

    return jax.lax.scan(body, carry0, (obs, reset))


@functools.lru_cache(maxsize=8)
def _trainer(env, cfg: IdentifyConfig, env_params):
    """Compiled pieces of the run: ``init(key)`` -> training carry, and ``run(carry, keys)`` ->
    (carry, history) for ``keys`` ``[K, 2]``, one iteration per key (one compile per K)."""

    enc, head = reader_modules(env, cfg)
    n, a, b = env.n_vehicles, env.num_agents, cfg.num_envs
    tx = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(learning_rate(cfg)))
    policy, privileged = make_policy(cfg.ego_policy, env, env_params)

    def init(key):
        k_enc, k_head, k_env = jax.random.split(key, 3)
        obs0 = jnp.zeros((a, OBS_DIM), jnp.float32)
        enc_p = enc.init(k_enc, enc.initial_carry(a), obs0, jnp.zeros(a, bool))["params"]
        head_p = head.init(k_head, jnp.zeros((n, 2 * cfg.encoder.hidden)))["params"]
        params = {"encoder": enc_p, "isi": head_p}
        state, ob = driver.reset(env, jax.random.split(k_env, b), env_params)
        carry = jax.vmap(lambda _: enc.initial_carry(a))(jnp.arange(b))
        return params, tx.init(params), state, ob, carry

    observed = functools.partial(encoder_view, cfg.observe_every)

    def iteration(c, key):
        params, opt, state, ob, carry = c
        k_roll, k_ep = jax.random.split(key)
        rec = lambda ob, act, ex, r: (ob.obs, ob.new_agent | ob.episode_start, ob.trait, ob.intention, ob.true_pos)
        (state, ob, _, _), (o, reset, trait, intention, pos) = driver.drive(
            env, policy, env_params, state, ob, jnp.zeros((b,), jnp.int32), driver.step_keys(k_roll, cfg.rollout_len, b),
            record=rec, privileged=privileged)
        o, reset, trait, intention, pos = observed(o, reset, trait, intention, pos)
        weight = loss_weights(o[:, :, 1:1 + n, PRESENT] > 0.5, pos[:, :, 1:1 + n], cfg)

        def loss_fn(p):
            _, (tl, il) = _sequence_logits(enc, head, p, carry, o, reset, n)
            return losses.isi_loss(tl, il, trait, intention, weight)

        def epoch(c2, _):
            p, s = c2
            (loss, info), g = jax.value_and_grad(loss_fn, has_aux=True)(p)
            upd, s = tx.update(g, s, p)
            return (optax.apply_updates(p, upd), s), (loss, info["trait_acc"], info["intention_acc"])

        (params, opt), hist = jax.lax.scan(epoch, (params, opt), None, length=cfg.epochs)
        carry, _ = _sequence_logits(enc, head, params, carry, o, reset, n)
        return (params, opt, state, ob, carry), jax.tree.map(lambda x: x[-1], hist)

    return jax.jit(init), jax.jit(lambda c, keys: jax.lax.scan(iteration, c, keys))


CHECKPOINT_CONFIG = "identify_config.json"


def _world_description(env_params) -> dict:
    """Every :class:`~jaxnav.sim.params.EnvParams` field of ``env_params``, JSON-ready."""
    return {f.name: np.asarray(getattr(env_params, f.name)).tolist() for f in dataclasses.fields(env_params)}


def _run_description(env, env_params, cfg: IdentifyConfig) -> dict:
    """What a checkpoint was trained on (layout, every EnvParams field, every config field), JSON-ready."""
    return {"layout": str(env.layout.name), "slots": [env.n_vehicles, env.n_pedestrians],
            "env_params": _world_description(env_params), "identify": dataclasses.asdict(cfg)}


def check_checkpoint(env, env_params, cfg: IdentifyConfig, directory: str) -> None:
    """Raise ``ValueError`` naming what differs if ``directory`` holds the checkpoints of another
    identifiability run (layout, world or config) than :func:`train_isi` of these arguments;
    nothing if it is empty, missing or this run's. Cheap: for checking before other work."""
    _check_checkpoint_run(directory, _run_description(env, env_params, cfg))


def _check_checkpoint_run(directory: str, description: dict) -> None:
    path = os.path.join(directory, CHECKPOINT_CONFIG)
    if not os.path.exists(path):
        return
    with open(path) as f:
        saved = json.load(f)
    # an IdentifyConfig field added after the checkpoint was written reads as its default (the
    # behaviour the run had); any other missing or changed entry is a difference
    saved["identify"] = dataclasses.asdict(identify_config(upgrade_saved(saved.get("identify", {}))))
    diff = [f"{part}.{k}: saved {saved.get(part, {}).get(k)!r}, now {v!r}"
            for part in ("env_params", "identify") for k, v in description[part].items()
            if saved.get(part, {}).get(k) != v]
    for k in ("slots", "layout"):
        if saved.get(k) != description[k]:
            diff.insert(0, f"{k}: saved {saved.get(k)!r}, now {description[k]!r}")
    if diff:
        raise ValueError(f"{directory} holds checkpoints of another identifiability run ({'; '.join(diff[:4])}"
                         f"{f'; +{len(diff) - 4} more' if len(diff) > 4 else ''}); use another directory")


def train_isi(env, env_params, cfg: IdentifyConfig = IdentifyConfig(), *, chunk_iterations: int | None = None,
              checkpoint_dir: str | None = None, progress: bool = False):
    """Train the ISI network supervised on scripted-ego rollouts. Returns (params, history
    ``(loss, trait_acc, intention_acc)`` per iteration, each ``[iterations]``).

    ``chunk_iterations``: compiled iterations per call (default: all in one); between chunks the
    host updates the progress bar (``progress``) and, with ``checkpoint_dir``, writes an atomic
    checkpoint (:mod:`jaxnav.checkpoint`: the parameters, Adam state, environments, encoder carry
    and history so far) from which a later call with the same run resumes — the same figures as
    an uninterrupted run. A directory holding another run's checkpoints (another layout, world or
    config) is a ``ValueError`` naming the difference, raised before any training."""

    if chunk_iterations is not None and chunk_iterations < 1:
        raise ValueError(f"chunk_iterations must be >= 1, got {chunk_iterations}")
    if checkpoint_dir is not None:
        description = _run_description(env, env_params, cfg)
        _check_checkpoint_run(checkpoint_dir, description)
    init, run = _trainer(env, cfg, env_params)
    key = jax.random.PRNGKey(cfg.seed)
    keys = jax.random.split(jax.random.fold_in(key, 1), cfg.iterations)
    chunk = cfg.iterations if chunk_iterations is None else min(chunk_iterations, cfg.iterations)
    c = init(key)
    hist = tuple(np.zeros(cfg.iterations, np.float32) for _ in range(3))
    done = 0
    if checkpoint_dir is not None:
        latest = checkpoint.latest_step(checkpoint_dir)
        if latest is not None:
            saved = checkpoint.restore(checkpoint_dir, {"carry": c, "history": hist})    # the newest: latest
            c, hist, done = saved["carry"], tuple(np.array(x) for x in saved["history"]), int(latest)
        else:
            os.makedirs(checkpoint_dir, exist_ok=True)
            with atomic_write(os.path.join(checkpoint_dir, CHECKPOINT_CONFIG)) as f:
                json.dump(description, f, indent=1)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.iterations, initial=done, desc="identify (supervised ISI)", unit="it", dynamic_ncols=True)
    while done < cfg.iterations:
        k = min(chunk, cfg.iterations - done)
        c, h = run(c, keys[done:done + k])
        for old, new in zip(hist, h):
            old[done:done + k] = np.asarray(new)
        done += k
        if checkpoint_dir is not None:
            checkpoint.save(checkpoint_dir, done, {"carry": c, "history": hist})
        if bar is not None:
            bar.update(k)
            bar.set_postfix(trait=f"{float(hist[1][done - 1]):.3f}", intention=f"{float(hist[2][done - 1]):.3f}")
    if bar is not None:
        bar.close()
    return c[0], tuple(jnp.asarray(x) for x in hist)


def restore_isi(env, env_params, directory: str):
    """The inference network ``{"encoder": ..., "isi": ...}`` of the *finished* supervised run
    whose checkpoints are in ``directory`` (:func:`train_isi`'s ``checkpoint_dir``;
    ``bench/headroom.py --identify-checkpoint DIR`` writes ``DIR/LAYOUT``), and that run's
    :class:`IdentifyConfig`. ``env_params`` only shapes the restore template (any world of
    ``env``). A ``ValueError`` names the problem: no run there, another layout or slot count
    than ``env``'s, or a run that has not finished its iterations."""

    path = os.path.join(directory, CHECKPOINT_CONFIG)
    if not os.path.exists(path):
        raise ValueError(f"{directory} holds no supervised identifiability run (no {CHECKPOINT_CONFIG}); "
                         f"python train.py --reader writes one (runs/<name>_reader)")
    with open(path) as f:
        saved = json.load(f)
    cfg = identify_config(upgrade_saved(saved.get("identify", {})))
    slots = [env.n_vehicles, env.n_pedestrians]
    if saved.get("layout") != str(env.layout.name) or saved.get("slots") != slots:
        raise ValueError(f"{directory} holds a run on layout {saved.get('layout')!r} with slots {saved.get('slots')} "
                         f"(vehicles, pedestrians); this environment is {str(env.layout.name)!r} with {slots}")
    latest = checkpoint.latest_step(directory)
    if latest is None or latest < cfg.iterations:
        raise ValueError(f"the supervised run in {directory} has not finished: {latest or 0} of {cfg.iterations} "
                         f"iterations; run the command that started it again to finish it")
    init, _ = _trainer(env, cfg, env_params)
    template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(init, jax.random.PRNGKey(0)))
    hist = tuple(np.zeros(cfg.iterations, np.float32) for _ in range(3))
    restored = checkpoint.restore(directory, {"carry": template, "history": hist}, step=latest)
    return jax.tree.map(jnp.asarray, restored["carry"][0]), cfg


def world_differences(directory: str, env_params) -> list[str]:
    """The :class:`~jaxnav.sim.params.EnvParams` fields on which the world the supervised run
    in ``directory`` was trained on differs from ``env_params``, as ``"field: saved X, now Y"``
    (empty for the same world, or for a run written before its world was recorded)."""
    with open(os.path.join(directory, CHECKPOINT_CONFIG)) as f:
        saved = json.load(f).get("env_params", {})
    return [f"{k}: saved {saved[k]!r}, now {v!r}" for k, v in _world_description(env_params).items()
            if k in saved and saved[k] != v]
