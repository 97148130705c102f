"""Can the student's network fit its teacher's labels at all? An offline fit of a method's policy
network to a planner's labels on a fixed data set, for the students of docs/distillation.md.

    python research/distill_capacity.py --run RUN [--seed-index 0] [--segments 16]
        [--heldout 0.25] [--epochs 60] [--lr 1e-3] [--batch 64] [--hidden 64 256]
        [--set KEY=VALUE ...] [--from-run] [--sample] [--every 10] [--json out.json]

*Data.* The run's student (seed ``--seed-index`` of the distillation run ``RUN``, its newest
checkpoint) drives ``--segments`` x ``ppo.num_envs`` fresh training episodes of its world for
``ppo.rollout_len`` decisions each, greedily (as it is evaluated; ``--sample`` draws its actions
as in training), and its teacher (``distill.teacher``, a memoryless planner) labels every
decision with its action and whether the decision is critical (only one of going and holding
safe in its lookahead, :func:`jaxnav.learn.distill.critical`). Every sequence starts at an
episode's first observation, so a network of any width starts from its zero memory. The last
``--heldout`` share of the sequences (whole episodes the fit never sees) is held out.

*Fit.* For each ``--hidden`` width, the method's policy network (``encoder.hidden``) fitted from
its initialisation (``--from-run``: the run's own trained parameters, width the run's; ``--set``
overrides the fitted networks' config, e.g. ``policy.conflict_inputs=true``) by Adam
at ``--lr`` on the cross-entropy to the labels, ``--epochs`` passes over the training sequences
in minibatches of ``--batch`` whole sequences (backpropagation through each sequence). Every
``--every`` epochs it prints the agreement (the share of decisions whose most likely action is
the teacher's) and the agreement on the critical decisions, on the training and on the held-out
sequences.

A network that reaches its teacher on the training sequences but not on the held-out ones
represents the choice and lacks data; one that stays short on the training sequences too is
bounded by what it can represent from its inputs.
"""

from __future__ import annotations

import argparse
import json
import time
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import yaml

from jaxnav.learn import distill, losses, objectives, rollout as R
from jaxnav.learn.rundir import get_trainer, load_run

# the transition fields the policy's sequence and the imitation loss read
# (and the student's own action, which the replayed sequence reproduces)
FIELDS = ("obs", "slot_reset", "episode_start", "states_in", "interactivity", "elapsed", "trait", "intention",
          "action", "teacher_action", "teacher_critical")


def collect(result, seed_index: int, segments: int, greedy: bool = True, key=None) -> dict:
    """The labelled data set: ``segments`` batches of fresh episodes driven by seed
    ``seed_index`` of the trained run ``result`` (a :class:`jaxnav.learn.TrainResult` of a
    distillation run), each labelled by its teacher. Returns numpy ``{field: [T, S, ...]}`` (S =
    ``segments`` x ``ppo.num_envs`` sequences, time-major) for :data:`FIELDS`."""
    cfg = result.cfg
    if cfg.method.algo != "distill":
        raise SystemExit(f"{result.run_dir} is not a distillation run (method.algo {cfg.method.algo!r})")
    if cfg.distill.teacher in distill.CARRYING:
        raise SystemExit(f"teacher {cfg.distill.teacher!r} keeps a memory; this diagnostic labels with memoryless teachers")
    cfg = cfg.override({"distill.replay_segments": 1})
    tr = get_trainer(cfg)
    params = jax.tree.map(lambda x: jnp.asarray(x[seed_index]), result.params)
    env_params = R.training_worlds(cfg, tr.env_params)

    def one(k):
        k_env, k_roll = jax.random.split(k)
        start = R.reset_envs(cfg, tr.env, tr.networks, env_params, k_env, cfg.ppo.num_envs)
        _, traj = R.rollout(cfg, tr.env, tr.networks, params, result.cf_params, env_params, start, k_roll,
                            greedy=greedy, beta=jnp.zeros((), jnp.float32))
        return {f: getattr(traj, f) for f in FIELDS}

    key = jax.random.PRNGKey(1234) if key is None else key
    out = jax.jit(lambda ks: jax.lax.map(one, ks))(jax.random.split(key, segments))   # [M, T, B, ...]
    return {f: np.concatenate(list(np.asarray(v)), axis=1) for f, v in out.items()}


