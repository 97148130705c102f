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


def _saved_paths(directory: str, step: int) -> set[tuple[str, ...]] | None:
    """Key paths of the arrays saved in checkpoint ``step`` (from Orbax's metadata file)."""
    import ast
    import json

    meta = os.path.join(directory, str(step), "default", "_METADATA")
    try:
        with open(meta) as f:
            return {tuple(ast.literal_eval(k)) for k in json.load(f)["tree_metadata"]}
    except (OSError, ValueError, KeyError, SyntaxError):
        return None


def _key_name(k) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def _mismatch(directory: str, step: int, template) -> str | None:
    """A readable account of how the saved tree's keys differ from ``template``'s, if they do."""
    saved = _saved_paths(directory, step)
    if saved is None:
        return None
    wanted = {tuple(_key_name(k) for k in path) for path, _ in jax.tree_util.tree_flatten_with_path(template)[0]}
    # (the metadata also lists empty placeholders, e.g. optax's EmptyState, so only keys the
    # template needs and the checkpoint lacks are reported)
    missing = sorted(wanted - saved)
    if not missing:
        return None
    shown = ", ".join("/".join(p) for p in missing[:3]) + (f" (+{len(missing) - 3} more)" if len(missing) > 3 else "")
    return (f"it was written by another version of jaxnav's training state and lacks {shown}. "
            "Retrain the run with this version (train.py --fresh), or use the version that wrote it.")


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
        raise CheckpointError(f"checkpoint {step} in {directory} could not be restored: "
                              f"{_mismatch(directory, step, abstract) or e}") from e
    finally:
        mngr.close()
    return jax.tree.map(lambda t, x: np.asarray(x, dtype=np.asarray(t).dtype), template, tree)
