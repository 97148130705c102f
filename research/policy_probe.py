"""What does a trained policy's memory know of the drivers' intentions? A linear probe.

    python research/policy_probe.py --run runs/<name> [--episodes 512] [--p-aggressive 0.5] [--seed 0]

Drives the run's greedy test policy (seed ``--seed``) on the fixed evaluation scenarios
(:func:`jaxnav.evaluate.scenario_keys`) and records, at every decision before the ego commits
(its front less than 0.5 m past its stop line) and before the episode's first end, the policy's
LSTM state (actor and critic ``(c, h)``, ``4 x hidden`` features) and the true intention of the
*first coming* driver of each crossing lane (the active driver whose front is nearest before the
lane's ego conflict point, within the 40 m courtesy range). A logistic regression on the first
70 % of the scenarios predicts each lane's intention on the other 30 %. Beside it, on the same
decisions: the majority guess, and the same probe on

* the policy's memory with the run's network at its *initial* parameters (``init``: what an
  untrained recurrent net's state carries by itself), and
* that driver's own observed motion (``motion``: its speed now and at the 3 previous decisions
  and its distance to the conflict point; the ego's distance to its line and speed).

Prints, per lane, held-out accuracy of each probe. A trained policy that reads the intentions
from the drivers' motion (the courtesy slow-down) has them in its memory above ``init``.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

LANES = (("east lane", 0), ("west lane", 1))
HISTORY = 4        # decisions of the driver's speed the motion probe reads (now and 3 before)


def logistic_probe(x_train, y_train, x_test, y_test, l2: float = 1e-2, iterations: int = 60):
    """Held-out accuracy of an L2-regularised logistic regression (Newton's method on
    standardised features with a bias). ``x`` float ``[n, d]``, ``y`` in {0, 1} ``[n]``."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    prep = lambda x: np.concatenate([(x - mu) / sd, np.ones((len(x), 1))], 1)
    a, b = prep(x_train), prep(x_test)
    w = np.zeros(a.shape[1])
    reg = l2 * np.eye(a.shape[1])
    reg[-1, -1] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(a @ w, -30, 30)))
        grad = a.T @ (p - y_train) / len(a) + reg @ w
        hess = (a * (p * (1 - p))[:, None]).T @ a / len(a) + reg
        w = w - np.linalg.solve(hess, grad)
    return float(np.mean(((b @ w) > 0).astype(int) == y_test))


