"""The training loop: done/reset alignment, variant wiring, frozen counterfactual, resume."""

import os
import warnings
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

import jaxnav
from jaxnav.learn import objectives, rollout as R
from jaxnav.learn.pretrain import Pretrainer
from jaxnav.learn.run import get_trainer
from jaxnav.learn.rundir import load_run
from jaxnav.learn.trainer import make_train
from jaxnav.learn.variants import flip_eligible, hide_states, manipulate_states
from tests.learn.conftest import tiny

pytestmark = pytest.mark.slow   # trains or compiles whole runs (see pyproject markers)



@pytest.fixture(scope="module")
def cf_params():
    cfg = tiny()
    return jax.jit(Pretrainer(cfg).init)(jax.random.PRNGKey(5)).params


@pytest.fixture(scope="module")
def full(cf_params):
    """Full method: trainer, runner, one update's outputs and the rollout it used."""
    cfg = tiny()
    tr = get_trainer(cfg)
    runner = jax.jit(lambda k: tr.init(k, cf_params))(jax.random.PRNGKey(0))
    new_runner, metrics = tr.update_fn()(runner)
    return cfg, tr, runner, new_runner, metrics


def _tree_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_full_method_update_is_finite_and_changes_params(full):
    cfg, tr, runner, new_runner, metrics = full
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())
    for k in ("tp_loss", "isi_loss", "trait_acc", "ade", "value_loss", "entropy"):
        assert k in metrics
    for group in ("actor", "critic", "aux"):
        assert not _tree_equal(runner.params[group], new_runner.params[group]), group
    assert int(new_runner.update) == 1
    # nothing in the runner is weak-typed: a runner restored from a checkpoint or given a
    # pre-trained inference network on the host has the same types, and the compiled chunk serves it
    weak = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_leaves_with_path(new_runner) if x.aval.weak_type]
    assert not weak, weak


def test_tp_loss_weight_scales_only_the_tp_term(full):
    """The separate supervised loss is ISI cross-entropy + tp_loss_weight x TP loss, both
    reported unweighted; the weight is read from the trainer's config."""
    from jaxnav.learn.trainer import Trainer

    cfg, tr, runner, _, _ = full

    @jax.jit
    def outputs(r):
        env_out, traj = tr._collect(r, jax.random.PRNGKey(3))
        traj, _, _, tgt, tmask = tr._targets(r, env_out, traj, jax.random.PRNGKey(4))
        return tr._aux_sequence(r.params["aux"], r.env["carry"]["aux"], traj), traj, tgt, tmask

    out, traj, tgt, tmask = outputs(runner)
    quarter = Trainer(cfg.override({"auxiliary.tp_loss_weight": 0.25}))
    t1, i1 = tr._aux_loss(out, traj, tgt, tmask)
    tq, iq = quarter._aux_loss(out, traj, tgt, tmask)
    for k in ("isi_loss", "tp_loss"):
        assert float(i1[k]) == float(iq[k]) and float(i1[k]) > 0, k
    np.testing.assert_allclose(float(t1), float(i1["isi_loss"] + i1["tp_loss"]), rtol=1e-6)
    np.testing.assert_allclose(float(tq), float(i1["isi_loss"] + 0.25 * i1["tp_loss"]), rtol=1e-6)


