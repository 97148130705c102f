"""LSTM cells run over whole time-major sequences, with a hand-written gradient.

Inside ``lax.scan`` autodiff accumulates a weight's gradient with one small product per step;
:func:`lstm_sequence` and :func:`lstm_cells_sequence` instead scan only the recurrence (the input
products ``x @ W_i`` are formed for all steps before the scan) and differentiate it by a reverse
scan that carries ``dh, dc`` and emits each step's gate gradient, after which the weight
gradients are one product over all steps. The arithmetic of each step is that of
``flax.linen.OptimizedLSTMCell`` (gates ``i, f, g, o``; ``c = s(f) c + s(i) tanh(g)``,
``h = s(o) tanh(c)``), up to float rounding.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

LSTM_GATES = ("i", "f", "g", "o")


def lstm_sequence(params, carry, xs, resets):
    """``nn.OptimizedLSTMCell`` run over a time-major sequence, from its parameters; several
    independent cells (e.g. the actor's and the critic's) run in one scan when ``params``,
    ``carry`` and ``xs`` are tuples of the same length.

    Args:
      params: the cell's parameters (``ii, if, ig, io`` kernels ``[F, H]``; ``hi, hf, hg, ho``
        kernels ``[H, H]`` and biases ``[H]``), or a tuple of them.
      carry: ``(c, h)``, float ``[..., H]`` (a tuple of them for several cells).
      xs: float ``[T, ..., F]`` (a tuple of them for several cells).
      resets: bool ``[T, ...]``: every carry restarts at zero before step ``t`` reads ``xs[t]``.

    Returns:
      (carry after the last step, ``h`` of every step ``[T, ..., H]``), tuples for several
      cells. Each step computes the cell's ``(h @ W_h + b) + x @ W_i`` and its gates;
      ``x @ W_i`` is formed for all steps in one product before the scan, so the scan holds only
      the recurrence.
    """
    several = isinstance(params, tuple)
    params, carry, xs = (params, carry, xs) if several else ((params,), (carry,), (xs,))
    cat = lambda p, kind, leaf: jnp.concatenate([p[f"{kind}{g}"][leaf] for g in LSTM_GATES], axis=-1)
    for x in xs:
        chex.assert_equal_shape_prefix([x, resets], resets.ndim)
    cells = [(cat(p, "i", "kernel"), cat(p, "h", "kernel"), cat(p, "h", "bias"), c, x)
             for p, c, x in zip(params, carry, xs)]
    carry, hs = lstm_cells_sequence(cells, (resets,) * len(cells))
    return (carry, hs) if several else (carry[0], hs[0])


def _lstm_forward(w_h, b_h, x_proj, carry, resets):
    """The scan of :func:`lstm_sequence` (tuples of cells). Returns ((carry, hs), residuals)."""

    def body(carries, inp):
        x_ts, reset_ts = inp
        new, hs, saved = [], [], []
        for (c, h), x_t, w, b, reset in zip(carries, x_ts, w_h, b_h, reset_ts):
            c, h = (jnp.where(reset[..., None], jnp.zeros_like(v), v) for v in (c, h))
            i, f, g, o = jnp.split((jnp.dot(h, w) + b) + x_t, 4, axis=-1)
            i, f, g, o = jax.nn.sigmoid(i), jax.nn.sigmoid(f), jnp.tanh(g), jax.nn.sigmoid(o)
            c_new = f * c + i * g
            h_new = o * jnp.tanh(c_new)
            new.append((c_new, h_new))
            hs.append(h_new)
            saved.append((c, h, i, f, g, o, c_new))
        return tuple(new), (tuple(hs), tuple(saved))

    carry, (hs, saved) = jax.lax.scan(body, carry, (x_proj, resets))
    return (carry, hs), (w_h, saved, resets)


def _lstm_backward(residuals, cotangents):
    """Gradient of :func:`_lstm_forward`: a reverse scan that carries only ``dh, dc`` and emits
    each step's gate gradient ``d pre`` ``[T, ..., 4H]``; the weight and bias gradients are then
    one product over all steps (``sum_t h_{t-1}^T d pre_t``) instead of one per step."""
    w_h, saved, resets = residuals
    d_carry, d_hs = cotangents

    def body(d_carries, inp):
        d_h_t, saved_t, reset_ts = inp
        new, d_pres = [], []
        for (dc, dh), dh_out, (c, h, i, f, g, o, c_new), w, reset in zip(d_carries, d_h_t, saved_t, w_h, reset_ts):
            keep = ~reset[..., None]
            dh = dh + dh_out
            tc = jnp.tanh(c_new)
            d_o = dh * tc * o * (1.0 - o)
            dc = dc + dh * o * (1.0 - tc * tc)
            d_pre = jnp.concatenate([dc * g * i * (1.0 - i), dc * c * f * (1.0 - f),
                                     dc * i * (1.0 - g * g), d_o], axis=-1)
            new.append((jnp.where(keep, dc * f, 0.0), jnp.where(keep, jnp.dot(d_pre, w.T), 0.0)))
            d_pres.append(d_pre)
        return tuple(new), tuple(d_pres)

    d_carry0, d_pre = jax.lax.scan(body, d_carry, (d_hs, saved, resets), reverse=True)
    d_w = tuple(jnp.dot(s[1].reshape(-1, s[1].shape[-1]).T, dp.reshape(-1, dp.shape[-1]))
                for s, dp in zip(saved, d_pre))
    d_b = tuple(dp.reshape(-1, dp.shape[-1]).sum(0) for dp in d_pre)
    return d_w, d_b, d_pre, d_carry0, None


@jax.custom_vjp
def _lstm_scan(w_h, b_h, x_proj, carry, resets):
    """LSTM cells over time-major sequences (tuples, one entry per cell): recurrent kernels
    ``w_h`` ``[H, 4H]``, biases ``b_h`` ``[4H]``, input products ``x_proj`` ``[T, ..., 4H]``,
    carries ``(c, h)`` ``[..., H]``, restarts ``resets`` bool ``[T, ...]``. Returns
    ``(carries, hs)``; differentiated by :func:`_lstm_backward`."""
    return _lstm_forward(w_h, b_h, x_proj, carry, resets)[0]


_lstm_scan.defvjp(_lstm_forward, _lstm_backward)


def lstm_cells_sequence(cells, resets):
    """Several independent LSTM cells over their own time-major sequences, in one scan, from raw
    parameters: ``cells`` a sequence of ``(w_in [F, 4H], w_rec [H, 4H], bias [4H], carry (c, h)
    [..., H], xs [T, ..., F])``, ``resets`` a matching sequence of bool ``[T, ...]`` (the cell's
    carry restarts at zero before step ``t``). Each step computes ``(h @ w_rec + bias) + x @ w_in``
    and the gates in order ``i, f, g, o``. Returns (carries, hs ``[T, ..., H]``), tuples in the
    cells' order."""
    w_h = tuple(c[1] for c in cells)
    b_h = tuple(c[2] for c in cells)
    x_proj = tuple(jnp.dot(c[4], c[0]) for c in cells)
    carry = tuple(tuple(c[3]) for c in cells)
    return _lstm_scan(w_h, b_h, x_proj, carry, tuple(resets))
