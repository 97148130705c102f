"""The Bayes filter over the drivers' internal states (jaxnav.policies.belief)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.policies import belief as B
from jaxnav import policies as Pol
from jaxnav.sim import layout as L
from jaxnav.sim import params as SP
from tests.sim.test_interactions import ENV, N, NO_SPAWN, _scene

PARTS = B.particles()
VERTICAL = jnp.asarray(L.lane_arrays(ENV.layout, N)["vertical"])


@pytest.fixture(scope="module")
def update():
    def f(log_w, prev, action, state, new, params):
        return B.update(ENV, params, PARTS, log_w, prev, action, state, new, jax.random.key(0))
    return jax.jit(f)


def test_particles_cover_each_class_at_its_quantiles():
    k = B.K_PER_CLASS
    assert len(PARTS["trait"]) == 4 * k
    for c, (t, i) in enumerate(B.CLASSES):
        sl = slice(c * k, (c + 1) * k)
        assert (PARTS["trait"][sl] == t).all() and (PARTS["intention"][sl] == i).all()
        np.testing.assert_allclose(np.sort(PARTS["u"][sl]), (np.arange(k) + 0.5) / k, atol=1e-6)
        np.testing.assert_allclose(PARTS["z"][sl], -PARTS["z"][sl][::-1], atol=1e-5)     # symmetric
    trait, intention, v_des, s0 = map(np.asarray, B.particle_drivers(PARTS, NO_SPAWN))
    np.testing.assert_array_equal(trait, PARTS["trait"])
    np.testing.assert_array_equal(intention, PARTS["intention"])
    for c, (t, i) in enumerate(B.CLASSES):
        sl = slice(c * k, (c + 1) * k)
        assert abs(v_des[sl].mean() - SP.DESIRED_SPEED_MEAN[t, i]) < 1e-4
        assert abs(s0[sl].mean() - (SP.MIN_GAP_LOW[t, i] + SP.MIN_GAP_WIDTH / 2)) < 1e-4


def test_the_prior_is_the_class_prior():
    params = NO_SPAWN.replace(p_aggressive=0.7)
    w = np.exp(np.asarray(B.prior_log_weights(PARTS, params, N)))
    assert w.shape == (4 * B.K_PER_CLASS, N)
    np.testing.assert_allclose(w.sum(0), 1.0, atol=1e-5)
    k = B.K_PER_CLASS
    by_class = [w[c * k:(c + 1) * k, 0].sum() for c in range(4)]
    np.testing.assert_allclose(by_class, [0.3 * 0.9, 0.3 * 0.1, 0.7 * 0.1, 0.7 * 0.9], atol=1e-5)
    p_aggr, p_not_yield = map(np.asarray, B.class_posterior(PARTS, jnp.log(w)))
    np.testing.assert_allclose(p_aggr, 0.7, atol=1e-5)
    np.testing.assert_allclose(p_not_yield, 0.03 + 0.63, atol=1e-5)


def _as_particle(st, slot, j):
    """``st`` with vehicle ``slot`` given hypothesis ``j`` exactly."""
    hyp = [np.asarray(x)[j] for x in B.particle_drivers(PARTS, NO_SPAWN)]
    veh = st.vehicles
    return st.replace(vehicles=veh.replace(trait=veh.trait.at[slot].set(hyp[0]), intention=veh.intention.at[slot].set(hyp[1]),
                                           v_des=veh.v_des.at[slot].set(hyp[2]), s0=veh.s0.at[slot].set(hyp[3])))


@pytest.mark.slow
@pytest.mark.parametrize("intention", [0, 1])
def test_an_exact_hypothesis_never_loses_weight_and_the_intention_shows(update, intention):
    # an east-lane driver 30 m out at 8.5 m/s, the ego approaching its stop line: a yielder slows
    # for it (courtesy), a non-yielder does not
    k, slot = B.K_PER_CLASS, 0
    j = (2 + intention) * k + 3                                     # an aggressive hypothesis
    st = _as_particle(_scene({slot: (L.LANE_HALF - 30.0, 8.5, 1, intention, False)}, ego_s=L.EGO_STOP_S - 14.0,
                             ego_v=3.0), slot, j)
    log_w = B.prior_log_weights(PARTS, NO_SPAWN, N)
    step = jax.jit(lambda s, a: ENV.simulate(jax.random.key(1), s, a, NO_SPAWN)[0])
    no_new = jnp.zeros(N, bool)
    for t in range(30):                                             # 3 s
        action = Pol.hold_action(st.ego.s)
        nxt = step(st, action)
        new_w = update(log_w, st, action, nxt, no_new, NO_SPAWN)
        gain = np.asarray(new_w[:, slot] - log_w[:, slot])
        assert (gain[j] >= gain - 1e-4).all(), t                    # the true hypothesis gains most
        log_w, st = new_w, nxt
    p_aggr, p_not_yield = map(np.asarray, B.class_posterior(PARTS, log_w))
    prior_not_yield = 0.5 * 0.1 + 0.5 * 0.9
    if intention == 0:
        assert p_not_yield[slot] < 0.1 < prior_not_yield
    else:
        assert p_not_yield[slot] > 0.9 > prior_not_yield
    # empty slots keep the prior
    np.testing.assert_allclose(np.asarray(log_w[:, 1]), np.asarray(B.prior_log_weights(PARTS, NO_SPAWN, N)[:, 1]),
                               atol=1e-5)


@pytest.fixture(scope="module")
def every_third():
    """The three-step transition held, one step, and the three-step update, each compiled once."""
    held = jax.jit(lambda s, a, key: B.advance(ENV, key, s, a, NO_SPAWN, 3))
    one = jax.jit(lambda s, a, key: ENV.simulate(key, s, a, NO_SPAWN)[0])
    update3 = jax.jit(lambda w, prev, a, nxt: B.update(ENV, NO_SPAWN, PARTS, w, prev, a, nxt, jnp.zeros(N, bool),
                                                       jax.random.key(0), 3))
    return held, one, update3


@pytest.mark.slow
@pytest.mark.parametrize("intention", [0, 1])
def test_a_reader_deciding_every_third_step_reads_the_intention(every_third, intention):
    # the scene above seen every 0.3 s (a policy holding its action three steps): one three-step
    # prediction per decision, the true hypothesis still gains most and the intention shows
    k, slot, steps = B.K_PER_CLASS, 0, 3
    j = (2 + intention) * k + 3
    st = _as_particle(_scene({slot: (L.LANE_HALF - 30.0, 8.5, 1, intention, False)}, ego_s=L.EGO_STOP_S - 14.0,
                             ego_v=3.0), slot, j)
    log_w = B.prior_log_weights(PARTS, NO_SPAWN, N)
    held, one, update3 = every_third
    for t in range(10):                                             # 3 s
        action = Pol.hold_action(st.ego.s)
        key = jax.random.key(t)
        nxt = held(st, action, key)
        by_hand = st
        for kk in jax.random.split(key, steps):                     # advance is the transition, held
            by_hand = one(by_hand, action, kk)
        np.testing.assert_array_equal(np.asarray(nxt.vehicles.v), np.asarray(by_hand.vehicles.v))
        new_w = update3(log_w, st, action, nxt)
        gain = np.asarray(new_w[:, slot] - log_w[:, slot])
        assert (gain[j] >= gain - 1e-4).all(), t
        log_w, st = new_w, nxt
    p_not_yield = np.asarray(B.class_posterior(PARTS, log_w)[1])
    assert (p_not_yield[slot] < 0.1) if intention == 0 else (p_not_yield[slot] > 0.9)


@pytest.mark.slow
def test_a_new_vehicle_restarts_from_the_prior(update):
    st = _scene({0: (20.0, 8.5, 0, 0, False), 3: (20.0, 8.5, 1, 1, False)}, ego_s=-12.0)
    nxt = ENV.simulate(jax.random.key(1), st, jnp.int32(0), NO_SPAWN)[0]
    skewed = jnp.log(jnp.full((4 * B.K_PER_CLASS, N), 1e-3).at[0].set(1.0))
    new = jnp.zeros(N, bool).at[3].set(True)
    out = np.asarray(update(skewed, st, jnp.int32(0), nxt, new, NO_SPAWN))
    prior = np.asarray(B.prior_log_weights(PARTS, NO_SPAWN, N))
    np.testing.assert_allclose(out[:, 3], prior[:, 3], atol=1e-5)
    assert out[0, 0] > prior[0, 0] + 1.0                            # slot 0 kept its evidence


@pytest.mark.slow
def test_the_filter_reads_no_true_internal_state(update):
    # a crossing driver and a stopped stop-sign driver whose start reads its trait: scrambling
    # every true trait, intention, desired speed and gap of the state before the step leaves the
    # posterior exactly as it was (the filter holds its believed drivers in their place)
    vert = int(np.flatnonzero(np.asarray(VERTICAL))[0])
    st = _scene({0: (15.0, 8.5, 0, 0, False), vert: (L.VERTICAL_STOP_S - 2.25 - 0.3, 0.0, 1, 1, True)},
                ego_s=-12.0)
    nxt = ENV.simulate(jax.random.key(1), st, jnp.int32(0), NO_SPAWN)[0]
    log_w = B.prior_log_weights(PARTS, NO_SPAWN, N)
    no_new = jnp.zeros(N, bool)
    veh = st.vehicles
    scrambled = st.replace(vehicles=veh.replace(trait=1 - veh.trait, intention=1 - veh.intention,
                                                v_des=veh.v_des + 0.7, s0=veh.s0 - 1.0))
    a = np.asarray(update(log_w, st, jnp.int32(0), nxt, no_new, NO_SPAWN))
    b = np.asarray(update(log_w, scrambled, jnp.int32(0), nxt, no_new, NO_SPAWN))
    np.testing.assert_array_equal(a, b)
    for slot in (0, vert):                                          # and it did learn something
        assert not np.allclose(a[:, slot], np.asarray(log_w[:, slot])), slot


def test_draws_follow_the_weights():
    veh = _scene({}, ego_s=-12.0).vehicles
    one_hot = jnp.full((4 * B.K_PER_CLASS, N), -jnp.inf).at[5].set(0.0)
    out = B.draw_states(PARTS, NO_SPAWN, one_hot, jax.random.key(0), veh)
    hyp = [np.asarray(x)[5] for x in B.particle_drivers(PARTS, NO_SPAWN)]
    for field, h in zip(("trait", "intention", "v_des", "s0"), hyp):
        np.testing.assert_allclose(np.asarray(getattr(out, field)), h)
    np.testing.assert_array_equal(np.asarray(out.s), np.asarray(veh.s))          # physics untouched
    params = NO_SPAWN.replace(p_aggressive=0.2)
    prior = B.prior_log_weights(PARTS, params, N)
    draws = jax.vmap(lambda k: B.draw_states(PARTS, params, prior, k, veh).trait)(jax.random.split(jax.random.key(1), 4000))
    assert abs(np.asarray(draws).mean() - 0.2) < 0.01


@pytest.mark.research
def test_lane_bench_reads_shares_that_sum_to_one(capsys):
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "research", "motion_filter.py")
    spec = importlib.util.spec_from_file_location("motion_filter", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--episodes", "2", "--ego", "mixed"])
    out = capsys.readouterr().out
    shares = [float(line.split(":")[1].split()[0]) for line in out.splitlines() if " lanes:" in line]
    assert len(shares) == 2 and abs(sum(shares) - 1.0) < 1e-6, out