@pytest.mark.research
def test_aux_gradient_bench_splits_the_losses_by_head(full, cf_params):
    """research/aux_gradients.py: each head gets the gradient of its own loss only, the shared
    encoder both, and the norms and cosine are consistent with the summed gradient."""
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(__file__), "..", "..", "research", "aux_gradients.py")
    spec = importlib.util.spec_from_file_location("aux_gradients", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    cfg, tr, runner, _, _ = full
    shares = bench.gradient_shares(tr, runner.params, cf_params, jax.random.PRNGKey(11), num_envs=2)
    assert shares["isi"][0] > 0 and shares["isi"][1] == 0.0       # ISI head: its loss only
    assert shares["tp"][0] == 0.0 and shares["tp"][1] > 0          # TP head: its loss only
    assert shares["encoder"][0] > 0 and shares["encoder"][1] > 0   # the shared encoder: both
    assert -1.0 <= shares["encoder"][2] <= 1.0
    l_isi, l_tp = shares["losses"]
    assert l_isi > 0 and l_tp > 0
    # norms and cosine agree with the summed gradient: |g|^2 = |g_isi head|^2 + |g_tp head|^2
    # + |g_isi enc|^2 + |g_tp enc|^2 + 2 cos |g_isi enc| |g_tp enc|
    n_isi, n_tp, cos = shares["encoder"]
    want = shares["isi"][0] ** 2 + shares["tp"][1] ** 2 + n_isi ** 2 + n_tp ** 2 + 2 * cos * n_isi * n_tp
    assert set(shares) == {"encoder", "isi", "tp", "losses", "global"}
    np.testing.assert_allclose(shares["global"] ** 2, want, rtol=1e-4)


def test_counterfactual_predictor_stays_frozen_and_initialises_the_tp_head(full, cf_params):
    cfg, tr, runner, new_runner, _ = full
    assert _tree_equal(new_runner.cf_params, cf_params)
    assert _tree_equal(runner.params["aux"]["tp"], cf_params["head"])      # §VII-A initialisation
    assert not _tree_equal(new_runner.params["aux"]["tp"], cf_params["head"])


def test_rollout_done_reset_alignment(full):
    cfg, tr, runner, _, _ = full
    steps = 300     # longer than an episode (250 steps): every environment resets at least once
    env_out, traj = jax.jit(lambda r: R.rollout(cfg, tr.env, tr.networks, r.params, r.cf_params, tr.env_params,
                                               r.env, jax.random.PRNGKey(1), steps=steps))(runner)
    done, start = np.asarray(traj.done), np.asarray(traj.episode_start)
    assert done.any(axis=0).all()
    np.testing.assert_array_equal(start[1:], done[:-1])           # an episode starts right after a done
    assert start[0].all()                                         # the runner begins with fresh episodes
    reset, new = np.asarray(traj.slot_reset), np.asarray(traj.new_agent)
    np.testing.assert_array_equal(reset, new | start[..., None])
    np.testing.assert_array_equal(np.asarray(env_out["ob"].episode_start), done[-1])
    # the ground-truth states the ISI(a) policy reads are the labels of the same observation
    present = np.asarray(traj.vehicle_present)
    gt = np.concatenate([np.eye(2)[np.asarray(traj.trait)], np.eye(2)[np.asarray(traj.intention)]], -1)
    np.testing.assert_allclose(np.asarray(traj.states_in)[present], gt[present])
    # interactivity: zero on the ego row and empty slots, finite and non-negative elsewhere
    w = np.asarray(traj.interactivity)
    assert (w[..., 0] == 0).all() and (w >= 0).all() and np.isfinite(w).all()
    assert (w[np.asarray(traj.obs)[..., 6] == 0] == 0).all()


@struct.dataclass
class _Seq:
    obs: jax.Array
    episode_start: jax.Array
    interactivity: jax.Array


def test_policy_memory_restarts_exactly_at_episode_starts(full):
    """Hand-made sequence: an episode start at t=3 makes the outputs from t=3 on identical to a
    fresh run on the suffix, while without it they differ (the memory matters)."""
    cfg, tr, runner, _, _ = full
    T, B = 6, 2
    obs = np.asarray(runner.env["ob"].obs)[:B]
    rng = np.random.default_rng(0)
    seq = np.repeat(obs[None], T, 0).copy()
    seq[..., :4] += rng.normal(0, 2.0, seq[..., :4].shape) * (seq[..., 6:7] > 0)
    start = np.zeros((T, B), bool)
    start[0] = True
    start[3, 0] = True                          # env 0 starts a new episode at t=3, env 1 does not
    a = obs.shape[1]
    w = np.zeros((T, B, a), np.float32)
    states = jnp.zeros((T, B, cfg.world.n_vehicles, 4))
    carry0 = jax.tree.map(lambda x: x[:B], runner.env["carry"]["policy"])
    seq_j = _Seq(obs=jnp.asarray(seq), episode_start=jnp.asarray(start), interactivity=jnp.asarray(w))
    logits, values = tr._policy_sequence(runner.params, carry0, seq_j, states, None)
    suffix = _Seq(obs=jnp.asarray(seq[3:]), episode_start=jnp.asarray(np.ones((T - 3, B), bool) & start[3:] | (np.arange(T - 3) == 0)[:, None]),
                  interactivity=jnp.asarray(w[3:]))
    logits2, values2 = tr._policy_sequence(runner.params, carry0, suffix, states[3:], None)
    np.testing.assert_allclose(np.asarray(values[3:, 0]), np.asarray(values2[:, 0]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(logits[3:, 0]), np.asarray(logits2[:, 0]), rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(values[3:, 1]), np.asarray(values2[:, 1]), atol=1e-6)


def test_manipulation_flips_the_stated_fraction():
    n = 20000
    p_cons = jnp.where(jnp.arange(n) % 2 == 0, 0.9, 0.2)
    probs = jnp.stack([p_cons, 1 - p_cons, jnp.full(n, 0.5), jnp.full(n, 0.5)], -1)
    out = np.asarray(manipulate_states(probs, jax.random.PRNGKey(0), "cons2aggr", 0.5))
    was_cons = np.asarray(p_cons) >= 0.5
    flipped = out[:, 0] < 0.5
    assert abs(flipped[was_cons].mean() - 0.5) < 0.02
    np.testing.assert_array_equal(out[~was_cons], np.asarray(probs)[~was_cons])     # others untouched
    out = np.asarray(manipulate_states(probs, jax.random.PRNGKey(0), "aggr2cons", 0.5))
    became_cons = out[:, 0] >= 0.5
    assert abs(became_cons[~was_cons].mean() - 0.5) < 0.02 and became_cons[was_cons].all()
    np.testing.assert_allclose(out[:, :2].sum(-1), 1.0, rtol=1e-6)


def test_intention_flips_swap_only_the_intention_of_eligible_vehicles():
    n = 20000
    p_yield = jnp.where(jnp.arange(n) % 2 == 0, 0.8, 0.3)
    probs = jnp.stack([jnp.full(n, 0.6), jnp.full(n, 0.4), p_yield, 1 - p_yield], -1)
    was_yield = np.asarray(p_yield) >= 0.5
    for mode, eligible in (("yield2not", was_yield), ("not2yield", ~was_yield)):
        out = np.asarray(manipulate_states(probs, jax.random.PRNGKey(1), mode, 0.5))
        changed = out[:, 2] != np.asarray(probs)[:, 2]
        assert abs(changed[eligible].mean() - 0.5) < 0.02 and not changed[~eligible].any()
        np.testing.assert_allclose(out[changed, 2], np.asarray(probs)[changed, 3])      # swapped, not set
        np.testing.assert_array_equal(out[:, :2], np.asarray(probs)[:, :2])              # the trait untouched
        np.testing.assert_array_equal(np.asarray(flip_eligible(probs, mode)), eligible)
    # a one-hot ground truth (ISI(GT)) flips the same way
    gt = jnp.asarray([[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0]])
    out = np.asarray(manipulate_states(gt, jax.random.PRNGKey(0), "yield2not", 1.0))
    np.testing.assert_array_equal(out, [[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0]])


def test_hiding_draws_the_state_from_its_conditional():
    """hide_intention: P(yield) from the trait the policy reads (0.9 conservative, 0.1 aggressive;
    a 50/50 belief 0.5); hide_trait at p = 0.7: P(aggr. | yield) = 0.07 / 0.34, P(aggr. | not
    yield) = 0.63 / 0.66 (Bayes). The other state passes through untouched."""
    n = 40000
    cons = jnp.arange(n) % 4
    trait_p = jnp.where(cons == 0, 1.0, jnp.where(cons == 1, 0.0, 0.5))[:, None]
    states = jnp.concatenate([trait_p, 1 - trait_p, jnp.where(cons[:, None] == 3, 1.0, 0.0) * jnp.ones((n, 1)),
                              jnp.where(cons[:, None] == 3, 0.0, 1.0) * jnp.ones((n, 1))], -1)
    prior = (0.7, 0.9, 0.1)
    out = np.asarray(hide_states(states, jax.random.PRNGKey(3), "hide_intention", *prior))
    np.testing.assert_array_equal(out[:, :2], np.asarray(states)[:, :2])
    assert set(np.unique(out[:, 2])) == {0.0, 1.0} and np.all(out[:, 2] + out[:, 3] == 1.0)
    c = np.asarray(cons)
    for k, p_yield in ((0, 0.9), (1, 0.1), (2, 0.5)):
        assert abs(out[c == k, 2].mean() - p_yield) < 0.02
    out = np.asarray(hide_states(states, jax.random.PRNGKey(4), "hide_trait", *prior))
    np.testing.assert_array_equal(out[:, 2:], np.asarray(states)[:, 2:])
    yields = np.asarray(states)[:, 2] == 1.0
    assert abs(out[yields, 1].mean() - 0.07 / 0.34) < 0.02
    assert abs(out[~yields, 1].mean() - 0.63 / 0.66) < 0.02
    # the same key draws the same states (one draw per slot per scenario); "none" and the trait
    # flips are not hidings
    again = np.asarray(hide_states(states, jax.random.PRNGKey(4), "hide_trait", *prior))
    np.testing.assert_array_equal(out, again)
    for mode in ("none", "cons2aggr"):
        np.testing.assert_array_equal(np.asarray(hide_states(states, jax.random.PRNGKey(4), mode, *prior)),
                                      np.asarray(states))
    np.testing.assert_array_equal(np.asarray(manipulate_states(states, jax.random.PRNGKey(4), "hide_trait")),
                                  np.asarray(states))


def test_act_hides_the_true_intention_with_one_draw_per_episode():
    """ISI(GT) at test with ``hide_intention``: the policy reads the true trait and an intention
    drawn once per slot (the episode's manipulation key), whatever the step's key."""
    cfg = tiny(isi="gt", tp="none", interactivity=False)
    tr = get_trainer(cfg)
    runner = jax.jit(tr.init)(jax.random.PRNGKey(0))
    ob = jax.tree.map(lambda x: x[0], runner.env["ob"])
    carry = jax.tree.map(lambda x: x[0], runner.env["carry"])
    prior = R.state_prior(tr.env_params)
    def states(mode, k, mk):     # step keys k [K], episode keys mk [K] -> states read [K, N, 4]
        one = lambda k1, mk1: R.act(cfg, tr.networks, runner.params, {}, carry, ob, jax.random.PRNGKey(k1),
                                    phase="test", manipulate=mode, manipulate_key=jax.random.PRNGKey(mk1),
                                    prior=prior)[2]["states"]
        return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(k), jnp.asarray(mk)))

    true = states("none", [1], [9])[0]
    hidden = states("hide_intention", [1, 2] + [1] * 40, [9, 9] + list(range(40)))
    np.testing.assert_array_equal(hidden[0, :, :2], true[:, :2])
    np.testing.assert_array_equal(hidden[0], hidden[1])                        # another step key
    draws = hidden[2:, :, 2]
    assert 0 < draws.mean() < 1 and np.all(draws.std(0) > 0)        # the key draws, not the truth
    with pytest.raises(ValueError, match="prior"):
        R.act(cfg, tr.networks, runner.params, {}, carry, ob, jax.random.PRNGKey(1), phase="test",
              manipulate="hide_intention")


