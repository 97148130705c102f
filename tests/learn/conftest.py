"""Tiny training configs shared by the learner tests (each compile costs seconds)."""

import pytest

from jaxnav.config import load_config

TINY = dict(name="tiny", n_vehicles=4, n_pedestrians=2, hidden=8, horizon=3, num_envs=4, rollout_len=8,
            num_minibatches=2, update_epochs=1, updates_per_chunk=2, total_env_steps=4 * 8 * 4,
            pretrain_env_steps=4 * 8 * 2, pretrain_num_envs=4, pretrain_rollout_len=8, pretrain_epochs=1,
            eval_episodes=0)


def tiny(**kw):
    return load_config(overrides={**TINY, **kw})


@pytest.fixture(scope="session")
def tiny_cfg():
    return tiny
