"""All the chosen experiments in order: the simulated ones, then the real data and the speed, then the sections
computed from the others (fig. 8 and the claims)."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from station.bench.claims import claims_section
from station.bench.experiments import EXPERIMENTS, PAPER, SIMULATED, Experiment, build_experiments
from station.bench.figures import plot_experiment, plot_offset_errors
from station.bench.paths import default_data_dir, default_figures_dir
from station.bench.real_data import check_real_data, real_data_section
from station.bench.results import ExperimentResult, experiment_tables, offset_error_tables, run_experiment
from station.bench.speed import speed_section
from station.bench.store import load_results, store_result, store_text
from station.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class Report:
    """Everything one invocation produced: markdown sections by experiment, and the raw results."""

    sections: dict[str, str]
    results: dict[str, ExperimentResult]
    elapsed_s: float
    command: str
    runs: int
    quick: bool
    #: per section: the command that produced it and its wall time (s), when results are stored
    origin: dict[str, tuple[str, float]] = field(default_factory=dict)


def _section(res: ExperimentResult) -> str:
    return (
        f"![{res.experiment.name}](figures/exp_{res.experiment.name}.png)\n\n{res.experiment.title}. "
        f"{res.runs} runs per setting; wall time of the experiment: {res.elapsed_s:.0f} s.\n\n"
        f"{experiment_tables(res)}"
    )


def _delay_error_section(results: dict[str, ExperimentResult], fig_dir: Path) -> str:
    """Fig. 8 from the runs of the noise / delay / interval experiments at hand."""
    parts = offset_error_tables(results)
    if not parts:
        return "(needs the noise, delay or interval experiment)"
    fig = fig_dir / "exp_delay_error.png"
    plot_offset_errors(results, [n for n in PAPER if n in results], fig)
    return f"![delay-error](figures/{fig.name})\n\n" + "\n\n".join(parts)


@dataclass
class _Run:
    """What one invocation runs with, and what it has produced so far."""

    wanted: list[str]
    runs: int
    quick: bool
    jobs: int
    fig_dir: Path
    command: str
    results_path: Path | None
    data_dir: Path | None
    results: dict[str, ExperimentResult] = field(default_factory=dict)
    sections: dict[str, str] = field(default_factory=dict)
    texts: dict[str, str] = field(default_factory=dict)
    origin: dict[str, tuple[str, float]] = field(default_factory=dict)


def _run_simulated(run: _Run, exps: dict[str, Experiment], stored: dict[str, ExperimentResult]) -> None:
    needed = set(run.wanted)
    if "delay-error" in needed and not stored.keys() & set(PAPER):
        needed |= set(PAPER) if not (needed & set(PAPER)) else set()
    for name in SIMULATED:
        if name not in needed:
            continue
        res = run_experiment(exps[name], run.runs, run.jobs)
        run.results[name] = res
        plot_experiment(res, run.fig_dir / f"exp_{name}.png")
        log.info("%s: %.0f s", name, res.elapsed_s)
        if run.results_path:
            store_result(run.results_path, res, run.command, run.quick)
            run.origin[name] = (run.command, res.elapsed_s)
        if name in run.wanted:
            run.sections[name] = _section(res)
    for name, res in stored.items():  # from earlier invocations
        if name not in run.results:
            run.results[name] = res
            run.sections[name] = _section(res)


def _run_measured(run: _Run) -> None:
    """The experiments that are text only: the real data and the speed."""
    for name in ("real", "speed"):
        if name not in run.wanted:
            continue
        clock = time.perf_counter()
        if name == "real":
            run.texts[name] = real_data_section(1 if run.quick else 3, run.data_dir)
        else:
            speed = speed_section(run.quick, run.fig_dir / "speed_scaling.png")
            run.texts[name] = "![speed](figures/speed_scaling.png)\n\n" + speed
        if run.results_path:
            elapsed_s = time.perf_counter() - clock
            store_text(
                run.results_path, name, run.texts[name], command=run.command, quick=run.quick, elapsed_s=elapsed_s
            )
            run.origin[name] = (run.command, elapsed_s)


def run_all(
    only: Sequence[str] | None = None,
    *,
    runs: int = 20,
    quick: bool = False,
    jobs: int = 1,
    fig_dir: Path | None = None,
    command: str = "",
    results_path: Path | None = None,
    data_dir: Path | None = None,
) -> Report:
    """Run the chosen experiments; figures go to ``fig_dir``; returns the markdown sections.

    ``fig_dir`` defaults to the checkout's ``docs/figures`` (``figures`` outside a checkout), ``data_dir`` (the
    ETH recordings, for ``real``) to ``../shared/data`` beside the checkout: without them ``real`` raises a
    :class:`ConfigError` before anything runs.

    With ``results_path``, every experiment's raw results are stored there as it finishes, and the report also
    holds the experiments that earlier invocations stored (same mode): a full document can be built by several
    shorter invocations with ``--only``.
    """
    wanted = list(EXPERIMENTS) if not only else list(only)
    unknown = [w for w in wanted if w not in EXPERIMENTS]
    if unknown:
        raise ConfigError(f"unknown experiment(s) {', '.join(unknown)}; choose from {', '.join(EXPERIMENTS)}")
    data_dir = data_dir if data_dir is not None else default_data_dir()
    if "real" in wanted:
        check_real_data(data_dir)
    t0 = time.perf_counter()
    exps = build_experiments(quick)
    run = _Run(wanted, runs, quick, jobs, fig_dir or default_figures_dir(), command, results_path, data_dir)
    stored, run.texts, run.origin = load_results(results_path, exps, quick) if results_path else ({}, {}, {})
    _run_simulated(run, exps, stored)
    _run_measured(run)
    sections = run.sections | run.texts
    if "delay-error" in wanted or (stored and run.results.keys() & set(PAPER)):
        sections["delay-error"] = _delay_error_section(run.results, run.fig_dir)
    if run.results:
        sections["claims"] = claims_section(run.results)
    return Report(sections, run.results, time.perf_counter() - t0, command, runs, quick, run.origin)
