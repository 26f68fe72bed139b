"""The command-line options of ``station bench`` and ``benchmarks/paper_experiments.py``, and the run they ask
for; the callers print what :func:`run` returns."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from station.bench.experiments import EXPERIMENTS
from station.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser, progress_flag: str = "--verbose") -> None:
    """The options of the script and of ``station bench`` (which names the progress flag ``--progress``: its
    ``--verbose`` is the station command's global ``-v``)."""
    parser.add_argument("--runs", type=int, help="seeded runs per setting (default 20; 2 with --quick)")
    parser.add_argument("--quick", action="store_true", help="few runs, fewer settings, short records")
    parser.add_argument(
        "--only", nargs="+", choices=EXPERIMENTS, metavar="NAME", help=f"any of: {', '.join(EXPERIMENTS)}"
    )
    parser.add_argument("--jobs", type=int, default=1, help="worker processes for the simulated runs (default 1)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run the simulated runs on this dask.distributed "
                        "scheduler instead (its workers need the project installed)")  # fmt: skip
    parser.add_argument("--doc", type=Path, help="write the markdown document here (e.g. docs/benchmarks.md)")
    parser.add_argument(
        "--figures", type=Path,
        help="directory for the PNG figures (default: next to --doc, figures/; without --doc the checkout's "
        "docs/figures, or figures/ here when installed)",
    )  # fmt: skip
    parser.add_argument(
        "--results", type=Path,
        help="raw results, kept across invocations so that --only runs add up to one document (default: next to "
        "--doc, <doc>_results.json)",
    )  # fmt: skip
    parser.add_argument(
        "--data", type=Path, metavar="DIR",
        help="folder of the ETH recordings for the 'real' experiment (default: ../shared/data beside the project "
        "checkout; required when installed)",
    )  # fmt: skip
    parser.add_argument(progress_flag, dest="verbose", action="store_true", help="log progress per experiment")


def _check(args: argparse.Namespace) -> int:
    """The number of runs per setting; :class:`ConfigError` for options out of range."""
    if args.runs is not None and args.runs < 1:
        raise ConfigError(f"--runs must be at least 1, got {args.runs}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    if args.doc is not None and args.doc.is_dir():
        raise ConfigError(f"--doc {args.doc} is a directory; give a file name")
    return int(args.runs) if args.runs is not None else (2 if args.quick else 20)


def run(args: argparse.Namespace, command: str) -> str:
    """Run the experiments ``args`` ask for (``command`` is how the document says they were run): the markdown
    document, or with ``--doc`` the line saying where it was written."""
    from station.bench.document import render_markdown, write_document
    from station.bench.machine import machine_line
    from station.bench.paths import default_figures_dir
    from station.bench.runner import run_all
    from station.bench.trials import dask_executor

    runs = _check(args)
    if args.verbose:
        logging.getLogger("station.bench").setLevel(logging.INFO)
    fig_dir = args.figures or ((args.doc.parent / "figures") if args.doc else default_figures_dir())
    results_path = args.results or (args.doc.with_name(args.doc.stem + "_results.json") if args.doc else None)
    with dask_executor(args.scheduler):
        report = run_all(
            args.only, runs=runs, quick=args.quick, jobs=args.jobs, fig_dir=fig_dir, command=command,
            results_path=results_path, data_dir=args.data,
        )  # fmt: skip
    text = render_markdown(report, machine_line())
    if not args.doc:
        return text
    write_document(args.doc, text)
    return f"wrote {args.doc} and figures in {fig_dir} ({report.elapsed_s:.0f} s)"


def command_line(prefix: str, argv: list[str]) -> str:
    """``prefix`` and ``argv`` as the document records them: without ``--data`` (a folder of this machine)."""
    kept: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
        elif a == "--data":
            skip = True
        elif not a.startswith("--data="):
            kept.append(a)
    return " ".join([prefix, *kept])
