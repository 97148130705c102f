"""jaxnav: interactive autonomous navigation in pure JAX.

The IIDM intersection simulator (:mod:`jaxnav.sim`), the graph networks (:mod:`jaxnav.nets`),
the training stack (:mod:`jaxnav.learn`) and the evaluation tools (:mod:`jaxnav.evaluate`).

>>> import jax, jaxnav
>>> env = jaxnav.make("four_way")
>>> cfg = jaxnav.load_config("configs/smoke.yaml")
>>> result = jaxnav.train(cfg)
"""

from jaxnav.config import ConfigError, TrainConfig, load_config
from jaxnav.sim import EnvParams, make


def train(cfg, resume: bool = True, quiet: bool = False, on_chunk=None):
    """Train ``cfg`` (see :func:`jaxnav.learn.run.train`); returns a ``TrainResult``."""
    from jaxnav.learn.run import train as _train

    return _train(cfg, resume=resume, quiet=quiet, on_chunk=on_chunk)


def evaluate(result, episodes: int = 1000, p_aggressive=None, layout=None, pedestrians: bool = True,
             manipulate: str = "none", key=None, batch_size=None, seeds=None, greedy: bool = True, **kwargs):
    """Evaluate a ``TrainResult`` or run directory on fixed scenarios (see
    :func:`jaxnav.evaluate.evaluate`); returns an ``EvalTable``. Once :mod:`jaxnav.evaluate` is
    imported, ``jaxnav.evaluate`` is that module, which is callable with the same arguments."""
    from jaxnav.evaluate import evaluate as _evaluate

    return _evaluate(result, episodes=episodes, p_aggressive=p_aggressive, layout=layout,
                     pedestrians=pedestrians, manipulate=manipulate, key=key, batch_size=batch_size,
                     seeds=seeds, greedy=greedy, **kwargs)


__all__ = ["ConfigError", "EnvParams", "TrainConfig", "evaluate", "load_config", "make", "train"]
__version__ = "0.1.0"
