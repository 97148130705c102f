"""gymnax compatibility: its wrappers and the gymnasium bridge run the environment unchanged."""

import jax
import jax.numpy as jnp
import numpy as np
from gymnax.environments import environment
from gymnax.wrappers.gym import GymnaxToGymWrapper
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper

import jaxnav


def test_is_a_gymnax_environment_on_request():
    env = jaxnav.make("four_way", gymnax=True)
    assert isinstance(env, environment.Environment)
    plain = jaxnav.make("four_way")
    assert not isinstance(plain, environment.Environment) and plain == env   # same world, shared compiles
    assert (plain.action_space().n, plain.observation_space().shape) == (env.action_space().n,
                                                                         env.observation_space().shape)
    key = jax.random.key(3)
    o1, s1 = plain.reset(key, plain.default_params)
    o2, s2 = env.reset(key, env.default_params)
    np.testing.assert_array_equal(np.asarray(o1), np.asarray(o2))


def test_log_and_flatten_wrappers_in_vmapped_scan():
    env = jaxnav.make("four_way", n_vehicles=4, n_pedestrians=2, gymnax=True)
    wrapped = LogWrapper(FlattenObservationWrapper(env))
    params = env.default_params
    batch, steps = 8, 300

    def run(key):
        k0, k1 = jax.random.split(key)
        keys0 = jax.random.split(k0, batch)
        obs, st = jax.vmap(wrapped.reset, in_axes=(0, None))(keys0, params)

        def body(c, k):
            obs, st = c
            ka, ks = jax.random.split(k)
            act = jnp.full((batch,), 2)
            obs, st, r, te, tr, info = jax.vmap(wrapped.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ks, batch), st, act, params)
            return (obs, st), (obs, info["returned_episode"], info["returned_episode_returns"])

        return jax.lax.scan(body, (obs, st), jax.random.split(k1, steps))[1]

    obs, done, returns = jax.jit(run)(jax.random.key(0))
    assert obs.shape == (steps, batch, 7 * 7)
    assert np.asarray(done).sum() > 0
    finished = np.asarray(returns)[np.asarray(done)]
    assert np.isfinite(finished).all() and finished.min() > -3 and finished.max() < 5


def test_gymnasium_bridge_steps_the_environment():
    env = jaxnav.make("four_way", gymnax=True)
    gym_env = GymnaxToGymWrapper(env, seed=0)
    obs, info = gym_env.reset(seed=1)
    assert np.asarray(obs).shape == (13, 7)
    assert gym_env.action_space.n == 3
    total, ended = 0.0, False
    for _ in range(260):
        obs, r, terminated, truncated, info = gym_env.step(2)
        total += float(r)
        if terminated or truncated:
            ended = True
            break
    assert ended and np.isfinite(total)
