"""Sweeps over p(Aggressive) (``train_sweep`` / ``train.py --sweep-p-aggressive``): one
compiled program trains every (p, seed) lane; each p gets an ordinary run directory whose
params equal a run of that p alone; resume from the newest step every group has."""

import os
import shutil

import jax
import numpy as np
import pytest
import yaml

import jaxnav
from jaxnav import checkpoint
from jaxnav.config import ConfigError
from jaxnav.learn import run as run_mod
from tests.learn.conftest import tiny

pytestmark = pytest.mark.slow   # trains whole (tiny) runs

FAST = dict(isi="none", tp="none", interactivity=False, num_seeds=2)
PS = (0.2, 0.9)


def _close(a, b, **kw):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), **kw)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    cfg = tiny(**FAST, run_dir=str(root / "runs"))
    results = jaxnav.train_sweep(cfg, PS, quiet=True)
    alone = jaxnav.train(cfg.override({"run.name": "alone", "world.env": {"p_aggressive": 0.9}}), quiet=True)
    return dict(cfg=cfg, root=root, results=results, alone=alone)


def test_sweep_writes_one_ordinary_run_directory_per_value(swept):
    cfg, results = swept["cfg"], swept["results"]
    assert [r.cfg.run.name for r in results] == ["tiny_p0.2", "tiny_p0.9"]
    for r, p in zip(results, PS):
        assert r.run_dir == os.path.join(cfg.run.run_dir, f"tiny_p{p:g}")
        with open(os.path.join(r.run_dir, "config.yaml")) as f:
            assert yaml.safe_load(f)["world"]["env"]["p_aggressive"] == p
        assert [row["update"] for row in r.metrics] == list(range(1, cfg.num_updates + 1))
        assert {"completion_rate_seed0", "completion_rate_seed1"} <= set(r.metrics[0])
        assert checkpoint.all_steps(os.path.join(r.run_dir, "checkpoints")) == [2, 4]
        assert jax.tree.leaves(r.params)[0].shape[0] == cfg.run.num_seeds
        loaded = run_mod.load_run(r.run_dir)          # an ordinary run directory
        _close(loaded.params, r.params, rtol=0, atol=0)
        assert loaded.cfg.world.env["p_aggressive"] == p
    # the lanes learn different things: their worlds differ
    assert not np.allclose(jax.tree.leaves(results[0].params)[0], jax.tree.leaves(results[1].params)[0])


def test_a_sweep_group_equals_the_same_run_alone(swept):
    """Same seed keys, same world (now a vmapped EnvParams instead of compiled-in numbers)."""
    group, alone = swept["results"][1], swept["alone"]
    _close(group.params, alone.params, rtol=1e-4, atol=1e-6)
    for a, b in zip(group.metrics, alone.metrics):
        assert a["completion_rate"] == pytest.approx(b["completion_rate"])
        assert a["value_loss"] == pytest.approx(b["value_loss"], rel=1e-4)


def test_sweep_resumes_from_the_newest_step_every_group_has(swept, tmp_path):
    cfg, results = swept["cfg"], swept["results"]
    root = tmp_path / "runs"
    shutil.copytree(cfg.run.run_dir, root)
    c = cfg.override({"run.run_dir": str(root)})
    # a kill between the two groups' saves: the second group lacks the newest checkpoint
    checkpoint.discard_after(str(root / "tiny_p0.9" / "checkpoints"), 2)
    resumed = jaxnav.train_sweep(c, PS, quiet=True)
    for r, ref in zip(resumed, results):
        _close(r.params, ref.params, rtol=1e-6, atol=1e-7)
        assert [row["update"] for row in r.metrics] == list(range(1, cfg.num_updates + 1))
        assert checkpoint.all_steps(os.path.join(r.run_dir, "checkpoints")) == [2, 4]


def test_interrupted_sweep_resumes_to_the_same_result(swept, tmp_path):
    cfg, results = swept["cfg"], swept["results"]
    c = cfg.override({"run.run_dir": str(tmp_path / "runs")})

    def stop(done, rows):
        assert len(rows) == len(PS) and all(len(r) == done for r in rows)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        jaxnav.train_sweep(c, PS, quiet=True, on_chunk=stop)
    resumed = jaxnav.train_sweep(c, PS, quiet=True)
    for r, ref in zip(resumed, results):
        _close(r.params, ref.params, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("ps, match", [((), "at least one"), ((0.5, 0.5), "twice"), ((0.5, 1.5), "p_aggressive")])
def test_bad_sweeps_are_config_errors(ps, match):
    with pytest.raises(ConfigError, match=match):
        run_mod.sweep_configs(tiny(**FAST), ps)


def test_train_cli_rejects_a_sweep_value_outside_0_1(capsys):
    import sys

    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    import train as train_cli

    with pytest.raises(SystemExit) as e:
        train_cli.parse_args(["--sweep-p-aggressive", "0.5", "1.5"])
    assert e.value.code == 2 and "probabilit" in capsys.readouterr().err
