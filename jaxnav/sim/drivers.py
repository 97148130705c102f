"""Surrounding drivers: the Intelligent Intersection Driver Model (IIDM, paper §IV-A).

Every vehicle drives its straight lane with the canonical IDM (eqs. 5-6). Interactions are
expressed as leaders, as the paper does:

* ``Follow``: the nearest vehicle ahead on the same lane (and the ego once it has merged into
  the west lane) is a moving leader.
* ``Yield``: a *virtual static leader* at the stop line (box entry) or at the conflict point,
  placed for pedestrians whose crossing conflicts with the lane within ``PED_HORIZON``, for a
  vertical vehicle that has committed to cross, and — for drivers whose intention is *yield* — for
  the ego once it has pulled past its stop line and until it has cleared the lane. Before that, a
  yielder *slows* (to ``COURTESY_SPEED_FRAC`` of its desired speed) for an ego that approaches
  or waits at its line, and resumes when the ego holds back: intention shows before the ego
  commits. A driver only yields where it can still stop (it passes otherwise).
* ``Not Yield``: drivers whose intention is *not yield* ignore the ego; one that the ego cut in
  front of in the west lane reacts late and limited (braking at most ``B_LATE``).

Vehicles on the vertical (south-bound) branch stop at their stop line. Aggressive ones then cross
whenever the first vehicle coming on each horizontal lane is conservative and can still stop;
conservative ones stay until the ego has completed its turn (in the world without the ego: until
the road is clear). Lane vectors ``[N]`` are indexed by slot; ``lanes`` is the dict of
:func:`jaxnav.sim.layout.lane_arrays` as jnp arrays.

Shapes: every per-slot array is ``[N, *b]`` with the batch shape ``b`` trailing (``b = ()`` for
one environment); per-environment scalars (the ego's, the params) have shape ``b``; the lane
constants carry trailing singleton axes (``[N, 1, ...]``) so that they broadcast. Reductions over
slots are over axis 0 (or 1 for pairwise ``[N, N, *b]`` arrays).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.sim import layout as L
from jaxnav.sim import params as P
from jaxnav.sim.state import VehicleState

HALF_LEN = L.VEHICLE_LENGTH / 2.0
INF_GAP = 1e4


def idm_acceleration(v, v_desired, gap, approach_rate, s0, T, a_max, b_comf, delta):
    """Canonical IDM acceleration (paper eqs. 5-6), element-wise over broadcastable arrays.

    ``dv/dt = a_max [1 - (v / v*)^delta - (s*(v, dv) / s)^2]`` with
    ``s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b_comf)))``; the ``max`` (Treiber & Kesting)
    only matters when the leader pulls away fast enough to make the bracket negative.

    Args:
      v: speed (m/s). v_desired: desired speed v* (m/s). gap: bumper-to-bumper distance s to the
        leader (m, > 0; use a large number for a free road). approach_rate: dv = v - v_leader
        (m/s). s0: minimum gap (m). T: time headway (s). a_max: maximum acceleration (m/s^2).
        b_comf: comfortable deceleration (m/s^2). delta: free-drive exponent.
    Returns:
      acceleration (m/s^2), same broadcast shape.
    """
    s_star = s0 + jnp.maximum(0.0, v * T + v * approach_rate / (2.0 * jnp.sqrt(a_max * b_comf)))
    return a_max * (1.0 - (v / v_desired) ** delta - (s_star / gap) ** 2)


def _free_road_term(ratio):
    """``ratio ** IDM_DELTA``; an integral exponent as multiplications (``pow`` costs ~5x)."""
    if float(P.IDM_DELTA).is_integer():
        return jax.lax.integer_pow(ratio, int(P.IDM_DELTA))
    return ratio ** P.IDM_DELTA


def _interaction(v, s0, gap, dv):
    """IDM interaction term (s*/s)^2 for one leader candidate; 0 where ``gap`` >= INF_GAP."""
    s_star = s0 + jnp.maximum(0.0, v * P.IDM_T + v * dv / (2.0 * jnp.sqrt(P.IDM_A_MAX * P.IDM_B_COMF)))
    term = (s_star / jnp.maximum(gap, 0.1)) ** 2
    return jnp.where(gap < INF_GAP, term, 0.0)


def can_stop(gap, v, b):
    """True where a vehicle at speed ``v`` (m/s) stops within ``gap`` (m) braking at ``b`` m/s^2."""
    return (gap > 0.0) & (v * v < 2.0 * b * gap)


def positions(veh: VehicleState, lanes) -> tuple[jax.Array, jax.Array]:
    """World positions ``(x, y)``, each ``[N, *b]`` (m), of the vehicle centres."""
    return lanes["origin_x"] + lanes["dir_x"] * veh.s, lanes["origin_y"] + lanes["dir_y"] * veh.s


def _by_class(table, trait, intention):
    """``table[trait, intention]`` for a 2x2 numpy table, as selects (no gather)."""
    t = [[float(table[i, j]) for j in range(2)] for i in range(2)]
    agg, not_yield = trait == 1, intention == 1
    return jnp.where(agg, jnp.where(not_yield, t[1][1], t[1][0]), jnp.where(not_yield, t[0][1], t[0][0]))


def sample_drivers(u_trait, u_intent, n_speed, u_gap, params):
    """Draw trait, intention, desired speed and minimum gap for new drivers (all ``[N]``).

    trait ~ Bernoulli(p_aggressive); intention = yield with P(yield | trait); desired speed
    ~ N(mean[trait, intention], 0.2 m/s); s0 ~ U(low[trait, intention], low + 3 m).
    """
    trait = (u_trait < params.p_aggressive).astype(jnp.int32)
    p_yield = jnp.where(trait == 1, params.p_yield_aggressive, params.p_yield_conservative)
    intention = (u_intent >= p_yield).astype(jnp.int32)
    mean = _by_class(P.DESIRED_SPEED_MEAN, trait, intention)
    low = _by_class(P.MIN_GAP_LOW, trait, intention)
    v_des = jnp.maximum(mean + P.DESIRED_SPEED_STD * n_speed, 1.0)
    s0 = low + P.MIN_GAP_WIDTH * u_gap
    return trait, intention, v_des, s0


def _yield_leader(front, v, s_conflict, b, enabled):
    """Gap to the virtual static leader of a yield: at the box entry where the driver can still
    stop before it braking at ``b``, else at the conflict point where it can still stop there;
    INF_GAP (no yield: the driver passes) otherwise."""
    gap_entry = L.BOX_ENTRY_S - front
    gap_conflict = s_conflict - front
    at_entry = can_stop(gap_entry, v, b)
    at_conflict = can_stop(gap_conflict, v, b)
    gap = jnp.where(at_entry, gap_entry, gap_conflict)
    return jnp.where(enabled & (at_entry | at_conflict), gap, INF_GAP)


def vehicle_accelerations(veh: VehicleState, lanes, ego, ped_conflict) -> jax.Array:
    """IIDM acceleration command ``[N]`` (m/s^2) for every slot, clipped to [-B_MAX, a_max].

    Args:
      veh: current vehicles. lanes: static lane constants per slot.
      ego: dict of scalars: ``present``, ``committed``, ``s`` (path coordinate), ``v``,
        ``x`` (world x of its centre) — see :func:`jaxnav.sim.ego.ego_interaction_flags`.
      ped_conflict: pair of bool ``[N, *b]``: a pedestrian conflicts with slot i's k-th crosswalk.
    """
    s, v, act = veh.s, veh.v, veh.active
    front = s + HALF_LEN
    lane = lanes["lane"]
    vertical = lanes["vertical"]

    # --- Follow: nearest vehicle ahead on the same lane ---------------------------------------
    same = lanes["same_lane"] & act[None] & (s[None] > s[:, None])
    gap_ij = jnp.where(same, s[None] - s[:, None] - L.VEHICLE_LENGTH, INF_GAP)
    follow = _interaction(v[:, None], veh.s0[:, None], gap_ij, v[:, None] - v[None]).max(axis=1)

    # --- Yield to pedestrians at each of the lane's two crosswalks; for one on the far crosswalk
    # a driver that can still stop before the near crosswalk waits there (it does not block the
    # box and the near crosswalk while it waits) ----------------------------------------------
    ped_terms = []
    gap_near = L.CROSSWALK_S[0][0] - front
    stop_before_box = (front < L.CROSSWALK_S[0][0]) & can_stop(gap_near, v, L.B_HARD)
    for k in range(2):
        near = L.CROSSWALK_S[k][0]
        gap = near - front
        if k == 1:
            gap = jnp.where(stop_before_box, gap_near, gap)
        ok = ped_conflict[k] & (front < near) & can_stop(gap, v, L.B_HARD)
        ped_terms.append(_interaction(v, veh.s0, jnp.where(ok, gap, INF_GAP), v))

    # --- Vertical lane: stop line ---------------------------------------------------------------
    stop_gap = jnp.where(vertical & ~veh.committed & (front < L.VERTICAL_STOP_S + 1.0),
                         L.VERTICAL_STOP_S + veh.s0 - front, INF_GAP)
    stop_term = _interaction(v, veh.s0, stop_gap, v)

    # --- Horizontal lanes: yield to a committed vertical vehicle that hasn't cleared the lane ---
    crossing = act & vertical & veh.committed
    blocks = crossing[None] & (s[None] < lanes["vertical_clear_s"][:, None])
    vert_gap = _yield_leader(front, v, lanes["vertical_conflict_s"], L.B_HARD,
                             ~vertical & blocks.any(axis=1))
    vert_term = _interaction(v, veh.s0, vert_gap, v)

    # --- Yield intention: slow down for an approaching ego, stop for a committed one until it
    # has cleared this lane; a yielder resumes when an uncommitted ego holds back -------------
    not_cleared = jnp.where(lane == 0, ego["s"] < L.EGO_CLEAR_EAST_S, ego["s"] < L.EGO_MERGED_S)
    yielder = (veh.intention == 0) & ~vertical & ego["present"] & not_cleared
    wants_yield = yielder & ego["committed"]
    ego_gap = _yield_leader(front, v, lanes["ego_conflict_s"], L.B_YIELD, wants_yield)
    ego_term = _interaction(v, veh.s0, ego_gap, v)
    courtesy = yielder & ego["approaching"] & ~ego["committed"] & (front < lanes["ego_conflict_s"]) \
        & (front > lanes["ego_conflict_s"] - L.COURTESY_RANGE)
    slow = P.IDM_A_MAX * (1.0 - _free_road_term(v / (L.COURTESY_SPEED_FRAC * veh.v_des)))
    slow = jnp.where(courtesy, jnp.maximum(slow, -P.IDM_B_COMF), INF_GAP)

    # --- Follow the ego once it has merged into the west lane (non-yielders: limited) ----------
    ego_lane_s = L.LANE_HALF - ego["x"]                     # west lane: s = 60 - x
    ego_rear = ego_lane_s - HALF_LEN
    follows_ego = (lane == 1) & ego["present"] & (ego["s"] >= L.EGO_MERGED_S) & (ego_rear > front - 0.5)
    follow_ego_gap = jnp.where(follows_ego, ego_rear - front, INF_GAP)
    follow_ego = _interaction(v, veh.s0, follow_ego_gap, v - ego["v"])

    term = jnp.maximum(jnp.maximum(jnp.maximum(follow, ped_terms[0]), jnp.maximum(ped_terms[1], stop_term)),
                       jnp.maximum(vert_term, ego_term))
    free = _free_road_term(v / veh.v_des)
    acc = P.IDM_A_MAX * (1.0 - free - term)
    # a driver who intends not to yield keeps its way: for an ego that cut in front of it, only a
    # late, limited reaction (braking at most B_LATE), so cutting in is a collision
    acc_ego = P.IDM_A_MAX * (1.0 - free - follow_ego)
    acc_ego = jnp.where(veh.intention == 1, jnp.maximum(acc_ego, -L.B_LATE), acc_ego)
    return jnp.clip(jnp.minimum(jnp.minimum(acc, acc_ego), slow), -L.B_MAX, P.IDM_A_MAX)


def vertical_decisions(veh: VehicleState, lanes, ego, ped_conflict) -> jax.Array:
    """Which stopped vertical vehicles commit to cross now (bool ``[N]``).

    An aggressive driver goes "whenever a conservative horizontal vehicle comes" (paper §IV-B):
    when the first vehicle coming within ``CROSS_HORIZON`` s on each horizontal lane is
    conservative and can stop at ``B_CROSS_CHECK`` (the ones behind it are held up by it), or
    none is coming. A conservative driver goes only once the ego is gone (its turn completed, or
    the counterfactual world) and no horizontal vehicle is coming. None starts while the ego is
    crossing its path or a pedestrian is on one of its crosswalks.
    """
    s, v, act = veh.s, veh.v, veh.active
    front, rear = s + HALF_LEN, s - HALF_LEN
    horizontal = act & ~lanes["vertical"]
    # Conflict with the vertical lane, as seen from each horizontal slot.
    conflict_s = lanes["vertical_conflict_s"]
    not_passed = rear < conflict_s + L.VEHICLE_WIDTH + 2.0
    eta = (conflict_s - front) / jnp.maximum(v, 0.5)
    coming = horizontal & not_passed & (eta < L.CROSS_HORIZON)
    # the first vehicle coming on each horizontal lane (the nearest to the conflict): the ones
    # behind it are held up by it if it yields
    ahead_coming = lanes["same_lane"] & coming[None] & (s[None] > s[:, None])      # [N, N, *b]
    first = coming & ~ahead_coming.any(axis=1)
    stoppable = can_stop(conflict_s - front, v, L.B_CROSS_CHECK)
    first_conservative_stoppable = ~jnp.any(first & ((veh.trait == 1) | ~stoppable), axis=0)
    none_coming = ~jnp.any(coming, axis=0)

    ego_crossing = ego["present"] & ego["committed"] & (ego["s"] < L.EGO_CLEAR_SOUTH_S)
    ego_gone = ~ego["present"]
    peds_clear = ~(ped_conflict[0] | ped_conflict[1])
    ready = act & lanes["vertical"] & veh.stopped & ~veh.committed & peds_clear
    aggressive_go = (veh.trait == 1) & first_conservative_stoppable
    conservative_go = (veh.trait == 0) & ego_gone & none_coming
    return ready & ~ego_crossing & (aggressive_go | conservative_go)


def integrate(veh: VehicleState, acc: jax.Array, dt: float) -> VehicleState:
    """Advance speeds and lane positions by ``dt`` (speeds never negative)."""
    v_new = jnp.maximum(veh.v + acc * dt, 0.0)
    s_new = veh.s + 0.5 * (veh.v + v_new) * dt
    v_new = jnp.where(veh.active, v_new, 0.0)
    s_new = jnp.where(veh.active, s_new, veh.s)
    return veh.replace(s=s_new, v=v_new)


def spawn_and_despawn(veh: VehicleState, lanes, u, n_speed, params, dt: float):
    """Remove vehicles past ``EXIT_S``; let at most one new vehicle enter each lane per step.

    Arrivals are Poisson at ``params.vehicle_spawn_rate`` per lane; an arrival enters once the
    lane's entry has room for it at *equilibrium*: the bumper gap to the lane's last vehicle is
    at least the newcomer's IDM equilibrium gap ``s0 + T v0`` at the entry speed
    ``v0 = min(0.9 v*, v_last)`` (an empty lane: ``0.9 v*``, and at least ``ENTRY_CLEAR`` m
    behind). So a lane fed faster than it drains runs at its IDM capacity (saturated traffic:
    headways near ``T`` plus the gap). ``u`` is ``[4, N]`` uniforms.

    Returns:
      (new VehicleState, new_agent bool [N]).
    """
    active = veh.active & (veh.s < L.EXIT_S)
    rear = jnp.where(active, veh.s - HALF_LEN, INF_GAP)
    pair_rear = jnp.where(lanes["same_lane"], rear[None], INF_GAP)                # [N, N, *b]
    nearest_rear = pair_rear.min(axis=1)
    last = lanes["same_lane"] & active[None] & (pair_rear == nearest_rear[:, None])
    v_last = jnp.where(last, veh.v[None], 0.0).max(axis=1)
    earlier_free = (lanes["earlier"] & ~active[None]).any(axis=1)
    arrive = u[0] < params.vehicle_spawn_rate * dt

    trait, intention, v_des, s0 = sample_drivers(u[1], u[2], n_speed, u[3], params)
    empty = nearest_rear >= INF_GAP
    v0 = jnp.where(empty, 0.9 * v_des, jnp.minimum(0.9 * v_des, v_last))
    gap = nearest_rear - L.VEHICLE_LENGTH                     # newcomer's front at s = 4.5 m
    room = empty | ((gap >= s0 + P.IDM_T * v0) & (nearest_rear > L.ENTRY_CLEAR))
    spawn = ~active & lanes["in_use"] & ~earlier_free & room & arrive
    new = VehicleState(
        s=jnp.where(spawn, HALF_LEN, veh.s), v=jnp.where(spawn, v0, jnp.where(active, veh.v, 0.0)),
        active=active | spawn,
        trait=jnp.where(spawn, trait, veh.trait), intention=jnp.where(spawn, intention, veh.intention),
        v_des=jnp.where(spawn, v_des, veh.v_des), s0=jnp.where(spawn, s0, veh.s0),
        stopped=jnp.where(spawn, False, veh.stopped), committed=jnp.where(spawn, False, veh.committed),
    )
    return new, spawn


def initial_vehicles(lanes, u, n_speed, params) -> VehicleState:
    """Vehicles at reset: a platoon per lane, close to the saturated steady state.

    Horizontal lanes: lead centre ~ U(EXIT_S - 25, EXIT_S - 2) m into the lane, centre gaps
    U(19, 27) m (about the IDM equilibrium spacing), speeds 85-100 % of desired.
    Vertical lane: lead ~ U(10, 45) m (before its stop line), gaps U(14, 28) m, speeds 30-80 %.
    ``u`` is ``[6, N, *b]`` uniforms. Slots that would start before the lane start stay empty.
    """
    vertical = lanes["vertical"]
    n = u.shape[1]
    # The lowest slot of each lane leads; the lead's position is drawn by that slot.
    lead_s = jnp.where(vertical, 10.0 + 35.0 * u[0], L.EXIT_S - 25.0 + 23.0 * u[0])
    gaps = jnp.where(vertical, 14.0 + 14.0 * u[1], 19.0 + 8.0 * u[1])
    # s_i = (lead position of i's lane) - (gaps of the slots from the lead to i): two constant
    # [N, N] matrices contracted over slots (a small matmul, cheaper than masked reductions).
    lead_of, behind = lanes["lead_of"].reshape(n, n), lanes["behind"].reshape(n, n)
    s = jnp.tensordot(lead_of, lead_s, axes=(1, 0)) - jnp.tensordot(behind, gaps, axes=(1, 0))
    trait, intention, v_des, s0 = sample_drivers(u[2], u[3], n_speed, u[4], params)
    frac = jnp.where(vertical, 0.3 + 0.5 * u[5], 0.85 + 0.15 * u[5])
    active = lanes["in_use"] & (s > HALF_LEN)
    return VehicleState(
        s=jnp.where(active, s, 0.0), v=jnp.where(active, frac * v_des, 0.0), active=active,
        trait=trait, intention=intention, v_des=v_des, s0=s0,
        stopped=jnp.zeros(s.shape, bool), committed=jnp.zeros(s.shape, bool),
    )
