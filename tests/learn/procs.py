"""Starting checks in fresh processes for the distributed tests (the device count and the
distributed system are fixed when JAX starts)."""

import os
import subprocess
import sys

from tests.conftest import SUITE_XLA_FLAGS

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def env(**extra):
    """The environment of a check's process: this one's, without jaxnav / JAX distributed / XLA
    settings (but for the suite's XLA flags, ``tests/conftest.py``), with the repository on
    ``PYTHONPATH``, plus ``extra`` (its ``XLA_FLAGS`` added to the suite's)."""
    out = {k: v for k, v in os.environ.items() if not k.startswith(("JAXNAV_", "JAX_COORDINATOR", "XLA_FLAGS"))}
    out.update(PYTHONPATH=ROOT + os.pathsep + out.get("PYTHONPATH", ""), **extra)
    # the suite's XLA flags carry over; other XLA flags do not
    suite = [f for f in os.environ.get("XLA_FLAGS", "").split() if f.startswith(tuple(SUITE_XLA_FLAGS))]
    flags = " ".join(suite + out.get("XLA_FLAGS", "").split())
    if flags:
        out["XLA_FLAGS"] = flags
    return out


def run(args, **extra):
    """``python -m args`` from the repository root in a fresh process (:func:`env`)."""
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=env(**extra), capture_output=True,
                          text=True, timeout=600)
