"""Starting checks in fresh processes for the distributed tests (the device count and the
distributed system are fixed when JAX starts)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def env(**extra):
    """The environment of a check's process: this one's, without jaxnav / JAX distributed / XLA
    settings, with the repository on ``PYTHONPATH``, plus ``extra``."""
    out = {k: v for k, v in os.environ.items() if not k.startswith(("JAXNAV_", "JAX_COORDINATOR", "XLA_FLAGS"))}
    out.update(PYTHONPATH=ROOT + os.pathsep + out.get("PYTHONPATH", ""), **extra)
    return out


def run(args, **extra):
    """``python -m args`` from the repository root in a fresh process (:func:`env`)."""
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=env(**extra), capture_output=True,
                          text=True, timeout=600)
