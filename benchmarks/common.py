"""Shared helpers of the benchmark scripts: machine description, timing, robust statistics, plots.

They live in the installed package, beside the paper experiments that ``station bench`` runs
(:mod:`station.bench`); the scripts import them from here under the same names.
"""

from __future__ import annotations

from station.bench.figures import plot_median_iqr
from station.bench.machine import machine_info, machine_line, median_time
from station.bench.tables import fmt_cell, fmt_num, markdown_table, median_iqr

__all__ = [
    "fmt_cell",
    "fmt_num",
    "machine_info",
    "machine_line",
    "markdown_table",
    "median_iqr",
    "median_time",
    "plot_median_iqr",
]
