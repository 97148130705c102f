"""On-policy distillation (method.algo: distill): the loss by hand, the mixing schedule, the
DAgger rollout policy, the recorded teacher labels and the config checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.config import ConfigError
from jaxnav.learn import distill, losses
from jaxnav.learn import rollout as R
from jaxnav.learn.rundir import get_trainer
from jaxnav.policies import belief
from tests.learn.conftest import TINY

BASE = {**TINY, "method.algo": "distill", "method.isi": "none", "method.tp": "none", "method.interactivity": False,
        "ppo.total_env_steps": 4 * 8 * 8, "distill.horizon_s": 1.0}


def test_distill_loss_is_the_cross_entropy_to_the_teacher():
    logits = jnp.asarray([[2.0, 0.0, -1.0], [0.0, 0.0, 3.0]])
    teacher = jnp.asarray([0, 1])
    loss, info = losses.distill_actor_loss(logits, teacher, ent_coef=0.0)
    ce_first = -(2.0 - np.log(np.exp([2.0, 0.0, -1.0]).sum()))        # teacher action 0
    ce_second = -(0.0 - np.log(np.exp([0.0, 0.0, 3.0]).sum()))        # teacher action 1
    by_hand = (ce_first + ce_second) / 2
    assert float(loss) == pytest.approx(by_hand, rel=1e-6) and float(info["pg_loss"]) == pytest.approx(by_hand, rel=1e-6)
    assert float(info["teacher_agreement"]) == 0.5
    with_ent, _ = losses.distill_actor_loss(logits, teacher, ent_coef=0.1)
    assert float(with_ent) == pytest.approx(by_hand - 0.1 * float(info["entropy"]), rel=1e-6)


def test_critical_decisions_weigh_critical_weight_times_the_others():
    logits = jnp.asarray([[2.0, 0.0, -1.0], [0.0, 0.0, 3.0], [1.0, 0.0, 0.0]])
    teacher = jnp.asarray([0, 1, 2])
    critical = jnp.asarray([True, False, True])
    ce = [-(row[a] - np.log(np.exp(row).sum())) for row, a in zip(np.asarray(logits), [0, 1, 2])]
    loss, info = losses.distill_actor_loss(logits, teacher, 0.0, critical, critical_weight=4.0)
    assert float(loss) == pytest.approx((4 * ce[0] + ce[1] + 4 * ce[2]) / 9, rel=1e-6)
    assert float(info["critical_share"]) == pytest.approx(2 / 3)
    assert float(info["critical_agreement"]) == 0.5            # the first critical step agrees, the third not
    assert float(info["teacher_agreement"]) == pytest.approx(1 / 3)
    plain, _ = losses.distill_actor_loss(logits, teacher, 0.0)
    even, _ = losses.distill_actor_loss(logits, teacher, 0.0, critical, critical_weight=1.0)
    assert float(even) == pytest.approx(float(plain), rel=1e-6) == pytest.approx(np.mean(ce), rel=1e-6)
    _, none = losses.distill_actor_loss(logits, teacher, 0.0, jnp.zeros(3, bool), critical_weight=4.0)
    assert float(none["critical_share"]) == 0.0 and float(none["critical_agreement"]) == 0.0
    ok = jnp.asarray([True, True, False, False])
    assert np.asarray(distill.critical({"go_ok": ok, "hold_ok": jnp.asarray([True, False, True, False])})).tolist() \
        == [False, True, True, False]


def test_mixing_falls_linearly_to_zero_over_the_stated_fraction():
    cfg = jaxnav.load_config(overrides={**BASE, "distill.beta0": 0.8, "distill.beta_fraction": 0.5})
    assert cfg.num_updates == 8
    betas = [float(distill.mixing_probability(cfg, jnp.asarray(u))) for u in range(6)]
    np.testing.assert_allclose(betas, [0.8, 0.6, 0.4, 0.2, 0.0, 0.0], atol=1e-6)


def test_dagger_policy_executes_the_teacher_with_probability_beta():
    student = lambda c, ob, k: (c + 1, jnp.asarray(2, jnp.int32), {"logits": jnp.log(jnp.asarray([0.2, 0.3, 0.5]))})
    teacher = lambda c, ob, k: (c, jnp.asarray(0, jnp.int32), {"go_ok": jnp.asarray(False), "hold_ok": jnp.asarray(True)})
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    for beta, share in ((1.0, 1.0), (0.0, 0.0), (0.3, 0.3)):
        policy = distill.dagger_policy(student, teacher, jnp.asarray(beta))
        carry, action, ex = jax.vmap(lambda k: policy(jnp.int32(0), None, k))(keys)
        assert (np.asarray(carry) == 1).all() and (np.asarray(ex["teacher_action"]) == 0).all()
        assert np.asarray(ex["teacher_critical"]).all()                # holding alone is safe: critical
        taught = np.asarray(action) == 0
        assert abs(taught.mean() - share) < 0.03
        np.testing.assert_allclose(np.asarray(ex["logp"]), np.where(taught, np.log(0.2), np.log(0.5)), rtol=1e-5)


@pytest.fixture(scope="module")
def trainer_and_runner():
    # with DAgger's aggregation (two earlier segments kept): the chunk below fits 3 segments per update
    cfg = jaxnav.load_config(overrides={**BASE, "distill.replay_segments": 3})
    tr = get_trainer(cfg)
    return cfg, tr, tr.init(jax.random.PRNGKey(0))


def test_rollouts_record_the_planners_labels(trainer_and_runner):
    cfg, tr, runner = trainer_and_runner
    roll = jax.jit(lambda r, k, beta: tr._collect(r, k, None, beta)[1])
    told = roll(runner, jax.random.PRNGKey(1), jnp.asarray(1.0))
    np.testing.assert_array_equal(np.asarray(told.action), np.asarray(told.teacher_action))   # beta 1: the teacher drives
    own = roll(runner, jax.random.PRNGKey(1), jnp.asarray(0.0))
    acts = np.asarray(own.action)
    assert set(np.unique(np.asarray(own.teacher_action))) <= {0, 1, 2}
    assert (acts != np.asarray(own.teacher_action)).any()         # an untrained student disagrees somewhere
    assert own.teacher_critical.dtype == bool and own.teacher_critical.shape == own.action.shape
    assert set(runner.env) == {"env_state", "ob", "carry", "replay"}   # the informed teacher keeps no memory
    b, t = cfg.ppo.num_envs, cfg.ppo.rollout_len
    assert runner.env["replay"]["data"][0].obs.shape == (b, 2, t) + own.obs.shape[2:]
    runner2, metrics = tr.chunk(runner)
    assert np.asarray(metrics["beta"]).tolist() == [1.0, 0.5]       # 8 updates, a quarter of them mixed
    for k in ("teacher_agreement", "critical_share", "critical_agreement"):
        assert 0.0 <= float(np.asarray(metrics[k]).min()) <= float(np.asarray(metrics[k]).max()) <= 1.0
    assert np.isfinite(np.asarray(metrics["pg_loss"])).all()
    # after updates 0 and 1 the ring holds their two segments (slots 0, 1), each a whole labelled rollout
    kept = runner2.env["replay"]["data"][0]
    first = np.asarray(kept.episode_start)[:, :, 0]                 # every environment began an episode at update 0
    assert first[:, 0].all() and not first[:, 1].all()
    assert not np.array_equal(np.asarray(kept.obs[:, 0]), np.asarray(kept.obs[:, 1]))
    assert set(np.unique(np.asarray(kept.teacher_action))) <= {0, 1, 2}


def test_aggregation_keeps_a_ring_of_the_last_segments():
    """DAgger's aggregation by hand: B = 2 environments, T = 3, 2 slots. At update 0 every slot is
    the current segment; the fit set is the current segment then the slots (environment axis);
    each update overwrites slot ``update % 2``, the oldest."""
    seg = lambda u: ({"h": jnp.full((2, 1), float(u)) + jnp.arange(2.0)[:, None]},          # carry [B, 1]
                     (jnp.full((3, 2), 10.0 * u) + jnp.arange(3.0)[:, None],))               # data ([T, B],)
    ring = distill.empty_replay(2, *seg(0))
    assert ring["carry"]["h"].shape == (2, 2, 1) and ring["data"][0].shape == (2, 2, 3)
    fits = []
    for u in range(4):
        carry, data, ring = distill.aggregate(ring, *seg(u), jnp.asarray(u))
        fits.append((np.asarray(carry["h"])[:, 0], np.asarray(data[0])[0]))
    # the carries' first column: env 0 and 1 of the current update, then slot 0's, then slot 1's
    np.testing.assert_array_equal(fits[0][0], [0, 1, 0, 1, 0, 1])
    np.testing.assert_array_equal(fits[1][0], [1, 2, 0, 1, 0, 1])
    np.testing.assert_array_equal(fits[2][0], [2, 3, 0, 1, 1, 2])
    np.testing.assert_array_equal(fits[3][0], [3, 4, 2, 3, 1, 2])
    np.testing.assert_array_equal(fits[3][1], [30, 30, 20, 20, 10, 10])   # data at t = 0, the same order
    np.testing.assert_array_equal(np.asarray(ring["data"][0])[:, :, 2], [[22, 32], [22, 32]])   # [B, slot] at t = 2


@pytest.fixture(scope="module")
def motion_trainer():
    cfg = jaxnav.load_config(overrides={**BASE, "distill.teacher": "planner_motion", "policy.decision_interval": 2})
    tr = get_trainer(cfg)
    return cfg, tr, tr.init(jax.random.PRNGKey(0))


def test_a_motion_teacher_keeps_its_filter_beside_the_student(motion_trainer):
    cfg, tr, runner = motion_trainer
    b, n = cfg.ppo.num_envs, cfg.world.n_vehicles
    assert runner.env["teacher"]["log_w"].shape == (b, 4 * belief.K_PER_CLASS, n)
    env_out, traj = jax.jit(lambda r, k: tr._collect(r, k, None, jnp.asarray(0.0)))(runner, jax.random.PRNGKey(1))
    # the filter's next transition is the one the executed (here the student's) action makes
    np.testing.assert_array_equal(np.asarray(env_out["teacher"]["action"]), np.asarray(traj.action[-1]))
    w = np.exp(np.asarray(env_out["teacher"]["log_w"]))
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-4)      # a posterior per slot
    assert set(np.unique(np.asarray(traj.teacher_action))) <= {0, 1, 2}
    assert set(env_out) == {"env_state", "ob", "carry", "teacher"}  # the runner's environments as they came


def test_distill_configs_are_checked():
    cfg = jaxnav.load_config(overrides=BASE)
    assert cfg.label == "Base distilled from planner_informed"
    with pytest.raises(ConfigError, match="distill.beta0"):
        jaxnav.load_config(overrides={**BASE, "distill.beta0": 1.5})
    with pytest.raises(ConfigError, match="p_aggressive_spread"):
        jaxnav.load_config(overrides={**BASE, "world.p_aggressive_spread": 0.2})
    with pytest.raises(ConfigError, match="distill.teacher"):
        jaxnav.load_config(overrides={**BASE, "distill.teacher": "gap"})
    with pytest.raises(ConfigError, match="distill.critical_weight"):
        jaxnav.load_config(overrides={**BASE, "distill.critical_weight": 0.0})
    with pytest.raises(ConfigError, match="distill.replay_segments"):
        jaxnav.load_config(overrides={**BASE, "distill.replay_segments": 0})
    with pytest.raises(ConfigError, match="distill.replay_segments.*method.algo is 'ppo'"):
        jaxnav.load_config(overrides={**BASE, "method.algo": "ppo", "distill.replay_segments": 2})
    # the PPO path records the action taken as its own label
    ppo = jaxnav.load_config(overrides={**BASE, "method.algo": "ppo"})
    assert R.Transition.__dataclass_fields__["teacher_action"] and ppo.method.algo == "ppo"


@pytest.fixture(scope="module")
def imitation_trainer():
    cfg = jaxnav.load_config(overrides={**BASE, "method.algo": "ppo", "distill.imitation_coef": 0.5,
                                        "distill.imitation_fraction": 0.5})
    tr = get_trainer(cfg)
    return cfg, tr, tr.init(jax.random.PRNGKey(0))


def test_ppo_with_an_imitation_term_adds_the_decaying_cross_entropy(imitation_trainer):
    """PPO with ``distill.imitation_coef``: the teacher labels PPO's own rollouts (the student's
    action always executed), and the actor loss gains coefficient x the cross-entropy to the
    labels, the coefficient falling linearly to 0 over the stated fraction of the updates."""
    cfg, tr, runner = imitation_trainer
    assert cfg.label == "Base (PPO + imitation of planner_informed)"
    coefs = [float(distill.imitation_coefficient(cfg, jnp.asarray(u))) for u in range(6)]
    np.testing.assert_allclose(coefs, [0.5, 0.375, 0.25, 0.125, 0.0, 0.0], atol=1e-6)
    assert float(tr.beta(jnp.asarray(0))) == 0.0                    # never the teacher's action

    def losses_at(r, k):
        env_out, traj = tr._collect(r, k, None, tr.beta(r.update))
        tj, adv, ret, tgt, tmask = tr._targets(r, env_out, traj, k)
        plain, _ = tr._ppo_loss(r.params, r.env["carry"], tj, adv, ret, tgt, tmask, 0.0, 0.0)
        imitating, info = tr._ppo_loss(r.params, r.env["carry"], tj, adv, ret, tgt, tmask, 0.0, 0.3)
        return traj, plain, imitating, info

    traj, plain, imitating, info = jax.jit(losses_at)(runner, jax.random.PRNGKey(1))
    assert (np.asarray(traj.action) != np.asarray(traj.teacher_action)).any()   # the student drives
    assert float(info["imitation_loss"]) > 0 and 0.0 <= float(info["teacher_agreement"]) <= 1.0
    assert 0.0 <= float(info["critical_share"]) <= 1.0 and "pg_loss" in info     # PPO's surrogate kept
    assert float(imitating) - float(plain) == pytest.approx(0.3 * float(info["imitation_loss"]), rel=1e-4)
    _, metrics = tr.chunk(runner)
    np.testing.assert_allclose(np.asarray(metrics["imitation_coef"]), [0.5, 0.375], atol=1e-6)
    assert "beta" not in metrics and np.isfinite(np.asarray(metrics["imitation_loss"])).all()


def test_imitation_configs_are_checked():
    ppo = {**BASE, "method.algo": "ppo", "distill.imitation_coef": 0.5}
    with pytest.raises(ConfigError, match="distill.imitation_coef"):
        jaxnav.load_config(overrides={**ppo, "distill.imitation_coef": -0.1})
    with pytest.raises(ConfigError, match="method.algo is 'a2c'"):
        jaxnav.load_config(overrides={**ppo, "method.algo": "a2c"})
    with pytest.raises(ConfigError, match="p_aggressive_spread"):
        jaxnav.load_config(overrides={**ppo, "world.p_aggressive_spread": 0.2})
    with pytest.raises(ConfigError, match="distill.imitation_fraction"):
        jaxnav.load_config(overrides={**ppo, "distill.imitation_fraction": 1.5})
    assert not distill.labels(jaxnav.load_config(overrides={**ppo, "distill.imitation_coef": 0.0}))


@pytest.mark.research
def test_teacher_labels_diagnostic_plans_each_decision_twice():
    """research/teacher_labels.py on a tiny world: the four cases of the informed planner share
    every decision, the critical ones are exactly one safe, and the planner agrees with itself."""
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                        "research", "teacher_labels.py")
    spec = importlib.util.spec_from_file_location("teacher_labels", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.labels(jaxnav.load_config(overrides=BASE), batch=4, decisions=8, seed=0)
    assert out["a1"].shape == (8, 4)
    assert (out["a1"] == out["a2"]).all()                         # planner_informed is deterministic
    lines = mod.report(out)
    shares = [float(line.split("share ")[1].split()[0]) for line in lines[3:]]
    assert sum(shares) == pytest.approx(1.0, abs=2e-3)
    with pytest.raises(SystemExit, match="memory"):
        mod.labels(jaxnav.load_config(overrides={**BASE, "distill.teacher": "planner_motion"}), 4, 8, 0)


@pytest.mark.research
def test_capacity_diagnostic_replays_the_students_choices_and_fits_the_labels(tmp_path):
    """research/distill_capacity.py on a tiny distillation run: every collected sequence starts
    at an episode's first observation; replayed from its zero memory the run's own student chooses
    on each decision the action it drove with (the data's alignment); a fresh network fitted to
    48 labels reaches them."""
    import importlib.util
    import json
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                        "research", "distill_capacity.py")
    spec = importlib.util.spec_from_file_location("distill_capacity", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    cfg = jaxnav.load_config(overrides={**BASE, "run.run_dir": str(tmp_path), "run.name": "student",
                                        "ppo.total_env_steps": 4 * 8 * 2})
    result = jaxnav.train(cfg, quiet=True)
    data = mod.collect(result, 0, segments=2)
    assert data["teacher_action"].shape == (8, 8) and data["obs"].shape[:2] == (8, 8)
    assert data["episode_start"][0].all()
    own = jax.tree.map(lambda x: x[0], result.params)
    rows = mod.fit(cfg, data, heldout=0.25, epochs=0, lr=1e-3, batch=2, every=1, key=jax.random.PRNGKey(0),
                   params=own, log=lambda _: None)
    agree = data["action"] == data["teacher_action"]
    assert rows[0]["train_agreement"] == pytest.approx(agree[:, :6].mean())
    assert rows[0]["heldout_agreement"] == pytest.approx(agree[:, 6:].mean())
    fitted = mod.fit(cfg, data, heldout=0.25, epochs=60, lr=1e-2, batch=2, every=30, key=jax.random.PRNGKey(0),
                     log=lambda _: None)
    assert [r["epoch"] for r in fitted] == [0, 30, 60]
    assert json.loads(json.dumps(fitted))[-1] == fitted[-1]      # the rows are what --json writes
    assert fitted[-1]["train_agreement"] >= 0.9 and fitted[-1]["train_cross_entropy"] < fitted[1]["train_cross_entropy"]
