"""The default environment, ``jaxnav.make(name)``, under gymnax's wrappers and its gymnasium
bridge, used the way a user writes it: its spaces are gymnax's own classes, so
``FlattenObservationWrapper``'s ``Box`` check and ``GymnaxToGymWrapper``'s space conversion
accept them. Without gymnax the spaces are the stand-ins of ``jaxnav.sim.spaces``."""

import sys

import gymnasium
import jax
import numpy as np
import pytest
from gymnax.environments import spaces
from gymnax.wrappers import FlattenObservationWrapper, GymnaxToGymWrapper, LogWrapper, StickyActionWrapper

import jaxnav

STEPS = 5


@pytest.fixture(scope="module", params=["four_way", "t_junction"])
def env(request):
    return jaxnav.make(request.param)


@pytest.fixture(scope="module")
def gym_env(env):
    return GymnaxToGymWrapper(env, env.default_params, seed=0)


def test_spaces_are_gymnax_classes(env):
    params = env.default_params
    assert isinstance(env.action_space(params), spaces.Discrete) and env.action_space(params).n == 3
    obs_space = env.observation_space(params)
    assert isinstance(obs_space, spaces.Box) and obs_space.shape == (env.num_agents, 7)
    assert isinstance(env.state_space(params), spaces.Dict)
    obs, state = env.reset(jax.random.key(0), params)
    assert bool(obs_space.contains(obs)) and bool(env.action_space(params).contains(2))
    StickyActionWrapper(env, 0.25)   # its constructor requires a gymnax Discrete action space


def test_log_and_flatten_wrappers(env):
    params = env.default_params
    wrapped = LogWrapper(FlattenObservationWrapper(env))
    flat = env.num_agents * 7
    assert isinstance(wrapped.observation_space(params), spaces.Box)
    assert wrapped.observation_space(params).shape == (flat,)
    key, k0 = jax.random.split(jax.random.key(1))
    obs, state = wrapped.reset(k0, params)
    assert obs.shape == (flat,)
    for _ in range(STEPS):
        key, ka, ks = jax.random.split(key, 3)
        action = wrapped.action_space(params).sample(ka)
        obs, state, reward, terminated, truncated, info = wrapped.step(ks, state, action, params)
        assert obs.shape == (flat,) and info["final_observation"].shape == (flat,)
        assert np.isfinite(float(reward))
    assert {"returned_episode", "returned_episode_returns", "returned_episode_lengths"} <= set(info)
    assert int(state.episode_lengths) + int(state.returned_episode_lengths) >= 1


def test_gymnasium_bridge(env, gym_env):
    assert isinstance(gym_env.observation_space, gymnasium.spaces.Box)
    assert gym_env.observation_space.shape == (env.num_agents, 7)
    assert isinstance(gym_env.action_space, gymnasium.spaces.Discrete) and gym_env.action_space.n == 3
    obs, info = gym_env.reset(seed=1)
    assert gym_env.observation_space.contains(np.asarray(obs))
    gym_env.action_space.seed(0)
    for _ in range(STEPS):
        obs, reward, terminated, truncated, info = gym_env.step(gym_env.action_space.sample())
        assert np.asarray(obs).shape == (env.num_agents, 7) and np.isfinite(float(reward))
        assert bool(terminated) in (True, False) and bool(truncated) in (True, False)


def test_without_gymnax_the_spaces_are_jaxnav_stand_ins(monkeypatch):
    from jaxnav.sim import spaces as own

    monkeypatch.setitem(sys.modules, "gymnax.environments", None)   # `import` now raises ImportError
    env = jaxnav.make("four_way")
    assert type(env.action_space()) is own.Discrete and env.action_space().n == 3
    assert type(env.observation_space()) is own.Box and env.observation_space().shape == (13, 7)
    state_space = env.state_space()
    assert type(state_space) is own.Dict and type(state_space.spaces["time"]) is own.Discrete
    assert int(env.action_space().sample(jax.random.key(0))) in (0, 1, 2)
