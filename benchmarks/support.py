"""Shared helpers of the benchmark scripts: machine description, timing, robust statistics, plots, processes.

The table, timing and plot helpers live in the installed package, beside the paper experiments that
``station bench`` runs (:mod:`station.bench`); the scripts import them from here under the same names.
"""

from __future__ import annotations

import os

from station.bench.figures import plot_median_iqr
from station.bench.machine import machine_info, machine_line, median_time
from station.bench.tables import fmt_cell, fmt_num, markdown_table, median_iqr

__all__ = [
    "descendants",
    "fmt_cell",
    "fmt_num",
    "machine_info",
    "machine_line",
    "markdown_table",
    "median_iqr",
    "median_time",
    "plot_median_iqr",
]


def descendants(pid: int) -> list[int]:
    """Process ids of the children of ``pid``, their children, ... (Linux; empty elsewhere). A process or thread
    that exits while they are listed is skipped; a pid listed may be gone by the time the caller reads it."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:  # gone meanwhile
            continue
        for task in tasks:
            try:  # a thread that ended since the listing: skipped, the others still read
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids = [int(x) for x in f.read().split()]
            except OSError:
                continue
            out.extend(kids)
            todo.extend(kids)
    return out
