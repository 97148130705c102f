"""The IIDM intersection simulator (paper §IV-V), pure JAX."""

from jaxnav.sim.drivers import idm_acceleration
from jaxnav.sim.env import NUM_ACTIONS, OBS_FEATURES, IntersectionEnv, make
from jaxnav.sim.params import EnvParams, validate_params
from jaxnav.sim.state import EgoState, EnvState, PedestrianState, VehicleState

__all__ = [
    "EnvParams", "EnvState", "EgoState", "IntersectionEnv", "NUM_ACTIONS", "OBS_FEATURES",
    "PedestrianState", "VehicleState", "idm_acceleration", "make", "validate_params",
]
