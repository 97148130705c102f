"""The IIDM interactions: Yield / Not Yield toward the ego, the vertical-branch rule, pedestrians."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sim import layout as L
from jaxnav.sim.state import VehicleState

ENV = jaxnav.make("four_way")
N = ENV.n_vehicles
LANE = ENV._lanes_np["lane"]          # [0 0 0 1 1 1 2 2]


def _scene(vehicles: dict, ego_s: float, ego_v: float = 0.0):
    """A reset state with the given vehicles (slot -> (s, v, trait, intention, extra)) and no peds."""
    _, st = ENV.reset(jax.random.key(0))
    s = np.zeros(N, np.float32); v = np.zeros(N, np.float32); act = np.zeros(N, bool)
    tr = np.zeros(N, np.int32); it = np.zeros(N, np.int32); stopped = np.zeros(N, bool)
    for slot, (si, vi, ti, ii, st_flag) in vehicles.items():
        s[slot], v[slot], act[slot], tr[slot], it[slot], stopped[slot] = si, vi, True, ti, ii, st_flag
    veh = VehicleState(s=jnp.asarray(s), v=jnp.asarray(v), active=jnp.asarray(act), trait=jnp.asarray(tr),
                       intention=jnp.asarray(it), v_des=jnp.full(N, 8.6), s0=jnp.full(N, 6.0),
                       stopped=jnp.asarray(stopped), committed=jnp.zeros(N, bool))
    peds = st.pedestrians.replace(active=jnp.zeros_like(st.pedestrians.active))
    ego = st.ego.replace(s=jnp.float32(ego_s), v=jnp.float32(ego_v))
    return st.replace(vehicles=veh, pedestrians=peds, ego=ego)


@jax.jit
def _run(state, action, params):
    def body(st, k):
        _, st2, _, _, _, info = ENV.step(k, st, action, params)
        v = jnp.where(st2.vehicles.active, st2.vehicles.v, jnp.nan)  # nan once a vehicle has left
        return st2, (st2.vehicles.s, v, st2.vehicles.committed, info["collision"])
    _, out = jax.lax.scan(body, state, jax.random.split(jax.random.key(1), 120))
    return out


NO_SPAWN = ENV.default_params.replace(pedestrians=False, vehicle_spawn_rate=0.0)


@pytest.mark.parametrize("slot", [0, 3])   # east lane, west lane
def test_yielding_and_non_yielding_drivers_toward_the_committed_ego(slot):
    # The ego has pulled past its stop line and waits there (action 0); a driver comes at 8.5 m/s.
    out = {}
    for intention in (0, 1):
        st = _scene({slot: (20.0, 8.5, 0, intention, False)}, ego_s=-4.8)
        s, v, _, _ = map(np.asarray, _run(st, 0, NO_SPAWN))
        out[intention] = (s[:, slot], v[:, slot])
    s_y, v_y = out[0]
    s_n, v_n = out[1]
    assert np.nanmin(v_y) < 0.5 and s_y.max() + 2.25 < L.BOX_ENTRY_S      # stops before the box
    assert np.nanmin(v_n) > 8.0 and s_n.max() > L.LANE_HALF + 10           # drives through at speed


def test_nobody_yields_to_an_ego_behind_its_stop_line():
    st = _scene({0: (20.0, 8.5, 0, 0, False)}, ego_s=-8.0)
    s, v, _, _ = map(np.asarray, _run(st, 0, NO_SPAWN))
    assert np.nanmin(v[:, 0]) > 8.0


def test_west_lane_drivers_follow_the_merged_ego():
    # ego already on the west lane at 2 m/s (action 0: it brakes to a stop); a non-yielder behind
    ego_s = L.ARC_LENGTH + 3.0
    ego_x = -L.BOX_HALF - 3.0
    st = _scene({3: (L.LANE_HALF - ego_x - 30.0, 8.0, 1, 1, False)}, ego_s=ego_s, ego_v=2.0)
    s, v, _, col = map(np.asarray, _run(st, 0, NO_SPAWN))
    assert not col.any()
    gap = (L.LANE_HALF - ego_x - 2.25) - (s[:, 3] + 2.25)
    assert gap.min() > 3.0 and v[-1, 3] < 0.5


def _vertical_case(vert_trait, vert_intent, horiz_trait, ego_s, params):
    # vertical slot 6 stopped at its stop line; an east-lane driver 40 m before the conflict
    st = _scene({6: (L.VERTICAL_STOP_S - 2.25 - 0.3, 0.0, vert_trait, vert_intent, True),
                 0: (15.0, 8.5, horiz_trait, 1, False)}, ego_s=ego_s)
    s, v, comm, col = map(np.asarray, _run(st, 0, params))
    return comm[:, 6], s, col


def test_aggressive_vertical_crosses_when_a_conservative_driver_comes():
    comm, s, col = _vertical_case(1, 1, horiz_trait=0, ego_s=-12.0, params=NO_SPAWN)
    assert comm[:5].all() and s[-1, 6] > L.LANE_HALF          # goes at once; the other yields
    assert s[np.argmax(s[:, 6] > L.LANE_HALF + 5), 0] + 2.25 < L.BOX_ENTRY_S
    comm, s, _ = _vertical_case(1, 1, horiz_trait=1, ego_s=-12.0, params=NO_SPAWN)
    # waits for the aggressive driver to pass the conflict point, then goes
    first = np.argmax(comm)
    assert comm.any() and s[first, 0] - 2.25 > L.LANES[0].vertical_conflict_s


def test_conservative_vertical_waits_for_the_ego():
    comm, s, _ = _vertical_case(0, 0, horiz_trait=0, ego_s=-12.0, params=NO_SPAWN)
    assert not comm.any() and s[-1, 6] < L.VERTICAL_STOP_S
    # without the ego (counterfactual world) it crosses once the road is clear
    comm, s, _ = _vertical_case(0, 0, horiz_trait=0, ego_s=-12.0, params=NO_SPAWN.replace(ego=False))
    assert comm.any() and s[np.argmax(comm), 0] - 2.25 > L.LANES[0].vertical_conflict_s


def test_vehicles_yield_to_crossing_pedestrians():
    _, st = ENV.reset(jax.random.key(0))
    st = _scene({0: (20.0, 8.5, 1, 1, False)}, ego_s=-12.0)
    # a pedestrian on the west crosswalk (crosswalk 0) in the middle of the east lane band
    peds = st.pedestrians
    peds = peds.replace(active=peds.active.at[0].set(True), crosswalk=peds.crosswalk.at[0].set(0),
                        direction=peds.direction.at[0].set(1.0), p=peds.p.at[0].set(5.5),
                        lateral=peds.lateral.at[0].set(0.0), speed=peds.speed.at[0].set(0.3))
    st = st.replace(pedestrians=peds)
    s, v, _, _ = map(np.asarray, _run(st, 0, NO_SPAWN.replace(pedestrians=True, pedestrian_spawn_rate=0.0)))
    assert np.nanmin(v[:, 0]) < 1.0                 # even an aggressive non-yielder stops for it
    assert (s[:, 0] + 2.25).max() < L.CROSSWALK_S[0][0]


def test_t_junction_has_no_vertical_traffic_and_no_north_crosswalk():
    env = jaxnav.make("t_junction")
    default = env.default_params
    assert default.p_yield_conservative == 1.0 and default.p_yield_aggressive == 0.0
    assert not default.pedestrians          # §VIII-D: the simplified T-intersection has none
    p = default.replace(pedestrians=True, pedestrian_spawn_rate=0.03)

    def roll(key):
        obs, st = env.reset(key, p)
        def body(st, k):
            _, st2, *_ = env.step(k, st, 0, p)
            return st2, (st2.vehicles.active, st2.pedestrians.crosswalk, st2.pedestrians.active,
                         st2.vehicles.trait, st2.vehicles.intention)
        return jax.lax.scan(body, st, jax.random.split(key, 300))[1]

    act, cw, pact, tr, it = map(np.asarray, jax.jit(jax.vmap(roll))(jax.random.split(jax.random.key(5), 16)))
    assert not act[..., LANE == 2].any() and act.any()
    assert not (cw[pact] == 2).any() and pact.any()
    assert (it[act] == tr[act]).all()     # conservative always yields (0), aggressive never (1)


# ------------------------------------------------------------------------------------------------
# the negotiating intersection: courtesy yielding, limited reactions, vertical and pedestrian rules
# ------------------------------------------------------------------------------------------------

@jax.jit
def _run_actions(state, actions, params):
    """Like ``_run`` with one ego action per step; also returns the ego's speed."""
    def body(st, x):
        k, a = x
        _, st2, _, _, _, info = ENV.step(k, st, a, params)
        v = jnp.where(st2.vehicles.active, st2.vehicles.v, jnp.nan)
        return st2, (st2.vehicles.s, v, info["collision"], st2.ego.v)
    _, out = jax.lax.scan(body, state, (jax.random.split(jax.random.key(1), actions.shape[0]), actions))
    return out


