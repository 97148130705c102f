"""The supervised identifiability run (jaxnav.learn.identify): shapes, counts and the split of
the near vehicles into crossing lanes and the stop-sign lane."""

import dataclasses
import math

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.evaluate.scenarios import scenario_keys
from jaxnav.evaluate.identifiability import heldout_accuracy
from jaxnav.config import EncoderConfig
from jaxnav.learn.identify import IdentifyConfig, train_isi

# the module's run uses both encoder extensions (the richer path; the paper's encoder differs only
# in the Encoder's flags, checked by test_modules_follow_the_config and tests/nets)
TINY = IdentifyConfig(encoder=EncoderConfig(hidden=8, motion_inputs=True, relative_edges=True), num_envs=4,
                      rollout_len=12, iterations=3, epochs=2, far_weight=0.5, lr_schedule="cosine")
SMALL = dict(n_vehicles=4, n_pedestrians=2)


@pytest.fixture(scope="module")
def trained():
    env = jaxnav.make("four_way", **SMALL)
    params, hist = train_isi(env, env.default_params, TINY)
    return env, params, hist


@pytest.mark.slow
def test_training_history_and_params_are_finite(trained):
    env, params, (loss, trait_acc, intention_acc) = trained
    assert loss.shape == trait_acc.shape == intention_acc.shape == (TINY.iterations,)
    assert np.all(np.isfinite(np.asarray(loss))) and np.all(np.asarray(loss) > 0)
    for acc in (trait_acc, intention_acc):
        assert np.all((np.asarray(acc) >= 0) & (np.asarray(acc) <= 1))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params))


@pytest.mark.slow
def test_heldout_counts_split_into_crossing_and_stop_sign_lanes(trained):
    env, params, _ = trained
    acc = heldout_accuracy(env, env.default_params, params, scenario_keys(6), TINY, max_steps=40)
    n, h, v = acc["vehicle_steps_near"], acc["vehicle_steps_near_horizontal"], acc["vehicle_steps_near_vertical"]
    assert 0 < n <= acc["vehicle_steps"] and h + v == n and h > 0 and v > 0   # 4 slots: 3 crossing, 1 vertical
    for k in ("trait", "intention"):
        parts = acc[f"{k}_acc_near_horizontal"] * h + acc[f"{k}_acc_near_vertical"] * v
        assert math.isclose(parts, acc[f"{k}_acc_near"] * n, rel_tol=1e-9, abs_tol=1e-9)
        assert all(0.0 <= acc[f"{k}_acc{g}"] <= 1.0 for g in ("", "_near", "_near_horizontal", "_near_vertical"))
    # the stop-sign lane's front-standing / queued-standing / moving steps partition it
    parts = ("_near_vertical_front_standing", "_near_vertical_queued_standing", "_near_vertical_moving")
    assert sum(acc["vehicle_steps" + g] for g in parts) == v
    assert acc["vehicle_steps_near_vertical_moving"] > 0
    for k in ("trait", "intention"):
        weighted = sum(acc[f"{k}_acc{g}"] * acc["vehicle_steps" + g] for g in parts if acc["vehicle_steps" + g])
        assert math.isclose(weighted, acc[f"{k}_acc_near_vertical"] * v, rel_tol=1e-9, abs_tol=1e-9)
    # 40 steps are less than 5 s: no vehicle has been seen that long; with 1 s, the vehicles of the
    # reset are too young for their first 10 steps, so some but not all crossing-lane steps count
    assert acc["vehicle_steps_near_horizontal_seen"] == 0 and math.isnan(acc["trait_acc_near_horizontal_seen"])
    acc1 = heldout_accuracy(env, env.default_params, params, scenario_keys(6), dataclasses.replace(TINY, seen_s=1.0),
                            max_steps=40)
    assert 0 < acc1["vehicle_steps_near_horizontal_seen"] < acc1["vehicle_steps_near_horizontal"] == h
    # without the north branch the vertical slots stay empty: no vertical vehicle-steps at all
    tj = jaxnav.make("t_junction", **SMALL)
    acc_tj = heldout_accuracy(tj, tj.default_params, params, scenario_keys(6), TINY, max_steps=40)
    assert acc_tj["vehicle_steps_near_vertical"] == 0 and math.isnan(acc_tj["trait_acc_near_vertical"])
    assert acc_tj["vehicle_steps_near_horizontal"] == acc_tj["vehicle_steps_near"] > 0


