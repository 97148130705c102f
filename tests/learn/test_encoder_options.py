"""The encoder extensions in the learner (``encoder_motion_inputs``, ``encoder_relative_edges``):
one PPO update of the ISI method with both, and the config check (its own file, so that the
test scheduler can place it beside the big trainer file)."""

import jax
import numpy as np
import pytest

from jaxnav.config import ConfigError
from jaxnav.learn.run import get_trainer
from tests.learn.conftest import tiny


def test_update_with_both_extensions_is_finite_and_uses_them():
    cfg = tiny(encoder_motion_inputs=True, encoder_relative_edges=True, tp="equal", interactivity=False)
    tr = get_trainer(cfg)
    runner = jax.jit(lambda k: tr.init(k, None))(jax.random.PRNGKey(4))
    new_runner, metrics = tr.update_fn()(runner)
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())
    enc, new_enc = runner.params["aux"]["encoder"], new_runner.params["aux"]["encoder"]
    assert set(enc["graph"]) == {"W", "Q", "U", "a"}
    assert enc["bottom_lstm"]["vehicle"]["kernel_in"].shape[0] == 6          # kinematics + velocity change
    assert not np.allclose(np.asarray(enc["graph"]["U"]["kernel"]), np.asarray(new_enc["graph"]["U"]["kernel"]))


def test_encoder_options_are_checked():
    with pytest.raises(ConfigError, match="encoder_relative_edges"):
        tiny(encoder="lstm", encoder_relative_edges=True)
    with pytest.raises(ConfigError, match="encoder_motion_inputs"):
        tiny(encoder_motion_inputs="sometimes")
