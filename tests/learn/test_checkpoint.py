"""Checkpoints: a round trip, and a clear error when the saved tree lacks what is asked for."""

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
