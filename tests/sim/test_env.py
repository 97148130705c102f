"""Environment behaviour: outcomes, rewards, observations, auto-reset, validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sim import layout as L
from jaxnav.sim.ego import ACTION_SPEEDS
from tests.sim.conftest import BATCH, PARKED, STEPS


def _episode_ends(r):
    return r["terminated"] | r["truncated"]


def test_api_shapes(env):
    params = env.default_params
    obs, st0 = env.reset(jax.random.key(0), params)
    assert obs.shape == (13, 7) and obs.dtype == jnp.float32
    obs, st, rew, te, tr, info = env.step(jax.random.key(1), st0, 2, params)
    # no state leaf is weak-typed: a state that went through the host (a checkpoint, a resume)
    # keeps its types, so the programs compiled for it are reused, not traced again
    for s in (st0, st):
        weak = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_leaves_with_path(s) if x.aval.weak_type]
        assert not weak, weak
    assert rew.shape == () and te.dtype == jnp.bool_ and tr.dtype == jnp.bool_
    assert info["trait"].shape == (8,) and info["trait"].dtype == jnp.int32
    assert info["intention"].shape == (8,) and info["true_agents"].shape == (13, 4)
    assert info["new_agent"].shape == (13,) and info["final_observation"].shape == (13, 7)
    assert env.action_space(params).n == 3 and ACTION_SPEEDS == (0.0, 1.0, 4.5)
    assert env.observation_space(params).shape == (13, 7)
    small = jaxnav.make("four_way", n_vehicles=5, n_pedestrians=2)
    o, _ = small.reset(jax.random.key(0))
    assert o.shape == (8, 7)


def test_parked_ego_never_collides_and_always_times_out(rollouts):
    r = rollouts["parked"]
    assert not r["collision"].any() and not r["goal"].any()
    ends = _episode_ends(r)
    assert (r["timeout"] == ends).all()
    # truncated exactly every 250 steps
    assert ends.sum(axis=1).tolist() == [STEPS // L.MAX_STEPS] * BATCH
    assert np.array_equal(np.nonzero(ends[0])[0] + 1, np.arange(1, STEPS // L.MAX_STEPS + 1) * L.MAX_STEPS)


def test_full_speed_ego_sometimes_collides_sometimes_succeeds(rollouts):
    r = rollouts["full"]
    n_col, n_goal = int(r["collision"].sum()), int(r["goal"].sum())
    assert n_col > 5 and n_goal > 5, (n_col, n_goal)
    # a successful full-speed turn takes 6-20 s
    done_t = r["time"]
    assert (r["goal"] & (done_t == 0)).sum() == n_goal   # state reset on the goal step


def test_each_episode_has_exactly_one_outcome(rollouts):
    for name in ("full", "random", "parked"):
        r = rollouts[name]
        outcome = r["collision"].astype(int) + r["goal"].astype(int) + r["timeout"].astype(int)
        assert (outcome == _episode_ends(r).astype(int)).all(), name
        assert not (r["collision"] & r["goal"]).any()
        assert (r["terminated"] == (r["collision"] | r["goal"])).all()


def test_reward_values(rollouts):
    for name in ("full", "random"):
        r = rollouts[name]
        speed_term = r["reward"] - 2.0 * r["goal"] + 2.0 * r["collision"]
        assert (speed_term >= -1e-6).all() and (speed_term <= 0.01 * 6.0 / 4.5 + 1e-6).all()
        live = ~_episode_ends(r)
        v = np.linalg.norm(r["true_agents"][..., 0, 2:4], axis=-1)
        np.testing.assert_allclose(speed_term[live], 0.01 * v[live] / 4.5, atol=1e-5)
    # parked: at most the initial creep speed decaying to zero
    assert rollouts["parked"]["reward"].max() <= 0.01 * 1.0 / 4.5 + 1e-6


def test_observation_layout_and_noise(rollouts, env):
    r = rollouts["random"]
    obs, true = r["obs"], r["true_agents"]
    n = env.n_vehicles
    present = obs[..., 6] == 1.0
    assert set(np.unique(obs[..., 6])) <= {0.0, 1.0}
    assert (obs[~present] == 0).all()
    assert (obs[..., : 1 + n, 4][present[..., : 1 + n]] == 1).all()      # ego + vehicles: is_vehicle
    assert (obs[..., 1 + n:, 5][present[..., 1 + n:]] == 1).all()        # pedestrians
    assert (obs[..., 4] + obs[..., 5] == obs[..., 6]).all()
    noise = (obs[..., :4] - true)[present]
    assert abs(noise.mean()) < 2e-3
    assert abs(noise.std() - 0.05) < 2e-3
    # roughly Gaussian: ~4.6 % beyond 2 sigma
    assert 0.035 < (np.abs(noise) > 0.1).mean() < 0.057
    assert present[..., 0].all()                                          # the ego is always there


def test_zero_noise_gives_true_state(env):
    p = env.default_params.replace(obs_noise_std=0.0)
    obs, st = env.reset(jax.random.key(3), p)
    obs, st, *_, info = env.step(jax.random.key(4), st, 1, p)
    np.testing.assert_array_equal(np.asarray(obs[:, :4]), np.asarray(info["true_agents"]))


def test_counterfactual_world_without_ego(rollouts):
    r = rollouts["no_ego"]
    assert (r["obs"][..., 0, :] == 0).all() and (r["obs0"][:, 0] == 0).all()
    assert not r["terminated"].any() and (r["reward"] == 0).all()
    assert r["timeout"].sum() == BATCH * (STEPS // L.MAX_STEPS)


def test_no_pedestrians_switch(rollouts, env):
    r = rollouts["no_peds"]
    assert (r["obs"][..., 1 + env.n_vehicles:, :] == 0).all()
    assert rollouts["random"]["obs"][..., 1 + env.n_vehicles:, 6].mean() > 0.2


def test_default_world_has_only_the_walkers_of_the_reset(rollouts, rollout_fn, env):
    """Default: each pedestrian slot holds a walker at reset with probability 0.25 and none
    arrives within the episode; with a stream (the fixture's worlds), empty slots fill again."""
    keys = jax.random.split(jax.random.key(2024), BATCH)
    obs0, traj = rollout_fn(keys, PARKED, env.default_params)
    occupied0 = np.asarray(obs0)[:, 1 + env.n_vehicles:, 6] > 0                  # [B, M]
    assert abs(occupied0.mean() - L.PED_INITIAL_OCCUPANCY) < 3 * np.sqrt(0.25 * 0.75 / occupied0.size)

    def arrivals(r):
        act, t = np.asarray(r["ped_active"]), np.asarray(r["time"])             # [B, T, M], [B, T]
        same_episode = (t[:, 1:] == t[:, :-1] + 1)[..., None]
        return (act[:, 1:] & ~act[:, :-1] & same_episode).sum()

    assert arrivals(traj) == 0
    assert arrivals(rollouts["parked"]) > 10


def test_simulated_agents_never_collide(rollouts):
    for name, r in rollouts.items():
        assert not r["veh_overlap"].any(), name
        assert not r["ped_hit"].any(), name


def test_traffic_statistics(rollouts):
    r = rollouts["random"]
    act = r["active"]
    assert 3.0 < act.sum(-1).mean() < 8.0                       # a busy but not jammed scene
    trait = r["trait"][act]
    assert abs(trait.mean() - 0.5) < 0.05
    # vertical (opposing) vehicles appear
    assert act[..., 6:].any()


def test_long_random_rollouts_are_finite(rollouts):
    for name, r in rollouts.items():
        assert np.isfinite(r["obs"]).all() and np.isfinite(r["reward"]).all(), name
        assert np.abs(r["true_agents"]).max() < 100.0


def test_auto_reset_and_final_observation(rollouts):
    r = rollouts["full"]
    b, t = np.nonzero(r["goal"])
    assert len(b) > 0
    # the state after a done step is a fresh episode; the final observation is the goal pose
    assert (r["time"][b, t] == 0).all()
    final_ego = r["final_ego"][b, t]
    assert (final_ego[:, 0] < -L.CROSSWALK_FAR).all()            # already on the west lane
    new_ego = r["obs"][b, t, 0]
    assert (new_ego[:, 1] < -L.STOP_LINE + 0.3).all()            # back behind the stop line
    # every present slot of the fresh episode is a new agent
    np.testing.assert_array_equal(r["new_agent"][b, t], r["obs"][b, t, :, 6] == 1)
    # between resets, every slot that went from empty to present holds a new agent; a slot can
    # also be handed over within one step (an agent leaves, a newcomer enters): that is rarer
    live = ~(r["terminated"] | r["truncated"])[:, 1:]
    pres = r["obs"][..., 6] == 1
    appeared = (pres[:, 1:] & ~pres[:, :-1])[live]
    new = r["new_agent"][:, 1:][live]
    assert appeared.sum() > 50 and (new | ~appeared).all()
    assert (new & ~appeared).sum() < 0.2 * appeared.sum()
    assert not new[:, 0].any()


def test_determinism(env, rollout_fn):
    keys = jax.random.split(jax.random.key(11), 4)
    a = rollout_fn(keys, 3, env.default_params)
    b = rollout_fn(keys, 3, env.default_params)
    jax.tree.map(lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y)), a, b)
    c = rollout_fn(jax.random.split(jax.random.key(12), 4), 3, env.default_params)
    assert not np.array_equal(np.asarray(a[1]["obs"]), np.asarray(c[1]["obs"]))


