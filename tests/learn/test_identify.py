"""The supervised identifiability run (jaxnav.learn.identify): shapes, counts and the split of
the near vehicles into crossing lanes and the stop-sign lane."""

import math

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.evaluate.scenarios import scenario_keys
from jaxnav.learn.identify import IdentifyConfig, heldout_accuracy, train_isi

TINY = IdentifyConfig(hidden=8, num_envs=4, rollout_len=12, iterations=3, epochs=2)
SMALL = dict(n_vehicles=4, n_pedestrians=2)


@pytest.fixture(scope="module")
def trained():
    env = jaxnav.make("four_way", **SMALL)
    params, hist = train_isi(env, env.default_params, TINY)
    return env, params, hist


def test_training_history_and_params_are_finite(trained):
    env, params, (loss, trait_acc, intention_acc) = trained
    assert loss.shape == trait_acc.shape == intention_acc.shape == (TINY.iterations,)
    assert np.all(np.isfinite(np.asarray(loss))) and np.all(np.asarray(loss) > 0)
    for acc in (trait_acc, intention_acc):
        assert np.all((np.asarray(acc) >= 0) & (np.asarray(acc) <= 1))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params))


def test_heldout_counts_split_into_crossing_and_stop_sign_lanes(trained):
    env, params, _ = trained
    acc = heldout_accuracy(env, env.default_params, params, scenario_keys(6), TINY, max_steps=40)
    n, h, v = acc["vehicle_steps_near"], acc["vehicle_steps_near_horizontal"], acc["vehicle_steps_near_vertical"]
    assert 0 < n <= acc["vehicle_steps"] and h + v == n and h > 0 and v > 0   # 4 slots: 3 crossing, 1 vertical
    for k in ("trait", "intention"):
        parts = acc[f"{k}_acc_near_horizontal"] * h + acc[f"{k}_acc_near_vertical"] * v
        assert math.isclose(parts, acc[f"{k}_acc_near"] * n, rel_tol=1e-9, abs_tol=1e-9)
        assert all(0.0 <= acc[f"{k}_acc{g}"] <= 1.0 for g in ("", "_near", "_near_horizontal", "_near_vertical"))
    # without the north branch the vertical slots stay empty: no vertical vehicle-steps at all
    tj = jaxnav.make("t_junction", **SMALL)
    acc_tj = heldout_accuracy(tj, tj.default_params, params, scenario_keys(6), TINY, max_steps=40)
    assert acc_tj["vehicle_steps_near_vertical"] == 0 and math.isnan(acc_tj["trait_acc_near_vertical"])
    assert acc_tj["vehicle_steps_near_horizontal"] == acc_tj["vehicle_steps_near"] > 0
