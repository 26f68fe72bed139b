"""``station bench``: reproduce the CHESS paper's experiments side by side with its baselines, and measure speed.

The experiments are :mod:`station.bench` (``benchmarks/paper_experiments.py`` is the same from a checkout); this
module parses the options and prints the document or where it was written.
"""

from __future__ import annotations

import argparse

from station.bench import options


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # not --verbose, which belongs to the station command's global -v
    options.add_arguments(parser, progress_flag="--progress")


def _command(args: argparse.Namespace) -> str:
    """How the document says it was made (without --data, a folder of this machine)."""
    parts = ["station bench"]
    if args.quick:
        parts.append("--quick")
    if args.runs is not None:
        parts.append(f"--runs {args.runs}")
    if args.only:
        parts.append("--only " + " ".join(args.only))
    if args.jobs != 1:
        parts.append(f"--jobs {args.jobs}")
    if args.doc is not None:
        parts.append(f"--doc {args.doc}")
    return " ".join(parts)


def run(args: argparse.Namespace) -> int:
    print(options.run(args, _command(args)))
    return 0