@pytest.mark.slow
def test_chunked_checkpointed_run_resumes_to_the_same_figures(trained, tmp_path):
    from jaxnav import checkpoint

    env, params, hist = trained
    d = str(tmp_path / "isi")
    with pytest.raises(ValueError, match="chunk_iterations must be >= 1"):
        train_isi(env, env.default_params, TINY, chunk_iterations=0, checkpoint_dir=d)
    # one iteration per compiled call, a checkpoint after each: the run of the module, number for number
    p1, h1 = train_isi(env, env.default_params, TINY, chunk_iterations=1, checkpoint_dir=d)
    same = lambda a, b: jax.tree.map(lambda x, y: np.testing.assert_allclose(np.asarray(x), np.asarray(y),
                                                                             rtol=1e-6, atol=1e-7), a, b)
    same(p1, params), same(h1, hist)
    assert checkpoint.all_steps(d) == [2, 3]                         # the two newest are kept
    # killed after iteration 2: the rerun restores it and trains only the last iteration
    checkpoint.discard_after(d, 2)
    p2, h2 = train_isi(env, env.default_params, TINY, chunk_iterations=1, checkpoint_dir=d)
    same(p2, params), same(h2, hist)
    # the directory belongs to this run: another config or world is refused before any training
    with pytest.raises(ValueError, match=r"another identifiability run \(identify.lr: saved 0.001, now 0.002"):
        train_isi(env, env.default_params, dataclasses.replace(TINY, lr=2e-3), checkpoint_dir=d)
    with pytest.raises(ValueError, match="env_params.p_aggressive: saved 0.5, now 0.9"):
        train_isi(env, env.default_params.replace(p_aggressive=0.9), TINY, checkpoint_dir=d)
    other = jaxnav.make("four_way", n_vehicles=3, n_pedestrians=2)
    with pytest.raises(ValueError, match=r"slots: saved \[4, 2\], now \[3, 2\]"):
        train_isi(other, other.default_params, TINY, checkpoint_dir=d)


@pytest.mark.slow
def test_encoder_view_by_hand_and_the_heldout_measure_looks_every_k_steps(trained):
    import jax.numpy as jnp

    from jaxnav.learn.identify import encoder_view

    obs = jnp.arange(6.0)[:, None]                                   # [T=6, 1]
    reset = jnp.array([[0, 1], [0, 0], [0, 0], [1, 0], [0, 0], [0, 0]], bool)   # [T, A=2]
    o, r, lab = encoder_view(3, obs, reset, jnp.arange(6) * 10)
    np.testing.assert_array_equal(np.asarray(o)[:, 0], [2.0, 5.0])   # the last step of each window
    np.testing.assert_array_equal(np.asarray(r), [[False, True], [True, False]])   # any reset of the window
    np.testing.assert_array_equal(np.asarray(lab), [20, 50])
    assert encoder_view(1, obs, reset)[0] is obs
    # the held-out measure at k = 2 reads and counts every second step only (20 of 40 here)
    env, params, _ = trained
    every = heldout_accuracy(env, env.default_params, params, scenario_keys(6), TINY, max_steps=40)
    half = heldout_accuracy(env, env.default_params, params, scenario_keys(6), dataclasses.replace(TINY, observe_every=2),
                            max_steps=40)
    assert 0.35 < half["vehicle_steps"] / every["vehicle_steps"] < 0.65
    assert half["vehicle_steps_near"] < every["vehicle_steps_near"]
    assert all(0.0 <= half[f"{k}_acc"] <= 1.0 for k in ("trait", "intention"))


def test_trait_bayes_ceiling_matches_hand_computed_values():
    from jaxnav.evaluate.identifiability import trait_bayes_ceiling

    p = jaxnav.EnvParams()                                   # P(yield | trait) 0.9 / 0.1, p_aggressive 0.5
    # intention alone: guess "aggressive" iff not yielding, right with probability 0.9
    assert abs(trait_bayes_ceiling(p, ("intention",), samples=200_000) - 0.9) < 0.003
    # T-junction classes (intention = trait): conservative N(8.4, 0.2) vs aggressive N(9.0, 0.2),
    # equal priors -> threshold 8.7, accuracy Phi(0.3 / 0.2)
    t = p.replace(p_yield_conservative=1.0, p_yield_aggressive=0.0)
    phi = 0.5 * (1.0 + math.erf(1.5 / math.sqrt(2.0)))
    assert abs(trait_bayes_ceiling(t, ("desired_speed",), samples=200_000) - phi) < 0.003
    assert trait_bayes_ceiling(t, samples=10_000) == 1.0     # the intention then is the trait
    # more cues never hurt the Bayes reader; the default four-way stays below 0.96 with all three
    one = trait_bayes_ceiling(p, ("desired_speed",), samples=200_000)
    every = trait_bayes_ceiling(p, samples=200_000)
    assert one < every < 0.96
    with pytest.raises(ValueError, match="unknown cue"):
        trait_bayes_ceiling(p, ("colour",))


