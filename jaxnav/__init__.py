"""jaxnav: interactive autonomous navigation in pure JAX.

The IIDM intersection simulator (:mod:`jaxnav.sim`), the graph networks (:mod:`jaxnav.nets`),
the training stack (:mod:`jaxnav.learn`) and the evaluation tools (:mod:`jaxnav.evaluate`).
"""

from jaxnav.sim import EnvParams, make

__all__ = ["EnvParams", "make"]
__version__ = "0.1.0"
