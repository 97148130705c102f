"""Evaluation (paper §VIII): fixed test scenarios, the paper's metrics, vmapped sweeps, pictures.

>>> table = jaxnav.evaluate(result, episodes=1000, p_aggressive=[0.5, 0.7, 0.9])
>>> print(table)                      # one row per p(Aggressive); mean ± std over seeds
>>> table.to_json("eval.json")

One module per concern:

* :mod:`~jaxnav.evaluate.metrics` — pure per-step accumulators and their reduction to metrics;
* :mod:`~jaxnav.evaluate.scenarios` — the fixed scenarios and the compiled functions that run a
  policy on them through the simulator's driver;
* :mod:`~jaxnav.evaluate.api` — :func:`evaluate` of a trained method, argument checks, loading;
* :mod:`~jaxnav.evaluate.table` — :class:`EvalTable` and the run directory's ``eval.json`` cache;
* :mod:`~jaxnav.evaluate.render` — frames, GIFs and the four-panel figure.

* :mod:`~jaxnav.evaluate.baselines` — scripted policies and planners on the same scenarios;
* :mod:`~jaxnav.evaluate.identifiability` — held-out accuracy of a supervised reader, the Bayes
  ceiling of a driver's own motion.

The package is callable: ``jaxnav.evaluate(result, ...)`` is :func:`evaluate`, and
``jaxnav.evaluate.EvalTable`` etc. are its names.
"""

import sys
import types

from jaxnav.evaluate.api import checkpoint_step, evaluate, load, method_name
from jaxnav.evaluate.checks import check_args, check_p
from jaxnav.evaluate.metrics import METRICS, episode_stats, init_stats, reduce_metrics, update_stats
from jaxnav.evaluate.render import render
from jaxnav.evaluate.scenarios import (DEFAULT_EVAL_KEY, LAYOUTS, MANIPULATIONS, eval_env_params, run_scenarios,
                                       scenario_keys)
from jaxnav.evaluate.table import EvalTable, cached_rows, read_eval_json, setting_key, write_eval_json

__all__ = [
    "DEFAULT_EVAL_KEY", "EvalTable", "LAYOUTS", "MANIPULATIONS", "METRICS", "cached_rows", "check_args", "check_p",
    "checkpoint_step", "episode_stats", "eval_env_params", "evaluate", "init_stats", "load", "method_name",
    "read_eval_json", "reduce_metrics", "render", "run_scenarios", "scenario_keys", "setting_key",
    "update_stats", "write_eval_json",
]


class _CallableModule(types.ModuleType):
    """``jaxnav.evaluate(result, ...)`` calls :func:`evaluate`."""

    def __call__(self, *args, **kwargs):
        return evaluate(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
