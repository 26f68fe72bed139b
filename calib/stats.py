"""Small robust statistics shared by the pipeline steps."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: MAD * 1.4826 estimates the standard deviation of Gaussian noise
MAD_TO_SIGMA = 1.4826


def mad_sigma(values: ArrayLike) -> float:
    """Robust standard deviation: 1.4826 times the median absolute deviation (0 for no values)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        return 0.0
    return float(MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))


#: a longer stream's noise is measured on this many samples, in blocks of consecutive ones spread over it (the
#: MAD of 1e5 differences is within about 0.5 % of the whole stream's; a million-sample stream took a tenth of its
#: calibration's time in :mod:`calib.convention` before)
NOISE_SAMPLES = 100_000
NOISE_BLOCK = 1_000


def noise_blocks(n: int) -> NDArray[np.intp] | None:
    """(blocks, :data:`NOISE_BLOCK`) indices of consecutive samples spread evenly over a stream of ``n`` samples
    longer than :data:`NOISE_SAMPLES`, where its noise is measured; None for a shorter stream (all of it)."""
    if n <= NOISE_SAMPLES:
        return None
    starts = np.linspace(0, n - NOISE_BLOCK, NOISE_SAMPLES // NOISE_BLOCK).astype(np.intp)
    return starts[:, None] + np.arange(NOISE_BLOCK)


def summary_stats(values: ArrayLike, digits: int | None = None) -> dict[str, float]:
    """Median, RMS, 95th percentile and maximum of ``values`` (NaN for no values), rounded to ``digits``."""
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        return {"median": float("nan"), "rms": float("nan"), "p95": float("nan"), "max": float("nan")}
    out = {
        "median": float(np.median(x)),
        "rms": float(np.sqrt(np.mean(x**2))),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
    }
    return out if digits is None else {k: round(v, digits) for k, v in out.items()}


def weighted_gram(a: NDArray[np.float64], weights: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """``a^T diag(weights) a`` of a thin ``(rows, n)`` matrix (a Gauss-Newton normal matrix, an information).

    One BLAS product. The processes of the station and the benchmarks run BLAS on one thread
    (:mod:`common.threads`), where this is about 4x faster than ``np.einsum("pi,pj->ij", ...)``: 8 against 30 ms
    for the 126,000 x 14 Jacobian of a 60 s corner-level refinement, called some 40 times per calibration.
    """
    left = a if weights is None else a * weights[:, None]
    return np.asarray(left.T @ a, dtype=np.float64)
