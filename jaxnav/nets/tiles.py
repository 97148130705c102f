"""Running a per-step function over a long time-major sequence in cache-sized tiles.

On a CPU whose memory is much slower than its caches (the 2-core machine this project is
measured on moves 25 GB/s within its 32 MB L3 cache and 4.5 GB/s beyond it), a non-recurrent
layer applied to all ``T x b`` steps of a rollout at once is limited by memory traffic, not
arithmetic: every intermediate (e.g. ``[128, 16, 13, 64]`` floats, 6.8 MB) leaves the cache
and its gradient comes back for it. :func:`time_tiled` runs the function on ``tile`` steps at a
time and, under differentiation, recomputes each tile's forward pass inside its backward pass
(``jax.checkpoint``), so what a tile touches stays in cache. The numbers are those of the
untiled call.
"""

from __future__ import annotations

import jax

DEFAULT_TILE = 16


def time_tiled(fn, xs, tile: int = DEFAULT_TILE, remat: bool = True):
    """``fn(*xs)`` for a function that treats every step of its time-major inputs
    (``[T, ...]`` leaves; ``None`` entries allowed) independently, evaluated ``tile`` steps at a
    time by ``lax.map`` over ``[T / tile, tile, ...]``; ``remat`` recomputes a tile's forward
    pass in its backward pass instead of storing it. ``tile <= 0``, ``tile >= T`` or a ``T``
    that ``tile`` does not divide: one call on everything. Returns ``fn``'s output (``[T, ...]``
    leaves)."""
    leaves = jax.tree.leaves(xs)
    if not leaves:
        return fn(*xs)
    steps = leaves[0].shape[0]
    if tile <= 0 or tile >= steps or steps % tile:
        return fn(*xs)
    body = jax.checkpoint(fn) if remat else fn
    split = jax.tree.map(lambda x: x.reshape((steps // tile, tile) + x.shape[1:]), xs)
    out = jax.lax.map(lambda a: body(*a), split)
    return jax.tree.map(lambda y: y.reshape((steps,) + y.shape[2:]), out)
