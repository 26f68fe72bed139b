"""``station bench``: reproduce the CHESS paper's experiments side by side with its baselines, and measure speed.

A thin front to ``benchmarks/paper_experiments.py`` (its options, loaded from the script). The benchmark scripts
live in the source tree, not in the installed package, so this command works from a checkout of the project.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import sys
from pathlib import Path
from types import ModuleType

from station.errors import ConfigError


def _script_path() -> Path:
    return Path(__file__).resolve().parents[2] / "benchmarks" / "paper_experiments.py"


def _load_script() -> ModuleType:
    path = _script_path()
    if not path.is_file():
        raise ConfigError(f"the benchmark scripts are not installed ({path} is missing): run from a source checkout")
    name = "paper_experiments"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    # registered before running so that worker processes can unpickle its functions by name
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # The script's own options; not --verbose, which belongs to the station command's global -v.
    _load_script().add_arguments(parser, progress_flag="--progress")


def run(args: argparse.Namespace) -> int:
    if args.runs is not None and args.runs < 1:
        raise ConfigError(f"--runs must be at least 1, got {args.runs}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    if args.doc is not None and args.doc.is_dir():
        raise ConfigError(f"--doc {args.doc} is a directory; give a file name")
    script = _load_script()
    if args.verbose:
        logging.getLogger("paper_experiments").setLevel(logging.INFO)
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
    return int(script.run_cli(args, " ".join(parts)))