def test_act_true_states_gives_an_inferring_policy_the_truth(full, cf_params):
    """ISI(a) at test with ``true_states``: the policy reads the one-hot true states it read in
    training, not its inference, while the inference metrics still score the inference head."""
    cfg, tr, runner, _, _ = full
    ob = jax.tree.map(lambda x: x[0], runner.env["ob"])
    carry = jax.tree.map(lambda x: x[0], runner.env["carry"])

    def extras(phase, mode):
        return jax.jit(lambda: R.act(cfg, tr.networks, runner.params, cf_params, carry, ob, jax.random.PRNGKey(1),
                                     phase=phase, manipulate=mode)[2])()

    inferred, oracle, train = extras("test", "none"), extras("test", "true_states"), extras("train", "none")
    truth = np.concatenate([np.eye(2)[np.asarray(ob.trait)], np.eye(2)[np.asarray(ob.intention)]], -1)
    np.testing.assert_array_equal(np.asarray(oracle["states"]), truth)
    np.testing.assert_array_equal(np.asarray(oracle["states"]), np.asarray(train["states"]))
    assert not np.allclose(np.asarray(inferred["states"]), truth)           # the head's probabilities
    for k in ("trait_correct", "intention_correct", "trait_logits"):
        np.testing.assert_array_equal(np.asarray(oracle[k]), np.asarray(inferred[k]))


