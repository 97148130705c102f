"""Atomic checkpoints (Orbax): a run's full training state, restorable bit for bit.

Orbax writes each step to a temporary directory and renames it when complete, so a kill during
a save never leaves a half-written checkpoint behind; the newest complete step is restored.
When it is damaged, the error names the older steps that still restore (``restore(..., step=N)``),
and :func:`discard_after` drops the steps after one (to resume from it).
"""

from __future__ import annotations

import os
import shutil
import uuid

import jax
import numpy as np


class CheckpointError(RuntimeError):
    """A run directory or checkpoint is missing, incomplete or does not match.

    ``step`` is the checkpoint that failed (if one did) and ``intact_steps`` the older
    checkpoints of the same directory that were restored successfully instead (newest first)."""

    def __init__(self, message: str, step: int | None = None, intact_steps: tuple[int, ...] = ()):
        super().__init__(message)
        self.step = step
        self.intact_steps = tuple(intact_steps)


_DRAIN_SECONDS = 60.0


def _draining_loop_policy():
    """An event loop policy whose loops finish their pending tasks before they close.

    Orbax runs a restore's reads (Tensorstore futures, gathered) in a fresh event loop and
    closes it as soon as the first read fails: ``asyncio.gather`` does not cancel the other
    reads, so they complete afterwards on Tensorstore's threads, whose callbacks then call
    ``call_soon_threadsafe`` on the closed loop (``RuntimeError: Event loop is closed``
    tracebacks on stderr), and their tasks are collected with exceptions nobody retrieved
    (``Task exception was never retrieved``). A loop of this policy instead runs until those
    reads are done (at most ``_DRAIN_SECONDS``; then they are cancelled) and closes after."""
    import asyncio

    base = getattr(asyncio.DefaultEventLoopPolicy, "_loop_factory", asyncio.SelectorEventLoop)

    class DrainingLoop(base):
        def close(self):
            if not self.is_closed() and not self.is_running():
                try:
                    pending = asyncio.all_tasks(self)
                    if pending:
                        self.run_until_complete(asyncio.wait(pending, timeout=_DRAIN_SECONDS))
                        for t in pending:
                            if not t.done():
                                t.cancel()
                        self.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
                    self.run_until_complete(asyncio.sleep(0))   # the done-callbacks (gather's) run
                except Exception:  # closing must not fail; the restore's own error is what counts
                    pass
            super().close()

    class DrainingPolicy(asyncio.DefaultEventLoopPolicy):
        def new_event_loop(self):
            return DrainingLoop()

    return DrainingPolicy()


def _manager(directory: str, create: bool):
    import orbax.checkpoint as ocp

    extra = {}
    if jax.process_count() > 1:
        # in a multi-process run each process reads (and process 0 alone writes) host numpy
        # trees, so no manager waits for the others
        me = jax.process_index()
        extra["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
            primary_host=me, active_processes={me}, barrier_sync_key_prefix=f"jaxnav_p{me}")
        if create:      # Orbax does not create the root with active_processes set
            os.makedirs(directory, exist_ok=True)
            create = False
    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=create, enable_async_checkpointing=False, **extra)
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


def all_steps(directory: str) -> list[int]:
    """The complete checkpoints under ``directory``, oldest first (``[]`` if none)."""
    if not os.path.isdir(directory):
        return []
    mngr = _manager(directory, create=False)
    try:
        return sorted(int(s) for s in mngr.all_steps())
    finally:
        mngr.close()


def discard_after(directory: str, step: int) -> list[int]:
    """Delete the checkpoints after ``step`` (to resume from it); returns the steps deleted.

    Each is first renamed out of the way (a name Orbax does not read as a step), so a kill
    part-way never leaves a half-deleted directory that looks like a checkpoint."""
    later = [s for s in all_steps(directory) if s > step]
    for s in sorted(later, reverse=True):
        path = os.path.join(directory, str(s))
        trash = os.path.join(directory, f".discarded-{s}-{uuid.uuid4().hex[:8]}")
        os.rename(path, trash)
        shutil.rmtree(trash)
    return later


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


def _restore_step(directory: str, step: int, abstract):
    """Restore ``step`` into ``abstract`` (zeros); raises whatever Orbax raises."""
    import orbax.checkpoint as ocp

    import asyncio

    mngr = _manager(directory, create=False)
    previous = asyncio.get_event_loop_policy()
    asyncio.set_event_loop_policy(_draining_loop_policy())
    try:
        return mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    finally:
        asyncio.set_event_loop_policy(previous)
        mngr.close()


def restore(directory: str, template, step: int | None = None):
    """Restore the checkpoint ``step`` (default: newest) into the structure of ``template``.

    Raises :class:`CheckpointError` if there is no such checkpoint or it cannot be restored; when
    the newest one is damaged, the message names the older checkpoints that restore
    (``e.intact_steps``; restore one with ``step=N``)."""
    if not os.path.isdir(directory):
        raise CheckpointError(f"no checkpoint directory at {directory}")
    steps = all_steps(directory)
    if not steps:
        raise CheckpointError(f"no complete checkpoint in {directory}")
    newest = step is None
    if newest:
        step = steps[-1]
    elif int(step) not in steps:
        raise CheckpointError(f"no checkpoint {step} in {directory} (it holds {_listing(steps)})")
    step = int(step)
    abstract = jax.tree.map(lambda x: np.zeros(np.shape(x), np.asarray(x).dtype), template)
    try:
        tree = _restore_step(directory, step, abstract)
    except Exception as e:  # orbax raises several types for corrupt or mismatched trees
        mismatch = _mismatch(directory, step, abstract)
        msg = f"checkpoint {step} in {directory} could not be restored: {mismatch or e}"
        intact = ()
        if newest and mismatch is None:
            intact = tuple(s for s in reversed(steps[:-1]) if _restores(directory, s, abstract))
            if intact:
                msg += (f". The older checkpoint{'s' if len(intact) > 1 else ''} {_listing(intact)} "
                        f"{'are' if len(intact) > 1 else 'is'} intact: restore it with step={intact[0]}")
        raise CheckpointError(msg, step=step, intact_steps=intact) from e
    return jax.tree.map(lambda t, x: np.asarray(x, dtype=np.asarray(t).dtype), template, tree)


def _restores(directory: str, step: int, abstract) -> bool:
    try:
        _restore_step(directory, step, abstract)
    except Exception:
        return False
    return True


def _listing(steps) -> str:
    steps = [str(s) for s in steps]
    return steps[0] if len(steps) == 1 else ", ".join(steps[:-1]) + " and " + steps[-1]
