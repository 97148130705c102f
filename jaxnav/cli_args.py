"""Argument types shared by the command lines (``train.py``, ``eval.py``): each turns a bad
value into an ``argparse`` error that names it (exit status 2)."""

from __future__ import annotations

import argparse


def positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def checkpoint_step(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a checkpoint step (an integer >= 0), got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a checkpoint step (an integer >= 0), got {text!r}")
    return v


def probability(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"p-aggressive values must be numbers, got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"p-aggressive values must be probabilities in [0, 1], got {text!r}")
    return v