def test_identify_config_overrides_are_checked():
    from jaxnav.learn.identify import identify_config

    cfg = identify_config({"motion_inputs": "true", "relative_edges": "1", "epochs": "8", "lr": "2e-3"})
    want = dataclasses.replace(IdentifyConfig(), encoder=EncoderConfig(motion_inputs=True, relative_edges=True),
                               epochs=8, lr=2e-3)
    assert cfg == want                              # the older flat field names, mapped into the encoder
    assert identify_config({"encoder.motion_inputs": True, "encoder": {"relative_edges": True}, "epochs": 8,
                            "lr": 2e-3}) == want
    from jaxnav.learn.identify import parse_fields

    # command-line fields are IdentifyConfig's own (num_envs here is not the training config's ppo.num_envs)
    assert parse_fields(["num_envs=2", "rollout_len=4", "encoder.hidden=8", "lr=0.002"]) == {
        "num_envs": 2, "rollout_len": 4, "encoder.hidden": 8, "lr": 0.002}
    assert identify_config(parse_fields(["num_envs=2", "rollout_len=4"])).num_envs == 2
    with pytest.raises(ValueError, match="must look like field=value"):
        parse_fields(["epochs"])
    assert identify_config() == IdentifyConfig()
    for bad, what in (({"epoch": 8}, r"unknown IdentifyConfig field\(s\) \['epoch'\]"),
                      ({"epochs": "8.5"}, "'epochs' must be an int"),
                      ({"motion_inputs": "yes please"}, "'encoder.motion_inputs' must be a bool"),
                      ({"lr": True}, "'lr' must be a number"), ({"iterations": 0}, "iterations must be >= 1"),
                      ({"ego_policy": "yolo"}, "ego_policy must be one of"),
                      ({"encoder": "lstm", "relative_edges": True}, "'encoder.relative_edges' needs encoder.kind 'st_gat'"),
                      ({"far_weight": 1.5}, r"far_weight must be in \[0, 1\]"),
                      ({"lr_schedule": "linear"}, "lr_schedule must be one of"),
                      ({"observe_every": 3}, r"rollout_len \(100\) must be a multiple of observe_every \(3\)"),
                      ({"observe_every": 0}, "observe_every must be >= 1")):
        with pytest.raises(ValueError, match=what):
            identify_config(bad)


def test_loss_weights_and_learning_rate_by_hand():
    import jax.numpy as jnp

    from jaxnav.learn.identify import learning_rate, loss_weights

    present = jnp.array([True, True, False, True])
    pos = jnp.array([[3.0, 4.0], [30.0, 0.1], [0.0, 0.0], [-29.0, 0.0]])       # 5 m, > 30 m, absent, 29 m
    w = loss_weights(present, pos, dataclasses.replace(TINY, far_weight=0.25))
    np.testing.assert_allclose(np.asarray(w), [1.0, 0.25, 0.0, 1.0])
    np.testing.assert_allclose(np.asarray(loss_weights(present, pos, IdentifyConfig())), [1.0, 1.0, 0.0, 1.0])
    assert learning_rate(IdentifyConfig(lr=3e-3)) == 3e-3
    sched = learning_rate(IdentifyConfig(lr=2e-3, lr_schedule="cosine", iterations=5, epochs=2))   # 10 Adam steps
    np.testing.assert_allclose([float(sched(k)) for k in (0, 5, 10)],
                               [2e-3, 2e-3 * 0.5 * (1 + math.cos(math.pi * 0.5)), 0.0], atol=1e-9)


@pytest.mark.slow
def test_modules_follow_the_config(trained):
    from jaxnav.learn.identify import reader_modules

    env, params, _ = trained
    assert set(params["encoder"]["graph"]) == {"W", "Q", "U", "a"}
    assert params["encoder"]["bottom_lstm"]["vehicle"]["kernel_in"].shape[0] == 6     # kinematics + velocity change
    enc, _ = reader_modules(env, IdentifyConfig())
    assert (enc.kind, enc.motion_inputs, enc.relative_edges) == ("st_gat", False, False)
    enc, _ = reader_modules(env, dataclasses.replace(IdentifyConfig(), encoder=EncoderConfig(kind="lstm", motion_inputs=True)))
    assert (enc.kind, enc.motion_inputs, enc.relative_edges) == ("lstm", True, False)


def _bench(name):
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "research",
                        f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.research
def test_stop_lane_bench_bin_rule_by_hand_and_shares(capsys):
    bench = _bench("stop_lane_cues")
    # bins [9.0, 9.25): labels 0, 0, 1 -> 2 right; [20.0, 20.25): 1, 1 -> 2 right; [30, 30.25): 0 -> 1 right
    pos = np.array([9.0, 9.1, 9.2, 20.0, 20.1, 30.0])
    lab = np.array([0, 0, 1, 1, 1, 0])
    assert bench.best_bin_rule(pos, lab) == 5 / 6
    assert bench.best_bin_rule(pos, lab, width=100.0) == 3 / 6
    assert math.isnan(bench.best_bin_rule(pos[:0], lab[:0]))
    bench.main(["--episodes", "3", "--ego", "always_wait"])
    rows = [line.split() for line in capsys.readouterr().out.splitlines()
            if line.startswith(("first,", "queued,", "moving"))]
    shares = [float(r[2] if r[0] != "moving" else r[1]) for r in rows]
    assert len(shares) == 3 and abs(sum(shares) - 1.0) < 2e-3 and all(0 <= s <= 1 for s in shares)
