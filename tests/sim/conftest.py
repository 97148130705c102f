"""Shared, compiled-once rollouts for the simulator tests."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sim import layout as L

BATCH = 48
STEPS = 600
PARKED, CREEP, FULL, RANDOM = 0, 1, 2, 3


def sim_overlaps(env, true_agents, present):
    """Vehicle-vehicle and vehicle-pedestrian footprint overlaps among simulated agents."""
    n = env.n_vehicles
    vp, vpres = true_agents[1:1 + n, :2], present[1:1 + n]
    vert = jnp.asarray(env._lanes_np["vertical"])
    hx = jnp.where(vert, L.VEHICLE_WIDTH / 2, L.VEHICLE_LENGTH / 2)
    hy = jnp.where(vert, L.VEHICLE_LENGTH / 2, L.VEHICLE_WIDTH / 2)
    dx = jnp.abs(vp[:, None, 0] - vp[None, :, 0])
    dy = jnp.abs(vp[:, None, 1] - vp[None, :, 1])
    vv = (dx < hx[:, None] + hx[None]) & (dy < hy[:, None] + hy[None]) & vpres[:, None] & vpres[None] \
        & ~jnp.eye(n, dtype=bool)
    pp, ppres = true_agents[1 + n:, :2], present[1 + n:]
    ddx = jnp.maximum(jnp.abs(pp[None, :, 0] - vp[:, None, 0]) - hx[:, None], 0.0)
    ddy = jnp.maximum(jnp.abs(pp[None, :, 1] - vp[:, None, 1]) - hy[:, None], 0.0)
    vph = (ddx ** 2 + ddy ** 2 < L.PEDESTRIAN_RADIUS ** 2) & vpres[:, None] & ppres[None]
    return vv.any(), vph.any()


def make_rollout(env, steps=STEPS):
    """jit(vmap(rollout)) over keys; ``policy`` (traced int) picks the action rule."""

    def rollout(key, policy, params):
        k0, k1 = jax.random.split(key)
        obs, st = env.reset(k0, params)

        def body(carry, k):
            obs, st = carry
            ka, ks = jax.random.split(k)
            rand = jax.random.randint(ka, (), 0, 3)
            action = jnp.where(policy == RANDOM, rand, policy)
            obs2, st2, r, te, tr, info = env.step(ks, st, action, params)
            vv, vph = sim_overlaps(env, info["true_agents"], obs2[:, 6] > 0)
            out = dict(obs=obs2, reward=r, terminated=te, truncated=tr, time=st2.time,
                       collision=info["collision"], goal=info["goal"], timeout=info["timeout"],
                       true_agents=info["true_agents"], new_agent=info["new_agent"],
                       trait=info["trait"], intention=info["intention"],
                       final_ego=info["final_observation"][0], veh_overlap=vv, ped_hit=vph,
                       active=st2.vehicles.active, crosswalk=st2.pedestrians.crosswalk,
                       ped_active=st2.pedestrians.active)
            return (obs2, st2), out

        _, out = jax.lax.scan(body, (obs, st), jax.random.split(k1, steps))
        return obs, out

    return jax.jit(jax.vmap(rollout, in_axes=(0, None, None)))


@pytest.fixture(scope="session")
def env():
    return jaxnav.make("four_way")


@pytest.fixture(scope="session")
def rollout_fn(env):
    return make_rollout(env)


@pytest.fixture(scope="session")
def rollouts(env, rollout_fn):
    """Numpy rollouts of BATCH envs x STEPS steps for several ego policies and worlds.

    The worlds have a stream of walkers (``pedestrian_spawn_rate`` 0.03 /s per empty slot; the
    default world has only the reset's), so the pedestrian rules are exercised all along."""
    keys = jax.random.split(jax.random.key(2024), BATCH)
    p = env.default_params.replace(pedestrian_spawn_rate=0.03)
    cases = {
        "parked": (PARKED, p), "full": (FULL, p), "random": (RANDOM, p),
        "no_ego": (PARKED, p.replace(ego=False)), "no_peds": (RANDOM, p.replace(pedestrians=False)),
    }
    out = {}
    for name, (policy, params) in cases.items():
        obs0, traj = rollout_fn(keys, policy, params)
        out[name] = jax.tree.map(np.asarray, traj)
        out[name]["obs0"] = np.asarray(obs0)
    return out
