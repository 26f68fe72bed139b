"""Small robust statistics shared by the pipeline steps."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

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