def _approach_scene(intention, ego_v=1.0):
    # the ego's front 6 m before its stop line, creeping; an east-lane driver 33 m before the conflict
    ego_s = L.EGO_STOP_S - 2.25 - 6.0
    return _scene({0: (25.0, 8.5, 0, intention, False)}, ego_s=ego_s, ego_v=ego_v)


def test_a_yielder_slows_for_an_approaching_ego_and_resumes_when_it_holds_back():
    creep = jnp.full((30,), 1, jnp.int32)                          # 3 s of creeping at 1 m/s
    _, v_y, col, ego_v = map(np.asarray, _run_actions(_approach_scene(0), creep, NO_SPAWN))
    _, v_n, _, _ = map(np.asarray, _run_actions(_approach_scene(1), creep, NO_SPAWN))
    assert ego_v.min() > 0.5 and not col.any()
    assert 2.5 < v_y[-1, 0] < 6.5                  # the yielder shows it: slows, does not stop yet
    assert np.nanmin(v_n[:, 0]) > 8.0               # the non-yielder does not react
    # the ego holds back (stops before its line): the yielder speeds up again
    hold = jnp.concatenate([jnp.full((15,), 1, jnp.int32), jnp.zeros((45,), jnp.int32)])
    _, v_h, _, ego_v = map(np.asarray, _run_actions(_approach_scene(0), hold, NO_SPAWN))
    assert ego_v[-1] < 0.05
    assert v_h[-1, 0] > v_h[14:, 0].min() + 1.0
    # an ego waiting at its line (front 0.3 m before it) counts as approaching: the yielder slows
    st = _scene({0: (25.0, 8.5, 0, 0, False)}, ego_s=L.EGO_STOP_S - 2.25 - 0.3)
    _, v_w, col, _ = map(np.asarray, _run_actions(st, jnp.zeros((30,), jnp.int32), NO_SPAWN))
    assert not col.any() and v_w[-1, 0] < 6.5


