"""Training and evaluation on a device mesh: 4 simulated CPU devices, and two processes over
loopback (``jax.distributed``). Each check runs in a fresh process (the device count and the
distributed system are fixed when JAX starts): see ``mesh_check.py`` / ``multiprocess_check.py``."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from jaxnav.learn import distribute

pytestmark = pytest.mark.slow   # compiles in subprocesses

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAXNAV_", "JAX_COORDINATOR", "XLA_FLAGS"))}
    env.update(PYTHONPATH=ROOT + os.pathsep + env.get("PYTHONPATH", ""), **extra)
    return env


def _run(args, **extra):
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=_env(**extra), capture_output=True,
                          text=True, timeout=600)


def test_on_four_simulated_devices():
    """One process with 4 simulated CPU devices (one start for all checks): envs — 8
    environments over 4 devices give one device's parameters (float tolerance); seeds — 4 seeds,
    one per device, likewise; indivisible — 6 environments on 4 devices is a clear error before
    compiling; eval — scenarios over 4 devices give one device's metrics; sweep — a
    p(Aggressive) sweep over 4 devices (one lane per device) gives one device's parameters."""
    checks = ["indivisible", "envs", "seeds", "eval", "sweep"]
    out = _run(["tests.learn.mesh_check", *checks], XLA_FLAGS="--xla_force_host_platform_device_count=4")
    assert out.returncode == 0, out.stdout + out.stderr[-3000:]
    for c in checks:
        assert f"OK {c}" in out.stdout, out.stdout


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _two_processes(run_dir, tmp_path, updates, tag):
    port = _free_port()
    outs = [tmp_path / f"{tag}{i}.json" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-m", "tests.learn.multiprocess_check", str(i), str(port),
                               str(run_dir), str(outs[i]), "--updates", str(updates)],
                              cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    logs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, logs):
        assert p.returncode == 0, err[-3000:]
    return [json.load(open(o)) for o in outs]


def test_two_processes_train_together_and_resume(tmp_path):
    """Two processes (one CPU device each) train a few updates together over loopback: they end
    with the same parameters, equal to one process's with the same total batch and key; one
    run directory is written (by process 0), and a second launch resumes from its checkpoint."""
    run_dir = tmp_path / "runs"
    first = _two_processes(run_dir, tmp_path, 4, "a")
    assert [r["mode"] for r in first] == ["envs", "envs"] and [r["step"] for r in first] == [4, 4]
    for x, y in zip(first[0]["params"], first[1]["params"]):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    files = sorted(os.listdir(run_dir / "mp"))
    assert files == ["checkpoints", "config.yaml", "learning_curve.png", "metrics.csv"], files
    assert sorted(os.listdir(run_dir / "mp" / "checkpoints")) == ["2", "4"]
    assert len(open(run_dir / "mp" / "metrics.csv").read().splitlines()) == 1 + 4      # header + 4 updates

    resumed = _two_processes(run_dir, tmp_path, 6, "b")          # total raised: goes on from update 4
    assert [r["step"] for r in resumed] == [6, 6]
    assert len(open(run_dir / "mp" / "metrics.csv").read().splitlines()) == 1 + 6

    out = _run(["tests.learn.multiprocess_check", "0", "0", str(tmp_path / "single"), str(tmp_path / "s.json"),
                "--single", "--updates", "6"])
    assert out.returncode == 0, out.stderr[-3000:]
    single = json.load(open(tmp_path / "s.json"))
    for x, y in zip(resumed[0]["params"], single["params"]):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)


def test_plan_on_one_device_is_the_plain_program():
    pl = distribute.plan(3, 64, "all")
    assert pl.mode == "single" and pl.mesh is None and pl.runner_shardings(object()) is None
    with pytest.raises(ValueError, match="2 asked for, 1 available"):
        distribute.plan(1, 64, "2")
