"""IDM physics and driver sampling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sim import drivers, idm_acceleration
from jaxnav.sim import params as P

TABLE = dict(T=P.IDM_T, a_max=P.IDM_A_MAX, b_comf=P.IDM_B_COMF, delta=P.IDM_DELTA)


def test_idm_formula_hand_computed():
    # s* = 2 + 5*1.5 + 5*1/(2*sqrt(3*2)) = 10.52062; a = 3 (1 - 0.5^4 - (s*/20)^2)
    s_star = 2.0 + 7.5 + 5.0 / (2.0 * np.sqrt(6.0))
    expected = 3.0 * (1.0 - 0.5 ** 4 - (s_star / 20.0) ** 2)
    got = idm_acceleration(5.0, 10.0, 20.0, 1.0, 2.0, **TABLE)
    np.testing.assert_allclose(float(got), expected, rtol=1e-6)
    assert abs(expected - 1.98237) < 1e-4
    # free road at rest: full acceleration
    np.testing.assert_allclose(float(idm_acceleration(0.0, 9.0, 1e9, 0.0, 5.0, **TABLE)), 3.0, rtol=1e-6)
    # at desired speed on a free road: zero acceleration
    np.testing.assert_allclose(float(idm_acceleration(9.0, 9.0, 1e9, 0.0, 5.0, **TABLE)), 0.0, atol=1e-6)
    # closing in fast on a near leader: strong braking
    assert float(idm_acceleration(9.0, 9.0, 5.0, 9.0, 5.0, **TABLE)) < -20.0


def _simulate(v0, gap0, v_lead, v_des, s0, seconds, dt=0.1):
    def body(c, _):
        v, gap = c
        a = idm_acceleration(v, v_des, gap, v - v_lead, s0, **TABLE)
        v_new = jnp.maximum(v + a * dt, 0.0)
        gap = gap + (v_lead - 0.5 * (v + v_new)) * dt
        return (v_new, gap), None

    (v, gap), _ = jax.lax.scan(body, (jnp.float32(v0), jnp.float32(gap0)), None, length=int(seconds / dt))
    return float(v), float(gap)


def test_lone_vehicle_converges_to_desired_speed():
    v, _ = _simulate(0.0, 1e9, 0.0, 8.6, 5.0, 60.0)
    assert abs(v - 8.6) < 0.05


def test_follower_settles_at_equilibrium_gap():
    v_lead, v_des, s0 = 6.0, 9.0, 5.0
    v, gap = _simulate(9.0, 60.0, v_lead, v_des, s0, 200.0)
    s_eq = (s0 + v_lead * P.IDM_T) / np.sqrt(1.0 - (v_lead / v_des) ** 4)
    assert abs(v - v_lead) < 0.02
    assert abs(gap - s_eq) < 0.05 * s_eq


def test_driver_class_parameters():
    n = 20000
    key = jax.random.key(0)
    u = jax.random.uniform(key, (4, n))
    z = jax.random.normal(jax.random.key(1), (n,))
    trait, intention, v_des, s0 = drivers.sample_drivers(u[0], u[1], z, u[2], jaxnav.EnvParams())
    trait, intention, v_des, s0 = map(np.asarray, (trait, intention, v_des, s0))
    for t in (0, 1):
        for i in (0, 1):
            m = (trait == t) & (intention == i)
            assert abs(v_des[m].mean() - P.DESIRED_SPEED_MEAN[t, i]) < 0.02
            low = P.MIN_GAP_LOW[t, i]
            assert s0[m].min() >= low - 1e-5 and s0[m].max() <= low + 3.0 + 1e-5
    # Aggressive non-yielding drivers are the fastest and closest-following class.
    assert P.DESIRED_SPEED_MEAN[1, 1] == 9.0 and P.MIN_GAP_LOW[1, 1] == 4.5


@pytest.mark.parametrize("layout", ["four_way", "t_junction"])
def test_trait_and_intention_frequencies_vmapped_over_p(layout):
    env = jaxnav.make(layout)
    ps = jnp.array([0.1, 0.5, 0.9])
    base = env.default_params
    params = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (3,)), base).replace(p_aggressive=ps)
    keys = jax.random.split(jax.random.key(7), 3000)

    def reset_many(p):
        _, st = jax.vmap(env.reset, in_axes=(0, None))(keys, p)
        return st.vehicles

    veh = jax.jit(jax.vmap(reset_many))(params)
    trait, intent = np.asarray(veh.trait), np.asarray(veh.intention)   # [3, K, N] (all slots sampled)
    py_c, py_a = (1.0, 0.0) if layout == "t_junction" else (0.9, 0.1)
    for k, p in enumerate([0.1, 0.5, 0.9]):
        assert abs(trait[k].mean() - p) < 0.01
        assert abs((intent[k][trait[k] == 0] == 0).mean() - py_c) < 0.015
        assert abs((intent[k][trait[k] == 1] == 0).mean() - py_a) < 0.015
