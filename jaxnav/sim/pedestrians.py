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
import numpy as np

from jaxnav.sim import layout as L
from jaxnav.sim import params as P
from jaxnav.sim.state import PedestrianState

_CW_AXIS = np.array([c[0] for c in L.CROSSWALKS], np.int32)      # 0: walks along y, 1: along x
_CW_COORD = np.array([c[1] for c in L.CROSSWALKS], np.float32)   # fixed coordinate of its line


def along(peds: PedestrianState) -> jax.Array:
    """Coordinate ``[M]`` (m) along the crosswalk axis, from -7.5 to 7.5 in walking direction."""
    return peds.direction * (peds.p - 0.5 * L.PEDESTRIAN_PATH)


def positions(peds: PedestrianState) -> jax.Array:
    """World positions ``[M, 2]`` (m)."""
    u = along(peds)
    axis = jnp.asarray(_CW_AXIS)[peds.crosswalk]
    fixed = jnp.asarray(_CW_COORD)[peds.crosswalk] + peds.lateral
    x = jnp.where(axis == 0, fixed, u)
    y = jnp.where(axis == 0, u, fixed)
    return jnp.stack([x, y], axis=-1)


def walk_direction(peds: PedestrianState) -> jax.Array:
    """Unit walking direction ``[M, 2]`` in the world frame."""
    axis = jnp.asarray(_CW_AXIS)[peds.crosswalk]
    d = peds.direction
    return jnp.stack([jnp.where(axis == 0, 0.0, d), jnp.where(axis == 0, d, 0.0)], axis=-1)


def lane_conflicts(peds: PedestrianState, lanes) -> jax.Array:
    """``[N, 2]`` bool: some pedestrian on slot i's k-th crosswalk will reach slot i's lane band
    within ``PED_HORIZON`` seconds and has not yet cleared it by ``PED_CLEAR_MARGIN``."""
    u = along(peds)                                            # [M]
    lo, hi = lanes["band"][:, 0], lanes["band"][:, 1]          # [N]
    d = peds.direction[None, :]
    reach = peds.speed[None, :] * L.PED_HORIZON
    uu = u[None, :]
    not_cleared = jnp.where(d > 0, uu < hi[:, None] + L.PED_CLEAR_MARGIN, uu > lo[:, None] - L.PED_CLEAR_MARGIN)
    reaches = jnp.where(d > 0, uu + reach > lo[:, None], uu - reach < hi[:, None])
    near_lane = peds.active[None, :] & not_cleared & reaches          # [N, M]
    out = []
    for k in range(2):
        on_cw = peds.crosswalk[None, :] == lanes["crosswalks"][:, k:k + 1]
        out.append((near_lane & on_cw).any(axis=1))
    return jnp.stack(out, axis=1)