@pytest.mark.parametrize("field,value", [("p_aggressive", 1.5), ("p_yield_conservative", -0.1),
                                         ("p_yield_aggressive", 2.0), ("obs_noise_std", -0.01)])
def test_bad_params_rejected(env, field, value):
    bad = env.default_params.replace(**{field: value})
    with pytest.raises(ValueError, match=field):
        env.reset(jax.random.key(0), bad)
    _, st = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=field):
        env.step(jax.random.key(0), st, 0, bad)
    batched = env.default_params.replace(**{field: jnp.array([0.5, value])})
    with pytest.raises(ValueError, match=field):
        env.reset(jax.random.key(0), batched)


def test_unknown_layout_and_option():
    with pytest.raises(ValueError, match="layout"):
        jaxnav.make("roundabout")
    with pytest.raises(TypeError, match="n_lanes"):
        jaxnav.make("four_way", n_lanes=3)


def test_params_vmap_and_jit_skip_validation(env):
    # Under vmap the params are tracers: no check, no error, a batched p_aggressive works.
    p = env.default_params.replace(p_aggressive=jnp.array([0.2, 0.8]))
    params = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (2,)), p)
    obs, st = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 2), params)
    assert obs.shape == (2, 13, 7)


def test_fusion_barrier_and_flat_draws_are_exact():
    from jaxnav.sim import rng
    from jaxnav.sim.barrier import draw, materialize
    tree = dict(f=jnp.array([-3.5, 0.0, 1e-30, 1e4, 123.456], jnp.float32),
                i=jnp.array([-7, 0, 3, 1 << 20], jnp.int32), b=jnp.array([True, False, True]))
    out = jax.jit(materialize)(tree)
    for k in tree:
        assert out[k].dtype == tree[k].dtype
        np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(tree[k]))
    # one flat draw split into pieces gives the same numbers as the flat sequence
    seed = rng.seed(jax.random.key(5))
    a, b = draw(seed, rng.uniform_from_seed, [(3, 4), (2,)], 1)
    flat = np.asarray(rng.uniform_from_seed(seed, (14,), 1))
    assert a.shape == (3, 4) and b.shape == (2,)
    np.testing.assert_array_equal(np.asarray(a).ravel(), flat[:12])
    np.testing.assert_array_equal(np.asarray(b), flat[12:])