def test_p_aggressive_spread_gives_each_env_its_world():
    """``world.p_aggressive_spread``: environment i trains at p + spread * i / (num_envs - 1), in
    the reset and in the rollouts (p 0 -> 1 over two envs: every driver of env 0 conservative,
    every one of env 1 aggressive, spawns included), and in the counterfactual pre-training's
    environments; the other world numbers are shared."""
    # 40 decisions of 1 s: past the 25 s time limit, so env resets and fresh spawns are read too
    cfg = tiny(isi="none", tp="none", interactivity=False, num_envs=2, num_minibatches=1, p_aggressive_spread=1.0,
               env={"p_aggressive": 0.0}, rollout_len=40, decision_interval=10)
    worlds = R.training_worlds(cfg, cfg.env_params())
    np.testing.assert_allclose(np.asarray(worlds.p_aggressive), [0.0, 1.0])
    base = cfg.env_params()
    for name in ("p_yield_conservative", "vehicle_spawn_rate", "max_steps"):
        got = np.asarray(getattr(worlds, name))
        assert got.shape == (2,), name
        np.testing.assert_allclose(got, np.float32(getattr(base, name)), err_msg=name)
    assert R.training_worlds(cfg.override({"world.p_aggressive_spread": 0.0}), base) is base
    tr = get_trainer(cfg)
    runner = jax.jit(tr.init)(jax.random.PRNGKey(0))
    env_out, traj = jax.jit(tr._collect)(runner, jax.random.PRNGKey(1))
    assert np.asarray(traj.done).any(axis=0).all()                  # every env started a new episode
    # the counterfactual pre-training (no ego) draws its environments from the same range
    pt = Pretrainer(cfg.override({"counterfactual.num_envs": 2}))
    np.testing.assert_allclose(np.asarray(pt.env_params.p_aggressive), [0.0, 1.0])
    assert not np.asarray(pt.env_params.ego).any()
    n = cfg.world.n_vehicles
    for ob in (runner.env["ob"], env_out["ob"], jax.jit(pt.init)(jax.random.PRNGKey(2)).ob):
        trait, present = np.asarray(ob.trait), np.asarray(ob.obs[:, 1:1 + n, 6] > 0.5)
        assert present[0].any() and present[1].any()
        assert np.all(trait[0][present[0]] == 0) and np.all(trait[1][present[1]] == 1)
    assert float(Pretrainer(cfg.override({"world.p_aggressive_spread": 0.0})).env_params.p_aggressive) == 0.0
    # one lane of a p(Aggressive) sweep: the spread starts from that lane's p
    lanes = jax.vmap(lambda p: R.training_worlds(cfg.override({"world.p_aggressive_spread": 0.4}),
                                                 base.replace(p_aggressive=p)).p_aggressive)
    np.testing.assert_allclose(np.asarray(lanes(jnp.asarray([0.1, 0.5]))), [[0.1, 0.5], [0.5, 0.9]], atol=1e-6)


