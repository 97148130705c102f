"""PPO / A2C with auxiliary tasks in one compiled loop (paper Algorithm 1), PureJaxRL style.

``make_train(cfg, cf_params) -> train(key)`` is pure: every environment step, network call,
target and update of the whole run happens inside nested ``lax.scan``s. :class:`Trainer` exposes
the same computation in compiled *chunks* of ``cfg.run.updates_per_chunk`` updates so that progress
bars, ``metrics.csv`` and checkpoints happen between chunks (Stoix style); ``jaxnav.train``
(:mod:`jaxnav.learn.run`) drives it.

One update (:meth:`Trainer.update`) is four named steps, each a method with its own docstring::

    _collect            rollout of cfg.ppo.rollout_len steps x cfg.ppo.num_envs environments
    _targets            GAE advantages; future-trajectory targets with masks
    _update_auxiliary   (separate-encoder methods) cfg.auxiliary.epochs passes of CE + TP loss
    _update_policy      cfg.ppo.update_epochs x cfg.ppo.num_minibatches recurrent PPO minibatches
                        (whole sequences, minibatches over environments); shared-encoder
                        methods add the supervised losses here; a joint optimiser (ISI(e))
                        steps all params on the coupled loss.

The losses these steps minimise over whole sequences are :mod:`jaxnav.learn.objectives`'s. How
a method is wired (optimiser groups, shared encoder, auxiliary weight) is read from its
:class:`jaxnav.methods.MethodSpec` (``cfg.spec``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxnav.config import TrainConfig
from jaxnav.learn import distill, distribute, objectives, rollout as R, targets
from jaxnav.learn.keys import raw_key
from jaxnav.learn.variants import Networks, build_networks
from jaxnav.sim import make as make_env
from jaxnav.sim.observation import IS_VEHICLE, OBS_DIM, PRESENT


@struct.dataclass
class Runner:
    """Everything a training run carries from update to update (one seed)."""

    params: dict
    opt_state: dict
    cf_params: Any
    env: dict               # env_state, ob, carry [, teacher, replay: DAgger's ring (distill.replay_segments)]
    key: jax.Array          # raw uint32[2] key (checkpoint friendly)
    update: jax.Array       # int32, updates done


def _adam(lr, max_norm, total_steps: int | None = None):
    """Adam after global-norm clipping; ``total_steps`` given: the rate falls linearly to 0 over
    that many optimiser steps."""
    if total_steps is not None:
        lr = optax.linear_schedule(lr, 0.0, max(1, total_steps))
    return optax.chain(optax.clip_by_global_norm(max_norm), optax.adam(lr, eps=1e-5))


class Trainer:
    """Compiled training of one method. ``init(key)`` -> :class:`Runner`; ``chunk(runner)`` ->
    (runner, metrics) runs ``cfg.run.updates_per_chunk`` updates (both vmapped over seeds when the
    runner has a leading seed axis, see :meth:`init_seeds` / :meth:`chunk_seeds`).

    The world is ``cfg.env_params()`` unless an :class:`~jaxnav.EnvParams` is passed: ``init``,
    ``update`` and ``chunk`` take ``env_params`` (one world), ``chunk_seeds`` / ``chunk_placed``
    a lane-stacked one (``[S]`` leaves: each seed lane in its own world, e.g. a sweep over
    p(Aggressive), :func:`jaxnav.learn.run.train_sweep`)."""

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.env = make_env(cfg.world.layout, n_vehicles=cfg.world.n_vehicles, n_pedestrians=cfg.world.n_pedestrians)
        self.env_params = cfg.env_params()
        self.spec = cfg.spec
        self.networks: Networks = build_networks(cfg)
        self.txs = self._optimisers()
        self.chunk = jax.jit(self._chunk)
        self.chunk_seeds = jax.jit(jax.vmap(self._chunk))
        self._init_one = jax.jit(self.init)
        self._placed: dict[int, tuple] = {}

    # -- optimisers ------------------------------------------------------------------------------
    def _optimisers(self):
        """One Adam per optimiser group; ``cfg.ppo.lr_schedule == "linear"`` anneals each to 0 over
        the optimiser steps the run gives it."""
        cfg = self.cfg
        linear = cfg.ppo.lr_schedule == "linear"
        ppo_steps = cfg.num_updates * (cfg.ppo.update_epochs * cfg.ppo.num_minibatches if cfg.method.algo != "a2c" else 1)
        # a shared encoder's auxiliary params step with every policy minibatch; a separate
        # encoder's in their own cfg.auxiliary.epochs passes
        aux_steps = ppo_steps if self.spec.shared_encoder else cfg.num_updates * cfg.auxiliary.epochs * cfg.ppo.num_minibatches
        adam = lambda lr, steps: _adam(lr, cfg.ppo.max_grad_norm, steps if linear else None)
        if self.spec.optimiser_groups == ("all",):
            return {"all": adam(cfg.ppo.lr_policy, ppo_steps)}
        txs = {"actor": adam(cfg.ppo.lr_policy, ppo_steps), "critic": adam(cfg.ppo.lr_value, ppo_steps)}
        if self.networks.aux_encoder is not None:
            txs["aux"] = adam(cfg.auxiliary.lr, aux_steps)
        return txs

    def ent_coef(self, update):
        """The entropy coefficient at ``update`` (0-based): ``cfg.ppo.ent_coef``, or with
        ``ent_schedule: linear`` falling linearly to ``cfg.ppo.ent_coef_end`` at the last update."""
        cfg = self.cfg
        if cfg.ppo.ent_schedule == "constant":
            return jnp.asarray(cfg.ppo.ent_coef, jnp.float32)
        frac = jnp.clip(update / max(1, cfg.num_updates - 1), 0.0, 1.0)
        return (cfg.ppo.ent_coef + frac * (cfg.ppo.ent_coef_end - cfg.ppo.ent_coef)).astype(jnp.float32)

    def _apply(self, params, opt_state, grads, groups):
        params, opt_state = dict(params), dict(opt_state)
        for g in groups:
            if g == "all":
                upd, opt_state["all"] = self.txs["all"].update(grads, opt_state["all"], params)
                params = optax.apply_updates(params, upd)
            else:
                upd, opt_state[g] = self.txs[g].update(grads[g], opt_state[g], params[g])
                params[g] = optax.apply_updates(params[g], upd)
        return params, opt_state

    # -- initialisation ----------------------------------------------------------------------------
    def init_params(self, key, cf_params=None):
        """Fresh trainable params ``{"actor", "critic", "aux"?}`` for one seed."""
        cfg, nw = self.cfg, self.networks
        n, a = cfg.world.n_vehicles, self.env.num_agents
        obs = jnp.zeros((a, OBS_DIM), jnp.float32).at[0, IS_VEHICLE].set(1.0).at[0, PRESENT].set(1.0)
        k_pol, k_enc, k_isi, k_tp = jax.random.split(key, 4)
        params: dict = {}
        aux = {}
        ctx = None
        if nw.aux_encoder is not None:
            enc_vars = nw.aux_encoder.init(k_enc, nw.aux_encoder.initial_carry(a), obs, jnp.zeros(a, bool))
            aux["encoder"] = enc_vars["params"]
            _, emb = nw.aux_encoder.apply(enc_vars, nw.aux_encoder.initial_carry(a), obs, jnp.zeros(a, bool))
            if nw.isi_head is not None:
                aux["isi"] = nw.isi_head.init(k_isi, emb[1:1 + n])["params"]
            if nw.tp_head is not None:
                aux["tp"] = nw.tp_head.init(k_tp, emb, obs)["params"]
                if cf_params is not None:
                    # §VII-A: the with-ego head starts from the pre-trained w/o-ego head.
                    aux["tp"] = jax.tree.map(jnp.array, cf_params["head"])
            ctx = emb[0] if self.spec.shared_encoder else None
            params["aux"] = aux
        ctx = R.policy_context(cfg, ctx, 0)
        pol = nw.policy.init(k_pol, nw.policy.initial_carry(), obs, jnp.asarray(True),
                             internal_state=jnp.zeros((n, 4)), interactivity=jnp.zeros((a,)), context=ctx)
        params["actor"] = pol["params"]["actor"]
        params["critic"] = pol["params"]["critic"]
        return params

    def init(self, key, cf_params=None, env_params=None) -> Runner:
        """A fresh :class:`Runner` for one seed from a raw or typed PRNG key (environments reset
        in ``env_params``, default the config's world)."""
        key = raw_key(key)
        k_par, k_env, k_run = jax.random.split(key, 3)
        params = self.init_params(k_par, cf_params)
        if "all" in self.txs:
            opt_state = {"all": self.txs["all"].init(params)}
        else:
            opt_state = {g: self.txs[g].init(params[g]) for g in self.txs}
        if self.cfg.ppo.lagrangian:       # the collision budget's multiplier, beside the optimisers' states
            opt_state["lagrange"] = jnp.zeros((), jnp.float32)
        env_params = R.training_worlds(self.cfg, self.env_params if env_params is None else env_params)
        env = R.reset_envs(self.cfg, self.env, self.networks, env_params, k_env, self.cfg.ppo.num_envs)
        if cf_params is None:
            cf_params = {}
        runner = Runner(params=params, opt_state=opt_state, cf_params=cf_params, env=env, key=k_run,
                        update=jnp.zeros((), jnp.int32))
        slots = distill.replay_slots(self.cfg)
        if slots:           # DAgger's aggregation: a ring of earlier segments shaped like this update's
            shapes = jax.eval_shape(lambda r: self._targets(r, *self._collect(r, k_run, env_params, self.beta(r.update)),
                                                            k_run), runner)
            runner = runner.replace(env={**env, "replay": distill.empty_replay(slots, env["carry"], shapes)})
        return runner

    def init_seeds(self, keys, cf_params=None, env_params=None) -> Runner:
        """Runners for several seeds stacked on a leading axis (trained side by side by vmap),
        all with ``cf_params`` and reset in ``env_params`` (one world, default the config's).

        Each seed is initialised by one compiled ``init`` and the runners stacked: on XLA:CPU
        (jax 0.10.2) ``jit(vmap(init))`` over two or more keys never returns once ``hidden`` is
        64 (the execution blocks with the CPU idle; the networks' initialisers are the part that
        hangs), while the vmapped training chunk itself runs fine."""
        runners = [self._init_one(k, cf_params, env_params) for k in keys]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *runners)

    # -- on a device mesh (jaxnav.learn.distribute) ----------------------------------------------
    def placement(self, num_seeds: int) -> distribute.Placement:
        """Where ``num_seeds`` seed-stacked runners live on ``cfg.run.devices`` (raises ``ValueError``
        before compiling when the batch does not divide over the devices)."""
        return self._placed_fns(num_seeds)[0]

    def _placed_fns(self, num_seeds: int):
        if num_seeds not in self._placed:
            pl = distribute.plan(num_seeds, self.cfg.ppo.num_envs, self.cfg.run.devices)
            if pl.mesh is None:
                self._placed[num_seeds] = (pl, self.init_seeds, self.chunk_seeds)
            else:
                chunk = jax.vmap(self._chunk)

                def init_fn(keys, cf_params, env_params=None):
                    # every process builds the same runners (same keys) and keeps its shards
                    runner = distribute.to_host(self.init_seeds(keys, cf_params, env_params))
                    return distribute.place(runner, pl.runner_shardings(runner))

                compiled = {}

                def chunk_fn(runner, env_params=None):
                    # the output layout is the runner's (fixed for a run): built at the first call
                    lanes = env_params is not None
                    if lanes not in compiled:
                        ms = pl.metrics_shardings(jax.eval_shape(chunk, runner, env_params)[1])
                        compiled[lanes] = jax.jit(chunk, out_shardings=(pl.runner_shardings(runner), ms))
                    if lanes:
                        env_params = distribute.place(distribute.to_host(env_params),
                                                      pl.metrics_shardings(env_params))
                    return compiled[lanes](runner, env_params)

                self._placed[num_seeds] = (pl, init_fn, chunk_fn)
        return self._placed[num_seeds]

    def init_placed(self, keys, cf_params=None) -> Runner:
        """:meth:`init_seeds` laid out on the run's devices (:meth:`placement`)."""
        return self._placed_fns(int(keys.shape[0]))[1](keys, cf_params)

    def place_runner(self, runner: Runner) -> Runner:
        """A seed-stacked host runner (e.g. several groups' :meth:`init_seeds` concatenated)
        laid out on the run's devices."""
        return distribute.place(runner, self.runner_shardings(runner))

    def chunk_placed(self, runner: Runner, env_params=None):
        """:meth:`chunk_seeds` on the run's devices; the runner keeps its layout. ``env_params``:
        optional lane-stacked worlds (``[S]`` leaves), as for :meth:`chunk_seeds`."""
        num_seeds = int(runner.update.shape[0])
        return self._placed_fns(num_seeds)[2](runner, env_params)

    def runner_shardings(self, runner: Runner):
        """The layout of a seed-stacked runner on the run's devices (``None``: one device)."""
        return self.placement(int(runner.update.shape[0])).runner_shardings(runner)

    # -- sequences and losses (jaxnav.learn.objectives) ---------------------------------------------
    def _aux_sequence(self, aux_params, carry0, traj):
        """Auxiliary encoder + heads over a [T, b] sequence
        (:func:`jaxnav.learn.rollout.aux_sequence`). Returns dict of [T, b, ...] outputs."""
        return R.aux_sequence(self.cfg, self.networks, aux_params, carry0, traj.obs, traj.slot_reset)

    def _policy_sequence(self, params, carry0, traj, states, context):
        """:func:`jaxnav.learn.objectives.policy_sequence` of this method's networks."""
        return objectives.policy_sequence(self.networks, self.spec, params, carry0, traj, states, context,
                                          R.critic_states(self.cfg, traj))

    def _aux_loss(self, out, traj, tgt, tmask):
        """:func:`jaxnav.learn.objectives.aux_loss` of this method."""
        return objectives.aux_loss(self.cfg, self.networks, out, traj, tgt, tmask)

    def _ppo_loss(self, params, carry0, traj, adv, ret, tgt, tmask, ent_coef, imitation_coef=0.0):
        """:func:`jaxnav.learn.objectives.policy_loss` of this method."""
        return objectives.policy_loss(self.cfg, self.networks, params, carry0, traj, adv, ret, tgt, tmask, ent_coef,
                                      imitation_coef)

    # -- one update ----------------------------------------------------------------------------------
    def update(self, runner: Runner, _=None, env_params=None):
        """One update: :meth:`_collect`, :meth:`_targets`, :meth:`_update_auxiliary` (separate
        encoder only) and :meth:`_update_policy`. Returns (runner, scalar metrics). The rollout
        runs in ``env_params`` (default: the config's world)."""
        key, k_roll, k_last, k_aux, k_ppo = jax.random.split(runner.key, 5)
        carry0 = runner.env["carry"]            # the segment's initial recurrent state
        # the named scopes label each phase's operations in profiles (bench/train_throughput.py --profile)
        price = runner.opt_state.get("lagrange")          # None without a collision budget
        with jax.named_scope("rollout"):
            env_out, traj = self._collect(runner, k_roll, env_params, self.beta(runner.update))
            data = self._targets(runner, env_out, traj, k_last, price)
        params, opt_state, aux_info = runner.params, runner.opt_state, {}
        if self.spec.separate_aux_update:
            with jax.named_scope("auxiliary_update"):
                params, opt_state, aux_info = self._update_auxiliary(params, opt_state, carry0, data, k_aux)
        ent_coef = self.ent_coef(runner.update)
        imitation = distill.imitation_coefficient(self.cfg, runner.update)
        fit_carry, fit_data = carry0, data
        if distill.replay_slots(self.cfg):     # the student also fits its earlier labelled segments
            fit_carry, fit_data, ring = distill.aggregate(runner.env["replay"], carry0, data, runner.update)
            env_out = {**env_out, "replay": ring}
        with jax.named_scope("ppo_update"):
            params, opt_state, ppo_info = self._update_policy(params, opt_state, fit_carry, fit_data, k_ppo, ent_coef,
                                                              imitation)
        metrics = {**self._rollout_metrics(traj), **aux_info, **ppo_info, "ent_coef": ent_coef}
        if price is not None:
            metrics["lagrange_multiplier"] = price
            opt_state = {**opt_state, "lagrange": self.next_price(price, metrics)}
        if self.cfg.distill.imitation_coef:
            metrics["imitation_coef"] = imitation
        if self.cfg.method.algo == "distill":
            metrics["beta"] = self.beta(runner.update)
        runner = Runner(params=params, opt_state=opt_state, cf_params=runner.cf_params, env=env_out,
                        key=key, update=runner.update + 1)
        return runner, metrics

    def next_price(self, price, metrics):
        """The collision budget's multiplier after an update (``ppo.lagrangian``): projected
        gradient ascent on the constraint, ``max(0, price + lagrange_lr x (collisions / episodes
        - collision_budget))`` over the update's rollout (a segment without an ending episode
        leaves it)."""
        ppo = self.cfg.ppo
        rate = metrics["collisions"] / jnp.maximum(metrics["episodes"], 1.0)
        step = jnp.where(metrics["episodes"] > 0, ppo.lagrange_lr * (rate - ppo.collision_budget), 0.0)
        return jnp.maximum(0.0, price + step).astype(jnp.float32)

    def beta(self, update):
        """Distillation (``method.algo: distill``): the probability a training decision executes
        the teacher's action at ``update`` (:func:`jaxnav.learn.distill.mixing_probability`);
        ``None`` otherwise."""
        if self.cfg.method.algo == "distill":
            return distill.mixing_probability(self.cfg, update)
        return jnp.zeros((), jnp.float32) if distill.labels(self.cfg) else None

    def _collect(self, runner: Runner, key, env_params=None, beta=None):
        """COLLECT TRAJECTORIES: ``cfg.ppo.rollout_len`` act+env steps of the ``cfg.ppo.num_envs``
        environments through the simulator's driver (with distillation, the teacher's labels and
        its action executed with probability ``beta``). Returns (runner env after the segment,
        :class:`~jaxnav.learn.rollout.Transition` ``[T, B]``)."""
        env_params = R.training_worlds(self.cfg, self.env_params if env_params is None else env_params)
        return R.rollout(self.cfg, self.env, self.networks, runner.params, runner.cf_params, env_params,
                         runner.env, key, beta=beta)

    def _targets(self, runner: Runner, env_out, traj, key, price=None):
        """CALCULATE TARGETS: GAE advantages and returns ``[T, B]`` (bootstrapped from the value
        of the observation after the segment) and the future-trajectory targets ``[T, B, A, T_f, 2]``
        with their mask; with a collision budget's multiplier ``price`` the return counts
        ``reward - price x collision``. Returns the update's data tuple ``(traj, adv, ret, tgt, tmask)``."""
        cfg, nw = self.cfg, self.networks
        act_last = jax.vmap(lambda c, ob, k: R.act(cfg, nw, runner.params, runner.cf_params, c, ob, k))
        _, _, ex_last = act_last(env_out["carry"], env_out["ob"], jax.random.split(key, cfg.ppo.num_envs))
        discount = cfg.gamma_step ** traj.sim_steps.astype(jnp.float32)       # gamma per decision
        reward = traj.reward if price is None else traj.reward - price * traj.collision.astype(jnp.float32)
        adv, ret = targets.gae(reward, traj.value, traj.done, ex_last["value"], discount, cfg.gae_lambda,
                               final_values=traj.final_value)
        present = traj.obs[..., PRESENT] > 0.5
        tgt, tmask = targets.future_trajectories(traj.true_pos, present, traj.new_agent, traj.done, cfg.auxiliary.horizon)
        return traj, adv, ret, tgt, tmask

    def _minibatches(self, carry0, data, key, n_mb):
        """Split the segment (``[T, B, ...]``; with DAgger's aggregation the current and the kept
        segments side by side) over environments into ``n_mb`` random minibatches of whole
        sequences: (initial carries ``[n_mb, b, ...]``, data ``[n_mb, T, b, ...]``)."""
        perm = jax.random.permutation(key, jax.tree.leaves(carry0)[0].shape[0])
        idx = perm.reshape(n_mb, -1)
        take_t = lambda x: jnp.take(x, idx, axis=1).swapaxes(0, 1)     # [n_mb, T, b, ...]
        take_b = lambda x: jnp.take(x, idx, axis=0)                    # [n_mb, b, ...]
        return jax.tree.map(take_b, carry0), jax.tree.map(take_t, data)

    def _update_auxiliary(self, params, opt_state, carry0, data, key):
        """UPDATE AUXILIARY (separate encoder): ``cfg.auxiliary.epochs`` passes over minibatches of the
        supervised losses (ISI cross-entropy + TP), stepping only the ``aux`` params. Returns
        (params, opt_state, mean metrics)."""
        cfg = self.cfg

        def aux_epoch(c, k):
            def aux_mb(c2, mb):
                p, o = c2
                c0, (tr, _, _, tg, tm) = mb

                def loss_fn(aux_p):
                    out = self._aux_sequence(aux_p, c0["aux"], tr)
                    return self._aux_loss(out, tr, tg, tm)

                (_, inf), g = jax.value_and_grad(loss_fn, has_aux=True)(p["aux"])
                p, o = self._apply(p, o, {"aux": g}, ["aux"])
                return (p, o), inf

            return jax.lax.scan(aux_mb, c, self._minibatches(carry0, data, k, cfg.ppo.num_minibatches))

        (params, opt_state), info = jax.lax.scan(aux_epoch, (params, opt_state), jax.random.split(key, cfg.auxiliary.epochs))
        return params, opt_state, jax.tree.map(jnp.mean, info)

    def _update_policy(self, params, opt_state, carry0, data, key, ent_coef, imitation_coef=0.0):
        """UPDATE NETWORK: recurrent PPO (``cfg.ppo.update_epochs`` x ``cfg.ppo.num_minibatches``) or A2C
        (one full-batch step) on :meth:`_ppo_loss`, stepping the spec's optimiser groups.
        Returns (params, opt_state, mean metrics)."""
        cfg = self.cfg
        groups = list(self.spec.optimiser_groups)
        epochs, n_mb = (cfg.ppo.update_epochs, cfg.ppo.num_minibatches) if cfg.method.algo != "a2c" else (1, 1)

        def ppo_epoch(c, k):
            def ppo_mb(c2, mb):
                p, o = c2
                c0, (tr, a, r, tg, tm) = mb
                (_, inf), g = jax.value_and_grad(self._ppo_loss, has_aux=True)(p, c0, tr, a, r, tg, tm, ent_coef,
                                                                                  imitation_coef)
                if "all" not in groups:
                    g = {k_: g[k_] for k_ in groups}
                p, o = self._apply(p, o, g, groups)
                return (p, o), inf

            return jax.lax.scan(ppo_mb, c, self._minibatches(carry0, data, k, n_mb))

        (params, opt_state), info = jax.lax.scan(ppo_epoch, (params, opt_state), jax.random.split(key, epochs))
        return params, opt_state, jax.tree.map(jnp.mean, info)

    def _rollout_metrics(self, traj):
        n_ep = traj.done.sum()
        m = {
            "episodes": n_ep.astype(jnp.float32),
            "goals": traj.goal.sum().astype(jnp.float32),
            "collisions": traj.collision.sum().astype(jnp.float32),
            "timeouts": traj.timeout.sum().astype(jnp.float32),
            "reward_per_step": traj.reward.mean(),
            "value_mean": traj.value.mean(),
            "interactivity_mean": jnp.sum(traj.interactivity) / jnp.maximum((traj.interactivity > 0).sum(), 1),
        }
        if self.networks.isi_head is not None:
            cnt = jnp.maximum(traj.vehicle_present.sum(), 1)
            m["rollout_trait_acc"] = traj.trait_correct.sum() / cnt
            m["rollout_intention_acc"] = traj.intention_correct.sum() / cnt
        return m

    def _chunk(self, runner: Runner, env_params=None):
        return jax.lax.scan(lambda r, _: self.update(r, None, env_params), runner, None,
                            length=self.cfg.run.updates_per_chunk)

    def update_fn(self):
        """One update as a jitted function (for tests and benchmarks)."""
        return jax.jit(lambda r: self.update(r, None))


def make_train(cfg: TrainConfig, cf_params=None):
    """PureJaxRL shape: returns a pure ``train(key) -> (runner, metrics)`` that runs all
    ``cfg.num_updates`` updates in one compiled scan (``jax.vmap(train)`` over keys trains seeds
    side by side). ``cf_params`` are the frozen pre-trained counterfactual params (required when
    ``cfg.method.interactivity``; see :mod:`jaxnav.learn.pretrain`)."""
    if cfg.spec.counterfactual and cf_params is None:
        raise ValueError("this method uses interactivity: pass the pre-trained counterfactual params "
                         "(jaxnav.learn.pretrain.pretrain_counterfactual)")
    trainer = Trainer(cfg)

    def train(key):
        runner = trainer.init(key, cf_params)
        return jax.lax.scan(trainer.update, runner, None, length=cfg.num_updates)

    return train

