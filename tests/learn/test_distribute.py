"""Training and evaluation on 4 simulated CPU devices, in a fresh process (the device count is
fixed when JAX starts): see ``mesh_check.py``. The two-process check is in ``test_multihost.py``
(its own file, so that pytest-xdist can run the two slowest checks on different workers)."""

import pytest

from jaxnav.learn import distribute
from tests.learn.procs import run

pytestmark = pytest.mark.slow   # compiles in subprocesses


def test_on_four_simulated_devices():
    """One process with 4 simulated CPU devices (one start for all checks): envs — 8
    environments over 4 devices give one device's parameters (float tolerance); seeds — 4 seeds
    are placed one per device (that this layout trains as one device is the sweep's check);
    indivisible — 6 environments on 4 devices is a clear error before compiling; eval —
    scenarios over 4 devices give one device's metrics; sweep — a p(Aggressive) sweep over 4
    devices (one lane per device) gives one device's parameters."""
    checks = ["indivisible", "envs", "seeds", "eval", "sweep"]
    out = run(["tests.learn.mesh_check", *checks], XLA_FLAGS="--xla_force_host_platform_device_count=4")
    assert out.returncode == 0, out.stdout + out.stderr[-3000:]
    for c in checks:
        assert f"OK {c}" in out.stdout, out.stdout


def test_plan_on_one_device_is_the_plain_program():
    pl = distribute.plan(3, 64, "all")
    assert pl.mode == "single" and pl.mesh is None and pl.runner_shardings(object()) is None
    with pytest.raises(ValueError, match="2 asked for, 1 available"):
        distribute.plan(1, 64, "2")
