"""jaxnav: interactive autonomous navigation in pure JAX.

The IIDM intersection simulator (:mod:`jaxnav.sim`), scripted policies and planners
(:mod:`jaxnav.policies`), the graph networks (:mod:`jaxnav.nets`), the training stack
(:mod:`jaxnav.learn`) and the evaluation tools (:mod:`jaxnav.evaluate`).

>>> import jax, jaxnav
>>> env = jaxnav.make("four_way")
>>> cfg = jaxnav.load_config("configs/smoke.yaml")
>>> result = jaxnav.train(cfg)

The names below are loaded when first used, so ``import jaxnav.sim`` loads the simulator
alone (no flax, no optax).
"""

from jaxnav import launch

launch.initialize_from_env()   # a multi-process run starts before any import touches JAX's backend

# public name -> (module, attribute), imported on first access (PEP 562)
_LAZY = {
    "make": ("jaxnav.sim", "make"),
    "EnvParams": ("jaxnav.sim", "EnvParams"),
    "ConfigError": ("jaxnav.config", "ConfigError"),
    "TrainConfig": ("jaxnav.config", "TrainConfig"),
    "load_config": ("jaxnav.config", "load_config"),
    "train": ("jaxnav.learn.run", "train"),
    "train_sweep": ("jaxnav.learn.run", "train_sweep"),
    "evaluate": ("jaxnav.evaluate", "evaluate"),
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxnav' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))


__all__ = ["ConfigError", "EnvParams", "TrainConfig", "evaluate", "load_config", "make", "train", "train_sweep"]
__version__ = "0.1.0"
