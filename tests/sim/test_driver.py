"""The seam: reset-with-labels and the scanned driver reproduce a hand-written env loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sim import driver

B, T = 4, 40


def _same(a, b, msg=""):
    """Equal: exactly for ints and bools; floats to float32 rounding (eager and compiled code
    round differently)."""
    a, b = np.asarray(a), np.asarray(b)
    if np.issubdtype(a.dtype, np.floating):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5, err_msg=msg)
    else:
        np.testing.assert_array_equal(a, b, err_msg=msg)


@pytest.fixture(scope="module")
def env():
    return jaxnav.make("four_way", n_vehicles=4, n_pedestrians=2)


def _alternating(carry, ob, key):
    """Go (2) on even steps, creep (1) on odd ones; counts steps in the carry."""
    action = jnp.where(carry % 2 == 0, 2, 1).astype(jnp.int32)
    return carry + 1, action, {"key_sum": jnp.sum(key).astype(jnp.uint32)}


def test_reset_with_labels_matches_reset_and_the_state(env):
    p = env.default_params
    key = jax.random.PRNGKey(3)
    obs, state, labels = env.reset_with_labels(key, p)
    obs_ref, state_ref = env.reset(key, p)
    _same(obs, obs_ref)
    np.testing.assert_array_equal(labels["trait"], state.vehicles.trait)
    np.testing.assert_array_equal(labels["intention"], state.vehicles.intention)
    present = np.asarray(obs[:, 6]) > 0.5
    np.testing.assert_array_equal(np.asarray(labels["new_agent"]), present)   # every present slot is new
    # noise-free positions: the observation is within 5 sigma of them, empty slots are zero
    err = np.abs(np.asarray(obs[:, :4]) - np.asarray(labels["true_agents"]))
    assert err[present].max() < 5 * float(p.obs_noise_std) and not np.asarray(labels["true_agents"])[~present].any()
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(state_ref)):
        _same(a, b)


def test_drive_equals_a_hand_written_loop(env):
    p = env.default_params
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    step_keys = driver.step_keys(jax.random.PRNGKey(1), T, B)

    def by_driver():
        state, ob = driver.reset(env, keys, p)
        rec = lambda ob, a, ex, r: dict(obs=ob.obs, start=ob.episode_start, action=a, reward=r.reward,
                                        done=r.done, trait=ob.trait, key_sum=ex["key_sum"])
        fold = lambda acc, t, ob, a, ex, r: acc + r.reward
        (state, ob, carry, acc), out = driver.drive(env, _alternating, p, state, ob, jnp.zeros(B, jnp.int32),
                                                    step_keys, record=rec, fold=fold, acc=jnp.zeros(B))
        return state, ob, carry, acc, out

    def by_hand():
        obs, state, labels = jax.vmap(env.reset_with_labels, in_axes=(0, None))(keys, p)
        start = jnp.ones(B, bool)
        outs = []
        for t in range(T):
            k_pol, k_env = jax.vmap(jax.random.split)(step_keys[t]).transpose(1, 0, 2)
            action = jnp.full(B, 2 if t % 2 == 0 else 1, jnp.int32)
            obs2, state, r, te, tr, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(k_env, state, action, p)
            outs.append(dict(obs=obs, start=start, action=action, reward=r, done=te | tr, trait=labels["trait"],
                             key_sum=jax.vmap(lambda k: jnp.sum(k).astype(jnp.uint32))(k_pol)))
            obs, labels, start = obs2, info, te | tr
        return state, obs, jax.tree.map(lambda *x: jnp.stack(x), *outs)

    state, ob, carry, acc, out = jax.jit(by_driver)()
    state_h, obs_h, out_h = by_hand()
    assert (np.asarray(carry) == T).all()
    for k in out_h:
        _same(out[k], out_h[k], k)
    np.testing.assert_allclose(np.asarray(acc), np.asarray(out_h["reward"]).sum(0), rtol=1e-6)
    _same(ob.obs, obs_h)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(state_h)):
        _same(a, b)


def test_privileged_policy_sees_the_true_state(env):
    p = env.default_params
    state, ob = driver.reset(env, jax.random.split(jax.random.PRNGKey(5), B), p)

    def peek(carry, ob, key):
        assert isinstance(ob, driver.PrivilegedObservation)
        return carry, jnp.int32(2), {"s": ob.state.ego.s, "time": ob.state.time}

    rec = lambda ob, a, ex, r: ex
    (_, _, _, _), out = jax.jit(lambda s, o: driver.drive(
        env, peek, p, s, o, jnp.zeros(B), driver.step_keys(jax.random.PRNGKey(6), 5, B),
        record=rec, privileged=True))(state, ob)
    np.testing.assert_array_equal(np.asarray(out["s"][0]), np.asarray(state.ego.s))
    np.testing.assert_array_equal(np.asarray(out["time"]), np.arange(5)[:, None] * np.ones((1, B), int))
