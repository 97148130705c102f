"""The intersection as a subclass of gymnax's ``Environment``, for code that checks types.

gymnax's wrappers (``LogWrapper``, ``FlattenObservationWrapper``) and its gymnasium bridge
(``GymnaxToGymWrapper``) test ``isinstance`` on the environment or its spaces. This module gives
them :class:`GymnaxIntersectionEnv`: the same environment (the same ``reset``/``step``, the same
numbers) with gymnax's space classes. It imports gymnax, and so flax; ``jaxnav.make(name,
gymnax=True)`` loads it on demand, so ``import jaxnav.sim`` alone needs neither.
"""

from __future__ import annotations

import jax.numpy as jnp
from gymnax.environments import environment, spaces

from jaxnav.sim import layout as L
from jaxnav.sim.env import NUM_ACTIONS, OBS_FEATURES, IntersectionEnv


class GymnaxIntersectionEnv(IntersectionEnv, environment.Environment):
    """:class:`IntersectionEnv` that is a gymnax ``Environment`` with gymnax spaces."""

    def action_space(self, params=None) -> spaces.Discrete:
        """Discrete(3): index into target speeds (0.0, 1.0, 4.5) m/s."""
        return spaces.Discrete(NUM_ACTIONS)

    def observation_space(self, params=None) -> spaces.Box:
        return spaces.Box(-100.0, 100.0, (self.num_agents, len(OBS_FEATURES)), jnp.float32)

    def state_space(self, params=None) -> spaces.Dict:
        return spaces.Dict({"time": spaces.Discrete(L.MAX_STEPS * 100)})
