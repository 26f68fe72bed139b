"""``station record --config sim --duration 30 --out run.mcap``: record the devices into MCAP.

``--config`` is a TOML file, or the name of a configuration shipped with the package (``sim``, ``sim_kuka``, ...:
:func:`station.config.config_source`), so an installed station records anywhere."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from station.commands.flags import add_overwrite
from station.commands.record_print import record_and_print

#: the bundled simulated station (``station/configs/sim.toml``)
DEFAULT_CONFIG = Path("sim")


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config`` and ``--set KEY=VALUE``: the station configuration of ``record`` and ``tui``."""
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help=f"station TOML, or the name of a bundled one (sim, sim_kuka, ...; default {DEFAULT_CONFIG})",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. devices.camera.options.width=640 (repeatable)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--duration", type=float, metavar="S", help="seconds to record (default: until Ctrl-C)")
    parser.add_argument("--out", type=Path, help="output .mcap (default: <out_dir>/<name>-<time>.mcap)")
    add_overwrite(parser, "the output file", old_force=True)
    add_motion_arguments(parser)


def add_motion_arguments(parser: argparse.ArgumentParser) -> None:
    """``--motion auto|PLAN.json``, ``--dry-run``, ``--yes``, ``--motion-mode`` (docs/motion.md)."""
    parser.add_argument(
        "--motion",
        metavar="auto|PLAN.json",
        help="move the robot while recording: 'auto' plans (after a bootstrap wiggle unless the configuration "
        "knows the mount), or a plan file from 'station plan'",
    )
    parser.add_argument("--dry-run", action="store_true", help="with --motion: print the program, move nothing")
    parser.add_argument("--yes", action="store_true", help="with --motion: execute without asking to confirm")
    parser.add_argument(
        "--motion-mode", choices=("servoL", "moveL"), default="servoL", help="how to stream the plan (servoL)"
    )


def run(args: argparse.Namespace) -> int:
    from station.commands import checks
    from station.config import load_config
    from station.errors import ConfigError

    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    checks.new_file("--out", args.out, args.overwrite)  # before a device opens or the robot moves
    config = load_config(args.config, args.set)
    out: Path = args.out or Path(config.out_dir) / f"{config.name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
    if args.motion is None:
        if args.dry_run or args.yes:
            raise ConfigError("--dry-run and --yes go with --motion")
        record_and_print(config, out, args.duration, force=args.overwrite, progress=_print_progress)
        return 0
    from station.commands.motion import record_with_motion

    return record_with_motion(config, out, args, progress=_print_progress)


def _print_progress(elapsed_s: float, snapshot: dict[str, dict[str, Any]]) -> None:
    parts = [f"{topic} {s['samples']}" + (f" ({s['dropped_queue_full']} dropped)" if s["dropped_queue_full"] else "")
             for topic, s in snapshot.items()]  # fmt: skip
    print(f"  {elapsed_s:6.1f} s: " + ", ".join(parts), file=sys.stderr, flush=True)
