"""Checkpoints: a round trip, a clear error when the saved tree lacks what is asked for, a damaged
newest checkpoint (the older intact one is named and restores; no orphaned reads are left to
print tracebacks), and discarding the checkpoints after a step."""

import gc
import logging
import sys
import time

import numpy as np
import pytest

from jaxnav import checkpoint
from jaxnav.checkpoint import CheckpointError


def test_round_trip_and_missing_key_is_named(tmp_path):
    old = {"params": {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}, "env": {"s": np.ones(4, np.float32)}}
    checkpoint.save(str(tmp_path), 3, old)
    back = checkpoint.restore(str(tmp_path), old)
    np.testing.assert_array_equal(back["params"]["w"], old["params"]["w"])
    # a newer training state with one more field: the error names the field that is missing
    new = {**old, "env": {**old["env"], "obs_noise": np.zeros(8, np.float32)}}
    with pytest.raises(CheckpointError, match="lacks env/obs_noise"):
        checkpoint.restore(str(tmp_path), new)


def _tree(n=64, value=0.0):
    """Enough arrays (random, so they do not compress away) that a restore has many reads in
    flight when one of them fails."""
    rng = np.random.default_rng(0)
    return {f"a{i:02d}": (value + rng.standard_normal((32, 32))).astype(np.float32) for i in range(n)}


def _truncate_largest_data_file(step_dir):
    """Empty the biggest array data file (Orbax's OCDBT ``d/`` files) of a checkpoint step."""
    files = [p for p in step_dir.rglob("*") if p.is_file() and p.parent.name == "d"]
    max(files, key=lambda p: p.stat().st_size).write_bytes(b"")


def test_damaged_newest_names_the_older_intact_one_which_restores(tmp_path):
    checkpoint.save(str(tmp_path), 1, _tree(value=1.0))
    checkpoint.save(str(tmp_path), 2, _tree(value=2.0))
    _truncate_largest_data_file(tmp_path / "2")
    with pytest.raises(CheckpointError,
                       match=r"checkpoint 2 .* could not be restored.*older checkpoint 1 is intact.*step=1") as info:
        checkpoint.restore(str(tmp_path), _tree())
    assert info.value.step == 2 and info.value.intact_steps == (1,)
    back = checkpoint.restore(str(tmp_path), _tree(), step=1)
    np.testing.assert_array_equal(back["a03"], _tree(value=1.0)["a03"])
    assert not np.array_equal(back["a03"], _tree(value=2.0)["a03"])
    with pytest.raises(CheckpointError, match="no checkpoint 7 .*holds 1 and 2"):
        checkpoint.restore(str(tmp_path), _tree(), step=7)


def test_failed_restore_leaves_no_orphaned_reads(tmp_path, monkeypatch):
    """Orbax closes its event loop when the first read fails; the reads still in flight must not
    call back into the closed loop ('RuntimeError: Event loop is closed' tracebacks on stderr)
    nor leave tasks with exceptions nobody retrieved ('Task exception was never retrieved')."""
    checkpoint.save(str(tmp_path), 1, _tree())
    _truncate_largest_data_file(tmp_path / "1")
    unraisable, logged = [], []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)

    class Collect(logging.Handler):
        def emit(self, record):
            logged.append(record.getMessage())

    handler = Collect()
    logging.getLogger("asyncio").addHandler(handler)
    try:
        for _ in range(5):
            with pytest.raises(CheckpointError, match="could not be restored"):
                checkpoint.restore(str(tmp_path), _tree())
            gc.collect()
        time.sleep(0.5)         # callbacks of abandoned reads come from Tensorstore's threads
        gc.collect()
    finally:
        logging.getLogger("asyncio").removeHandler(handler)
    assert [repr(u.exc_value) for u in unraisable] == [] and logged == []


def test_discard_after_removes_later_steps_so_they_can_be_saved_again(tmp_path):
    for s in (1, 2, 3):
        checkpoint.save(str(tmp_path), s, _tree(n=2, value=float(s)))
    assert checkpoint.all_steps(str(tmp_path)) == [2, 3]          # max_to_keep=2
    assert checkpoint.discard_after(str(tmp_path), 2) == [3]
    assert checkpoint.all_steps(str(tmp_path)) == [2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["2"]   # nothing left half-deleted
    checkpoint.save(str(tmp_path), 3, _tree(n=2, value=30.0))     # step 3 can be written again
    np.testing.assert_array_equal(checkpoint.restore(str(tmp_path), _tree(n=2))["a00"], _tree(n=2, value=30.0)["a00"])