def blocked(peds: PedestrianState, ped_pos, others_pos, others_ext, others_present,
            veh_s, veh_v, veh_active, lanes) -> jax.Array:
    """``[M]`` bool: the pedestrian must stand still this step.

    Args:
      ped_pos: ``[M, 2]``. others_pos: ``[K, 2]`` positions of the non-pedestrian agents (ego and
        vehicles); others_ext: ``[K, 2]`` their half extents along world x and y (m);
        others_present: ``[K]``. veh_*: ``[N]`` vehicle lane coordinates, speeds, activity.
    """
    wd = walk_direction(peds)                                   # [M, 2]
    axis = jnp.asarray(_CW_AXIS)[peds.crosswalk]                # [M]
    rel = others_pos[None, :, :] - ped_pos[:, None, :]          # [M, K, 2]
    ahead = (rel * wd[:, None, :]).sum(-1)
    lat = jnp.where(axis[:, None] == 0, rel[..., 0], rel[..., 1])
    ext_ahead = jnp.where(axis[:, None] == 0, others_ext[None, :, 1], others_ext[None, :, 0])
    ext_lat = jnp.where(axis[:, None] == 0, others_ext[None, :, 0], others_ext[None, :, 1])
    r = L.PEDESTRIAN_RADIUS
    in_front = others_present[None, :] & (ahead > 0.0) & (ahead < ext_ahead + r + 1.0) \
        & (jnp.abs(lat) < ext_lat + r + 0.3)
    # Another pedestrian walking the same way just ahead.
    prel = ped_pos[None, :, :] - ped_pos[:, None, :]
    p_ahead = (prel * wd[:, None, :]).sum(-1)
    p_lat = jnp.abs(jnp.where(axis[:, None] == 0, prel[..., 0], prel[..., 1]))
    same_way = (peds.crosswalk[:, None] == peds.crosswalk[None, :]) & \
        (peds.direction[:, None] == peds.direction[None, :]) & peds.active[None, :]
    ped_front = same_way & (p_ahead > 0.0) & (p_ahead < 1.0) & (p_lat < 0.8)

    # About to enter a lane band in which a vehicle could not stop before the crosswalk.
    u = along(peds)                                              # [M]
    lo, hi = lanes["band"][:, 0], lanes["band"][:, 1]            # [N]
    d = peds.direction[:, None]
    uu = u[:, None]
    entering = jnp.where(d > 0, (uu > lo[None, :] - 0.8) & (uu < lo[None, :] + 0.2),
                         (uu < hi[None, :] + 0.8) & (uu > hi[None, :] - 0.2))     # [M, N]
    front = veh_s + L.VEHICLE_LENGTH / 2
    rear = veh_s - L.VEHICLE_LENGTH / 2
    danger = []
    for k in range(2):
        near, far = L.CROSSWALK_S[k]
        stop_dist = veh_v ** 2 / (2.0 * L.B_PED_CHECK) + 1.0
        dk = veh_active & (front > near - stop_dist) & (rear < far + 0.5)
        on_cw = peds.crosswalk[:, None] == lanes["crosswalks"][None, :, k]
        danger.append(on_cw & dk[None, :])
    kerb_wait = (entering & (danger[0] | danger[1])).any(axis=1)
    return in_front.any(axis=1) | ped_front.any(axis=1) | kerb_wait


def sample_new(u, layout: L.Layout, peds_on) -> PedestrianState:
    """New walkers for every slot (``u``: ``[5, M]`` uniforms); ``active`` = ``peds_on``."""
    cws = jnp.asarray(np.array(layout.crosswalks_in_use, np.int32))
    cw = cws[jnp.minimum((u[0] * len(layout.crosswalks_in_use)).astype(jnp.int32), len(layout.crosswalks_in_use) - 1)]
    return PedestrianState(
        p=jnp.zeros_like(u[0]),
        speed=P.PED_SPEED[0] + (P.PED_SPEED[1] - P.PED_SPEED[0]) * u[1],
        crosswalk=cw,
        direction=jnp.where(u[2] < 0.5, -1.0, 1.0),
        lateral=P.PED_LATERAL * (2.0 * u[3] - 1.0),
        active=jnp.broadcast_to(peds_on, u[0].shape),
    )


def initial_pedestrians(u, layout: L.Layout, params) -> PedestrianState:
    """Pedestrians at reset: each slot occupied with probability 0.75, on its near sidewalk."""
    peds = sample_new(u[:5], layout, params.pedestrians)
    p = (L.SIDEWALK_EXTENT - 0.8) * u[5]
    return peds.replace(p=p, active=peds.active & (u[6] < 0.75))


def step_pedestrians(peds: PedestrianState, is_blocked, u, layout: L.Layout, params, dt: float):
    """Walk, retire finished walkers, spawn new ones. Returns (state, new_agent ``[M]``)."""
    moving = peds.active & ~is_blocked
    p = peds.p + jnp.where(moving, peds.speed * dt, 0.0)
    active = peds.active & (p < L.PEDESTRIAN_PATH)
    spawn = ~active & params.pedestrians & (u[5] < params.pedestrian_spawn_rate * dt)
    fresh = sample_new(u[:5], layout, True)
    new = jax.tree.map(lambda a, b: jnp.where(spawn, a, b), fresh, peds.replace(p=p))
    return new.replace(active=(active | spawn) & params.pedestrians), spawn
