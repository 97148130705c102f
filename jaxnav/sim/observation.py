"""The observation layout, and its assembly from every slot's kinematics.

``obs`` is float32 ``[A, OBS_DIM]`` (``OBS_DIM = 7``), ``A = 1 + N + M`` slots (0 ego, 1..N
vehicles, N+1..N+M pedestrians), one row per slot with the columns :data:`OBS_FEATURES`:
``[x, y, vx, vy, is_vehicle, is_pedestrian, present]`` (m, m/s; the indices :data:`X` ..
:data:`PRESENT`). The first four (:data:`KINEMATICS`) carry Gaussian noise of std
``params.obs_noise_std``; the ego's row has ``is_vehicle = 1``; empty slots are all zero.

This module is the one definition of the layout: the networks (:mod:`jaxnav.nets`), the
scripted policies and the learners read the columns by these names.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.sim import struct

OBS_FEATURES = ("x", "y", "vx", "vy", "is_vehicle", "is_pedestrian", "present")
OBS_DIM = len(OBS_FEATURES)
X, Y, VX, VY, IS_VEHICLE, IS_PEDESTRIAN, PRESENT = (OBS_FEATURES.index(f) for f in OBS_FEATURES)
KINEMATICS = slice(X, VY + 1)      # the noisy columns x, y, vx, vy
POSITION = slice(X, Y + 1)         # x, y
VELOCITY = slice(VX, VY + 1)       # vx, vy
FLAGS = slice(IS_VEHICLE, PRESENT + 1)   # is_vehicle, is_pedestrian, present
NUM_KINEMATICS = VY + 1 - X


@struct.dataclass
class Geometry:
    """Noise-free kinematics of every slot, each array ``[A, *b]`` (slot 0 the ego, 1..N
    vehicles, N+1..N+M pedestrians; ``b`` the trailing batch axes).

    ``x, y`` (m) and ``vx, vy`` (m/s) are the observation's columns; ``hx, hy`` (m) are the
    half extents of each slot's axis-aligned box (a pedestrian's radius); ``present`` marks the
    slots that hold an agent. The ego's pose is kept apart: ``ego_x, ego_y`` (m) and the cosine
    and sine of its heading, each ``[*b]``.
    """

    x: jax.Array
    y: jax.Array
    vx: jax.Array
    vy: jax.Array
    hx: jax.Array
    hy: jax.Array
    present: jax.Array
    ego_x: jax.Array
    ego_y: jax.Array
    ego_cos: jax.Array
    ego_sin: jax.Array

    @property
    def columns(self):
        """``(x, y, vx, vy)``, the observation's kinematic columns."""
        return (self.x, self.y, self.vx, self.vy)

    def rows(self, start: int, stop: int | None = None):
        """``(positions (x, y), half extents (hx, hy), present)`` of slots ``start:stop``."""
        sl = slice(start, stop)
        return (self.x[sl], self.y[sl]), (self.hx[sl], self.hy[sl]), self.present[sl]


def observe(noise, geo: Geometry, n_vehicles: int):
    """``(obs [A, OBS_DIM, *b], true [A, 4, *b])`` of ``geo`` with empty slots zeroed: the
    kinematic columns plus ``noise`` ``[A * 4, *b]`` (already scaled), the kind flags (slots
    ``0..n_vehicles`` vehicle-like, the rest pedestrians) and ``present``."""
    present = geo.present
    n = present.shape[0]
    b = present.shape[1:]
    kind = np.zeros((n, 2), np.float32)          # the columns is_vehicle, is_pedestrian
    kind[: 1 + n_vehicles, 0] = 1.0
    kind[1 + n_vehicles:, 1] = 1.0
    kind = jnp.broadcast_to(jnp.asarray(kind.reshape((n, 2) + (1,) * len(b))), (n, 2) + b)
    pres = present.astype(jnp.float32)[:, None]
    noise = noise.reshape((n, NUM_KINEMATICS) + b)
    true = jnp.stack(geo.columns, axis=1)
    # columns in OBS_FEATURES order: kinematics, is_vehicle, is_pedestrian, present
    obs = jnp.concatenate([true + noise, kind, jnp.ones((n, 1) + b)], axis=1) * pres
    return obs, true * pres


assert OBS_FEATURES[KINEMATICS] == ("x", "y", "vx", "vy") and OBS_FEATURES[FLAGS] == (
    "is_vehicle", "is_pedestrian", "present")
