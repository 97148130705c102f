"""Starting checks in fresh processes for the distributed tests (the device count and the
distributed system are fixed when JAX starts)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def env(**extra):
    """The environment of a check's process: this one's, without jaxnav / JAX distributed / XLA
    settings (but for XLA's optimisation level), with the repository on ``PYTHONPATH``, plus
    ``extra`` (its ``XLA_FLAGS`` added to that level)."""
    out = {k: v for k, v in os.environ.items() if not k.startswith(("JAXNAV_", "JAX_COORDINATOR", "XLA_FLAGS"))}
    out.update(PYTHONPATH=ROOT + os.pathsep + out.get("PYTHONPATH", ""), **extra)
    # the suite's optimisation level (tests/conftest.py) carries over; other XLA flags do not
    level = [f for f in os.environ.get("XLA_FLAGS", "").split() if f.startswith(("--xla_backend_optimization_level", "--xla_cpu_use_fusion_emitters"))]
    flags = " ".join(level + out.get("XLA_FLAGS", "").split())
    if flags:
        out["XLA_FLAGS"] = flags
    return out


def run(args, **extra):
    """``python -m args`` from the repository root in a fresh process (:func:`env`)."""
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=env(**extra), capture_output=True,
                          text=True, timeout=600)
