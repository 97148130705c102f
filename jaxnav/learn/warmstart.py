"""Starting a run from another run's trained networks (``run.start_from``; jaxnav's, beyond the paper).

A finished run whose networks have the same structure (a distilled student of the same method,
say: ``method.algo: distill`` trains the method's own actor, critic and heads) hands its newest
checkpoint's parameters to every seed of a fresh run: seed ``i`` starts from the source's seed
``i`` (or from its only seed). The optimisers' states, the update count, the environments and
the counterfactual predictor start afresh, so the run's budget (``ppo.total_env_steps``) counts
its own steps only; a resumed run restores its checkpoint and does not read the source again.
"""

from __future__ import annotations

import jax
import numpy as np

from jaxnav.config import ConfigError, TrainConfig
from jaxnav.learn import distribute
from jaxnav.learn.rundir import load_run


def _shapes(tree, drop_seed_axis: bool) -> dict:
    """``{path: shape}`` of ``tree``'s leaves (the leading seed axis dropped when asked)."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(p): tuple(np.shape(x))[1 if drop_seed_axis else 0:] for p, x in flat}


def source_params(cfg: TrainConfig, template, seeds: int) -> dict:
    """The parameters of the run ``cfg.run.start_from`` stacked ``[seeds, ...]`` like ``template``
    (one seed's parameters, unstacked). A ``ConfigError`` names what does not fit: no finished run
    there, a network of another structure or shape, or a seed count that is neither 1 nor ``seeds``."""
    path = cfg.run.start_from
    try:
        source = load_run(path)
    except Exception as e:          # a missing or damaged run: name the key and the path
        raise ConfigError(f"config key 'run.start_from': cannot load the run in {path!r}: {e}") from None
    want, have = _shapes(template, False), _shapes(source.params, True)
    diff = sorted(set(want) ^ set(have)) + [k for k in want if k in have and want[k] != have[k]]
    if diff:
        shown = "; ".join(f"{k}: saved {have.get(k)}, the run's {want.get(k)}" for k in diff[:4])
        raise ConfigError(f"config key 'run.start_from': the networks in {path} do not fit this run's "
                          f"({len(diff)} parameter(s) differ: {shown})")
    saved = int(np.shape(jax.tree.leaves(source.params)[0])[0])
    if saved not in (1, seeds):
        raise ConfigError(f"config key 'run.start_from': {path} has {saved} seeds; this run trains {seeds} "
                          f"(start from a run with 1 seed or with as many as this one)")
    pick = (lambda x: np.repeat(np.asarray(x)[:1], seeds, 0)) if saved == 1 else np.asarray
    return jax.tree.map(lambda t, x: pick(x).astype(np.asarray(t).dtype), template, source.params)


def load_source(trainer, cfg: TrainConfig, seeds: int) -> dict:
    """:func:`source_params` checked against the shapes ``trainer`` initialises (nothing is
    trained or compiled for it): call it before any work, hand the result to :func:`started_runner`."""
    template = jax.eval_shape(trainer.init_params, jax.random.PRNGKey(0))
    return source_params(cfg, jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template), seeds)


def started_runner(trainer, runner, params: dict, groups: int):
    """``runner`` (``groups`` lanes' worth of seeds, stacked group by group) with every lane's
    parameters replaced by ``params`` (``[seeds, ...]``, :func:`load_source`); the rest as it was."""
    host = distribute.to_host(runner)
    stacked = jax.tree.map(lambda x: np.concatenate([x] * groups), params) if groups > 1 else params
    return trainer.place_runner(host.replace(params=stacked))