def test_a_non_yielder_reacts_late_and_limited_to_an_ego_that_cut_in():
    # ego merged on the west lane at 2 m/s; a driver 10 m behind at 8.5 m/s
    ego_s = L.ARC_LENGTH + 3.0
    ego_x = -L.BOX_HALF - 3.0
    outcome = {}
    for intention in (0, 1):
        st = _scene({3: (L.LANE_HALF - ego_x - 2.25 - 10.0 - 2.25, 8.5, 1, intention, False)},
                    ego_s=ego_s, ego_v=2.0)
        _, _, col, _ = map(np.asarray, _run_actions(st, jnp.zeros((60,), jnp.int32), NO_SPAWN))
        outcome[intention] = col.any()
    assert not outcome[0] and outcome[1]            # a yielder stops in time; a non-yielder hits it


def test_vertical_drivers_do_not_start_into_an_ego_crossing_their_path():
    # an aggressive vertical driver and a conservative east-lane driver coming (it would go) ...
    comm, _, _ = _vertical_case(1, 1, horiz_trait=0, ego_s=-12.0, params=NO_SPAWN)
    assert comm[:5].all()
    # ... but not while the ego is in the box, across its lane
    comm, _, _ = _vertical_case(1, 1, horiz_trait=0, ego_s=2.0, params=NO_SPAWN)
    assert not comm[:5].any()


def test_the_ego_does_not_brake_for_crossing_vehicles_inside_the_lanes():
    # ego on its arc (s = 3 m, in the box) at 3 m/s; a committed vertical vehicle crossing ~5 m ahead
    st = _scene({6: (L.LANE_HALF - 4.0, 5.0, 1, 1, True)}, ego_s=3.0, ego_v=3.0)
    st = st.replace(vehicles=st.vehicles.replace(committed=st.vehicles.committed.at[6].set(True)))
    _, _, col, ego_v = map(np.asarray, _run_actions(st, jnp.full((1,), 2, jnp.int32), NO_SPAWN))
    assert not col.any() and ego_v[0] > 3.0          # accelerates on: no emergency brake
    # before its front has entered the lanes, a vehicle crossing ahead does stop it
    st = _scene({0: (L.LANE_HALF + 1.75, 8.0, 1, 1, False)}, ego_s=-3.0, ego_v=3.0)
    _, _, col, ego_v = map(np.asarray, _run_actions(st, jnp.full((1,), 2, jnp.int32), NO_SPAWN))
    assert not col.any() and ego_v[0] < 3.0


def test_a_standing_vehicle_before_the_crosswalk_does_not_hold_a_pedestrian_at_the_kerb():
    # east-lane driver standing 1 m before the west crosswalk; a pedestrian at the south kerb of it
    st = _scene({0: (L.CROSSWALK_S[0][0] - 2.25 - 1.0, 0.0, 0, 0, False)}, ego_s=-12.0)
    peds = st.pedestrians
    peds = peds.replace(active=peds.active.at[0].set(True), crosswalk=peds.crosswalk.at[0].set(0),
                        direction=peds.direction.at[0].set(1.0), p=peds.p.at[0].set(L.SIDEWALK_EXTENT - 0.5),
                        lateral=peds.lateral.at[0].set(0.0), speed=peds.speed.at[0].set(1.2))
    st = st.replace(pedestrians=peds)

    @jax.jit
    def walk(st):
        def body(st, k):
            _, st2, *_ = ENV.step(k, st, 0, NO_SPAWN.replace(pedestrians=True, pedestrian_spawn_rate=0.0))
            return st2, st2.pedestrians.p[0]
        return jax.lax.scan(body, st, jax.random.split(jax.random.key(2), 40))[1]

    p = np.asarray(walk(st))
    assert p[-1] > L.SIDEWALK_EXTENT + 3.0            # it crosses (the vehicle waits for it)
