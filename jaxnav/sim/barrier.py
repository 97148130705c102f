"""Values computed once on XLA's CPU backend: a fusion barrier (:func:`materialize`) and flat
random draws stored once and then split (:func:`draw`).

XLA recomputes "cheap" elementwise producers inside every consumer fusion; without these the
environment's observation re-derived the whole step per element (see :mod:`jaxnav.sim.env`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def draw(seed, sampler, shapes, stream):
    """Arrays of ``shapes`` (each ``[*shape, *seed.shape]``) from one flat draw
    ``sampler(seed, (K,), stream)``, stored once (see :func:`materialize`) and then split.

    A flat draw vectorises over its whole length; one shaped like ``[13, 4]`` only over the last
    axis (4-5x slower on the CPU). One draw per phase also means one loop instead of several.
    """
    sizes = [int(np.prod(sh)) for sh in shapes]
    flat = materialize(sampler(seed, (sum(sizes),), stream))
    out, start = [], 0
    for sh, k in zip(shapes, sizes):
        out.append(flat[start:start + k].reshape(tuple(sh) + seed.shape))
        start += k
    return out


def materialize(tree):
    """A fusion barrier for XLA's CPU backend: each leaf is computed once and stored.

    XLA recomputes "cheap" elementwise producers inside every consumer fusion, which here made
    the observation re-derive the whole step per element. A float divide is "expensive", so a
    value passed through ``x / (0 * x + 1)`` is stored instead; the divisor is built from ``x``
    itself (division by a broadcast would be rewritten as a cheap multiply). Exact for every
    finite ``x`` (the simulator's values all are); integers and bools go through float32 (exact
    for small integers).
    """
    def barrier(x):
        if jnp.issubdtype(x.dtype, jnp.floating):
            return x / (x * 0.0 + 1.0)
        f = x.astype(jnp.float32)
        f = f / (f * 0.0 + 1.0)
        return f > 0.5 if x.dtype == jnp.bool_ else f.astype(x.dtype)
    return jax.tree.map(barrier, tree)