def test_make_train_is_pure_and_vmaps_over_seeds():
    # Base (the whole run is one program; the method's parts are the update's, tested above)
    cfg = tiny(isi="none", tp="none", interactivity=False, total_env_steps=4 * 8 * 2)
    train = make_train(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    runners, metrics = jax.jit(jax.vmap(train))(keys)
    assert np.asarray(runners.update).tolist() == [cfg.num_updates] * 2
    assert np.asarray(metrics["value_loss"]).shape == (2, cfg.num_updates)
    a = jax.tree.leaves(runners.params["actor"])[0]
    assert not np.allclose(a[0], a[1])        # different seeds, different params
    with pytest.raises(ValueError, match="counterfactual"):
        make_train(tiny())                    # the full method needs its pre-trained predictor


def test_resume_equals_uninterrupted(tmp_path):
    # with the inference network pre-trained supervised first (2 iterations of 2 x 4 decisions),
    # which the resumed run restores from its directory instead of training again
    cfg = tiny(num_seeds=2, total_env_steps=4 * 8 * 6, run_dir=str(tmp_path), name="straight",
               **{"inference_pretrain.env_steps": 2 * 2 * 4, "inference_pretrain.num_envs": 2,
                  "inference_pretrain.rollout_len": 4, "inference_pretrain.epochs": 1})
    straight = jaxnav.train(cfg, quiet=True)

    cfg2 = cfg.override({"run.name": "interrupted"})

    def stop_after_first(done, rows):
        if done == cfg.run.updates_per_chunk:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        jaxnav.train(cfg2, quiet=True, on_chunk=stop_after_first)
    afresh = load_run(str(tmp_path / "interrupted"))        # its first chunk: two updates from the start
    resumed = jaxnav.train(cfg2, quiet=True)
    assert _tree_equal(straight.params, resumed.params)
    assert len(resumed.metrics) == len(straight.metrics) == cfg.num_updates
    for r1, r2 in zip(straight.metrics, resumed.metrics):
        assert r1 == r2
    run = tmp_path / "interrupted"
    for f in ("config.yaml", "metrics.csv", "learning_curve.png", "counterfactual", "checkpoints", "isi_pretrain"):
        assert (run / f).exists(), f
    # a changed computation cannot silently resume into the same directory
    with pytest.raises(jaxnav.ConfigError, match="hidden"):
        jaxnav.train(cfg2.override({"encoder.hidden": 16}), quiet=True)

    # run.start_from: a fresh run whose seeds start from the finished run's networks (the same
    # compiled chunk); after two updates it is nearer its source than a run started afresh
    start = {"run.start_from": str(tmp_path / "straight"), "ppo.total_env_steps": 4 * 8 * 2}
    started = jaxnav.train(cfg.override({"run.name": "started", **start}), quiet=True)
    dist = lambda a: float(sum(np.sum((np.asarray(x) - np.asarray(y)) ** 2)
                               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(straight.params))))
    assert 0 < dist(started.params) < 0.5 * dist(afresh.params)      # ignored, it would equal afresh's
    assert cfg.override(start).label == cfg.label + " started from straight"
    for i, (bad, match) in enumerate((({"run.start_from": str(tmp_path / "nowhere")}, "run.start_from.*cannot load"),
                       ({"encoder.hidden": 16}, r"run.start_from.*do not fit.*parameter\(s\) differ"),
                       ({"run.num_seeds": 3}, "run.start_from.*has 2 seeds; this run trains 3"))):
        with pytest.raises(jaxnav.ConfigError, match=match):
            jaxnav.train(cfg.override({"run.name": f"refused{i}", **start, **bad}), quiet=True)


