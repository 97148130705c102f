"""Two processes training together over loopback (``jax.distributed``), each a fresh process:
see ``multiprocess_check.py``."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from tests.learn.procs import ROOT, env, run

pytestmark = pytest.mark.slow   # compiles in subprocesses


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _two_processes(run_dir, tmp_path, updates, tag):
    port = _free_port()
    outs = [tmp_path / f"{tag}{i}.json" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-m", "tests.learn.multiprocess_check", str(i), str(port),
                               str(run_dir), str(outs[i]), "--updates", str(updates)],
                              cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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

    out = run(["tests.learn.multiprocess_check", "0", "0", str(tmp_path / "single"), str(tmp_path / "s.json"),
                "--single", "--updates", "6"])
    assert out.returncode == 0, out.stderr[-3000:]
    single = json.load(open(tmp_path / "s.json"))
    for x, y in zip(resumed[0]["params"], single["params"]):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)
