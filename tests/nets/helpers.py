"""Shared helpers for the network tests."""

import numpy as np


def make_obs(seed=0, steps=4, absent=(), num_veh=3, num_ped=2):
    """[steps, A, 7] random obs in the simulator layout; `absent` slots empty at all steps."""
    rng = np.random.default_rng(seed)
    num = 1 + num_veh + num_ped
    obs = np.zeros((steps, num, 7), np.float32)
    obs[..., :2] = rng.uniform(-60, 60, (steps, num, 2))
    obs[..., 2:4] = rng.uniform(-10, 10, (steps, num, 2))
    obs[:, : 1 + num_veh, 4] = 1.0
    obs[:, 1 + num_veh :, 5] = 1.0
    obs[..., 6] = 1.0
    obs[:, list(absent)] = 0.0
    return obs
