"""Environment parameters (vmappable numbers) and the driver-class constants of the paper.

:class:`EnvParams` holds only numbers and bools, consumed with ``jnp.where``, so a batch of
parameters (e.g. a vector of ``p_aggressive`` values) can be ``vmap``-ed through ``reset`` and
``step``. Shapes (slot counts, layout) are static and live on the environment object instead.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxnav.sim import layout as L
from jaxnav.sim import struct

# --- IDM constants shared by every driver (paper Table I) ----------------------------------------
IDM_DELTA = 4.0          # free-drive exponent
IDM_T = 1.5              # s, safe time headway
IDM_A_MAX = 3.0          # m/s^2, maximum acceleration
IDM_B_COMF = 2.0         # m/s^2, comfortable deceleration

# --- per-class constants, indexed [trait, intention] -------------------------------------------
# trait: 0 conservative, 1 aggressive; intention: 0 yield, 1 not yield (paper §IV-B).
DESIRED_SPEED_MEAN = np.array([[8.4, 8.6], [8.8, 9.0]], np.float32)     # m/s
DESIRED_SPEED_STD = 0.2                                                   # m/s (Gaussian)
MIN_GAP_LOW = np.array([[6.0, 5.7], [4.8, 4.5]], np.float32)             # m, s0 ~ U(low, low + 3)
MIN_GAP_WIDTH = 3.0                                                       # m

# --- pedestrians --------------------------------------------------------------------------------
PED_SPEED = (1.0, 1.5)   # m/s, constant walking speed ~ U(low, high)
PED_LATERAL = 1.0        # m, lateral offset within the 3 m crosswalk ~ U(-x, x)

PROBABILITY_FIELDS = ("p_aggressive", "p_yield_conservative", "p_yield_aggressive")
NONNEGATIVE_FIELDS = ("obs_noise_std", "vehicle_spawn_rate", "pedestrian_spawn_rate")


@struct.dataclass
class EnvParams:
    """Numbers that define one intersection world; all fields may be batched under ``vmap``.

    Attributes:
      p_aggressive: probability that a newly entering driver is aggressive.
      p_yield_conservative: P(intention = yield | conservative).
      p_yield_aggressive: P(intention = yield | aggressive).
      pedestrians: when False no pedestrian ever appears.
      ego: when False the ego is absent (counterfactual world): it takes part in no interaction,
        is not observed (row 0 empty), and the episode only ends by time-out.
      obs_noise_std: std (m and m/s) of the Gaussian noise on observed positions and velocities.
      max_steps: episode length in steps of ``DT`` = 0.1 s (truncation).
      vehicle_spawn_rate: per-lane arrival rate of new vehicles (1/s) once the lane entry is clear.
      pedestrian_spawn_rate: per-slot rate (1/s) at which an empty pedestrian slot gets a walker.
        0 by default: the walkers of the reset (each slot with probability
        ``PED_INITIAL_OCCUPANCY``) cross once and no new ones arrive within the episode — a
        stream of arrivals stops the main road so often that blind driving gets through
        (docs/simulator.md, "the paper says / jaxnav does / why").
    """

    p_aggressive: float = 0.5
    p_yield_conservative: float = 0.9
    p_yield_aggressive: float = 0.1
    pedestrians: bool = True
    ego: bool = True
    obs_noise_std: float = 0.05
    max_steps: int = L.MAX_STEPS
    vehicle_spawn_rate: float = 2.0
    pedestrian_spawn_rate: float = 0.0


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def validate_params(params: EnvParams) -> EnvParams:
    """Raise ``ValueError`` naming the field if a concretely given parameter is out of range.

    Leaves that are tracers (inside ``jit``/``vmap``) are skipped: no check is possible there.
    Batched concrete arrays are checked element-wise. Returns ``params`` unchanged.
    """
    if not isinstance(params, EnvParams):
        raise TypeError(f"expected jaxnav.EnvParams, got {type(params).__name__}")
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if not _is_concrete(value):
            continue
        arr = np.asarray(value)
        if not np.all(np.isfinite(arr.astype(np.float64))):
            raise ValueError(f"EnvParams.{f.name} must be finite, got {value!r}")
        if f.name in PROBABILITY_FIELDS and (np.any(arr < 0) or np.any(arr > 1)):
            raise ValueError(f"EnvParams.{f.name} is a probability and must lie in [0, 1], got {value!r}")
        if f.name in NONNEGATIVE_FIELDS and np.any(arr < 0):
            raise ValueError(f"EnvParams.{f.name} must be non-negative, got {value!r}")
        if f.name == "max_steps" and np.any(arr < 1):
            raise ValueError(f"EnvParams.max_steps must be >= 1, got {value!r}")
    return params
