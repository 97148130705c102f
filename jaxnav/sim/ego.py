"""The ego vehicle: left-turn reference path, longitudinal PD speed control, safety brake, and
oriented-footprint collision checks (paper §V).

The discrete action selects a target speed in ``ACTION_SPEEDS``; a PD controller tracks it along
the path. If another agent is directly ahead within a short safety distance the ego brakes at
``EMERGENCY_BRAKE`` instead, whatever the action.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from jaxnav.sim import layout as L

ACTION_SPEEDS = (0.0, 1.0, 4.5)   # m/s, target speed of each discrete action
KP = 2.0                          # 1/s, proportional gain on the speed error
KD = 0.05                         # derivative gain (on the error change per step / dt)
A_MAX = 1.5                       # m/s^2, ego acceleration limit (a car starting a turn from a stop)
B_COMF = 4.0                      # m/s^2, ego braking limit under PD control
EMERGENCY_BRAKE = 8.0             # m/s^2, safety-check braking
V_MAX = 6.0                       # m/s, ego speed cap
SAFETY_GAP = 1.0                  # m, plus SAFETY_HEADWAY * v: "too close" distance ahead
SAFETY_HEADWAY = 0.4              # s
PED_CORRIDOR = 1.2                # m, lateral margin for walking pedestrians (0.2 m otherwise)
HALF_LEN = L.VEHICLE_LENGTH / 2
HALF_WID = L.VEHICLE_WIDTH / 2


def pose(s):
    """Ego centre and heading on the path at coordinate ``s`` (m).

    Returns ``(x, y, cos_h, sin_h)``: straight north up to the box, a quarter circle of radius
    5.25 m, straight west. Works element-wise.
    """
    th = jnp.clip(s / L.ARC_RADIUS, 0.0, math.pi / 2)
    c, sn = jnp.cos(th), jnp.sin(th)
    ax = L.ARC_CENTRE[0] + L.ARC_RADIUS * c
    ay = L.ARC_CENTRE[1] + L.ARC_RADIUS * sn
    before = s < 0.0
    after = s > L.ARC_LENGTH
    x = jnp.where(before, L.EGO_LANE_X, jnp.where(after, -L.BOX_HALF - (s - L.ARC_LENGTH), ax))
    y = jnp.where(before, -L.BOX_HALF + s, jnp.where(after, L.LANE_WIDTH / 2, ay))
    # heading = pi/2 + th: cos = -sin(th), sin = cos(th)
    return x, y, -sn, c


def aabb_half_extents(cos_h, sin_h):
    """Half extents along world x and y of the ego footprint's bounding box (m)."""
    ac, as_ = jnp.abs(cos_h), jnp.abs(sin_h)
    return HALF_LEN * ac + HALF_WID * as_, HALF_LEN * as_ + HALF_WID * ac


def pd_acceleration(action, v, prev_error, dt):
    """PD speed tracking. Returns (acceleration m/s^2, speed error m/s)."""
    sp = ACTION_SPEEDS
    target = jnp.where(action == 0, sp[0], jnp.where(action == 1, sp[1], sp[2])).astype(jnp.float32)
    err = target - v
    acc = KP * err + KD * (err - prev_error) / dt
    return jnp.clip(acc, -B_COMF, A_MAX), err


def safety_brake(ex, ey, cos_h, sin_h, v, others_xy, others_ext, others_present, lateral_margin=0.2):
    """True (shape ``b``) if any present agent is directly ahead of the ego within the safety
    distance.

    The ego's pose and speed have the batch shape ``b``; ``others_xy`` = ``(x, y)`` and
    ``others_ext`` = ``(hx, hy)`` (half extents along world x, y, m) are each ``[K, *b]``.
    ``lateral_margin``: scalar or ``[K, *b]`` widening of the ego's corridor (m); walking
    pedestrians get a wide one (``PED_CORRIDOR``) because they may step into the ego's path.
    """
    dx = others_xy[0] - ex
    dy = others_xy[1] - ey
    lon = dx * cos_h + dy * sin_h
    lat = -dx * sin_h + dy * cos_h
    ac, as_ = jnp.abs(cos_h), jnp.abs(sin_h)
    ext_lon = others_ext[0] * ac + others_ext[1] * as_
    ext_lat = others_ext[0] * as_ + others_ext[1] * ac
    reach = HALF_LEN + ext_lon + SAFETY_GAP + SAFETY_HEADWAY * v
    hit = others_present & (lon > 0.0) & (lon < reach) & (jnp.abs(lat) < HALF_WID + ext_lat + lateral_margin)
    return hit.any(axis=0)


def box_overlaps(ex, ey, cos_h, sin_h, centres, half_x, half_y):
    """Separating-axis test: ego oriented box vs axis-aligned boxes -> bool ``[K, *b]``.

    ``centres`` = ``(x, y)``, each ``[K, *b]``; ``half_x``/``half_y`` broadcast against them.
    """
    dx = centres[0] - ex
    dy = centres[1] - ey
    ac, as_ = jnp.abs(cos_h), jnp.abs(sin_h)
    sep_x = jnp.abs(dx) > half_x + HALF_LEN * ac + HALF_WID * as_
    sep_y = jnp.abs(dy) > half_y + HALF_LEN * as_ + HALF_WID * ac
    sep_u = jnp.abs(dx * cos_h + dy * sin_h) > HALF_LEN + half_x * ac + half_y * as_
    sep_v = jnp.abs(-dx * sin_h + dy * cos_h) > HALF_WID + half_x * as_ + half_y * ac
    return ~(sep_x | sep_y | sep_u | sep_v)


def circle_overlaps(ex, ey, cos_h, sin_h, centres, radius):
    """Ego oriented box vs circles of ``radius`` at ``centres`` = ``(x, y)`` -> bool ``[K, *b]``."""
    dx = centres[0] - ex
    dy = centres[1] - ey
    lon = dx * cos_h + dy * sin_h
    lat = -dx * sin_h + dy * cos_h
    qx = jnp.clip(lon, -HALF_LEN, HALF_LEN)
    qy = jnp.clip(lat, -HALF_WID, HALF_WID)
    return (lon - qx) ** 2 + (lat - qy) ** 2 < radius ** 2


def ego_interaction_flags(s, v, x, present):
    """The ego facts the surrounding drivers react to (a dict of scalars): ``committed`` (its
    front is 0.5 m past its stop line), ``approaching`` (what a yielding driver reacts to:
    committed, waiting at its line — front within ``EGO_AT_LINE`` of it — or moving faster than
    ``EGO_MOVING`` with its front within ``YIELD_TRIGGER`` of it; an ego standing further back
    holds back), and its path coordinate, speed and world x."""
    committed = s > L.EGO_COMMIT_S
    to_line = L.EGO_STOP_S - (s + HALF_LEN)
    at_line = to_line < L.EGO_AT_LINE
    approaching = committed | ((to_line < L.YIELD_TRIGGER) & ((v > L.EGO_MOVING) | at_line))
    return dict(present=present, committed=committed, approaching=approaching, s=s, v=v, x=x)


def initial_ego(u):
    """Ego at reset from two uniforms: front bumper 0-15 m behind its stop line, 0-1 m/s."""
    gap = L.EGO_START_FRONT_GAP[0] + (L.EGO_START_FRONT_GAP[1] - L.EGO_START_FRONT_GAP[0]) * u[0]
    s = L.EGO_STOP_S - HALF_LEN - gap
    v = L.EGO_START_SPEED[0] + (L.EGO_START_SPEED[1] - L.EGO_START_SPEED[0]) * u[1]
    return s, v