def test_decision_interval_truncation_bootstrap_and_schedules(cf_params):
    """k = 2 with 5-step episodes: decisions of 2, 2, 1 simulator steps, the last truncated
    with a bootstrap value; a privileged critic's values in the rollout are the loss's; a
    time-aware policy's clock reads 0, 2, 4 simulator steps into each episode and the loss
    replays it (without it the values differ); a collision budget's multiplier starts at 0,
    follows max(0, λ + lr (collisions / episodes − budget)) and prices a collision into the
    return; the entropy coefficient falls linearly; after the run's last update the linearly annealed rates
    are 0, so one more update leaves the params as they are. (One
    compiled program: the first segment's rollout, then the run's 3 updates and one more in a
    scan, which compiles the update once.)"""
    cfg = tiny(decision_interval=2, env={"max_steps": 5}, lr_schedule="linear", ent_schedule="linear",
               ent_coef=0.02, ent_coef_end=0.005, total_env_steps=4 * 8 * 2 * 3, privileged_critic=True,
               isi="c", time_input=True, lagrangian=True, collision_budget=0.25, lagrange_lr=2.0)
    # (isi c: its policy reads inferred states in training, its critic the true ones)
    assert cfg.num_updates == 3
    tr = get_trainer(cfg)

    def program(key):
        runner = tr.init(key, cf_params)
        _, traj = tr._collect(runner, jax.random.PRNGKey(1))
        # the values the loss recomputes on the rollout, with the privileged critic's true states and without
        carry0 = runner.env["carry"]["policy"]
        clock = R.policy_context(cfg, None, traj.elapsed)
        values = tr._policy_sequence(runner.params, carry0, traj, traj.states_in, clock)[1]
        blind = objectives.policy_sequence(tr.networks, tr.spec, runner.params, carry0, traj, traj.states_in, clock)[1]
        timeless = tr._policy_sequence(runner.params, carry0, traj, traj.states_in, jnp.zeros_like(clock))[1]
        # a collision at decision 1 of environment 0, priced at 1.5 and at 0
        crash = traj.replace(collision=traj.collision.at[1, 0].set(True))
        env_out = runner.env        # the value after the segment is not what is compared
        priced = [tr._targets(runner, env_out, crash, jax.random.PRNGKey(2), jnp.asarray(p))[2] for p in (1.5, 0.0)]
        step = lambda r, _: (lambda out: (out[0], (out[1], out[0].params)))(tr.update(r, None))
        _, (metrics, params) = jax.lax.scan(step, runner, None, length=cfg.num_updates + 1)
        return runner.params, traj, metrics, params, values, blind, timeless, priced

    start, traj, metrics, params, values, blind, timeless, priced = jax.jit(program)(jax.random.PRNGKey(0))
    # a privileged critic reads the true states in the rollout and in the loss alike
    np.testing.assert_allclose(np.asarray(values), np.asarray(traj.value), rtol=1e-4, atol=1e-5)
    assert not np.allclose(np.asarray(blind), np.asarray(traj.value), atol=1e-4)
    steps = np.asarray(traj.sim_steps)[:, 0]
    np.testing.assert_array_equal(steps[:6], [2, 2, 1, 2, 2, 1])
    np.testing.assert_array_equal(np.asarray(traj.elapsed)[:6, 0], [0, 2, 4, 0, 2, 4])
    assert np.abs(np.asarray(timeless) - np.asarray(traj.value)).max() > 1e-4
    trunc = np.asarray(traj.truncated) & ~(np.asarray(traj.goal) | np.asarray(traj.collision))
    np.testing.assert_array_equal(np.asarray(traj.truncated), trunc)
    np.testing.assert_array_equal(trunc[:, 0], steps == 1)
    fv = np.asarray(traj.final_value)
    assert (fv[~trunc] == 0).all() and (fv[trunc] != 0).all() and np.isfinite(fv).all()

    lam = np.asarray(metrics["lagrange_multiplier"])
    rate = np.asarray(metrics["collisions"]) / np.maximum(np.asarray(metrics["episodes"]), 1)
    assert lam[0] == 0
    np.testing.assert_allclose(lam[1:], np.maximum(0, lam[:-1] + 2.0 * (rate[:-1] - 0.25)), rtol=1e-6)
    for price, coll, eps, after in ((0.5, 3, 4, 1.5), (0.5, 1, 10, 0.2), (0.1, 0, 10, 0.0), (0.7, 0, 0, 0.7)):
        got = tr.next_price(jnp.asarray(price), {"collisions": jnp.asarray(coll, jnp.float32),
                                                 "episodes": jnp.asarray(eps, jnp.float32)})
        np.testing.assert_allclose(float(got), after, rtol=1e-6, atol=1e-7)
    diff = np.asarray(priced[0]) - np.asarray(priced[1])          # the returns, priced minus free
    gl = cfg.gamma_step ** 2 * cfg.gae_lambda                      # one decision back: k = 2 steps of γ, λ
    np.testing.assert_allclose(diff[:2, 0], [-1.5 * gl, -1.5], rtol=1e-5)
    assert (diff[2:, 0] == 0).all() and (diff[:, 1:] == 0).all()
    at = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    end, after = at(params, cfg.num_updates - 1), at(params, cfg.num_updates)
    moved = lambda a, b: max(float(np.abs(np.asarray(x) - np.asarray(y)).max())
                             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    trained = moved(end["actor"], start["actor"])
    assert trained > 1e-4                                   # the run's updates did move the policy
    for g in ("actor", "critic", "aux"):                    # a rate of 0 leaves them (float rounding)
        assert moved(after[g], end[g]) < 1e-6 * trained, g


def test_isi_pretrained_networks_replace_every_lane_of_their_group(cf_params):
    from jaxnav.learn.reader import with_pretrained_isi

    tr = get_trainer(tiny())
    runner = tr.init_seeds(jax.random.split(jax.random.PRNGKey(0), 4), cf_params)    # 2 groups x 2 seeds
    one = jax.tree.map(lambda x: np.asarray(x)[0], runner.params["aux"])
    groups = [{p: jax.tree.map(lambda x, g=g: x + 1.0 + g, one[p]) for p in ("encoder", "isi")} for g in range(2)]
    out = with_pretrained_isi(tr, runner, groups, seeds=2)
    for lane in range(4):
        for part in ("encoder", "isi"):
            got = jax.tree.map(lambda x: np.asarray(x)[lane], out.params["aux"][part])
            assert _tree_equal(got, groups[lane // 2][part])
    # the rest of the runner is untouched: the TP head, the policy, Adam's state, the environments
    assert _tree_equal(out.params["aux"]["tp"], runner.params["aux"]["tp"])
    assert _tree_equal(out.params["actor"], runner.params["actor"])
    assert _tree_equal(out.opt_state, runner.opt_state) and _tree_equal(out.env, runner.env)


def test_inference_pretrain_from_run_starts_the_run_from_a_finished_supervised_run(tmp_path):
    """``inference_pretrain.from_run``: the run's inference network (every seed lane) starts as the saved
    supervised run's; a directory that does not fit is refused, naming why, before any
    pre-training."""
    import shutil

    from jaxnav.learn.identify import IdentifyConfig, train_isi
    from jaxnav.learn.reader import isi_from_run

    # the computation of test_resume_equals_uninterrupted's runs: one compiled chunk serves both
    cfg = tiny(num_seeds=2, run_dir=str(tmp_path), name="from_saved")
    env = get_trainer(cfg).env
    icfg = IdentifyConfig(encoder=cfg.encoder, num_envs=2, rollout_len=6, iterations=2, epochs=1,
                          observe_every=cfg.policy.decision_interval)
    d = str(tmp_path / "identify")
    saved, _ = train_isi(env, cfg.env_params(), icfg, chunk_iterations=1, checkpoint_dir=d)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # the run's own world: no warning
        restored, got_cfg = isi_from_run(cfg.override({"inference_pretrain.from_run": d}), env)
    assert got_cfg == icfg and _tree_equal(restored, saved)
    # another world, or a range of worlds, is allowed but named
    p = float(cfg.env_params().p_aggressive)
    with pytest.warns(UserWarning, match=rf"another world.*p_aggressive: saved {p!r}, now 0\.25\b"):
        other_world, _ = isi_from_run(cfg.override({"inference_pretrain.from_run": d, "world.env": {**cfg.world.env, "p_aggressive": 0.25}}), env)
    assert _tree_equal(other_world, saved)
    with pytest.warns(UserWarning, match=r"trains over p_aggressive .*world\.p_aggressive_spread"):
        isi_from_run(cfg.override({"inference_pretrain.from_run": d, "world.p_aggressive_spread": 0.2}), env)

    run = jaxnav.train(cfg.override({"inference_pretrain.from_run": d}), quiet=True)
    fresh = jaxnav.train(cfg.override({"run.name": "fresh"}), quiet=True)
    # each of the run's Adam steps moves a weight by at most ~lr (|m/sqrt(v)| <= 1.05 for the
    # first ten steps), so a network that started as the saved one is within steps x lr of it
    steps = cfg.num_updates * cfg.auxiliary.epochs * cfg.ppo.num_minibatches
    bound = 1.1 * steps * cfg.auxiliary.lr
    assert steps <= 10
    for lane in range(2):
        for part in ("encoder", "isi"):
            got = jax.tree.map(lambda x: np.asarray(x)[lane], run.params["aux"][part])
            base = jax.tree.map(lambda x: np.asarray(x)[lane], fresh.params["aux"][part])
            far = max(float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(base), jax.tree.leaves(saved[part])))
            near = max(float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(saved[part])))
            assert near <= bound < 0.1 * far, (lane, part, near, bound, far)

    # what does not fit is a ConfigError naming it
    with pytest.raises(jaxnav.ConfigError, match="hidden: saved 8, the run's 16"):
        isi_from_run(cfg.override({"inference_pretrain.from_run": d, "encoder.hidden": 16}), env)
    k = cfg.policy.decision_interval
    with pytest.raises(jaxnav.ConfigError, match=f"observe_every: saved {k}, the run's {k + 1}"):
        isi_from_run(cfg.override({"inference_pretrain.from_run": d, "policy.decision_interval": k + 1}), env)
    with pytest.raises(jaxnav.ConfigError, match="holds no supervised identifiability run"):
        isi_from_run(cfg.override({"inference_pretrain.from_run": str(tmp_path / "nowhere")}), env)
    unfinished = str(tmp_path / "unfinished")
    shutil.copytree(d, unfinished)
    shutil.rmtree(os.path.join(unfinished, "2"))
    with pytest.raises(jaxnav.ConfigError, match="has not finished: 1 of 2 iterations"):
        isi_from_run(cfg.override({"inference_pretrain.from_run": unfinished}), env)
    other = jaxnav.make("t_junction", n_vehicles=4, n_pedestrians=2)
    with pytest.raises(jaxnav.ConfigError, match="layout"):
        isi_from_run(cfg.override({"inference_pretrain.from_run": d}), other)
    # refused before the counterfactual pre-training starts
    with pytest.raises(jaxnav.ConfigError, match="inference_pretrain.from_run"):
        jaxnav.train(cfg.override({"run.name": "refused", "inference_pretrain.from_run": unfinished}), quiet=True)
    assert not (tmp_path / "refused" / "counterfactual").exists()
    # resuming (here: the finished run) restores it without reading the source again
    os.rename(d, str(tmp_path / "moved"))
    again = jaxnav.train(cfg.override({"inference_pretrain.from_run": d}), quiet=True)
    assert _tree_equal(again.params, run.params)


@pytest.mark.parametrize("isi, epochs, aux_epochs", [("b", 3, 1), ("a", 3, 2)])
def test_linear_schedule_spans_the_steps_each_group_takes(isi, epochs, aux_epochs):
    """With ``lr_schedule: linear`` every optimiser group's rate reaches 0 exactly after the
    steps the run gives it: a shared encoder's auxiliary params step with each policy minibatch
    (update_epochs x num_minibatches per update), a separate encoder's in its own
    auxiliary.epochs x num_minibatches passes. Read off Adam on a constant unit gradient, whose
    step is the rate itself (up to eps)."""
    cfg = tiny(isi=isi, tp="none", interactivity=False, lr_schedule="linear", update_epochs=epochs,
               **{"auxiliary.epochs": aux_epochs})
    tr = jaxnav.learn.trainer.Trainer(cfg)
    per_update = {"actor": epochs * 2, "aux": (epochs if isi == "b" else aux_epochs) * 2}   # 2 minibatches
    for group, lr in (("actor", cfg.ppo.lr_policy), ("aux", cfg.auxiliary.lr)):
        tx, total = tr.txs[group], cfg.num_updates * per_update[group]
        x, state = jnp.zeros(()), tr.txs[group].init(jnp.zeros(()))
        steps = []
        for _ in range(total + 1):
            upd, state = tx.update(jnp.ones(()), state, x)
            steps.append(-float(upd))
        np.testing.assert_allclose(steps[:total], lr * (1 - np.arange(total) / total), rtol=1e-3)
        assert steps[total] == 0.0, (group, steps)
