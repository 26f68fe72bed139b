"""Rational resampling by a polyphase FIR, in numpy: what ``scipy.signal.resample_poly(x, up, down, axis=-1,
padtype="line")`` computes, with its default filter (a Kaiser-windowed sinc, beta 5, 10 zero crossings per side).

Written here because importing ``scipy.signal`` costs 1-2.5 s (it imports ``scipy.stats`` and parses thousands of
docstrings at import), more than the rest of a calibration's start-up; the time offset (:mod:`calib.sync`) needs
only this one filter. ``tests/calib/test_polyphase.py`` checks it against scipy.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: the filter's half length in zero crossings of the faster of the two rates (scipy's default)
HALF_ZEROS = 10
#: the Kaiser window's beta (scipy's default window, ``("kaiser", 5.0)``)
KAISER_BETA = 5.0


def lowpass_fir(up: int, down: int) -> FloatArray:
    """The anti-aliasing FIR of ``resample_poly`` for ``up / down`` (reduced), gain ``up``: ``2 * 10 * max + 1`` taps
    of a windowed sinc with its cut-off at ``1 / max(up, down)`` of the Nyquist rate, scaled to unit DC gain
    (``scipy.signal.firwin``) and then by ``up``."""
    max_rate = max(up, down)
    cutoff = 1.0 / max_rate
    numtaps = 2 * HALF_ZEROS * max_rate + 1
    m = np.arange(numtaps, dtype=np.float64) - 0.5 * (numtaps - 1)
    h = cutoff * np.sinc(cutoff * m) * np.kaiser(numtaps, KAISER_BETA)
    return h / h.sum() * up


def resample_poly_line(x: FloatArray, up: int, down: int) -> FloatArray:
    """Resample ``x`` along its last axis by ``up / down``: zero-stuff by ``up``, low-pass (:func:`lowpass_fir`),
    keep every ``down``-th sample, aligned so that output sample ``n`` sits at input position ``n * down / up``.

    Beyond its ends the signal is continued on the line through its first and last samples (scipy's
    ``padtype="line"``).

    Parameters
    ----------
    x : (..., M) float64
    up, down : positive integers

    Returns
    -------
    (..., ceil(M * up / down)) float64
    """
    if up < 1 or down < 1:
        raise ValueError(f"up and down must be at least 1, got {up}, {down}")
    g = math.gcd(up, down)
    up, down = up // g, down // g
    x = np.asarray(x, dtype=np.float64)
    if up == down == 1:
        return x.copy()
    n_in = x.shape[-1]
    if n_in < 1:
        raise ValueError("cannot resample an empty signal")
    n_out = -(-n_in * up // down)
    half_len = HALF_ZEROS * max(up, down)
    # scipy's alignment: the filter padded at its front so that output sample 0 is the filter's centre on input 0
    n_pre_pad = down - half_len % down
    n_pre_remove = (half_len + n_pre_pad) // down
    h = np.concatenate([np.zeros(n_pre_pad), lowpass_fir(up, down)])
    taps = len(h)
    # output n of the full filtered stream lies at stuffed position p = n * down; the input samples under the filter
    # there are i = p // up - k (k = 0..K-1), each weighted by h[p % up + k * up]
    n = np.arange(n_pre_remove, n_pre_remove + n_out)
    p = n * down
    last_i, phase = p // up, p % up
    k_max = -(-taps // up)
    padded_h = np.zeros(k_max * up)
    padded_h[:taps] = h
    weights = padded_h.reshape(k_max, up).T  # (up, K): weights[r, k] = h[r + k * up]
    # the line through the first and last samples, over every index the filter reaches
    lo = int(last_i.min()) - (k_max - 1)
    hi = int(last_i.max())
    idx = np.arange(lo, hi + 1)
    slope = (x[..., -1] - x[..., 0]) / (n_in - 1) if n_in > 1 else np.zeros(x.shape[:-1])
    ext = np.empty((*x.shape[:-1], len(idx)))
    inside = (idx >= 0) & (idx < n_in)
    ext[..., inside] = x[..., idx[inside]]
    left, right = idx < 0, idx >= n_in
    ext[..., left] = x[..., :1] + idx[left] * slope[..., None]
    ext[..., right] = x[..., -1:] + (idx[right] - (n_in - 1)) * slope[..., None]
    # windows[..., j, :] = ext[..., j : j + K]; output n takes the window ending at base_n, against the flipped taps
    windows = np.lib.stride_tricks.sliding_window_view(ext, k_max, axis=-1)
    start = last_i - lo - (k_max - 1)
    return np.einsum("...nk,nk->...n", windows[..., start, :], weights[phase, ::-1])