def collect(run_dir, episodes, p_aggressive, seed):
    """Per-decision records ``dict`` of numpy arrays ``[B, T, ...]`` (see module doc): the trained
    policy acts; the same network at its initial parameters reads the same observations beside
    it (its actions unused), so both memories are recorded on the same decisions."""
    import jax
    import jax.numpy as jnp

    from jaxnav.evaluate import scenario_keys
    from jaxnav.sim.scenarios import scenario_reset_keys, scenario_step_keys
    from jaxnav.evaluate.api import load
    from jaxnav.learn import rollout as R
    from jaxnav.learn.trainer import Trainer
    from jaxnav.sim import driver
    from jaxnav.sim import drivers as D
    from jaxnav.sim import ego as E
    from jaxnav.sim import layout as L

    result = load(run_dir)
    cfg = result.cfg
    trainer = Trainer(cfg)
    env, nw = trainer.env, trainer.networks
    params = result.seed_params(seed)
    init = trainer.init_params(jax.random.PRNGKey(seed), result.cf_params)
    env_params = env.default_params.replace(p_aggressive=float(p_aggressive))
    lanes = env._lanes(0)
    keys = scenario_keys(episodes)
    policy = R.make_policy(cfg, nw, params, result.cf_params, phase="test", greedy=True)
    listener = R.make_policy(cfg, nw, init, result.cf_params, phase="test", greedy=True)

    def with_memory(carry, ob, key):
        trained, untrained = carry
        memory = (trained["policy"], untrained["policy"])        # the states the nets act from
        trained, action, extras = policy(trained, ob, key)
        untrained, _, _ = listener(untrained, ob, key)
        return (trained, untrained), action, {**extras, "memory": memory}

    def record(ob, action, ex, res):
        st = ob.state
        veh = st.vehicles
        front = veh.s + D.HALF_LEN
        before = veh.active & ~lanes["vertical"] & (front < lanes["ego_conflict_s"]) \
            & (front > lanes["ego_conflict_s"] - L.COURTESY_RANGE)
        out = {}
        for name, lane in LANES:
            cand = before & (lanes["lane"] == lane)
            idx = jnp.argmax(jnp.where(cand, front, -jnp.inf))
            out[name] = dict(valid=cand.any(), intention=veh.intention[idx],
                             to_conflict=lanes["ego_conflict_s"][idx] - front[idx], slot=idx)
        feats = lambda m: jnp.concatenate([m["actor"][0], m["actor"][1], m["critic"][0], m["critic"][1]])
        ego_to_line = L.EGO_STOP_S - (st.ego.s + E.HALF_LEN)
        return dict(memory=feats(ex["memory"][0]), init_memory=feats(ex["memory"][1]), lanes=out,
                    committed=st.ego.s > L.EGO_COMMIT_S, done=res.done, ego=jnp.stack([ego_to_line, st.ego.v]),
                    speeds=veh.v)

    def run(ks):
        state, ob = driver.reset(env, scenario_reset_keys(ks), env_params)
        carry = jax.vmap(lambda _: R.initial_carry(cfg, nw, env.num_agents))(jnp.arange(ks.shape[0]))
        carry = (carry, carry)
        step_keys = scenario_step_keys(ks, -(-int(env_params.max_steps) // cfg.policy.decision_interval))
        return driver.drive(env, with_memory, env_params, state, ob, carry, step_keys, record=record,
                            privileged=True, decision_interval=cfg.policy.decision_interval)[1]

    out = jax.jit(run)(keys)
    return jax.tree.map(lambda x: np.swapaxes(np.asarray(x), 0, 1), out)          # [B, T, ...]


def probe_table(trained, train_frac=0.7):
    """``{lane: {probe: accuracy, "decisions": n, "majority": acc}}`` from :func:`collect`'s
    records; probes fit on the first ``train_frac`` of the scenarios, scored on the rest."""
    b = trained["done"].shape[0]
    alive = np.cumsum(np.cumsum(trained["done"], 1), 1) <= 1          # up to the first end
    ok = alive & ~trained["committed"]
    split = np.arange(b) < int(round(train_frac * b))
    res = {}
    for name, _ in LANES:
        ln = trained["lanes"][name]
        mask = ok & ln["valid"]
        y = ln["intention"].astype(int)
        slot = ln["slot"]
        # that slot's speed now and k decisions before (only t >= HISTORY is used)
        hist = [np.take_along_axis(np.roll(trained["speeds"], k, axis=1), slot[..., None], 2)[..., 0]
                for k in range(HISTORY)]
        motion = np.stack(hist + [ln["to_conflict"], trained["ego"][..., 0], trained["ego"][..., 1]], -1)
        tr, te = mask & split[:, None], mask & ~split[:, None]
        tr[:, :HISTORY] = te[:, :HISTORY] = False
        row = {"decisions": int(te.sum()), "majority": float(max(y[te].mean(), 1 - y[te].mean()))}
        for probe, x in (("trained memory", trained["memory"]), ("init memory", trained["init_memory"]),
                         ("motion", motion)):
            row[probe] = logistic_probe(x[tr], y[tr], x[te], y[te])
        res[name] = row
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True)
    ap.add_argument("--episodes", type=int, default=512)
    ap.add_argument("--p-aggressive", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if not 0.0 <= args.p_aggressive <= 1.0:
        raise SystemExit(f"--p-aggressive must be a probability in [0, 1], got {args.p_aggressive}")
    res = probe_table(collect(args.run, args.episodes, args.p_aggressive, args.seed))
    print(f"{args.run}, seed {args.seed}: {args.episodes} scenarios at p = {args.p_aggressive}, decisions before the "
          "ego commits; intention of each crossing lane's first coming driver (held-out 30 % of the scenarios)")
    print(f"{'lane':10s} {'decisions':>9s} {'majority':>9s} {'trained memory':>15s} {'init memory':>12s} {'motion':>8s}")
    for name, row in res.items():
        print(f"{name:10s} {row['decisions']:9d} {row['majority']:9.3f} {row['trained memory']:15.3f} "
              f"{row['init memory']:12.3f} {row['motion']:8.3f}")


if __name__ == "__main__":
    main()
