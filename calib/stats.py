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
