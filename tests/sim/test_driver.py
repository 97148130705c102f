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


K, D = 3, 9           # decision interval, decisions (27 simulator steps)


def _held_by_hand(env, p, keys, step_keys, discount):
    """Decisions of K held steps written out: stop at an episode's end, discounted reward."""
    obs, state, labels = jax.vmap(env.reset_with_labels, in_axes=(0, None))(keys, p)
    outs = []
    for d in range(D):
        k_env = jax.vmap(jax.random.split)(step_keys[d])[:, 1]
        sub = jax.vmap(lambda k: jax.random.split(k, K))(k_env)              # [B, K, 2]
        action = jnp.full(B, 2 if d % 2 == 0 else 1, jnp.int32)
        rows = []
        for i in range(B):
            st = jax.tree.map(lambda x: x[i], state)
            ret, n, fresh, info = 0.0, 0, np.zeros(env.num_agents, bool), None
            for j in range(K):
                o2, st, r, te, tr, info = env.step(sub[i, j], st, action[i], p)
                ret += discount ** j * float(r)
                n += 1
                fresh |= np.asarray(info["final_labels"]["new_agent"])
                if bool(te | tr):
                    break
            done = bool(info["terminated"] | info["truncated"])
            rows.append(dict(obs=o2, state=st, reward=ret, steps=n, done=done, trunc=bool(info["truncated"]),
                             final_obs=info["final_observation"],
                             new_agent=np.asarray(info["new_agent"]) if done else fresh))
        outs.append(dict(reward=np.array([r["reward"] for r in rows]), steps=np.array([r["steps"] for r in rows]),
                         done=np.array([r["done"] for r in rows]), truncated=np.array([r["trunc"] for r in rows]),
                         final_obs=np.stack([r["final_obs"] for r in rows]),
                         new_agent=np.stack([r["new_agent"] for r in rows])))
        state = jax.tree.map(lambda *x: jnp.stack(x), *[r["state"] for r in rows])
    return state, outs


def test_decision_interval_holds_the_action_and_stops_at_an_episode_end(env):
    """k = 3: each decision is 3 held simulator steps with the decision key split in 3; an
    episode that ends inside (max_steps = 10 is not a multiple of 3) ends the decision there,
    the reward is the discounted sum, and new agents seen at any held step are flagged."""
    p = env.default_params.replace(max_steps=10)
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    step_keys = driver.step_keys(jax.random.PRNGKey(1), D, B)
    discount = 0.9

    def by_driver():
        state, ob = driver.reset(env, keys, p)
        rec = lambda ob, a, ex, r: dict(reward=r.reward, steps=r.steps, done=r.done, truncated=r.truncated,
                                        final_obs=r.final.obs, start=ob.episode_start, new_agent=ob.new_agent)
        (state, ob, carry, _), out = driver.drive(env, _alternating, p, state, ob, jnp.zeros(B, jnp.int32),
                                                  step_keys, record=rec, decision_interval=K,
                                                  reward_discount=discount)
        return state, carry, out

    state, carry, out = jax.jit(by_driver)()
    state_h, outs = _held_by_hand(env, p, keys, step_keys, discount)
    assert (np.asarray(carry) == D).all()           # the policy ran once per decision
    for d, o in enumerate(outs):
        for k in ("reward", "steps", "done", "truncated", "final_obs"):
            _same(out[k][d], o[k], f"{k} at decision {d}")
        if d + 1 < D:      # the next decision's observation carries the flags of all held steps
            _same(out["new_agent"][d + 1], o["new_agent"], f"new_agent after decision {d}")
            _same(out["start"][d + 1], o["done"], f"episode_start after decision {d}")
    # episodes of 10 steps: decisions of 3, 3, 3, 1 simulator steps
    np.testing.assert_array_equal(np.asarray(out["steps"][:4, 0]), [3, 3, 3, 1])
    assert np.asarray(out["truncated"][3]).all()
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(state_h)):
        _same(a, b)


def test_bootstrap_runs_on_the_final_observation_of_truncated_episodes(env):
    """``bootstrap(carry, final_ob)`` sees the observation the time-limited episode ended on
    (not the auto-reset one) with the carry after acting; zeros where nothing was truncated."""
    p = env.default_params.replace(max_steps=6)
    state, ob = driver.reset(env, jax.random.split(jax.random.PRNGKey(2), B), p)
    boot = lambda carry, final: jnp.sum(final.obs) + 1000.0 * carry
    rec = lambda ob, a, ex, r: dict(boot=r.bootstrap, trunc=r.truncated, final=r.final.obs, next_start=r.done)
    (_, _, _, _), out = jax.jit(lambda s, o: driver.drive(
        env, _alternating, p, s, o, jnp.zeros(B, jnp.int32), driver.step_keys(jax.random.PRNGKey(3), 8, B),
        record=rec, bootstrap=boot))(state, ob)
    trunc = np.asarray(out["trunc"])
    assert trunc[5].all() and not trunc[:5].any()                # step 6 of each episode
    expect = np.asarray(out["final"]).sum((-1, -2)) + 1000.0 * (np.arange(8)[:, None] + 1)
    np.testing.assert_allclose(np.asarray(out["boot"])[trunc], expect[trunc], rtol=1e-5)
    assert (np.asarray(out["boot"])[~trunc] == 0).all()
