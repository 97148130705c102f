"""Pedestrians (paper §IV-B): constant speed along a crosswalk, highest right of way.

A pedestrian walks a 15 m straight path: 4 m of sidewalk, the 7 m crossing, 4 m of sidewalk. It
stands still while another agent is directly in front of it, and — so that the simulated world
never produces a collision — while it is about to step into a lane in which a vehicle is so
close to the crosswalk that it could not stop (braking at ``B_PED_CHECK``). Every vehicle yields
to a pedestrian that will reach its lane within ``PED_HORIZON`` seconds (see ``drivers``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.sim import layout as L
from jaxnav.sim import params as P
from jaxnav.sim.state import PedestrianState

# Crosswalks 0, 1 are walked along y (across the horizontal road), 2, 3 along x; the fixed
# coordinate of each centre line on the other axis. Lookups are selects (no gather).
_CW_COORD = tuple(float(c[1]) for c in L.CROSSWALKS)
assert tuple(c[0] for c in L.CROSSWALKS) == (0, 0, 1, 1)

# Shapes: per-pedestrian arrays are ``[M, *b]``, per-vehicle ``[N, *b]`` (batch shape ``b``
# trailing, as in ``drivers``); pairwise arrays put the two slot axes first.


def _along_x(crosswalk) -> jax.Array:
    """True where the crosswalk is walked along x (north and south crosswalks)."""
    return crosswalk >= 2


def _fixed_coord(crosswalk) -> jax.Array:
    c = _CW_COORD
    return jnp.where(crosswalk == 0, c[0], jnp.where(crosswalk == 1, c[1], jnp.where(crosswalk == 2, c[2], c[3])))


def along(peds: PedestrianState) -> jax.Array:
    """Coordinate ``[M, *b]`` (m) along the crosswalk axis, from -7.5 to 7.5 in walking direction."""
    return peds.direction * (peds.p - 0.5 * L.PEDESTRIAN_PATH)


def positions(peds: PedestrianState) -> tuple[jax.Array, jax.Array]:
    """World positions ``(x, y)``, each ``[M, *b]`` (m)."""
    u = along(peds)
    ax = _along_x(peds.crosswalk)
    fixed = _fixed_coord(peds.crosswalk) + peds.lateral
    return jnp.where(ax, u, fixed), jnp.where(ax, fixed, u)


def walk_direction(peds: PedestrianState) -> tuple[jax.Array, jax.Array]:
    """Unit walking direction ``(dx, dy)``, each ``[M, *b]``, in the world frame."""
    ax = _along_x(peds.crosswalk)
    d = peds.direction
    return jnp.where(ax, d, 0.0), jnp.where(ax, 0.0, d)


def lane_conflicts(peds: PedestrianState, lanes) -> tuple[jax.Array, jax.Array]:
    """Pair of bool ``[N, *b]``: some pedestrian on slot i's k-th crosswalk will reach slot i's
    lane band within ``PED_HORIZON`` seconds and has not yet cleared it by ``PED_CLEAR_MARGIN``."""
    u = along(peds)[None]                                      # [1, M, *b]
    lo, hi = lanes["band_lo"][:, None], lanes["band_hi"][:, None]     # [N, 1, ...]
    fwd = peds.direction[None] > 0
    reach = peds.speed[None] * L.PED_HORIZON
    not_cleared = jnp.where(fwd, u < hi + L.PED_CLEAR_MARGIN, u > lo - L.PED_CLEAR_MARGIN)
    reaches = jnp.where(fwd, u + reach > lo, u - reach < hi)
    near_lane = peds.active[None] & not_cleared & reaches      # [N, M, *b]
    cw = peds.crosswalk[None]
    return tuple((near_lane & (cw == lanes[f"cw{k}"][:, None])).any(axis=1) for k in range(2))


def blocked(peds: PedestrianState, ped_xy, others_xy, others_ext, others_present,
            veh_s, veh_v, veh_active, lanes) -> jax.Array:
    """``[M, *b]`` bool: the pedestrian must stand still this step.

    Args:
      ped_xy: ``(x, y)`` of the pedestrians, each ``[M, *b]``. others_xy: ``(x, y)``, each
        ``[K, *b]``, of the non-pedestrian agents (ego and vehicles); others_ext: their half
        extents ``(hx, hy)`` along world x and y (m), each ``[K, *b]``; others_present ``[K, *b]``.
        veh_*: ``[N, *b]`` vehicle lane coordinates, speeds, activity.
    """
    wx, wy = walk_direction(peds)
    ax = _along_x(peds.crosswalk)[:, None]                      # [M, 1, *b]
    px, py = ped_xy[0][:, None], ped_xy[1][:, None]
    rx, ry = others_xy[0][None] - px, others_xy[1][None] - py   # [M, K, *b]
    ahead = rx * wx[:, None] + ry * wy[:, None]
    lat = jnp.where(ax, ry, rx)
    ext_x, ext_y = others_ext[0][None], others_ext[1][None]
    ext_ahead = jnp.where(ax, ext_x, ext_y)
    ext_lat = jnp.where(ax, ext_y, ext_x)
    r = L.PEDESTRIAN_RADIUS
    in_front = others_present[None] & (ahead > 0.0) & (ahead < ext_ahead + r + 1.0) \
        & (jnp.abs(lat) < ext_lat + r + 0.3)
    # Another pedestrian walking the same way just ahead.
    qx, qy = ped_xy[0][None] - px, ped_xy[1][None] - py         # [M, M, *b]
    p_ahead = qx * wx[:, None] + qy * wy[:, None]
    p_lat = jnp.abs(jnp.where(ax, qy, qx))
    same_way = (peds.crosswalk[:, None] == peds.crosswalk[None]) & \
        (peds.direction[:, None] == peds.direction[None]) & peds.active[None]
    ped_front = same_way & (p_ahead > 0.0) & (p_ahead < 1.0) & (p_lat < 0.8)

    # About to enter a lane band in which a vehicle could not stop before the crosswalk.
    u = along(peds)[:, None]                                     # [M, 1, *b]
    lo, hi = lanes["band_lo"][None], lanes["band_hi"][None]      # [1, N, ...]
    entering = jnp.where(peds.direction[:, None] > 0, (u > lo - 0.8) & (u < lo + 0.2),
                         (u < hi + 0.8) & (u > hi - 0.2))        # [M, N, *b]
    front = veh_s + L.VEHICLE_LENGTH / 2
    rear = veh_s - L.VEHICLE_LENGTH / 2
    stop_dist = veh_v ** 2 / (2.0 * L.B_PED_CHECK) + 1.0
    cw = peds.crosswalk[:, None]
    danger = False
    for k in range(2):
        near, far = L.CROSSWALK_S[k]
        # a standing vehicle is a danger only while it is on the crosswalk: one standing before
        # it waits for the pedestrian, one standing past it has cleared it (no mutual waiting)
        standing_off = (veh_v < 0.5) & ((front < near) | (rear > far))
        dk = veh_active & ~standing_off & (front > near - stop_dist) & (rear < far + 0.5)
        danger = danger | ((cw == lanes[f"cw{k}"][None]) & dk[None])
    kerb_wait = (entering & danger).any(axis=1)
    return in_front.any(axis=1) | ped_front.any(axis=1) | kerb_wait


def sample_new(u, layout: L.Layout, peds_on) -> PedestrianState:
    """New walkers for every slot (``u``: ``[4, M, *b]`` uniforms); ``active`` = ``peds_on``."""
    cws = layout.crosswalks_in_use
    pick = jnp.minimum((u[0] * len(cws)).astype(jnp.int32), len(cws) - 1)
    cw = jnp.zeros(pick.shape, jnp.int32)
    for i, c in enumerate(cws):
        if c:
            cw = jnp.where(pick == i, jnp.int32(c), cw)
    return PedestrianState(
        p=jnp.zeros_like(u[0]),
        speed=P.PED_SPEED[0] + (P.PED_SPEED[1] - P.PED_SPEED[0]) * u[1],
        crosswalk=cw,
        direction=jnp.where(u[2] < 0.5, jnp.float32(-1.0), jnp.float32(1.0)),   # float32, not weak-typed
        lateral=P.PED_LATERAL * (2.0 * u[3] - 1.0),
        active=jnp.broadcast_to(peds_on, u[0].shape),
    )


def initial_pedestrians(u, layout: L.Layout, params) -> PedestrianState:
    """Pedestrians at reset: each slot occupied with probability ``PED_INITIAL_OCCUPANCY``, on its
    near sidewalk."""
    peds = sample_new(u[:4], layout, params.pedestrians)
    p = (L.SIDEWALK_EXTENT - 0.8) * u[4]
    return peds.replace(p=p, active=peds.active & (u[5] < L.PED_INITIAL_OCCUPANCY))


def step_pedestrians(peds: PedestrianState, is_blocked, u, layout: L.Layout, params, dt: float):
    """Walk, retire finished walkers, spawn new ones. Returns (state, new_agent ``[M]``)."""
    moving = peds.active & ~is_blocked
    p = peds.p + jnp.where(moving, peds.speed * dt, 0.0)
    active = peds.active & (p < L.PEDESTRIAN_PATH)
    spawn = ~active & params.pedestrians & (u[4] < params.pedestrian_spawn_rate * dt)
    fresh = sample_new(u[:4], layout, True)
    new = jax.tree.map(lambda a, b: jnp.where(spawn, a, b), fresh, peds.replace(p=p))
    return new.replace(active=(active | spawn) & params.pedestrians), spawn
