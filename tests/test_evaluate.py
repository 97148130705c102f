"""Evaluation: the metric reduction on hand-made episodes, the fixed scenarios and their sweeps,
manipulation, transfer, pictures, eval.json and the eval.py command line."""

import dataclasses
import importlib
import importlib.util
import json
import os
import shutil
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import jaxnav
from jaxnav.checkpoint import CheckpointError
from jaxnav.evaluate.render import slot_labels
from jaxnav.learn.targets import future_trajectories

E = importlib.import_module("jaxnav.evaluate")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
from tests.learn.conftest import TINY  # noqa: E402  (4 vehicles, 2 pedestrians, width 8, 128 steps)
PS = [0.5, 0.7, 0.9]


def _binomial_ok(frac, p, n, sigmas=4.0):
    return abs(frac - p) <= sigmas * np.sqrt(p * (1 - p) / n) + 1e-9


# ------------------------------------------------------------------------------------------------
# shared, compiled-once fixtures
# ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = jaxnav.load_config(overrides={**TINY, "run.run_dir": str(tmp_path_factory.mktemp("runs"))})
    return jaxnav.train(cfg, quiet=True)


@pytest.fixture(scope="module")
def sweep(run):
    """32 scenarios x 3 p values in one compiled call (shape shared with the parked policy)."""
    return E.evaluate(run, episodes=32, p_aggressive=PS)