def fit(cfg, data: dict, heldout: float, epochs: int, lr: float, batch: int, every: int, key,
        params=None, log=print) -> list[dict]:
    """Fit ``cfg``'s policy network (fresh, or ``params``) to ``data``'s labels (:func:`collect`).
    Returns one row per report: epoch, agreement and critical agreement on the training and the
    held-out sequences, the training cross-entropy, seconds."""
    tr = get_trainer(cfg)
    nw, spec = tr.networks, tr.spec
    n_seq = data["teacher_action"].shape[1]
    n_held = int(round(heldout * n_seq))
    n_train = n_seq - n_held
    if n_train < batch or n_held < 1:
        raise SystemExit(f"{n_seq} sequences split {n_train} / {n_held}: too few for minibatches of {batch}")
    dev = jax.tree.map(jnp.asarray, data)
    if params is None:
        params = tr.init_params(key)
    params = {"actor": params["actor"], "critic": params["critic"]}
    carry1 = R.initial_carry(cfg, nw, tr.env.num_agents)["policy"]
    tx = optax.chain(optax.clip_by_global_norm(cfg.ppo.max_grad_norm), optax.adam(lr, eps=1e-5))

    def logits_of(p, d):
        b = d["teacher_action"].shape[1]
        c0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), carry1)
        seq = types.SimpleNamespace(**d)          # the fields policy_sequence reads, as attributes
        return objectives.policy_sequence(nw, spec, p, c0, seq, d["states_in"], R.policy_context(cfg, None, d["elapsed"]),
                                          R.critic_states(cfg, seq))[0]

    def loss(p, d):
        return losses.distill_actor_loss(logits_of(p, d), d["teacher_action"], 0.0, d["teacher_critical"])

    take = lambda d, idx: jax.tree.map(lambda x: jnp.take(x, idx, axis=1), d)

    @jax.jit
    def epoch(p, o, k):
        perm = jax.random.permutation(k, n_train)[: (n_train // batch) * batch].reshape(-1, batch)

        def step(c, idx):
            p_, o_ = c
            (l, _), g = jax.value_and_grad(loss, has_aux=True)(p_, take(dev, idx))
            upd, o_ = tx.update(g, o_, p_)
            return (optax.apply_updates(p_, upd), o_), l

        (p, o), ls = jax.lax.scan(step, (p, o), perm)
        return p, o, ls.mean()

    @jax.jit
    def score(p, idx):
        """Decisions agreeing, critical decisions and critical agreeing over sequences ``idx``."""
        def part(i):
            d = take(dev, i)
            agree = logits_of(p, d).argmax(-1) == d["teacher_action"]
            crit = d["teacher_critical"]
            return jnp.stack([agree.sum(), agree.size * jnp.ones(()), crit.sum(), (agree & crit).sum()]).astype(jnp.float32)
        return jax.lax.map(part, idx).sum(0)

    def scores(p, lo, hi):
        # every sequence scored, in equal parts of at most ``batch`` (the largest divisor of the count)
        part = max(d for d in range(1, min(batch, hi - lo) + 1) if (hi - lo) % d == 0)
        idx = np.arange(lo, hi).reshape(-1, part)
        a, n, c, ca = np.asarray(score(p, jnp.asarray(idx)))
        return a / n, ca / max(c, 1), c / n

    opt = tx.init(params)
    rows, t0, ce = [], time.perf_counter(), float("nan")
    for e in range(epochs + 1):
        if e % every == 0 or e == epochs:
            tr_a, tr_c, share = scores(params, 0, n_train)
            he_a, he_c, _ = scores(params, n_train, n_seq)
            row = dict(epoch=e, train_agreement=float(tr_a), train_critical_agreement=float(tr_c),
                       heldout_agreement=float(he_a), heldout_critical_agreement=float(he_c),
                       critical_share=float(share), train_cross_entropy=ce, seconds=time.perf_counter() - t0)
            rows.append(row)
            log(f"  epoch {e:4d}  train {tr_a:.3f} (critical {tr_c:.3f})  held-out {he_a:.3f} "
                f"(critical {he_c:.3f})  cross-entropy {ce:.4f}  {row['seconds']:.0f} s")
        if e < epochs:
            params, opt, ce = epoch(params, opt, jax.random.fold_in(key, e))
            ce = float(ce)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="a distillation run directory")
    ap.add_argument("--seed-index", type=int, default=0)
    ap.add_argument("--segments", type=int, default=16)
    ap.add_argument("--heldout", type=float, default=0.25)
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--from-run", action="store_true", help="also fit from the run's own trained parameters")
    ap.add_argument("--sample", action="store_true", help="the student samples its actions (as in training)")
    ap.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                    help="config overrides of the fitted networks (e.g. policy.conflict_inputs=true), not of the data's student")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if not 0 < args.heldout < 1:
        ap.error(f"--heldout must be in (0, 1), got {args.heldout}")
    result = load_run(args.run)
    if not 0 <= args.seed_index < result.cfg.run.num_seeds:
        ap.error(f"--seed-index {args.seed_index}: {args.run} has {result.cfg.run.num_seeds} seed(s)")
    try:
        over = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in args.set)}
        result.cfg.override(over)
    except ValueError as e:             # a malformed KEY=VALUE or an unknown key (ConfigError is one)
        ap.error(f"--set: {e}")
    t0 = time.perf_counter()
    data = collect(result, args.seed_index, args.segments, greedy=not args.sample)
    crit = data["teacher_critical"]
    print(f"data: {crit.shape[1]} sequences x {crit.shape[0]} decisions from {args.run} (seed {args.seed_index}), "
          f"critical share {crit.mean():.3f}, {time.perf_counter() - t0:.0f} s")
    out = {"run": args.run, "seed_index": args.seed_index, "sequences": int(crit.shape[1]), "fits": {}}
    shown = "".join(f", {kv}" for kv in args.set)
    fits = [(f"hidden {h}{shown}", result.cfg.override({**over, "encoder.hidden": h}), None) for h in args.hidden]
    if args.from_run:
        own = jax.tree.map(lambda x: jnp.asarray(x[args.seed_index]), result.params)
        fits.append(("the run's parameters", result.cfg, own))
    for name, cfg, params in fits:
        print(f"{name}:")
        out["fits"][name] = fit(cfg, data, args.heldout, args.epochs, args.lr, args.batch, args.every,
                                jax.random.PRNGKey(7), params)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
        print(f"-> {args.json}")


if __name__ == "__main__":
    main()
