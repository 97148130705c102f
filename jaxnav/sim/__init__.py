"""The IIDM intersection simulator (paper §IV-V), pure JAX: ``import jaxnav.sim`` needs jax and
numpy only (no flax, no optax, no gymnax)."""

from jaxnav.sim.drivers import idm_acceleration
from typing import Any

from jaxnav.sim.env import NUM_ACTIONS, IntersectionEnv
from jaxnav.sim.observation import OBS_DIM, OBS_FEATURES
from jaxnav.sim.params import EnvParams, validate_params
from jaxnav.sim.state import EgoState, EnvState, PedestrianState, VehicleState


def make(name: str = "four_way", gymnax: bool = False, **kwargs: Any) -> IntersectionEnv:
    """Build an environment: ``jaxnav.make("four_way")`` or ``jaxnav.make("t_junction")``.

    Keyword overrides are static: ``n_vehicles=`` and ``n_pedestrians=``. The environment's
    spaces are gymnax's own ``Discrete``/``Box``/``Dict`` whenever gymnax is importable (imported
    on the first space call, see :mod:`jaxnav.sim.spaces`), so gymnax's wrappers and its
    gymnasium bridge (``GymnaxToGymWrapper``) take it as it is. ``gymnax=True`` returns the same
    environment as a subclass of gymnax's ``Environment`` (:mod:`jaxnav.sim.gymnax_env`; imports
    gymnax at once), for code that checks ``isinstance(env, Environment)``; both kinds compare
    equal and share compiled functions.
    """
    unknown = set(kwargs) - {"n_vehicles", "n_pedestrians"}
    if unknown:
        raise TypeError(f"unknown make() option(s) {sorted(unknown)}; allowed: n_vehicles, n_pedestrians, gymnax")
    if gymnax:
        from jaxnav.sim.gymnax_env import GymnaxIntersectionEnv  # optional dependency: gymnax (and flax)

        return GymnaxIntersectionEnv(layout=name, **kwargs)
    return IntersectionEnv(layout=name, **kwargs)


__all__ = [
    "EnvParams", "EnvState", "EgoState", "IntersectionEnv", "NUM_ACTIONS", "OBS_DIM", "OBS_FEATURES",
    "PedestrianState", "VehicleState", "idm_acceleration", "make", "validate_params",
]