@pytest.fixture(scope="module")
def cli():
    spec = importlib.util.spec_from_file_location("eval_cli", os.path.join(ROOT, "eval.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ------------------------------------------------------------------------------------------------
# the pure metric computation on hand-made inputs
# ------------------------------------------------------------------------------------------------

def _stats(**kw):
    e = len(kw["goal"])
    base = {k: np.zeros(e, np.int64) for k in ("steps", "vehicle_steps", "trait_correct", "intention_correct",
                                               "entered", "entered_aggressive", "ade_count", "fde_count",
                                               "flip_eligible", "flipped")}
    base.update(ade_sum=np.zeros(e), fde_sum=np.zeros(e), goal=np.zeros(e, bool), collision=np.zeros(e, bool),
                timeout=np.zeros(e, bool))
    base.update({k: np.asarray(v) for k, v in kw.items()})
    return base


def test_reduce_metrics_on_hand_made_episodes():
    s = _stats(goal=[1, 0, 0, 1], collision=[0, 1, 0, 0], timeout=[0, 0, 1, 0], steps=[100, 20, 250, 50],
               vehicle_steps=[10, 0, 5, 5], trait_correct=[5, 0, 5, 0], intention_correct=[10, 0, 0, 5],
               ade_sum=[3.0, 0, 1.0, 0], ade_count=[2, 0, 2, 0], fde_sum=[2.0, 0, 0, 0], fde_count=[1, 0, 0, 1],
               entered=[3, 1, 0, 0], entered_aggressive=[1, 1, 0, 0])
    m = E.reduce_metrics(s)
    assert (m["completion_rate"], m["collision_rate"], m["timeout_rate"]) == (0.5, 0.25, 0.25)
    assert m["completion_rate"] + m["collision_rate"] + m["timeout_rate"] == 1.0
    assert m["unfinished_rate"] == 0.0
    # time to completion only over the two completed episodes: (100 + 50) / 2 steps of 0.1 s
    assert m["time_to_completion"] == pytest.approx(7.5)
    # accuracies pool present vehicle-steps: 10 / 20 and 15 / 20
    assert m["trait_acc"] == pytest.approx(0.5) and m["intention_acc"] == pytest.approx(0.75)
    assert m["ade"] == pytest.approx(1.0) and m["fde"] == pytest.approx(1.0)
    assert m["aggr_frac"] == pytest.approx(0.5)
    assert np.isnan(m["flip_frac"])                       # nothing eligible: nan, not 0


def test_collision_partner_on_a_hand_made_episode():
    """A = ego + 2 vehicles (slot 2 on the stop-sign lane) + 1 pedestrian; steps 0-1 touch
    nothing that ends the episode (a contact without a collision does not count), step 2 hits the
    pedestrian and the stop-sign vehicle at once, step 3 (after the end) is not counted."""
    T, A, N = 4, 4, 2
    f = lambda *shape: np.zeros(shape, bool)
    contact = f(T, A)
    contact[1, 1] = True                                  # touching, no collision flagged
    contact[2, [2, 3]] = True
    contact[3, 1] = True                                  # after the episode ended
    collision = np.array([0, 0, 1, 1], bool)
    rec = dict(done=collision.copy(), goal=f(T), collision=collision, timeout=f(T),
               present=np.ones((T, A), bool), new_agent=f(T, A), trait=np.zeros((T, N), np.int32),
               trait_correct=f(T, N), intention_correct=f(T, N), true_pos=np.zeros((T, A, 2), np.float32),
               contact=contact, intention=np.tile(np.array([1, 0], np.int32), (T, 1)),
               vertical=np.tile(np.array([False, True]), (T, 1)))
    s = E.episode_stats(jax.tree.map(jnp.asarray, rec))
    assert [bool(s[k]) for k in E.metrics.HIT_KINDS] == [True, True, False, False]
    m = E.reduce_metrics(jax.tree.map(lambda x: np.asarray(x)[None], s))
    assert (m["collision_pedestrian_rate"], m["collision_stop_sign_rate"]) == (1.0, 1.0)
    assert (m["collision_yielder_rate"], m["collision_non_yielder_rate"]) == (0.0, 0.0)
    # the crossing vehicle (slot 1, not yielding) had it been the one hit at step 2
    rec["contact"] = np.zeros((T, A), bool)
    rec["contact"][2, 1] = True
    s = E.episode_stats(jax.tree.map(jnp.asarray, rec))
    assert [bool(s[k]) for k in E.metrics.HIT_KINDS] == [False, False, False, True]
    # accumulators without the counts (older records): nan, not 0
    assert np.isnan(E.reduce_metrics(_stats(goal=[1], collision=[0], timeout=[0]))["collision_yielder_rate"])


def test_reduce_metrics_seed_axis_and_no_completion():
    s = _stats(goal=[[0, 0], [1, 0]], collision=[[1, 0], [0, 0]], timeout=[[0, 1], [0, 1]],
               steps=[[30, 250], [80, 250]])
    m = E.reduce_metrics(s)
    assert m["completion_rate"].tolist() == [0.0, 0.5]
    assert np.isnan(m["time_to_completion"][0]) and m["time_to_completion"][1] == pytest.approx(8.0)
    assert np.isnan(m["trait_acc"]).all()                 # no vehicle ever present


def _record(T, N, M, H=None):
    A = 1 + N + M
    r = dict(done=np.zeros(T, bool), goal=np.zeros(T, bool), collision=np.zeros(T, bool),
             timeout=np.zeros(T, bool), present=np.zeros((T, A), bool), new_agent=np.zeros((T, A), bool),
             trait=np.zeros((T, N), np.int32), trait_correct=np.zeros((T, N), bool),
             intention_correct=np.zeros((T, N), bool), true_pos=np.zeros((T, A, 2), np.float32))
    if H:
        r["mu"] = np.zeros((T, A, H, 2), np.float32)
    return r


def test_episode_stats_counts_only_the_first_episode_and_present_vehicles():
    T, N, M = 8, 2, 1
    r = _record(T, N, M)
    r["present"][:, 0] = True                            # ego
    r["present"][:, 1] = True                            # vehicle slot 1 throughout
    r["present"][2:, 2] = True                           # vehicle slot 2 enters at t = 2 ...
    r["new_agent"][0, :2] = True
    r["new_agent"][2, 2] = True
    r["trait"][:, 1] = 1                                 # ... aggressive
    r["present"][:, 3] = True                            # a pedestrian
    r["trait_correct"][:, 0] = True                      # slot 1 always right
    r["trait_correct"][:, 1] = True                      # slot 2 "right" also while absent (t < 2)
    r["intention_correct"][::2, 0] = True
    r["done"][3] = r["goal"][3] = True                   # the first episode ends at t = 3 ...
    r["done"][6] = r["collision"][6] = True              # ... a later collision must not count
    r["trait_correct"][4:] = False
    r["true_pos"][:, 1] = [20.0, 20.0]                   # slot 1 28.3 m from the centre: near
    r["true_pos"][:, 2] = [0.0, -31.0]                   # slot 2 31 m away: not near
    s = jax.tree.map(np.asarray, E.episode_stats(jax.tree.map(jnp.asarray, r)))
    assert s["goal"] and not s["collision"] and not s["timeout"]
    assert s["steps"] == 4
    assert s["vehicle_steps"] == 4 + 2                   # slot 1 at t = 0..3, slot 2 at t = 2, 3
    assert s["trait_correct"] == 6                       # absent slot-steps are not counted
    assert s["intention_correct"] == 2                   # t = 0, 2 for slot 1
    assert s["entered"] == 2 and s["entered_aggressive"] == 1
    assert s["pedestrian_steps"] == 4
    m = E.reduce_metrics(jax.tree.map(lambda x: x[None], s))
    assert m["completion_rate"] == 1.0 and m["time_to_completion"] == pytest.approx(0.4)
    assert m["trait_acc"] == pytest.approx(1.0) and m["intention_acc"] == pytest.approx(2 / 6)
    # within 30 m of the centre: slot 1 only (t = 0..3), intention right at t = 0, 2
    assert s["vehicle_steps_near"] == 4 and s["trait_correct_near"] == 4 and s["intention_correct_near"] == 2
    assert m["trait_acc_near"] == pytest.approx(1.0) and m["intention_acc_near"] == pytest.approx(0.5)
    old = {k: v for k, v in s.items() if not k.endswith("_near")}   # accumulators of an older jaxnav
    assert np.isnan(E.reduce_metrics(jax.tree.map(lambda x: x[None], old))["trait_acc_near"])


def test_discounted_return_sums_the_first_episode_from_its_start():
    """``return_sum`` discounts each decision's reward by RETURN_GAMMA_STEP to the simulator steps
    before it (decisions of 3 steps here) and stops after the episode's ending transition."""
    T, N, M = 5, 1, 0
    r = _record(T, N, M)
    r["present"][:, 0] = True
    r["sim_steps"] = np.full(T, 3, np.int32)
    r["reward"] = np.asarray([0.01, 0.02, 2.0, 5.0, 5.0], np.float32)
    r["done"][2] = r["goal"][2] = True                   # ends on the third decision
    s = jax.tree.map(np.asarray, E.episode_stats(jax.tree.map(jnp.asarray, r)))
    d = E.metrics.RETURN_GAMMA_STEP
    assert d == pytest.approx(0.95 ** 0.1)
    assert s["return_sum"] == pytest.approx(0.01 + d ** 3 * 0.02 + d ** 6 * 2.0, rel=1e-6)
    m = E.reduce_metrics(jax.tree.map(lambda x: np.stack([x, 0 * x]), s))        # two episodes
    assert m["discounted_return"] == pytest.approx(s["return_sum"] / 2, rel=1e-6)
    assert np.isnan(E.reduce_metrics(_stats(goal=[1], collision=[0], timeout=[0]))["discounted_return"])


def test_prediction_errors_match_future_trajectories():
    """Online ADE/FDE == future_trajectories targets over the first episode, ego excluded."""
    rng = np.random.default_rng(0)
    T, N, M, H = 30, 3, 1, 4
    A = 1 + N + M
    r = _record(T, N, M, H)
    r["present"] = rng.random((T, A)) < 0.85
    r["present"][:, 0] = True
    r["new_agent"] = rng.random((T, A)) < 0.1
    r["true_pos"] = rng.normal(size=(T, A, 2)).astype(np.float32) * 10
    r["mu"] = rng.normal(size=(T, A, H, 2)).astype(np.float32) * 10
    t_end = 21
    r["done"][t_end] = r["timeout"][t_end] = True
    r["done"][26] = True
    s = E.episode_stats(jax.tree.map(jnp.asarray, r))
    tgt, mask = future_trajectories(jnp.asarray(r["true_pos"])[:, None], jnp.asarray(r["present"])[:, None],
                                    jnp.asarray(r["new_agent"])[:, None], jnp.asarray(r["done"])[:, None], H)
    tgt, mask = np.asarray(tgt)[:, 0], np.asarray(mask)[:, 0]              # [T, A, H, 2], [T, A, H]
    mask = mask & (np.arange(T) <= t_end)[:, None, None] & (np.arange(A) > 0)[None, :, None]
    err = np.linalg.norm(r["mu"] - tgt, axis=-1)
    assert mask.sum() > 20 and int(s["ade_count"]) == mask.sum()
    assert float(s["ade_sum"]) == pytest.approx(err[mask].sum(), rel=1e-5)
    assert int(s["fde_count"]) == mask[..., -1].sum()
    assert float(s["fde_sum"]) == pytest.approx(err[..., -1][mask[..., -1]].sum(), rel=1e-5)


def test_prediction_errors_of_exact_and_offset_predictions():
    T, N, M, H = 12, 1, 0, 3
    r = _record(T, N, M, H)
    r["present"][:] = True
    t = np.arange(T, dtype=np.float32)
    r["true_pos"][:, 1, 0] = 2.0 * t                                        # 2 m per step along x
    r["true_pos"][:, 0, 1] = 5.0 * t                                        # the ego (never scored)
    r["mu"][:, 1, :, 0] = 2.0 * (t[:, None] + np.arange(1, H + 1))
    r["mu"][:, 1, :, 1] = 3.0                                               # 3 m off in y
    r["done"][-1] = r["timeout"][-1] = True
    m = E.reduce_metrics(jax.tree.map(lambda x: np.asarray(x)[None], E.episode_stats(jax.tree.map(jnp.asarray, r))))
    assert m["ade"] == pytest.approx(3.0) and m["fde"] == pytest.approx(3.0)


# ------------------------------------------------------------------------------------------------
# the fixed scenarios
# ------------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_sweep_one_row_per_p_and_rates_sum_to_one(sweep, run):
    assert [r["p_aggressive"] for r in sweep.rows] == PS
    assert {r["method"] for r in sweep.rows} == {"tiny"}
    st = sweep.episode_stats
    assert st["goal"].shape == (3, 1, 32)                  # [P, seeds, episodes]
    outcomes = st["goal"].astype(int) + st["collision"].astype(int) + st["timeout"].astype(int)
    assert (outcomes == 1).all()                           # every episode ends exactly once
    assert ((st["steps"] >= 1) & (st["steps"] <= 250)).all()
    assert (st["timeout"] == (st["steps"] == 250) & ~st["goal"] & ~st["collision"]).all()
    for r in sweep.rows:
        assert r["completion_rate_mean"] + r["collision_rate_mean"] + r["timeout_rate_mean"] == pytest.approx(1.0)
        assert r["episodes"] == 32 and r["seeds"] == 1 and r["layout"] == "four_way" and r["pedestrians"]
        for m in ("trait_acc", "intention_acc"):
            assert 0.0 <= r[f"{m}_mean"] <= 1.0
        assert np.isfinite(r["ade_mean"]) and r["fde_mean"] >= 0 and r["flip_frac_mean"] is None
    assert (st["pedestrian_steps"].sum(-1) > 0).all()
    # the return: the outcome's reward discounted to the ending step, plus a speed reward of at
    # most 0.01 x V_MAX / 4.5 per simulator step (0.95 per s)
    d = E.metrics.RETURN_GAMMA_STEP
    steps = st["steps"].astype(np.float64)
    terminal = 2.0 * d ** (steps - 1) * (st["goal"].astype(float) - st["collision"].astype(float))
    speed = st["return_sum"] - terminal
    assert (speed >= -1e-5).all() and (speed <= 0.01 * 6.0 / 4.5 * (1 - d ** steps) / (1 - d) + 1e-5).all()
    assert (speed > 0).any()
    for i, r in enumerate(sweep.rows):
        assert r["discounted_return_mean"] == pytest.approx(st["return_sum"][i].mean(), rel=1e-5)
    text = str(sweep)
    assert "completion" in text and "0.70" in text and len(text.splitlines()) == 2 + 3 + 1
    assert sweep.seconds > 0
    # the same p as the training world reproduces the first row: scenarios are fixed
    again = E.evaluate(run, episodes=32, p_aggressive=PS)
    assert again.rows == sweep.rows


@pytest.mark.slow
def test_parked_policy_times_out_and_traits_follow_p(run):
    table = E.evaluate(run, episodes=32, p_aggressive=PS, action_override=0)
    st = table.episode_stats
    assert st["timeout"].all() and not st["goal"].any() and not st["collision"].any()
    assert (st["steps"] == 250).all()
    fracs = []
    for i, r in enumerate(table.rows):
        assert r["timeout_rate_mean"] == 1.0 and r["completion_rate_mean"] == 0.0
        assert np.isnan(r["time_to_completion_mean"])      # no completed episode
        n = int(st["entered"][i].sum())
        assert n > 100
        assert _binomial_ok(r["aggr_frac_mean"], r["p_aggressive"], n), (r["p_aggressive"], r["aggr_frac_mean"])
        fracs.append(r["aggr_frac_mean"])
    assert fracs == sorted(fracs)


@pytest.mark.slow
def test_results_do_not_depend_on_batch_size_or_the_work_queue(run, sweep):
    # the sweep ran its 32 scenarios as a work queue on 8 environments; these run side by side
    # in chunks of 8 for all 250 steps, finished ones masked: every per-episode count is equal
    small = E.evaluate(run, episodes=32, p_aggressive=PS, batch_size=8, slots=None)
    a, b = sweep.episode_stats, small.episode_stats
    assert a["ade_count"].sum() > 0 and a["flip_eligible"].sum() == 0
    for k in a:
        if np.issubdtype(a[k].dtype, np.floating):
            np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-5, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for ra, rb in zip(sweep.rows, small.rows):
        for k in ("completion_rate_mean", "collision_rate_mean", "timeout_rate_mean", "time_to_completion_mean",
                  "trait_acc_mean", "intention_acc_mean", "aggr_frac_mean"):
            assert ra[k] == rb[k], k
    # scenario i is the same scenario whatever else is evaluated: the first 8 of 32 == 8 alone
    first = E.evaluate(run, episodes=8, p_aggressive=PS)
    np.testing.assert_array_equal(first.episode_stats["steps"], a["steps"][..., :8])


@pytest.mark.slow
def test_without_pedestrians(run):
    table = E.evaluate(run, episodes=8, p_aggressive=PS, pedestrians=False)   # shapes of the batch test
    assert all(not r["pedestrians"] for r in table.rows)
    assert table.episode_stats["pedestrian_steps"].sum() == 0
    st = table.episode_stats
    assert ((st["goal"].astype(int) + st["collision"] + st["timeout"]) == 1).all()


def _leaning(run, trait: int, strength: float = 8.0):
    """``run`` with the ISI head's output ``trait`` (0 / 1: conservative / aggressive; 2 / 3:
    yield / not yield) raised by ``strength``: the barely trained head then infers that state
    for almost every vehicle."""
    params = jax.tree.map(lambda x: x, run.params)
    bias = params["aux"]["isi"]["mlp"]["dense_2"]["bias"]
    params["aux"]["isi"]["mlp"]["dense_2"]["bias"] = jnp.asarray(bias).at[..., trait].add(strength)
    return dataclasses.replace(run, params=params)


@pytest.mark.slow
def test_manipulation_flips_half_of_the_eligible_vehicles(run):
    # a head that infers (nearly) everyone conservative makes (nearly) every vehicle eligible
    table = E.evaluate(_leaning(run, trait=0), episodes=32, p_aggressive=[0.5], manipulate="cons2aggr")
    st = table.episode_stats
    n = int(st["flip_eligible"].sum())
    assert n > 100
    # one flip draw per vehicle slot per scenario (flips persist over the episode), so the
    # independent trials are the 32 x N slot draws, not the vehicle-steps
    assert _binomial_ok(table.rows[0]["flip_frac_mean"], 0.5, 32 * run.cfg.world.n_vehicles)
    assert st["flipped_other"].sum() == 0                  # inferred aggressive ones are never touched
    assert table.rows[0]["manipulate"] == "cons2aggr"
    # the intention flips: a head that infers (nearly) everyone yielding, told half of them do not
    table = E.evaluate(_leaning(run, trait=2), episodes=32, p_aggressive=[0.5], manipulate="yield2not")
    st = table.episode_stats
    assert int(st["flip_eligible"].sum()) > 100 and st["flipped_other"].sum() == 0
    assert _binomial_ok(table.rows[0]["flip_frac_mean"], 0.5, 32 * run.cfg.world.n_vehicles)
    assert table.rows[0]["manipulate"] == "yield2not"


@pytest.mark.slow
def test_t_junction_transfer_with_aggr2cons(run):
    table = E.evaluate(run, episodes=16, layout="t_junction", manipulate="aggr2cons")
    r = table.rows[0]
    assert r["layout"] == "t_junction" and r["p_aggressive"] == 0.5
    assert r["completion_rate_mean"] + r["collision_rate_mean"] + r["timeout_rate_mean"] == pytest.approx(1.0)
    st = table.episode_stats
    assert st["flipped_other"].sum() == 0
    if st["flip_eligible"].sum() > 50:
        assert _binomial_ok(r["flip_frac_mean"], 0.5, 16 * run.cfg.world.n_vehicles)
    # the T-junction world (§VIII-D): conservative drivers always yield, aggressive never, and no
    # pedestrians unless asked for; the training layout keeps the training world's
    assert r["pedestrians"] is False
    p = E.eval_env_params(run.cfg, "t_junction")
    assert float(p.p_yield_conservative) == 1.0 and float(p.p_yield_aggressive) == 0.0
    assert not bool(p.pedestrians) and bool(E.eval_env_params(run.cfg, "t_junction", True).pedestrians)
    assert bool(E.eval_env_params(run.cfg, "four_way").pedestrians)
    assert not bool(E.eval_env_params(run.cfg, "four_way", False).pedestrians)


# ------------------------------------------------------------------------------------------------
# errors, before anything is compiled
# ------------------------------------------------------------------------------------------------

@pytest.fixture
def no_compile(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("compiled before the input was checked")
    monkeypatch.setattr(sys.modules["jaxnav.evaluate.api"], "compiled_method", boom)
    monkeypatch.setattr(sys.modules["jaxnav.evaluate.render"], "compiled_method_trace", boom)


@pytest.mark.slow
def test_bad_arguments_are_clear_errors(run, no_compile):
    with pytest.raises(ValueError, match="p_aggressive"):
        E.evaluate(run, episodes=4, p_aggressive=[0.5, 1.5])
    with pytest.raises(ValueError, match="p_aggressive"):
        E.evaluate(run, episodes=4, p_aggressive=-0.1)
    with pytest.raises(ValueError, match="manipulate"):
        E.evaluate(run, episodes=4, manipulate="flip")
    with pytest.raises(ValueError, match="layout"):
        E.evaluate(run, episodes=4, layout="roundabout")
    with pytest.raises(ValueError, match="episodes"):
        E.evaluate(run, episodes=0)
    with pytest.raises(ValueError, match="batch_size"):
        E.evaluate(run, episodes=4, batch_size=0)
    with pytest.raises(ValueError, match="slots"):
        E.evaluate(run, episodes=4, slots=0)
    with pytest.raises(ValueError, match="slots"):
        E.evaluate(run, episodes=4, slots="half")
    base = jaxnav.load_config(overrides={**TINY, "method.isi": "none", "method.tp": "none",
                                         "method.interactivity": False})
    from jaxnav.learn.run import TrainResult
    fake = TrainResult(cfg=base, params=run.params, cf_params=None, metrics=[], run_dir="")
    with pytest.raises(ValueError, match="inferred"):
        E.evaluate(fake, episodes=4, manipulate="cons2aggr")
    with pytest.raises(ValueError, match="reads internal states"):      # Base reads none to hide
        E.evaluate(fake, episodes=4, manipulate="hide_intention")
    gt = TrainResult(cfg=base.override({"method.isi": "gt"}), params=run.params, cf_params=None, metrics=[], run_dir="")
    with pytest.raises(ValueError, match="inferred"):                   # no trait flips of true states
        E.evaluate(gt, episodes=4, manipulate="aggr2cons")
    with pytest.raises(ValueError, match="inferred"):                   # ISI(GT) reads the truth already
        E.evaluate(gt, episodes=4, manipulate="true_states")


@pytest.mark.slow
def test_missing_and_corrupt_runs_are_checkpoint_errors(run, tmp_path, no_compile):
    missing = str(tmp_path / "nope")
    with pytest.raises(CheckpointError, match="nope"):
        E.evaluate(missing, episodes=4)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CheckpointError, match="config.yaml"):
        E.evaluate(str(empty), episodes=4)
    bad = tmp_path / "corrupt"
    shutil.copytree(run.run_dir, bad)
    for root, _, files in os.walk(bad / "checkpoints"):
        for f in files:
            if "default" in root:
                (open(os.path.join(root, f), "wb")).write(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=str(bad)):
        E.evaluate(str(bad), episodes=4)
    nockpt = tmp_path / "nockpt"
    shutil.copytree(run.run_dir, nockpt)
    shutil.rmtree(nockpt / "checkpoints")
    with pytest.raises(CheckpointError, match="checkpoints"):
        E.evaluate(str(nockpt), episodes=4)


# ------------------------------------------------------------------------------------------------
# pictures
# ------------------------------------------------------------------------------------------------

def test_labels_show_what_the_method_has():
    present = [True, False]
    assert slot_labels([0.934, 0.1], [1.2, 0.0], present, True, True) == ["0.93 | 1.20", ""]
    assert slot_labels([0.934, 0.1], [1.2, 0.0], present, True, False) == ["0.93", ""]
    assert slot_labels([0.934, 0.1], [1.2, 0.0], present, False, True) == ["1.20", ""]


@pytest.mark.slow
def test_render_writes_frames_gif_and_four_panel_figure(run, tmp_path):
    out = E.render(run, k=1, out_dir=str(tmp_path / "frames"), every=25)
    assert len(out["gifs"]) == 1 and os.path.exists(out["gifs"][0])
    o = out["outcomes"][0]
    t_end = int(round(o["seconds"] / 0.1)) - 1
    expected = len(set(range(0, t_end + 1, 25)) | {t_end})
    assert len(out["frames"]) == expected and all(os.path.exists(f) for f in out["frames"])
    assert Image.open(out["gifs"][0]).n_frames == expected
    fig = Image.open(out["figure"])
    assert fig.size[0] > 3 * fig.size[1]                   # four panels side by side
    assert np.asarray(fig.convert("L")).std() > 10
    # frames of a scenario are those of evaluation scenario 0 (same fixed key)
    assert o["outcome"] in ("completed", "collision", "timeout")


# ------------------------------------------------------------------------------------------------
# eval.json and the command line
# ------------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_json_round_trip(sweep, tmp_path):
    path = sweep.to_json(str(tmp_path / "t.json"))
    data = json.load(open(path))                           # strict JSON (nan -> null)
    back = E.EvalTable.from_dict(data)
    assert len(back) == 3 and back.rows[0]["completion_rate_mean"] == sweep.rows[0]["completion_rate_mean"]
    assert back.rows[0]["flip_frac_mean"] is None
    assert E.setting_key(sweep.rows[0]) == "four_way|p=0.5|peds|none|n=32"


@pytest.mark.slow
def test_cli_evaluates_merges_eval_json_and_compares(run, cli, tmp_path, capsys):
    d = run.run_dir
    assert cli.main(["--run", d, "--episodes", "32", "--p-aggressive", "0.5", "0.7", "0.9"]) == 0
    assert "completion" in capsys.readouterr().out
    data = json.load(open(os.path.join(d, "eval.json")))
    assert {"four_way|p=0.5|peds|none|n=32", "four_way|p=0.9|peds|none|n=32"} <= set(data)
    # a cached row is reused while it holds every metric; one written before a metric existed is not
    setting = dict(layout="four_way", p_aggressive=0.5, pedestrians=True, manipulate="none", episodes=32)
    assert E.table.cached_rows(d, [setting])[0]["discounted_return_mean"] is not None
    stale = json.loads(json.dumps(data))
    del stale["four_way|p=0.5|peds|none|n=32"]["discounted_return_mean"]
    with open(os.path.join(d, "eval.json"), "w") as f:
        json.dump(stale, f)
    assert E.table.cached_rows(d, [setting]) is None
    with open(os.path.join(d, "eval.json"), "w") as f:
        json.dump(data, f)
    assert cli.main(["--run", d, "--episodes", "8", "--p-aggressive", "0.5", "0.7", "0.9",
                     "--no-pedestrians"]) == 0
    data = json.load(open(os.path.join(d, "eval.json")))
    assert "four_way|p=0.7|no_peds|none|n=8" in data and "four_way|p=0.7|peds|none|n=32" in data
    # a second method: a copy of the run under another name, compared from eval.json (no evaluation)
    other = os.path.join(os.path.dirname(d), "tiny_copy")
    shutil.copytree(d, other, dirs_exist_ok=True)
    out = tmp_path / "cmp"
    capsys.readouterr()
    assert cli.main(["--compare", d, other, "--episodes", "32", "--p-aggressive", "0.5", "0.7", "0.9",
                     "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "tiny_copy" in cap.out and cap.err.count("using") == 2
    assert os.path.getsize(out / "outcomes.png") > 1000 and os.path.getsize(out / "robustness.png") > 1000
    assert os.path.getsize(out / "learning_curves.png") > 1000
    assert len(json.load(open(out / "comparison.json"))["rows"]) == 6


@pytest.mark.slow
def test_cli_bad_input_exits_2(run, cli, tmp_path, capsys, no_compile):
    with pytest.raises(SystemExit) as e:
        cli.main(["--run", run.run_dir, "--p-aggressive", "1.5"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main(["--run", run.run_dir, "--manipulate", "sideways"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main([])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main(["--run", run.run_dir, "--pedestrians", "--no-pedestrians"])
    assert e.value.code == 2 and "not allowed with" in capsys.readouterr().err
    assert cli.parser().parse_args(["--run", "r"]).pedestrians is None
    capsys.readouterr()
    assert cli.main(["--run", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err


@pytest.mark.slow
def test_package_level_evaluate_is_callable(run, sweep):
    import jaxnav.evaluate.table  # noqa: F401  (importing a submodule later must not rebind it)

    # the package is callable: jaxnav.evaluate(result) is jaxnav.evaluate.evaluate(result)
    assert jaxnav.evaluate is E and E.__name__ == "jaxnav.evaluate" and E.__path__ and callable(jaxnav.evaluate)
    assert "evaluate" in jaxnav.__all__
    again = jaxnav.evaluate(run, episodes=32, p_aggressive=PS)        # the sweep fixture's compiled shape
    assert [r["completion_rate_mean"] for r in again.rows] == [r["completion_rate_mean"] for r in sweep.rows]


@pytest.mark.research
def test_policy_probe_reads_memories_on_the_same_decisions(run):
    """research/policy_probe.py: the logistic read-out on synthetic data, and the trained and the
    initial network's memories recorded side by side along the trained policy's decisions."""
    spec = importlib.util.spec_from_file_location("policy_probe", os.path.join(ROOT, "research", "policy_probe.py"))
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 3))
    y = (x[:, 0] - 0.5 * x[:, 2] > 0).astype(int)                    # linearly separable
    assert probe.logistic_probe(x[:300], y[:300], x[300:], y[300:]) >= 0.97
    y_noise = rng.integers(0, 2, 400)                                   # nothing to read
    assert abs(probe.logistic_probe(x[:300], y_noise[:300], x[300:], y_noise[300:]) - 0.5) < 0.12
    rec = probe.collect(run, episodes=6, p_aggressive=0.5, seed=0)
    b, t = rec["done"].shape
    assert b == 6 and t == -(-250 // run.cfg.policy.decision_interval)
    assert rec["memory"].shape == rec["init_memory"].shape == (b, t, 4 * run.cfg.encoder.hidden)
    assert not np.allclose(rec["memory"], rec["init_memory"])        # two nets, one trajectory
    np.testing.assert_array_equal(rec["memory"][:, 0], 0.0)            # a fresh episode's memory
    for name, _ in probe.LANES:
        lane = rec["lanes"][name]
        assert set(np.unique(lane["intention"][lane["valid"]])) <= {0, 1}
        assert np.all(lane["to_conflict"][lane["valid"]] > 0) and np.all(lane["to_conflict"][lane["valid"]] < 40)


# ------------------------------------------------------------------------------------------------
# the paired comparison with a scripted policy (where the learner loses)
# ------------------------------------------------------------------------------------------------

def _paired_fields():
    """Three hand-made episodes of 6 decisions (3 simulator steps each) with 4 vehicle slots
    (east, east, west, south): a goal after standing 0.9 s, a collision with the south (stop-sign)
    vehicle, a time-out."""
    from jaxnav.sim import layout as L

    B, T, N = 3, 6, 4
    f = dict(time=np.tile(np.arange(T) * 3, (B, 1)), ego_s=np.full((B, T), -10.0), ego_v=np.zeros((B, T)),
             veh_s=np.full((B, T, N), 20.0), veh_v=np.full((B, T, N), 8.0), veh_active=np.ones((B, T, N), bool),
             trait=np.zeros((B, T, N), np.int32), intention=np.zeros((B, T, N), np.int32),
             done=np.zeros((B, T), bool), goal=np.zeros((B, T), bool), collision=np.zeros((B, T), bool),
             contact=np.zeros((B, T, 1 + N + 2), bool))
    f["ego_s"][0, 3:] = [L.EGO_COMMIT_S + 0.1, 2.0, 8.0]
    f["ego_v"][0, 3:] = 4.0
    f["done"][0, 5] = f["goal"][0, 5] = True
    f["ego_s"][1, 1:] = L.EGO_COMMIT_S + 1.0
    f["ego_v"][1, 1:] = 3.0
    f["done"][1, 2] = f["collision"][1, 2] = True
    f["contact"][1, 2, 4] = True                            # agent 4 = vehicle slot 3 (south lane)
    f["trait"][1, 2, 3], f["intention"][1, 2, 3], f["veh_v"][1, 2, 3] = 1, 1, 5.0
    return f, L.lane_arrays(L.FOUR_WAY, N)


def test_paired_summaries_of_hand_made_episodes():
    from jaxnav.evaluate import paired as P

    f, lanes = _paired_fields()
    goal, hit, late = P.summarise(f, lanes)
    assert goal["outcome"] == "goal" and goal["go_s"] == pytest.approx(0.9) and goal["end_s"] == pytest.approx(1.5)
    assert goal["wait_s"] == pytest.approx(0.9)             # three decisions of 0.3 s below 0.5 m/s
    assert hit["outcome"] == "collision" and hit["go_s"] == pytest.approx(0.3) and hit["wait_s"] == pytest.approx(0.3)
    assert hit["hit"]["kind"] == "stop-sign vehicle"
    assert (hit["hit"]["trait"], hit["hit"]["intention"], hit["hit"]["speed"], hit["hit"]["ego_speed"]) == (1, 1, 5.0, 3.0)
    assert late["outcome"] == "timeout" and late["go_s"] is None and late["wait_s"] == pytest.approx(1.8)
    assert late["stop_gap_m"] == pytest.approx(-3.5 - (-10.0 + 2.25))


def test_waited_for_is_the_vehicle_nearest_the_conflict_in_time():
    from jaxnav.evaluate import paired as P

    f, lanes = _paired_fields()
    c = lanes["ego_conflict_s"]
    f["veh_s"][2, 4] = [c[0] - 10.0, c[1] - 30.0, c[2] - 0.2, c[3] - 1.0]
    f["veh_v"][2, 4] = [10.0, 10.0, 0.0, 1.0]
    f["veh_active"][2, 4, 3] = False                        # the nearest in distance is absent
    w = P.waited_for(f, lanes, 2, at_s=1.25)                # nearest decision: time 12 steps (t = 4)
    assert w["kind"] == "priority vehicle, yielding" and w["stopped"]
    assert w["distance"] == pytest.approx(0.2, abs=1e-5) and w["ttc"] == pytest.approx(0.4, abs=1e-5)
    f["intention"][2, 4, 2] = 1
    f["veh_s"][2, 4, 2] = c[2] + 3.0                        # past its conflict point: not waited for
    w = P.waited_for(f, lanes, 2, at_s=1.2)
    assert w["kind"] == "priority vehicle, yielding" and w["ttc"] == pytest.approx(1.0) and not w["stopped"]


def test_paired_tables_count_outcome_pairs_and_losses():
    from jaxnav.evaluate import paired as P

    f, lanes = _paired_fields()
    learner = P.summarise(f, lanes)
    reference = [dict(learner[0]), dict(learner[0]), dict(learner[0])]        # the reference completes all
    p = P.Paired(method="m", against="ref", setting=dict(layout="four_way", p_aggressive=0.5, pedestrians=True,
                                                           episodes=3),
                 seeds=[0], learner=[learner], reference=reference,
                 waits=[{2: P.waited_for(f, lanes, 2, reference[2]["go_s"])}])
    t = p.tables()
    assert t["pairs"]["goal|goal"] == t["pairs"]["collision|goal"] == t["pairs"]["timeout|goal"] == pytest.approx(1 / 3)
    assert sum(t["pairs"].values()) == pytest.approx(1.0) and t["reference"]["goal"] == 1.0
    assert t["collisions"]["count"] == 1 and t["collisions"]["kind"]["stop-sign vehicle"] == 1.0
    assert t["collisions"]["went_earlier_s_median"] == pytest.approx(0.9 - 0.3)
    assert t["timeouts"]["count"] == 1 and t["timeouts"]["never_went"] == 1.0
    assert t["timeouts"]["waited_for"]["count"] == 1
    text = P.to_markdown(p)
    assert "| collision | 0.0 % |" not in text and "| collision | 33.3 % | 0.0 % | 0.0 % | 33.3 % |" in text


@pytest.mark.slow
def test_cli_against_pairs_the_run_with_a_policy(run, sweep, cli, capsys):
    d = run.run_dir
    assert cli.main(["--run", d, "--against", "always_go", "--episodes", "32", "--p-aggressive", "0.5",
                     "--batch-size", "32"]) == 0
    out = capsys.readouterr().out
    assert "against always_go" in out
    stem = os.path.join(d, "paired", "always_go__four_way__p=0.5__peds__none__n=32")
    data = json.load(open(stem + ".json"))
    t = data["tables"]
    assert sum(t["pairs"].values()) == pytest.approx(1.0)
    # the traced episodes are the evaluation's: the learner's outcomes are the sweep's rates at p 0.5
    row = sweep.rows[0]
    assert t["learner"]["goal"] == pytest.approx(row["completion_rate_mean"])
    assert t["learner"]["collision"] == pytest.approx(row["collision_rate_mean"])
    from jaxnav.evaluate import paired as P
    from jaxnav.evaluate.baselines import evaluate_policy

    ref = evaluate_policy("always_go", episodes=32, p_aggressive=0.5, env_params=run.cfg.env_params(),
                          n_vehicles=run.cfg.world.n_vehicles, n_pedestrians=run.cfg.world.n_pedestrians).rows[0]
    assert t["reference"]["goal"] == pytest.approx(ref["completion_rate_mean"])
    assert t["reference"]["collision"] == pytest.approx(ref["collision_rate_mean"])
    assert os.path.exists(stem + ".md") and (data["example"] is None) == (not os.path.exists(stem + ".png"))
    with pytest.raises(SystemExit):
        cli.main(["--against", "always_go"])                 # needs --run
    with pytest.raises(ValueError, match="unknown policy"):
        P.paired(run, against="nobody")
