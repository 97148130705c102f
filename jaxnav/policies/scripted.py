"""Scripted ego policies: constant actions, the stop-line approach, gap acceptance on the
observation, and the per-episode mix of always-go and gap acceptance.

Each is a driver policy ``policy(carry, ob, key) -> (carry, action, extras)`` of
:mod:`jaxnav.sim.driver` with an int32 scalar carry.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp

from jaxnav.sim import ego as E
from jaxnav.sim import layout as L
from jaxnav.sim.observation import PRESENT, VX, VY, X, Y

GO, CREEP, STOP = 2, 1, 0   # action indices: target speeds 4.5, 1.0, 0.0 m/s


def constant_policy(action: int):
    """Always the same action (``GO`` = always-go, ``STOP`` = always-wait)."""

    def policy(carry, ob, key):
        return carry, jnp.int32(action), {}

    return policy


def hold_action(ego_s, ego_v=None):
    """Drive up to the stop line and wait there: 4.5 m/s while more than 6 m before it, then
    1 m/s, and 0 m/s from 0.5 m before it on (and once past it)."""
    return approach_action(L.EGO_STOP_S - (ego_s + E.HALF_LEN))


def approach_action(to_line):
    """The approach of :func:`hold_action` from the front bumper's distance to the stop line (m)."""
    return jnp.where(to_line > 6.0, GO, jnp.where(to_line > 0.5, CREEP, STOP)).astype(jnp.int32)


def gap_policy(n_vehicles: int, critical_gap_s: float):
    """Gap acceptance on the observation ``[A, 7]`` (noisy positions and velocities only).

    A vehicle threatens the turn while its nearest bumper has not passed the conflict box
    (``|x|, |y| < 3.5 m``) and it would reach the box within ``critical_gap_s`` at its observed
    speed. A pedestrian blocks it while on the south crosswalk near the ego's lane or on the
    west crosswalk where the ego leaves the box. Once the ego's front is past its stop line it
    goes on.
    """
    n = n_vehicles
    box, hl = L.BOX_HALF, E.HALF_LEN

    def policy(carry, ob, key):
        o = ob.obs
        ey = o[0, Y]
        to_line = -L.STOP_LINE - (ey + hl)                   # valid on the straight approach
        on_approach = ey < -box
        x, y, vx, vy, present = (o[1:1 + n, i] for i in (X, Y, VX, VY, PRESENT))
        present = present > 0.5
        horizontal = jnp.abs(y) < box
        east = horizontal & (y < 0)
        # time for the front bumper to reach the box; "passed" once the rear has left it
        t_east = (-box - (x + hl)) / jnp.maximum(vx, 0.1)
        t_west = (x - hl - box) / jnp.maximum(-vx, 0.1)
        t_vert = (y - hl - box) / jnp.maximum(-vy, 0.1)
        passed_east, passed_west, passed_vert = x - hl > box, x + hl < -box, y + hl < -box
        threat = jnp.where(horizontal, jnp.where(east, (t_east < critical_gap_s) & ~passed_east,
                                                  (t_west < critical_gap_s) & ~passed_west),
                           (t_vert < critical_gap_s) & ~passed_vert)
        vehicles_clear = ~jnp.any(present & threat)
        px, py, pp = o[1 + n:, X], o[1 + n:, Y], o[1 + n:, PRESENT] > 0.5
        on_south = (py > -L.CROSSWALK_FAR - 0.5) & (py < -L.CROSSWALK_NEAR + 0.5) & (px > -1.0) & (px < box + 1.0)
        on_west = (px > -L.CROSSWALK_FAR - 0.5) & (px < -L.CROSSWALK_NEAR + 0.5) & (py > -1.0) & (py < box + 1.0)
        peds_clear = ~jnp.any(pp & (on_south | on_west))
        committed = ~on_approach | (to_line < -0.5)
        action = jnp.where(committed | (vehicles_clear & peds_clear), GO, approach_action(to_line)).astype(jnp.int32)
        return carry, action, {}

    return policy


# ================================================================================================
# PRIVILEGED LOOKAHEAD PLANNERS
# ================================================================================================

def mixed_policy(n_vehicles: int, critical_gap_s: float):
    """Per episode, ``always_go`` or ``gap`` with probability 1/2 each (drawn at the episode's
    first step and kept in the carry): the scripted ego of the identifiability run, so drivers
    meet both an ego that commits at once and one that approaches, waits and probes."""
    gap = gap_policy(n_vehicles, critical_gap_s)

    def policy(carry, ob, key):
        k_mode, k_gap = jax.random.split(key)
        mode = jnp.where(ob.episode_start, jax.random.bernoulli(k_mode).astype(jnp.int32), carry)
        _, a_gap, _ = gap(carry, ob, k_gap)
        return mode, jnp.where(mode == 1, GO, a_gap).astype(jnp.int32), {}

    return policy
