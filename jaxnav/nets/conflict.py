"""Each vehicle's timing against the ego's path, from the observation alone (``Policy(conflict_inputs=True)``).

A gap decision turns on *when* a priority driver reaches the point where the ego's path enters
its lane, against how far the ego has to go to that point. The plain rows show it only as a
quotient of two noisy inputs (a distance over a speed), which a tanh network fits poorly; these
three columns give it directly. They are jaxnav's, beyond the paper (the paper's policy reads
the positions and velocities).

Per vehicle row (zero on the ego's row, on pedestrians and on empty slots), in the world frame
of :mod:`jaxnav.sim.layout`:

* the vehicle's lane, read from its row (:func:`row_lanes`): the south-bound lane (x = -1.75)
  where the vehicle is within half a lane of its centre line and outside the conflict box, or
  inside it moving mostly along y (faster than :data:`V_MIN`) or, stopped, nearer that centre
  line than a horizontal lane's; otherwise the east-bound lane (y < 0) or the west-bound lane;
* ``d_v`` (m): its distance along the lane to the point where the ego's path enters the lane
  (east: x = 1.75, the arc's start; west: x = 0.41 and south-bound: y = 0.41, where the arc
  crosses the road's centre line), negative once past; divided by :data:`D_VEHICLE_SCALE`;
* ``t_v`` (s): ``d_v`` over its speed along the lane (at least :data:`V_MIN`), clipped to
  ``[-T_PAST, T_MAX]``; divided by :data:`T_SCALE`;
* ``d_e`` (m): the ego's distance along its own path (the stem, the left-turn arc, the west lane;
  read from the ego's row) to the same point, negative once past; divided by
  :data:`D_EGO_SCALE`.

Both layouts share the lanes (the T-junction has no south-bound traffic). The observation noise
of the rows carries into the columns.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxnav.sim import layout as L
from jaxnav.sim.observation import IS_PEDESTRIAN, PRESENT, VX, VY, X, Y

CONFLICT_FEATURES = ("d_vehicle", "t_vehicle", "d_ego")
NUM_CONFLICT_FEATURES = len(CONFLICT_FEATURES)

D_VEHICLE_SCALE = 30.0   # m
T_SCALE = 5.0            # s
D_EGO_SCALE = 10.0       # m
V_MIN = 0.5              # m/s: the speed a stopped vehicle's time is computed with
T_MAX = 10.0             # s: later arrivals read as this
T_PAST = 2.0             # s: a vehicle past the point reads at most this far past

_CX, _CY = L.ARC_CENTRE
_R = L.ARC_RADIUS
_HALF = L.LANE_WIDTH / 2.0
# where the ego's path (its centre) enters each lane: the arc's start for the east-bound lane
# (y = -3.5 .. 0), its crossing of the road's centre line for the west-bound lane (y = 0 .. 3.5)
# and for the south-bound lane (x = -3.5 .. 0)
EAST_X = L.EGO_LANE_X
WEST_X = _CX + math.sqrt(_R ** 2 - _CY ** 2)                 # 0.41 m
SOUTH_Y = _CY + math.sqrt(_R ** 2 - _CX ** 2)                # 0.41 m
# the same points in the ego's path coordinate (0 at the arc's start, the stem negative)
EGO_S = {"east": 0.0, "west": _R * math.asin(-_CY / _R), "south": _R * math.acos(-_CX / _R)}


def ego_path_s(x: jax.Array, y: jax.Array) -> jax.Array:
    """The ego's path coordinate (m) of its centre at world ``(x, y)``: ``y + 3.5`` on the stem
    (negative before the arc), ``R * angle`` on the arc, ``ARC_LENGTH`` plus the distance driven
    west after it."""
    angle = jnp.arctan2(y - _CY, x - _CX)
    on_arc = _R * jnp.clip(angle, 0.0, math.pi / 2)
    return jnp.where(y <= _CY, y - _CY, jnp.where(x >= _CX, on_arc, L.ARC_LENGTH + (_CX - x)))


def row_lanes(obs: jax.Array) -> jax.Array:
    """int32 ``[A]``: the lane each row of ``obs`` ``[A, 7]`` drives in, read from the row (module
    doc), as the indices of :data:`jaxnav.sim.layout.LANES`: 0 east-bound, 1 west-bound, 2
    south-bound. Meaningful on vehicle rows only."""
    x, y, vx, vy = obs[:, X], obs[:, Y], obs[:, VX], obs[:, VY]
    off_south = jnp.abs(x + _HALF)
    moving = jnp.maximum(jnp.abs(vx), jnp.abs(vy)) > V_MIN
    # inside the box: by the direction of travel, or when stopped by the nearer centre line
    in_box = jnp.where(moving, jnp.abs(vy) > jnp.abs(vx), off_south < jnp.abs(jnp.abs(y) - _HALF))
    south = (off_south < _HALF) & ((jnp.abs(y) > L.BOX_HALF) | in_box)
    return jnp.where(south, 2, jnp.where(y < 0.0, 0, 1)).astype(jnp.int32)


def conflict_features(obs: jax.Array) -> jax.Array:
    """float ``[A, 3]`` :data:`CONFLICT_FEATURES` of observation ``obs`` ``[A, 7]`` (module doc),
    scaled; zero on row 0 (the ego), pedestrians and empty slots."""
    x, y, vx, vy = obs[:, X], obs[:, Y], obs[:, VX], obs[:, VY]
    num = obs.shape[0]
    vehicle = (obs[:, PRESENT] > 0.5) & ~(obs[:, IS_PEDESTRIAN] > 0.5) & (jnp.arange(num) > 0)
    lane = row_lanes(obs)
    south, east = lane == 2, lane == 0      # else the west-bound lane
    d_v = jnp.where(south, y - SOUTH_Y, jnp.where(east, EAST_X - x, x - WEST_X))
    speed = jnp.where(south, -vy, jnp.where(east, vx, -vx))
    t_v = jnp.clip(d_v / jnp.maximum(speed, V_MIN), -T_PAST, T_MAX)
    s_ego = ego_path_s(obs[0, X], obs[0, Y])
    d_e = jnp.where(south, EGO_S["south"], jnp.where(east, EGO_S["east"], EGO_S["west"])) - s_ego
    cols = jnp.stack([d_v / D_VEHICLE_SCALE, t_v / T_SCALE, d_e / D_EGO_SCALE], axis=-1)
    return jnp.where(vehicle[:, None], cols, 0.0).astype(obs.dtype)
