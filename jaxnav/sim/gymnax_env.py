"""The intersection as a subclass of gymnax's ``Environment``, for code that checks its type.

:class:`~jaxnav.sim.env.IntersectionEnv` itself already runs under gymnax's wrappers
(``LogWrapper``, ``FlattenObservationWrapper``) and its gymnasium bridge (``GymnaxToGymWrapper``):
those check the types of the spaces, which are gymnax's own classes whenever gymnax imports, not
the type of the environment. :class:`GymnaxIntersectionEnv` is for code that does test
``isinstance(env, gymnax.environments.environment.Environment)``: the same environment (the same
``reset``/``step``/spaces, the same numbers) with gymnax's base class. This module imports gymnax,
and so flax; ``jaxnav.make(name, gymnax=True)`` loads it on demand, so ``import jaxnav.sim``
alone needs neither.
"""

from __future__ import annotations

from gymnax.environments import environment

from jaxnav.sim.env import IntersectionEnv


class GymnaxIntersectionEnv(IntersectionEnv, environment.Environment):
    """:class:`IntersectionEnv` that is also a gymnax ``Environment``; every method is
    :class:`IntersectionEnv`'s (it comes first in the method order)."""
