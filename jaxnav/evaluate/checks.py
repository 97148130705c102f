"""Argument checks shared by the evaluation entry points: each raises ``ValueError`` naming the
bad argument before anything is compiled."""

from __future__ import annotations

import numpy as np

from jaxnav.evaluate.scenarios import LAYOUTS, MANIPULATIONS
from jaxnav.learn.variants import HIDINGS, INTENTION_FLIPS, ORACLE, TRAIT_FLIPS


def check_p(p_aggressive) -> list[float] | None:
    """``p_aggressive`` (``None``, one value or a list) as a list of floats in [0, 1]."""
    if p_aggressive is None:
        return None
    values = np.atleast_1d(np.asarray(p_aggressive, dtype=np.float64)).ravel() \
        if not isinstance(p_aggressive, (list, tuple)) else np.asarray([float(v) for v in p_aggressive])
    if values.size == 0:
        raise ValueError("p_aggressive must hold at least one probability")
    bad = [float(v) for v in values if not (np.isfinite(v) and 0.0 <= v <= 1.0)]
    if bad:
        raise ValueError(f"p_aggressive values must be probabilities in [0, 1], got {bad}")
    return [float(v) for v in values]


def check_manipulation(manipulate: str, spec, who: str = "") -> None:
    """Raise ``ValueError`` unless the method (``spec``) can take ``manipulate``: the trait flips
    (§VIII-C) and ``true_states`` act on inferred states, the hidings and the intention flips on
    any states its policy reads."""
    source = spec.states("test")
    if (manipulate in HIDINGS or manipulate in INTENTION_FLIPS) and source not in ("gt", "inferred"):
        raise ValueError(f"manipulate={manipulate!r} needs a method whose policy reads internal states "
                         f"(isi gt or a-e); {who}")
    if (manipulate in TRAIT_FLIPS or manipulate == ORACLE) and source != "inferred":
        raise ValueError(f"manipulate={manipulate!r} needs a method whose policy reads inferred internal "
                         f"states (isi a-e); {who}")


def check_args(episodes, layout, manipulate, batch_size, action_override):
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if layout is not None and layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; choose one of {list(LAYOUTS)}")
    if manipulate not in MANIPULATIONS:
        raise ValueError(f"unknown manipulate {manipulate!r}; choose one of {list(MANIPULATIONS)}")
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer))
                                   or batch_size < 1):
        raise ValueError(f"batch_size must be a positive integer or None, got {batch_size!r}")
    if action_override is not None and action_override not in (0, 1, 2):
        raise ValueError(f"action_override must be None or an action index 0, 1, 2; got {action_override!r}")
