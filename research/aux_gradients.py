"""Who trains the shared encoder of the supervised heads: the gradient of the ISI cross-entropy
against that of the (interactivity-weighted) TP loss, per parameter group, at a trained run's
parameters on rollouts of its own policy.

    python research/aux_gradients.py --run runs/default [--step N] [--seed 0] [--envs 64] [tp_loss_weight=W ...]

One warm-up segment fills the intersections with traffic, then on the next segment (the run's
``num_envs`` x ``rollout_len`` decisions, or ``--envs`` environments) it prints both losses,
each group's gradient norm under each loss (``encoder`` is shared, ``isi`` / ``tp`` are the
heads), their ratio and cosine, and the global norm the optimiser clips to ``max_grad_norm``.
The TP gradient is shown at the run's own ``tp_loss_weight`` (``key=value`` overrides it, to
see what another weight would do to the same parameters: the loss is linear in the weight, so
its gradient is the unweighted one times it). Separate-encoder methods with both
heads only (``isi: a`` / ``c`` / ``d`` with ``tp``).

Measured on a trained default full method (``--envs 32``): the TP gradient on the encoder is 43x
the ISI gradient and points slightly against it (cosine -0.24; -0.18 and 40x over all 64
environments) — the encoder learns to predict trajectories, and the inference head reads what
that leaves (results/measurements.md).
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import optax

from jaxnav.checkpoint import CheckpointError
from jaxnav.learn import run as RUN
from jaxnav.learn.trainer import Trainer  # noqa: F401  (the type of gradient_shares' trainer)


def gradient_shares(trainer: Trainer, params: dict, cf_params, key, num_envs: int | None = None,
                    tp_loss_weight: float | None = None) -> dict:
    """Per aux parameter group: ``{group: (|g_isi|, |g_tp|, cosine)}`` with the TP gradient at
    ``tp_loss_weight`` (default the trainer's), plus ``"losses"`` (ISI, TP unweighted) and
    ``"global"`` (the norm of the summed gradient, before clipping), for ``params`` (one seed)
    on a fresh segment after a warm-up segment of the trainer's own rollouts."""
    w = trainer.cfg.auxiliary.tp_loss_weight if tp_loss_weight is None else tp_loss_weight
    k_init, k_warm, k_roll, k_last = jax.random.split(key, 4)
    runner = trainer.init(k_init, cf_params)
    runner = runner.replace(params=params)
    env_out, _ = trainer._collect(runner, k_warm)
    runner = runner.replace(env=env_out)
    carry0 = runner.env["carry"]
    env_out, traj = trainer._collect(runner, k_roll)
    traj, _, _, tgt, tmask = trainer._targets(runner, env_out, traj, k_last)
    if num_envs is not None:
        cut = lambda x: x[:, :num_envs]
        traj, tgt, tmask = jax.tree.map(cut, traj), cut(tgt), cut(tmask)
        carry0 = jax.tree.map(lambda x: x[:num_envs], carry0)

    def parts(aux_p):
        _, info = trainer._aux_loss(trainer._aux_sequence(aux_p, carry0["aux"], traj), traj, tgt, tmask)
        return info["isi_loss"], info["tp_loss"]        # both unweighted

    @jax.jit
    def losses_and_grads(aux_p):
        # one forward pass, one backward pass per loss
        (l_isi, l_tp), pullback = jax.vjp(parts, aux_p)
        one = jnp.ones((), l_isi.dtype)
        return (l_isi, l_tp), pullback((one, 0.0 * one))[0], pullback((0.0 * one, one))[0]

    p = params["aux"]
    (l_isi, l_tp), g_isi, g_tp = losses_and_grads(p)
    g_tp = jax.tree.map(lambda g: w * g, g_tp)
    out = {"losses": (float(l_isi), float(l_tp))}
    for name in p:
        na, nb = float(optax.tree.norm(g_isi[name])), float(optax.tree.norm(g_tp[name]))
        out[name] = (na, nb, float(optax.tree.vdot(g_isi[name], g_tp[name])) / max(na * nb, 1e-12))
    out["global"] = float(optax.tree.norm(jax.tree.map(jnp.add, g_isi, g_tp)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a run directory (train.py's runs/NAME)")
    ap.add_argument("--step", type=int, default=None, help="checkpoint (update count); default the newest")
    ap.add_argument("--seed", type=int, default=0, help="which seed lane of the run")
    ap.add_argument("--envs", type=int, default=None, help="environments of the segment measured (default all)")
    ap.add_argument("--key", type=int, default=7, help="PRNG seed of the measured rollouts")
    ap.add_argument("overrides", nargs="*", help="key=value: tp_loss_weight only")
    args = ap.parse_args(argv)
    over = {}
    for item in args.overrides:
        k, sep, v = item.partition("=")
        if not sep or k != "tp_loss_weight":
            ap.error(f"only tp_loss_weight=W may be overridden, got {item!r}")
        try:
            over[k] = float(v)
        except ValueError:
            ap.error(f"tp_loss_weight must be a number, got {v!r}")
        if over[k] < 0:
            ap.error(f"tp_loss_weight must be >= 0, got {over[k]!r}")
    try:
        res = RUN.load_run(args.run, step=args.step)
    except CheckpointError as e:
        ap.error(str(e))
    cfg = res.cfg
    if not (cfg.spec.isi_head and cfg.spec.separate_aux_update and cfg.method.tp != "none"):
        ap.error(f"{args.run} trains no separate encoder shared by an ISI and a TP head "
                 f"(isi {cfg.method.isi!r}, tp {cfg.method.tp!r})")
    if not 0 <= args.seed < cfg.run.num_seeds:
        ap.error(f"--seed {args.seed}: the run has {cfg.run.num_seeds} seed lane(s)")
    if args.envs is not None and not 1 <= args.envs <= cfg.ppo.num_envs:
        ap.error(f"--envs {args.envs}: must lie in 1..{cfg.ppo.num_envs}")
    w = over.get("tp_loss_weight", cfg.auxiliary.tp_loss_weight)
    shares = gradient_shares(RUN.get_trainer(cfg), res.seed_params(args.seed), res.cf_params,
                             jax.random.PRNGKey(args.key), args.envs, tp_loss_weight=w)
    l_isi, l_tp = shares.pop("losses")
    glob = shares.pop("global")
    print(f"{args.run} (update {res.step}, seed {args.seed}), tp_loss_weight {w:g}")
    print(f"  losses: ISI cross-entropy {l_isi:.4f}, TP {l_tp:.4f} (x{w:g} in the sum)")
    print(f"  {'group':10s} {'|g_isi|':>9s} {'|g_tp|':>9s} {'tp/isi':>8s} {'cosine':>7s}")
    for name, (na, nb, cos) in shares.items():
        ratio = f"{nb / na:8.2f}" if na > 0 else "       -"
        print(f"  {name:10s} {na:9.4f} {nb:9.4f} {ratio} {cos:+7.3f}")
    print(f"  global norm of the sum {glob:.3f}, clipped to max_grad_norm {cfg.ppo.max_grad_norm:g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
