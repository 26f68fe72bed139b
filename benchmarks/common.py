"""Shared helpers of the benchmark scripts: machine description, timing, robust statistics, plots."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def descendants(pid: int) -> list[int]:
    """Process ids of the children of ``pid``, their children, ... (Linux; empty elsewhere)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids = [int(x) for x in f.read().split()]
                out.extend(kids)
                todo.extend(kids)
        except OSError:
            continue
    return out


def machine_info() -> dict[str, str]:
    """Cores, CPU model (from /proc/cpuinfo when there is one), Python and numpy versions."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "os": f"{platform.system()} {platform.release()}",
    }


def machine_line() -> str:
    m = machine_info()
    return f"{m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']} ({m['os']})"


def median_time(fn: Callable[[], Any], repeats: int) -> tuple[float, list[float]]:
    """Median wall time of ``repeats`` calls of ``fn`` (s) and the individual times."""
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), times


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


def plot_median_iqr(
    path: Path,
    x: Sequence[float],
    series: dict[str, tuple[list[np.ndarray], list[np.ndarray]]],
    *,
    xlabel: str,
    title: str,
    ylabels: tuple[str, str] = ("rotation error [deg]", "translation error [mm]"),
    xticklabels: Sequence[str] | None = None,
    styles: dict[str, dict[str, Any]] | None = None,
) -> None:
    """Two side-by-side panels (like the paper's figures): median line and IQR band per method.

    ``series[method] = (values_left, values_right)``, one array of run values per x.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.4))
    for panel, ax in enumerate(axes):
        for name, data in series.items():
            stats = np.array([median_iqr(v) for v in data[panel]])
            if not np.any(np.isfinite(stats[:, 0])):
                continue
            style = (styles or {}).get(name, {})
            (line,) = ax.plot(x, stats[:, 0], marker="o", ms=3, label=name, **style)
            ax.fill_between(x, stats[:, 1], stats[:, 2], color=line.get_color(), alpha=0.18, lw=0)
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabels[panel])
        ax.grid(True, which="both", alpha=0.25)
        if xticklabels is not None:
            ax.set_xticks(list(x))
            ax.set_xticklabels(list(xticklabels), fontsize=7)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
