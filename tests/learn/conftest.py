"""Tiny training configs shared by the learner tests (each compile costs seconds)."""

import pytest

from jaxnav.config import load_config
from jaxnav.config_compat import FLAT_KEYS

TINY = {"run.name": "tiny", "world.n_vehicles": 4, "world.n_pedestrians": 2, "encoder.hidden": 8,
        "auxiliary.horizon": 3, "ppo.num_envs": 4, "ppo.rollout_len": 8, "ppo.num_minibatches": 2,
        "ppo.update_epochs": 1, "run.updates_per_chunk": 2, "ppo.total_env_steps": 4 * 8 * 4,
        "counterfactual.env_steps": 4 * 8 * 2, "counterfactual.num_envs": 4, "counterfactual.rollout_len": 8,
        "counterfactual.epochs": 1, "run.eval_episodes": 0}


def tiny(**kw):
    """The tiny config with ``kw`` on top: dotted keys, or a key's short name (``isi="none"``,
    ``lr_policy=...``: the name it has in its section or had in the flat configs)."""
    over = dict(TINY)
    for k, v in kw.items():
        over[k if "." in k else ".".join(FLAT_KEYS[k])] = v
    return load_config(overrides=over)


@pytest.fixture(scope="session")
def tiny_cfg():
    return tiny
