"""Robust statistics and markdown tables of the benchmarks: ``median (q25–q75)`` cells, compact numbers."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def median_iqr(values: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """Median, 25th and 75th percentiles of the finite values (NaN when there are none)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), float("nan"), float("nan")
    q25, med, q75 = np.percentile(v, [25, 50, 75])
    return float(med), float(q25), float(q75)


def fmt_num(x: float) -> str:
    """Compact number for tables: 3 significant digits, no exponent for the usual range."""
    if not np.isfinite(x):
        return "-"
    ax = abs(x)
    if ax == 0:
        return "0"
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 1e-3:
        return f"{x:.3g}"
    return f"{x:.2e}"


def fmt_cell(values: Sequence[float] | np.ndarray) -> str:
    """``median (q25-q75)`` of the finite values."""
    med, q25, q75 = median_iqr(values)
    if not np.isfinite(med):
        return "-"
    return f"{fmt_num(med)} ({fmt_num(q25)}–{fmt_num(q75)})"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)
