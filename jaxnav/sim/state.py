"""Typed simulator state (Waymax style): one dataclass per kind of agent, all unbatched shapes.

``N`` = number of vehicle slots, ``M`` = number of pedestrian slots. A slot keeps its agent for
as long as the agent lives; ``active`` is False for an empty slot.
"""

from __future__ import annotations

import jax

from jaxnav.sim import struct


@struct.dataclass
class VehicleState:
    """Surrounding vehicles, each bound to the lane of its slot (see ``layout.Layout.slot_lanes``).

    Attributes (all ``[N]``):
      s: lane coordinate of the vehicle centre (m). v: speed (m/s, >= 0).
      active: slot holds a vehicle. trait: 0 conservative, 1 aggressive (int32).
      intention: 0 yield, 1 not yield (int32). v_des: desired speed (m/s). s0: IDM minimum gap (m).
      stopped: (vertical lane) has come to a stop at its stop line.
      committed: (vertical lane) has decided to cross the intersection.
    """

    s: jax.Array
    v: jax.Array
    active: jax.Array
    trait: jax.Array
    intention: jax.Array
    v_des: jax.Array
    s0: jax.Array
    stopped: jax.Array
    committed: jax.Array


@struct.dataclass
class PedestrianState:
    """Pedestrians walking one crosswalk each, kerb-side sidewalk to the far sidewalk.

    Attributes (all ``[M]``):
      p: progress along the 15 m path (m). speed: walking speed (m/s). crosswalk: int32 index.
      direction: +1 or -1 along the crosswalk axis. lateral: offset across the crosswalk (m).
      active: slot holds a pedestrian.
    """

    p: jax.Array
    speed: jax.Array
    crosswalk: jax.Array
    direction: jax.Array
    lateral: jax.Array
    active: jax.Array


@struct.dataclass
class EgoState:
    """The ego on its left-turn path. ``s`` (m), ``v`` (m/s), ``prev_error`` (m/s, PD memory)."""

    s: jax.Array
    v: jax.Array
    prev_error: jax.Array


@struct.dataclass
class EnvState:
    """Full simulator state. ``time``: int32 steps since the episode's reset (gymnax's field).

    ``new_agent`` ``[A]`` marks slots that took a new agent on the step that produced this state.
    ``obs_noise`` ``[A * 4]``: standard normals for the noise of the *next* observation, drawn one
    step ahead (the step that uses them stores the next draw). Drawing ahead keeps the noise an
    input of the step, which XLA's CPU backend then computes once in one vectorised loop instead
    of inside the observation's assembly; the noise stays independent of the state it perturbs.
    """

    time: jax.Array
    ego: EgoState
    vehicles: VehicleState
    pedestrians: PedestrianState
    new_agent: jax.Array
    obs_noise: jax.Array
