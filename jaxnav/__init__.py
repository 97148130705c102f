"""jaxnav: interactive autonomous navigation in pure JAX.

The IIDM intersection simulator (:mod:`jaxnav.sim`), the graph networks (:mod:`jaxnav.nets`),
the training stack (:mod:`jaxnav.learn`) and the evaluation tools (:mod:`jaxnav.evaluate`).

>>> import jax, jaxnav
>>> env = jaxnav.make("four_way")
>>> cfg = jaxnav.load_config("configs/smoke.yaml")
>>> result = jaxnav.train(cfg)
"""

from jaxnav import _launch

_launch.initialize_from_env()   # a multi-process run starts before any import touches JAX's backend

from jaxnav.config import ConfigError, TrainConfig, load_config  # noqa: E402
from jaxnav.evaluate import evaluate  # noqa: E402 (the function; for the package: from jaxnav.evaluate import ...)
from jaxnav.sim import EnvParams, make  # noqa: E402


def train(cfg, resume: bool = True, quiet: bool = False, on_chunk=None, **kwargs):
    """Train ``cfg`` (see :func:`jaxnav.learn.run.train`, which takes the keyword arguments);
    returns a ``TrainResult``."""
    from jaxnav.learn.run import train as _train

    return _train(cfg, resume=resume, quiet=quiet, on_chunk=on_chunk, **kwargs)


def train_sweep(cfg, p_aggressive, resume: bool = True, quiet: bool = False, **kwargs):
    """Train ``cfg``'s seeds at each p(Aggressive) side by side, one run directory per value
    (see :func:`jaxnav.learn.run.train_sweep`); returns a list of ``TrainResult``."""
    from jaxnav.learn.run import train_sweep as _sweep

    return _sweep(cfg, p_aggressive, resume=resume, quiet=quiet, **kwargs)


__all__ = ["ConfigError", "EnvParams", "TrainConfig", "evaluate", "load_config", "make", "train", "train_sweep"]
__version__ = "0.1.0"
