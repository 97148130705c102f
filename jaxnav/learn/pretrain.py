"""Counterfactual pre-training (paper §VII-A): the "w/o ego" encoder and trajectory head.

Rollouts of the world *without* the ego (``EnvParams.ego = False``: it takes part in no
interaction and is not observed) train an encoder with ``with_ego=False`` and a trajectory head
on the true future positions (equal weights). The result is frozen for the formal training: it
produces the counterfactual predictions behind the interactivity scores, and its head initialises
the with-ego head. Same compiled-chunk structure as the trainer.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxnav import nets
from jaxnav.config import TrainConfig
from jaxnav.learn import targets
from jaxnav.learn.keys import raw_key
from jaxnav.learn.rollout import training_worlds
from jaxnav.learn.variants import make_encoder
from jaxnav.sim import driver
from jaxnav.sim import make as make_env
from jaxnav.sim.observation import OBS_DIM, PRESENT


@struct.dataclass
class PretrainState:
    params: dict            # {"encoder", "head"}
    opt_state: optax.OptState
    env_state: object
    ob: driver.Observation  # [B]: the current observations and their labels
    carry: dict             # encoder carry [B, ...]
    key: jax.Array
    iteration: jax.Array


class Pretrainer:
    """``init(key)`` -> :class:`PretrainState`; ``chunk(state)`` -> (state, metrics)."""

    def __init__(self, cfg: TrainConfig, iterations_per_chunk: int = 5):
        self.cfg = cfg
        self.env = make_env(cfg.world.layout, n_vehicles=cfg.world.n_vehicles, n_pedestrians=cfg.world.n_pedestrians)
        # the run's training worlds without the ego (one world, or its p(Aggressive) range)
        self.env_params = training_worlds(cfg, cfg.env_params().replace(ego=False), cfg.counterfactual.num_envs)
        self.encoder = make_encoder(cfg, with_ego=False)
        self.head = nets.TrajectoryHead(horizon=cfg.auxiliary.horizon, hidden=cfg.encoder.hidden)
        self.tx = optax.chain(optax.clip_by_global_norm(cfg.ppo.max_grad_norm), optax.adam(cfg.auxiliary.lr, eps=1e-5))
        self.iterations_per_chunk = iterations_per_chunk
        # counterfactual.rollout_len counts observations at the decision interval, as the learner sees them
        steps_per_iteration = cfg.counterfactual.num_envs * cfg.counterfactual.rollout_len * cfg.policy.decision_interval
        self.num_iterations = max(1, cfg.counterfactual.env_steps // steps_per_iteration)
        self.chunk = jax.jit(self._chunk)

    def init(self, key) -> PretrainState:
        key = raw_key(key)
        cfg, a = self.cfg, self.env.num_agents
        k_enc, k_head, k_env, key = jax.random.split(key, 4)
        obs0 = jnp.zeros((a, OBS_DIM), jnp.float32)
        carry1 = self.encoder.initial_carry(a)
        enc_p = self.encoder.init(k_enc, carry1, obs0, jnp.zeros(a, bool))["params"]
        emb = jnp.zeros((a, 2 * cfg.encoder.hidden), jnp.float32)
        head_p = self.head.init(k_head, emb, obs0)["params"]
        params = {"encoder": enc_p, "head": head_p}

        st, ob = driver.reset(self.env, jax.random.split(k_env, cfg.counterfactual.num_envs), self.env_params)
        carry = jax.vmap(lambda _: self.encoder.initial_carry(a))(jnp.arange(cfg.counterfactual.num_envs))
        return PretrainState(params=params, opt_state=self.tx.init(params), env_state=st, ob=ob, carry=carry,
                             key=key, iteration=jnp.zeros((), jnp.int32))

    def _predict_sequence(self, params, carry0, obs, reset):
        def one(c, o, r):
            c, emb = self.encoder.apply({"params": params["encoder"]}, c, o, r)
            return c, self.head.apply({"params": params["head"]}, emb, o)

        def body(c, x):
            return jax.vmap(one)(c, *x)

        return jax.lax.scan(body, carry0, (obs, reset))      # (final carry, mu [T, b, A, T_f, 2])

    def _collect(self, env_params, env_state, ob, key):
        """One segment of ``counterfactual.rollout_len`` observations (at the decision interval) of the
        batch in ``env_params`` without the ego: (env_state, ob, obs ``[T, B, A, 7]``, reset
        ``[T, B, A]``, targets ``[T, B, A, horizon, 2]`` m, target mask ``[T, B, A, horizon]``;
        the ego's slot masked out)."""
        cfg = self.cfg
        b = cfg.counterfactual.num_envs
        # no ego: the action is ignored; each step key goes to the simulator
        keys = driver.step_keys(key, cfg.counterfactual.rollout_len, b)
        (st, ob, _, _), (o, tp, na, es, dn) = driver.drive(
            self.env, _no_action, env_params, env_state, ob, jnp.zeros((b,)), (keys, keys),
            record=lambda ob, a, ex, r: (ob.obs, ob.true_pos, ob.new_agent, ob.episode_start, r.done),
            decision_interval=cfg.policy.decision_interval)
        reset = na | es[..., None]
        tgt, tmask = targets.future_trajectories(tp, o[..., PRESENT] > 0.5, na, dn, cfg.auxiliary.horizon)
        tmask = tmask & (jnp.arange(o.shape[2]) > 0)[:, None]
        return st, ob, o, reset, tgt, tmask

    def _iteration(self, s: PretrainState, _):
        cfg = self.cfg
        key, k_roll, k_mb = jax.random.split(s.key, 3)
        b = cfg.counterfactual.num_envs

        # COLLECT TRAJECTORIES
        st, ob, o, reset, tgt, tmask = self._collect(self.env_params, s.env_state, s.ob, k_roll)

        # UPDATE NETWORK (epochs x minibatches over environments, whole sequences)
        n_mb = max(1, min(4, b))

        def epoch(c, k):
            idx = jax.random.permutation(k, b).reshape(n_mb, -1)

            def mb(c2, i):
                p, opt = c2
                take = lambda x: jnp.take(x, i, axis=1)
                c0 = jax.tree.map(lambda x: jnp.take(x, i, axis=0), s.carry)

                def loss_fn(p):
                    mu = self._predict_sequence(p, c0, take(o), take(reset))[1]
                    return nets.trajectory_loss(mu, take(tgt), take(tmask))

                l, g = jax.value_and_grad(loss_fn)(p)
                upd, opt = self.tx.update(g, opt, p)
                return (optax.apply_updates(p, upd), opt), l

            return jax.lax.scan(mb, c, idx)

        (params, opt_state), loss = jax.lax.scan(epoch, (s.params, s.opt_state),
                                                 jax.random.split(k_mb, cfg.counterfactual.epochs))
        # carry the encoder memory forward to the next rollout (and measure the fit on the way)
        carry, mu = self._predict_sequence(params, s.carry, o, reset)
        ade = displacement_error(mu, tgt, tmask)
        s = PretrainState(params=params, opt_state=opt_state, env_state=st, ob=ob, carry=carry, key=key,
                          iteration=s.iteration + 1)
        return s, {"cf_tp_loss": loss.mean(), "cf_ade": ade}

    def _chunk(self, s: PretrainState):
        return jax.lax.scan(self._iteration, s, None, length=self.iterations_per_chunk)

    @functools.partial(jax.jit, static_argnums=(0, 4))
    def heldout_ade(self, params, env_params, key, segments: int):
        """How well the predictor ``params`` (``{"encoder", "head"}``) fits worlds it did not
        train on: ADE (m) over ``segments`` consecutive segments of ``counterfactual.num_envs`` fresh
        environments of ``env_params`` (the ego removed; shared or batched ``[B]``), the
        encoder's memory carried from segment to segment as in training, no update. Returns
        (ADE over every masked future point of every segment, float; per-segment ADEs
        ``[segments]``)."""
        b, a = self.cfg.counterfactual.num_envs, self.env.num_agents
        k_env, key = jax.random.split(raw_key(key))
        env_params = env_params.replace(ego=jnp.zeros_like(jnp.asarray(env_params.ego)))     # no ego, as in training
        st, ob = driver.reset(self.env, jax.random.split(k_env, b), env_params)
        carry = jax.vmap(lambda _: self.encoder.initial_carry(a))(jnp.arange(b))

        def segment(c, k):
            st, ob, carry = c
            st, ob, o, reset, tgt, tmask = self._collect(env_params, st, ob, k)
            carry, mu = self._predict_sequence(params, carry, o, reset)
            return (st, ob, carry), _distance_sum(mu, tgt, tmask)

        _, (total, count) = jax.lax.scan(segment, (st, ob, carry), jax.random.split(key, segments))
        return total.sum() / jnp.maximum(count.sum(), 1), total / jnp.maximum(count, 1)


def _distance_sum(mu, target, mask):
    """(sum of the Euclidean distances (m) between ``mu`` and ``target`` ``[..., 2]`` where
    ``mask`` ``[...]`` is set, number of such points)."""
    sq = jnp.sum(jnp.square(jnp.where(mask[..., None], mu - target, 0.0)), -1)
    return jnp.sum(jnp.sqrt(sq + 1e-12) * mask), mask.sum()


def displacement_error(mu, target, mask):
    """Average displacement error (m): the mean Euclidean distance between predicted ``mu`` and
    ``target`` positions ``[..., 2]`` over the points where ``mask`` ``[...]`` is set (0 if none)."""
    total, count = _distance_sum(mu, target, mask)
    return total / jnp.maximum(count, 1)


def _no_action(carry, ob, key):
    """The driver policy of a world without the ego: action 0, ignored by the simulator."""
    return carry, jnp.zeros((), jnp.int32), None


def pretrain_counterfactual(cfg: TrainConfig, key, progress=None, pretrainer: Pretrainer | None = None):
    """Run the whole pre-training; returns (frozen params ``{"encoder", "head"}``, metrics list).

    ``progress`` (optional callable) is called after each chunk with (iterations done, total,
    metrics of the chunk)."""
    pt = Pretrainer(cfg) if pretrainer is None else pretrainer
    s = pt.init(key)
    history = []
    done = 0
    while done < pt.num_iterations:
        s, m = pt.chunk(s)
        done += pt.iterations_per_chunk
        m = jax.tree.map(lambda x: float(jnp.mean(x)), m)
        history.append(m)
        if progress is not None:
            progress(min(done, pt.num_iterations), pt.num_iterations, m)
    return s.params, history
