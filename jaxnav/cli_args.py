"""Argument types shared by the command lines (``train.py``, ``eval.py``): each turns a bad
value into an ``argparse`` error that names it (exit status 2)."""

from __future__ import annotations

import argparse

from jaxnav.config import ConfigError, env_overrides


def _int_at_least(text, low: int, what: str) -> int:
    """``int(text)`` if it is an integer ``>= low``, else an ``ArgumentTypeError`` naming ``what``."""
    try:
        v = int(text)
    except ValueError:
        v = None
    if v is None or v < low:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def positive_int(text):
    return _int_at_least(text, 1, "a positive integer")


def checkpoint_step(text):
    return _int_at_least(text, 0, "a checkpoint step (an integer >= 0)")


def probability(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"p-aggressive values must be numbers, got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"p-aggressive values must be probabilities in [0, 1], got {text!r}")
    return v


def env_field(text):
    """``"vehicle_spawn_rate=0.4"`` -> ``("vehicle_spawn_rate", 0.4)``, one checked
    :class:`jaxnav.EnvParams` field (:func:`jaxnav.config.env_overrides`); ``dict()`` of a list of
    them is ready for ``params.replace(**...)``."""

    try:
        ((name, value),) = env_overrides([text]).items()
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return name, value
