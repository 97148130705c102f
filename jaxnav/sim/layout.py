"""Intersection geometry: every constant of the road layout, with its unit, in one place.

World frame: metres, origin at the centre of the intersection, x east, y north. Right-hand
traffic, one 3.5 m lane per direction on each road.

Four-way layout (``"four_way"``), two-way stop: the horizontal road (x axis) has priority; the
vertical branches have stop signs.

* lane 0 ``east``  : y = -1.75, driving +x, from x = -60 to x = +60
* lane 1 ``west``  : y = +1.75, driving -x, from x = +60 to x = -60
* lane 2 ``south`` : x = -1.75, driving -y (the branch opposing the ego), stop line at y = +7
* the ego starts on the south branch (x = +1.75, driving +y), stops at its stop line y = -7, and
  turns left along a circular arc (centre (-3.5, -3.5), radius 5.25 m) into the west lane.
* four crosswalks, 3 m wide, 3.5 m to 6.5 m from the centre: west (x = -5), east (x = +5),
  north (y = +5), south (y = -5); sidewalks run 4 m beyond each kerb.

T-junction (``"t_junction"``): the same horizontal road and ego stem, no north branch (no
vertical traffic and no north crosswalk). Vehicle slots of the vertical lane stay empty.

Each lane is parametrised by its arc length ``s`` in [0, LANE_LENGTH]; the intersection centre is
at ``s = LANE_HALF``. Lanes are axis-aligned, so positions are linear in ``s`` (no trigonometry in
the hot loop). The ego path is parametrised by ``s`` too, with ``s = 0`` at the start of the arc.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

# --- road -------------------------------------------------------------------------------------
LANE_WIDTH = 3.5            # m, one lane
ROAD_HALF_WIDTH = 3.5       # m, centre line to kerb (two lanes per road)
LANE_HALF = 60.0            # m, distance from lane start to the intersection centre
LANE_LENGTH = 120.0         # m, lane start to lane end (drawn road; see EXIT_S for where vehicles leave)
EXIT_S = LANE_HALF + 10.0   # m, lane coordinate 10 m past the centre where a vehicle leaves the scene
ENTRY_CLEAR = 12.0          # m, a lane admits a newcomer only once its last vehicle's rear is this far in
BOX_HALF = 3.5              # m, half size of the square conflict box
CROSSWALK_NEAR = 3.5        # m, crosswalk edge nearest the centre
CROSSWALK_FAR = 6.5         # m, crosswalk edge farthest from the centre
CROSSWALK_CENTRE = 5.0      # m
STOP_LINE = 7.0             # m from the centre, on the stop-sign branches
SIDEWALK_EXTENT = 4.0       # m a pedestrian walks on the sidewalk before and after crossing
PEDESTRIAN_PATH = 2.0 * (ROAD_HALF_WIDTH + SIDEWALK_EXTENT)   # 15 m, kerb-to-kerb plus sidewalks

# --- agents -----------------------------------------------------------------------------------
VEHICLE_LENGTH = 4.5        # m
VEHICLE_WIDTH = 1.8         # m
PEDESTRIAN_RADIUS = 0.35    # m

# --- time -------------------------------------------------------------------------------------
DT = 0.1                    # s, simulation step
MAX_STEPS = 250             # steps, 25 s episode

# --- ego path ---------------------------------------------------------------------------------
EGO_LANE_X = 1.75           # m, x of the northbound stem lane
ARC_CENTRE = (-BOX_HALF, -BOX_HALF)
ARC_RADIUS = BOX_HALF + LANE_WIDTH / 2.0                 # 5.25 m
ARC_LENGTH = ARC_RADIUS * math.pi / 2.0                  # 8.25 m
EGO_STOP_S = -(STOP_LINE - BOX_HALF)                     # -3.5: stop line in ego path coords
EGO_START_FRONT_GAP = (0.0, 15.0)   # m, ego front bumper this far behind its stop line at reset
EGO_START_SPEED = (0.0, 1.0)        # m/s, "at rest or slow"
EGO_GOAL_S = ARC_LENGTH + CROSSWALK_FAR - BOX_HALF + VEHICLE_LENGTH / 2.0   # rear clear of west crosswalk
EGO_COMMIT_S = EGO_STOP_S - VEHICLE_LENGTH / 2.0 + 0.5   # front 0.5 m past its stop line


def _arc_s_where_y(y: float) -> float:
    """Ego path coordinate on the arc where the ego centre reaches world ``y``."""
    return ARC_RADIUS * math.asin((y - ARC_CENTRE[1]) / ARC_RADIUS)


def _arc_s_where_x(x: float) -> float:
    """Ego path coordinate on the arc where the ego centre reaches world ``x``."""
    return ARC_RADIUS * math.acos((x - ARC_CENTRE[0]) / ARC_RADIUS)


# Ego path coordinates at which the ego has cleared each lane it crosses (centre + margin).
EGO_CLEAR_EAST_S = _arc_s_where_y(1.0)      # centre in the west lane: east lane free
EGO_MERGED_S = ARC_LENGTH - 1.0             # heading within ~11 deg of the west lane: a leader
# Ego rear bumper 0.5 m west of the south lane's vehicles (x = -1.75 - 0.9): centre x < -5.4.
EGO_CLEAR_SOUTH_S = ARC_LENGTH + (-(LANE_WIDTH / 2 + VEHICLE_WIDTH / 2 + 0.5) - VEHICLE_LENGTH / 2 + BOX_HALF) * -1.0

# --- behaviour constants (simulator-side, not learnable) ----------------------------------------
PED_HORIZON = 3.0           # s, vehicles yield to pedestrians reaching their lane within this
PED_INITIAL_OCCUPANCY = 0.25 # probability that a pedestrian slot holds a walker at reset
PED_CLEAR_MARGIN = 1.0      # m, a pedestrian has cleared a lane this far past its edge
B_HARD = 6.0                # m/s^2, hardest braking a driver plans with to stop for a pedestrian
B_YIELD = 4.0               # m/s^2, hardest braking a driver accepts to yield to a vehicle
B_PED_CHECK = 5.0           # m/s^2, a pedestrian waits at the kerb for vehicles that can't stop at this
B_MAX = 9.0                 # m/s^2, physical braking limit applied to every IDM command
B_LATE = 3.0                # m/s^2, hardest braking of a non-yielding driver for an ego that cut in
CROSS_HORIZON = 6.0         # s, a stopped vertical driver watches horizontal traffic this far ahead
YIELD_TRIGGER = 8.0         # m, a yielding driver reacts to an ego whose front is this close to its stop line...
EGO_MOVING = 0.3            # m/s, ...while the ego moves faster than this (or has pulled past the line)
EGO_AT_LINE = 1.5           # m, ...or waits with its front this close to the line (further back it holds back)
COURTESY_SPEED_FRAC = 0.5   # a yielder slows to this fraction of its desired speed for an approaching ego
COURTESY_RANGE = 40.0       # m, ...when its front is within this distance before its ego conflict point
EGO_IN_LANES_S = EGO_STOP_S + 1.25  # ego path coordinate where its front enters the east lane (y = -3.5)
B_CROSS_CHECK = 3.0         # m/s^2, an aggressive vertical driver goes if approaching ones can stop at this


@dataclasses.dataclass(frozen=True)
class Lane:
    """A straight, axis-aligned lane. ``origin`` is its start, ``direction`` a unit vector."""

    name: str
    origin: tuple[float, float]
    direction: tuple[float, float]
    vertical: bool
    # Ego conflict: virtual leader position (its rear, lane coords) for a driver yielding to the ego.
    ego_conflict_s: float
    # Vertical-traffic conflict for horizontal lanes: virtual leader position, and the vertical
    # vehicle's lane coordinate past which it has cleared this lane.
    vertical_conflict_s: float
    vertical_clear_s: float
    # Crosswalks the lane crosses, in driving order, and this lane's band on the crosswalk axis.
    crosswalks: tuple[int, int]
    band: tuple[float, float]


def _lane_s_of_x(lane_dir: float, x: float) -> float:
    return LANE_HALF + lane_dir * x


_EAST = Lane(
    "east", (-LANE_HALF, -LANE_WIDTH / 2), (1.0, 0.0), False,
    ego_conflict_s=_lane_s_of_x(1.0, ARC_CENTRE[0] + ARC_RADIUS * math.cos(_arc_s_where_y(-1.75) / ARC_RADIUS))
    - (VEHICLE_WIDTH / 2 + 0.6),
    vertical_conflict_s=LANE_HALF - LANE_WIDTH / 2 - (VEHICLE_WIDTH / 2 + 0.6),
    vertical_clear_s=LANE_HALF + LANE_WIDTH / 2 + VEHICLE_WIDTH / 2 + VEHICLE_LENGTH / 2 + 0.5,
    crosswalks=(0, 1), band=(-ROAD_HALF_WIDTH, 0.0),
)
_WEST = Lane(
    "west", (LANE_HALF, LANE_WIDTH / 2), (-1.0, 0.0), False,
    ego_conflict_s=_lane_s_of_x(-1.0, ARC_CENTRE[0] + ARC_RADIUS * math.cos(_arc_s_where_y(0.0) / ARC_RADIUS))
    - (VEHICLE_LENGTH / 2 + 0.5),
    vertical_conflict_s=LANE_HALF + LANE_WIDTH / 2 - (VEHICLE_WIDTH / 2 + 0.6),
    vertical_clear_s=LANE_HALF - LANE_WIDTH / 2 + VEHICLE_WIDTH / 2 + VEHICLE_LENGTH / 2 + 0.5,
    crosswalks=(1, 0), band=(0.0, ROAD_HALF_WIDTH),
)
_SOUTH = Lane(
    "south", (-LANE_WIDTH / 2, LANE_HALF), (0.0, -1.0), True,
    ego_conflict_s=LANE_HALF - 1.45 - (VEHICLE_WIDTH / 2 + 0.6),
    vertical_conflict_s=-1.0, vertical_clear_s=-1.0,
    crosswalks=(2, 3), band=(-ROAD_HALF_WIDTH, 0.0),
)
LANES = (_EAST, _WEST, _SOUTH)

# Crosswalks: (axis along which pedestrians walk: 0 = y (crossing the horizontal road), 1 = x,
# fixed coordinate of the crosswalk centre line on the other axis).
CROSSWALKS = (
    (0, -CROSSWALK_CENTRE),   # 0 west: walk along y at x = -5
    (0, CROSSWALK_CENTRE),    # 1 east: walk along y at x = +5
    (1, CROSSWALK_CENTRE),    # 2 north: walk along x at y = +5
    (1, -CROSSWALK_CENTRE),   # 3 south: walk along x at y = -5
)
# Lane coordinates of the first and second crosswalk each lane crosses (near edge, far edge).
CROSSWALK_S = ((LANE_HALF - CROSSWALK_FAR, LANE_HALF - CROSSWALK_NEAR),
               (LANE_HALF + CROSSWALK_NEAR, LANE_HALF + CROSSWALK_FAR))
VERTICAL_STOP_S = LANE_HALF - STOP_LINE      # 53 m: stop line of the vertical lane
BOX_ENTRY_S = LANE_HALF - BOX_HALF           # 56.5 m: where a lane enters the conflict box


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static description of one intersection: which lanes carry traffic, which crosswalks exist.

    Attributes:
      name: ``"four_way"`` or ``"t_junction"``.
      lanes_in_use: lane indices (into :data:`LANES`) that spawn vehicles.
      crosswalks_in_use: crosswalk indices (into :data:`CROSSWALKS`) pedestrians may use.
    """

    name: str
    lanes_in_use: tuple[int, ...]
    crosswalks_in_use: tuple[int, ...]

    def slot_lanes(self, n_vehicles: int) -> np.ndarray:
        """Lane index of each vehicle slot, horizontal lanes first: ``min(2, N // 3)`` slots for the
        vertical lane (its drivers queue at the stop line), the rest split between east and west
        (east gets the odd one); 8 slots are 3 east, 3 west, 2 vertical.

        Slots are assigned to lanes for both layouts in the same way (so a policy trained on one
        layout runs on the other); slots of a lane that is not in use stay empty.
        """
        n_vertical = min(2, n_vehicles // 3)
        n_east = (n_vehicles - n_vertical + 1) // 2
        n_west = n_vehicles - n_vertical - n_east
        return np.repeat(np.arange(3), [n_east, n_west, n_vertical]).astype(np.int32)


FOUR_WAY = Layout("four_way", lanes_in_use=(0, 1, 2), crosswalks_in_use=(0, 1, 2, 3))
T_JUNCTION = Layout("t_junction", lanes_in_use=(0, 1), crosswalks_in_use=(0, 1, 3))
LAYOUTS = {"four_way": FOUR_WAY, "t_junction": T_JUNCTION}


def lane_arrays(layout: Layout, n_vehicles: int) -> dict[str, np.ndarray]:
    """Per-slot static lane constants as numpy arrays of shape ``[N]`` (pairwise: ``[N, N]``).

    ``origin``/``direction``/``band``/``crosswalks`` (``[N, 2]``) also come split per component
    (``origin_x``, ``dir_x``, ``band_lo``, ``cw0``, ...), which is what the simulator's core uses.
    Pairwise constants, row i and column j: ``same_lane`` (slots i and j share a lane),
    ``earlier`` (``j < i`` on the same lane), ``behind`` (``j <= i`` on the same lane and j is not
    the lane's lead slot), ``lead_of`` (j is the lowest, leading slot of i's lane); the last two
    are float32, to be contracted with per-slot values.
    """
    idx = layout.slot_lanes(n_vehicles)
    lanes = [LANES[i] for i in idx]
    origin = np.array([l.origin for l in lanes], np.float32).reshape(-1, 2)
    direction = np.array([l.direction for l in lanes], np.float32).reshape(-1, 2)
    band = np.array([l.band for l in lanes], np.float32).reshape(-1, 2)
    crosswalks = np.array([l.crosswalks for l in lanes], np.int32).reshape(-1, 2)
    same = idx[:, None] == idx[None, :]
    order = np.arange(len(idx))
    earlier = same & (order[None, :] < order[:, None])
    is_lead = ~earlier.any(axis=1)
    return dict(
        lane=idx,
        in_use=np.array([i in layout.lanes_in_use for i in idx], bool),
        origin=origin, direction=direction,
        origin_x=origin[:, 0], origin_y=origin[:, 1], dir_x=direction[:, 0], dir_y=direction[:, 1],
        vertical=np.array([l.vertical for l in lanes], bool),
        ego_conflict_s=np.array([l.ego_conflict_s for l in lanes], np.float32),
        vertical_conflict_s=np.array([l.vertical_conflict_s for l in lanes], np.float32),
        vertical_clear_s=np.array([l.vertical_clear_s for l in lanes], np.float32),
        crosswalks=crosswalks, cw0=crosswalks[:, 0], cw1=crosswalks[:, 1],
        band=band, band_lo=band[:, 0], band_hi=band[:, 1],
        same_lane=same, earlier=earlier,
        lead_of=(same & is_lead[None, :]).astype(np.float32),
        behind=(same & (order[None, :] <= order[:, None]) & ~is_lead[None, :]).astype(np.float32),
    )


def ego_pose_np(s: float) -> tuple[float, float, float]:
    """Ego centre (x, y) and heading (rad) at path coordinate ``s`` (numpy, for rendering)."""
    if s < 0:
        return EGO_LANE_X, -BOX_HALF + s, math.pi / 2
    if s <= ARC_LENGTH:
        th = s / ARC_RADIUS
        return ARC_CENTRE[0] + ARC_RADIUS * math.cos(th), ARC_CENTRE[1] + ARC_RADIUS * math.sin(th), math.pi / 2 + th
    return -BOX_HALF - (s - ARC_LENGTH), LANE_WIDTH / 2, math.pi
