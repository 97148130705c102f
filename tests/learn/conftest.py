"""Tiny training configs shared by the learner tests (each compile costs seconds)."""

import dataclasses

import pytest

from jaxnav.config import SECTION_TYPES, load_config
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
        over[k if "." in k else _section_key(k)] = v
    return load_config(overrides=over)


def _section_key(name: str) -> str:
    """``name``'s dotted key: its flat name's section, else the one section with such a field."""
    if name in FLAT_KEYS:
        return ".".join(FLAT_KEYS[name])
    found = [f"{s}.{name}" for s, t in SECTION_TYPES.items() if name in {f.name for f in dataclasses.fields(t)}]
    assert len(found) == 1, f"{name!r} names no single config field ({found})"
    return found[0]


@pytest.fixture(scope="session")
def tiny_cfg():
    return tiny
