"""Atomic checkpoints (Orbax): a run's full training state, restorable bit for bit.

Orbax writes each step to a temporary directory and renames it when complete, so a kill during
a save never leaves a half-written checkpoint behind; the newest complete step is restored.
"""

from __future__ import annotations

import os

import jax
import numpy as np


class CheckpointError(RuntimeError):
    """A run directory or checkpoint is missing, incomplete or does not match."""


def _manager(directory: str, create: bool):
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=create, enable_async_checkpointing=False)
    return ocp.CheckpointManager(os.path.abspath(directory), options=options)


def save(directory: str, step: int, tree) -> None:
    """Save ``tree`` (a pytree of arrays) as checkpoint ``step`` under ``directory``."""
    import orbax.checkpoint as ocp

    tree = jax.tree.map(np.asarray, tree)
    mngr = _manager(directory, create=True)
    mngr.save(int(step), args=ocp.args.StandardSave(tree), force=True)
    mngr.wait_until_finished()
    mngr.close()


def latest_step(directory: str) -> int | None:
    if not os.path.isdir(directory):
        return None
    mngr = _manager(directory, create=False)
    step = mngr.latest_step()
    mngr.close()
    return step


def restore(directory: str, template, step: int | None = None):
    """Restore the checkpoint ``step`` (default: newest) into the structure of ``template``."""
    import orbax.checkpoint as ocp

    if not os.path.isdir(directory):
        raise CheckpointError(f"no checkpoint directory at {directory}")
    mngr = _manager(directory, create=False)
    step = mngr.latest_step() if step is None else step
    if step is None:
        mngr.close()
        raise CheckpointError(f"no complete checkpoint in {directory}")
    abstract = jax.tree.map(lambda x: np.zeros(np.shape(x), np.asarray(x).dtype), template)
    try:
        tree = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as e:  # orbax raises several types for corrupt or mismatched trees
        raise CheckpointError(f"checkpoint {step} in {directory} could not be restored: {e}") from e
    finally:
        mngr.close()
    return jax.tree.map(lambda t, x: np.asarray(x, dtype=np.asarray(t).dtype), template, tree)
