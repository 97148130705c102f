"""Checks run in a fresh process with 4 simulated CPU devices (``tests/learn/test_distribute.py``
starts it: the device count is fixed when JAX starts, so it cannot be changed in the test process).

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python -m tests.learn.mesh_check CHECK

Each check prints ``OK <check>`` and exits 0, or raises.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from jaxnav.learn.trainer import Trainer
from tests.learn.conftest import tiny


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(jax.device_get(tree))]


def _close(a, b, what, rtol=2e-4, atol=2e-6):
    for i, (x, y) in enumerate(zip(_leaves(a), _leaves(b))):
        np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, err_msg=f"{what}: leaf {i}")


def _train(cfg, num_seeds, cf):
    tr = Trainer(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    runner = tr.init_placed(keys, cf)
    for _ in range(2):                     # 2 chunks x 2 updates
        runner, metrics = tr.chunk_placed(runner)
    return tr, runner, metrics


def check_envs():
    """One seed, 8 environments split over 4 devices == one device with all 8 (Base+ISI(a): the
    graph encoder and the inference head beside the policy; the counterfactual parts are
    replicated like every other parameter)."""
    assert len(jax.devices()) == 4, jax.devices()
    cfg = tiny(num_envs=8, num_minibatches=2, tp="none", interactivity=False)
    cf = None
    tr4, r4, m4 = _train(cfg.override({"run.devices": "4"}), 1, cf)
    assert tr4.placement(1).mode == "envs"
    env_leaf = jax.tree.leaves(r4.env)[0]
    assert len(env_leaf.sharding.device_set) == 4 and not env_leaf.sharding.is_fully_replicated
    assert jax.tree.leaves(r4.params)[0].sharding.is_fully_replicated
    tr1, r1, m1 = _train(cfg.override({"run.devices": "1"}), 1, cf)
    assert tr1.placement(1).mode == "single"
    _close(r4.params, r1.params, "params")
    _close(r4.opt_state, r1.opt_state, "optimiser state")
    for k in ("goals", "collisions", "episodes"):
        np.testing.assert_array_equal(np.asarray(m4[k]), np.asarray(m1[k]), err_msg=k)


def check_seeds():
    """Four seeds are placed one per device: the parameters, Adam's state and the
    environments split over the seed axis. (That the seeds layout trains as one device does
    is ``check_sweep``'s: its 2 values x 2 seeds are 4 lanes in this layout.)"""
    cfg = tiny(isi="none", tp="none", interactivity=False, devices="all")
    tr = Trainer(cfg)
    assert tr.placement(4).mode == "seeds"
    runner = tr.init_placed(jax.random.split(jax.random.PRNGKey(0), 4), None)
    for what in ("params", "opt_state", "env"):
        for leaf in jax.tree.leaves(getattr(runner, what)):
            if getattr(leaf, "ndim", 0) and leaf.shape[0] == 4:
                assert len(leaf.sharding.device_set) == 4 and not leaf.sharding.is_fully_replicated, what


def check_indivisible():
    """A batch that divides over neither seeds nor environments fails before compiling."""
    cfg = tiny(num_envs=6, num_minibatches=2, devices="4")
    tr = Trainer(cfg)
    try:
        tr.placement(1)
    except ValueError as e:
        assert "num_envs (6)" in str(e) and "4 devices" in str(e), e
    else:
        raise AssertionError("no error for 6 environments on 4 devices")
    assert not tr._init_one._cache_size() and not tr.chunk_seeds._cache_size()     # nothing compiled
    try:
        tiny(devices="8") and Trainer(tiny(devices="8")).placement(1)
    except ValueError as e:
        assert "8 asked for, 4 available" in str(e), e
    else:
        raise AssertionError("no error for 8 devices of 4")


def check_eval():
    """Scenarios split over 4 devices give one device's metrics (an odd count: padded)."""
    from jaxnav.evaluate.baselines import evaluate_policy

    for name in ("gap",):                   # reads the observations, goes and waits
        one = evaluate_policy(name, episodes=10, p_aggressive=[0.5, 0.9], n_vehicles=4, n_pedestrians=2)
        four = evaluate_policy(name, episodes=10, p_aggressive=[0.5, 0.9], n_vehicles=4, n_pedestrians=2,
                               devices="all")
        for a, b in zip(one.rows, four.rows):
            for m in ("completion_rate_mean", "collision_rate_mean", "timeout_rate_mean", "time_to_completion_mean"):
                assert a[m] == b[m] or (np.isnan(a[m]) and np.isnan(b[m])), (name, m, a[m], b[m])


def check_sweep():
    """A p(Aggressive) sweep on 4 devices: 2 values x 2 seeds, one lane (and its world) per
    device == the same sweep on one device. (With fewer lanes than devices the environments are
    split and the worlds replicated: the envs layout, checked by ``check_envs``.)"""
    import tempfile

    from jaxnav.learn.run import train_sweep

    with tempfile.TemporaryDirectory() as root:
        for seeds, mode in ((2, "seeds"),):
            cfg = tiny(isi="none", tp="none", interactivity=False, num_seeds=seeds, run_dir=root,
                       name=f"sw{seeds}")
            four = train_sweep(cfg.override({"run.devices": "all"}), (0.2, 0.9), resume=False, quiet=True)
            assert Trainer(cfg.override({"run.devices": "all"})).placement(2 * seeds).mode == mode
            one = train_sweep(cfg.override({"run.devices": "1"}), (0.2, 0.9), resume=False, quiet=True)
            for a, b in zip(four, one):
                _close(a.params, b.params, f"sweep {mode} {a.cfg.run.name}")
                assert [r["completion_rate"] for r in a.metrics] == [r["completion_rate"] for r in b.metrics]


CHECKS = {"sweep": check_sweep, "envs": check_envs, "seeds": check_seeds, "indivisible": check_indivisible, "eval": check_eval}

if __name__ == "__main__":
    for name in sys.argv[1:]:
        CHECKS[name]()
        print(f"OK {name}", flush=True)
