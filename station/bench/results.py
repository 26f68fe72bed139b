"""An experiment's runs gathered per method, metric and setting, and the markdown tables made of them."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from station.bench.experiments import METHODS, PAPER, Experiment
from station.bench.tables import fmt_cell, markdown_table, median_iqr
from station.bench.trials import Task, run_tasks

log = logging.getLogger(__name__)

METRICS = ("offset_ms", "rot_deg", "trans_mm", "time_s")
#: the methods whose time-offset estimate fig. 8 shows
OFFSET_METHODS = ("chess", "refined", "ethz")


@dataclass
class ExperimentResult:
    """``values[method][metric]`` is a list (one per setting) of arrays of run values; metric in
    ``offset_ms``, ``rot_deg``, ``trans_mm``, ``time_s``."""

    experiment: Experiment
    methods: tuple[str, ...]
    values: dict[str, dict[str, list[np.ndarray]]]
    failures: dict[str, list[int]]
    runs: int
    elapsed_s: float

    def medians(self, method: str, metric: str) -> np.ndarray:
        return np.array([median_iqr(v)[0] for v in self.values[method][metric]])

    def subset(self, keep: list[int]) -> ExperimentResult:
        """The same result restricted to the settings at the indices ``keep``."""
        exp = replace(self.experiment, settings=tuple(self.experiment.settings[i] for i in keep))
        values = {m: {k: [v[i] for i in keep] for k, v in d.items()} for m, d in self.values.items()}
        failures = {m: [f[i] for i in keep] for m, f in self.failures.items()}
        return ExperimentResult(exp, self.methods, values, failures, self.runs, self.elapsed_s)


def run_experiment(exp: Experiment, runs: int, jobs: int, methods: Sequence[str] = METHODS) -> ExperimentResult:
    """``runs`` seeded runs of every setting of ``exp`` (in ``jobs`` processes, or on the active Dask client)."""
    t0 = time.perf_counter()
    drift = exp.name == "realistic"
    tasks = [Task(exp.name, i, r, s, tuple(methods), drift) for i, s in enumerate(exp.settings) for r in range(runs)]
    trials = run_tasks(tasks, jobs)
    values = {m: {k: [np.array([])] * len(exp.settings) for k in METRICS} for m in methods}
    failures = {m: [0] * len(exp.settings) for m in methods}
    for i in range(len(exp.settings)):
        mine = [t for t in trials if t.task.index == i]
        for m in methods:
            rows = np.array([t.errors[m] for t in mine if m in t.errors]).reshape(-1, 4)
            for k, key in enumerate(METRICS):
                values[m][key][i] = rows[:, k]
            failures[m][i] = sum(m in t.failures for t in mine)
            for t in mine:
                if m in t.failures:
                    log.debug(
                        "%s %s run %d: %s failed: %s", exp.name, exp.settings[i].label, t.task.run, m, t.failures[m]
                    )
    return ExperimentResult(exp, tuple(methods), values, failures, runs, time.perf_counter() - t0)


def _cell(res: ExperimentResult, method: str, metric: str, i: int) -> str:
    fails = res.failures[method][i]
    text = fmt_cell(res.values[method][metric][i])
    return text if not fails else f"{text} [{fails} failed]"


def experiment_tables(res: ExperimentResult) -> str:
    """The rotation and translation error of X per setting and method, and the failures."""
    exp = res.experiment
    out = []
    for metric, unit in (("rot_deg", "rotation error of X [deg]"), ("trans_mm", "translation error of X [mm]")):
        header = [exp.xlabel, *res.methods]
        rows = [[s.label, *(_cell(res, m, metric, i) for m in res.methods)] for i, s in enumerate(exp.settings)]
        out.append(f"**{unit}**, median (IQR) over {res.runs} runs\n\n" + markdown_table(header, rows))
    fails = {m: sum(f) for m, f in res.failures.items() if sum(f)}
    if fails:
        out.append(
            "Failures (the method raised a CalibrationError; not in the statistics, marked `[n failed]`): "
            + ", ".join(f"{m}: {n}" for m, n in fails.items())
        )
    return "\n\n".join(out)


def offset_error_tables(results: dict[str, ExperimentResult]) -> list[str]:
    """Fig. 8's tables: the error of the time-offset estimate itself, from the runs of the noise / delay /
    interval experiments (those of them in ``results``)."""
    parts = []
    for name in PAPER:
        if name not in results:
            continue
        res = results[name]
        rows = [
            [s.label, *(fmt_cell(res.values[m]["offset_ms"][i]) for m in OFFSET_METHODS)]
            for i, s in enumerate(res.experiment.settings)
        ]
        parts.append(
            f"*{name}* (offset error [ms], median (IQR))\n\n"
            + markdown_table([res.experiment.xlabel, *OFFSET_METHODS], rows)
        )
    return parts
