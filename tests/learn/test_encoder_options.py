"""The encoder extensions in the learner (``encoder.motion_inputs``, ``encoder.relative_edges``):
the config reaches both encoders and the carries, and bad values are refused. (No compile: the
extensions themselves are tested in ``tests/nets``, trained in ``tests/learn/test_identify.py``.)"""

import pytest

from jaxnav.config import ConfigError
from jaxnav.learn import rollout as R
from jaxnav.learn.pretrain import Pretrainer
from jaxnav.learn.variants import build_networks
from tests.learn.conftest import tiny


def test_both_encoders_and_their_carries_follow_the_config():
    for on in (True, False):
        cfg = tiny(motion_inputs=on, relative_edges=on)      # the full method: both encoders
        nw = build_networks(cfg)
        for enc in (nw.aux_encoder, nw.cf_encoder, Pretrainer(cfg).encoder):
            assert (enc.motion_inputs, enc.relative_edges) == (on, on)
        carry = R.initial_carry(cfg, nw, 1 + cfg.world.n_vehicles + cfg.world.n_pedestrians)
        assert ("prev" in carry["aux"]) == on and ("prev" in carry["cf"]) == on
        if on:
            assert carry["aux"]["prev"].shape == (1 + cfg.world.n_vehicles + cfg.world.n_pedestrians, 3)


def test_encoder_options_are_checked():
    with pytest.raises(ConfigError, match="encoder.relative_edges"):
        tiny(**{"encoder.kind": "lstm", "encoder.relative_edges": True})
    with pytest.raises(ConfigError, match="encoder.motion_inputs"):
        tiny(motion_inputs="sometimes")