def test_noise_is_drawn_one_step_ahead(env):
    """The state carries the standard normals of the next observation's noise."""
    p = env.default_params
    obs, st = env.reset(jax.random.key(3), p)
    assert st.obs_noise.shape == (13 * 4,)
    obs2, st2, *_, info = env.step(jax.random.key(4), st, 1, p)
    pres = np.asarray(obs2[:, 6]) == 1
    noise = (np.asarray(obs2[:, :4]) - np.asarray(info["true_agents"]))[pres]
    np.testing.assert_allclose(noise, p.obs_noise_std * np.asarray(st.obs_noise).reshape(13, 4)[pres], atol=1e-5)
    assert not np.array_equal(np.asarray(st2.obs_noise), np.asarray(st.obs_noise))


def test_the_policy_timing_columns_read_each_vehicle_lane_and_the_ego_path(rollouts, env):
    """``jaxnav.nets.conflict`` on simulated rows: from the noise-free rows every present
    vehicle's lane is its slot's; from the noisy rows all but the vehicles stopped where two centre
    lines cross (where the row cannot tell); the ego's path coordinate never runs backward
    within an episode; the vehicles' timing is zero on other rows."""
    from jaxnav.nets import conflict as C

    n = env.n_vehicles
    want = L.FOUR_WAY.slot_lanes(n)
    lanes = jax.jit(jax.vmap(C.row_lanes))
    for name in ("random", "full"):
        r = rollouts[name]
        true_rows = r["obs"].copy()
        true_rows[..., :4] = r["true_agents"]
        pres = r["obs"][..., 1:1 + n, 6] > 0.5
        for rows, most in ((true_rows, 1.0), (r["obs"], 0.9999)):
            flat = rows.reshape(-1, *rows.shape[-2:])
            got = np.asarray(lanes(flat)).reshape(rows.shape[:-1])[..., 1:1 + n]
            assert pres.sum() > 10_000 and (got == want)[pres].mean() >= most, name
        s = np.asarray(jax.vmap(jax.vmap(lambda o: C.ego_path_s(o[0, 0], o[0, 1])))(true_rows))
        live = ~(r["terminated"] | r["truncated"])[:, 1:]
        assert (np.diff(s, axis=1)[live] > -1e-4).all(), name
    cols = np.asarray(jax.vmap(C.conflict_features)(rollouts["full"]["obs"][:, 100]))
    assert (cols[:, 0] == 0).all() and (cols[:, 1 + n:] == 0).all()
    assert np.abs(cols[:, 1:1 + n]).max() > 0
