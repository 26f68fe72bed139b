"""``station tui [--config sim] [--out DIR]``: the terminal UI for guided capture."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from station.commands.record import add_config_arguments

if TYPE_CHECKING:
    from collections.abc import Callable

    from station.config import StationConfig
    from station.devices import Station
    from station.tui.app import StationApp


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument(
        "--out", type=Path, metavar="DIR", help="recordings and reports go here (default: the config's out_dir)"
    )
    parser.add_argument(
        "--processes",
        type=int,
        help="worker processes of the board detection and the report's figures, threads of the rolling-shutter "
        "correction (default: all cores)",
    )
    parser.add_argument(
        "--no-preview", action="store_true", help="leave the devices closed between recordings (no live panel)"
    )
    parser.add_argument(
        "--motion", action="store_true", help="simulated station: the m key moves its robot (no scripted orbit)"
    )
    parser.add_argument("--duration", type=float, help="seconds of the m key's motion (default: [motion] duration_s)")
    parser.add_argument(
        "--motion-mode", choices=("servoL", "moveL"), default="servoL", help="how to stream the plan (servoL)"
    )


def run(args: argparse.Namespace) -> int:
    from station.config import load_config
    from station.errors import ConfigError

    if args.processes is not None and args.processes < 1:
        raise ConfigError(f"--processes must be at least 1, got {args.processes}")
    config = load_config(args.config, args.set)
    out: Path = args.out if args.out is not None else Path(config.out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; give a directory")
    app = build_app(config, out, args)
    app.run()
    return int(app.return_code or 0)


def build_app(config: StationConfig, out: Path, args: argparse.Namespace) -> StationApp:
    """The app for ``args``: with the ``m`` key (:class:`station.tui.ur_motion.URMotionDriver`) on an eye-in-hand
    UR station, a real one always, a simulated one with ``--motion`` (then opened commanded)."""
    from station.tui.app import StationApp  # Textual is imported only here

    factory: Callable[[StationConfig], Station] | None = None
    motion = None
    from calib.setups import Setup

    ur = config.device("hand").driver == "ur_rtde" and config.setup == Setup.EYE_IN_HAND
    if ur and (args.motion or config.sim is None):
        from station.tui.ur_motion import URMotionDriver, station_factory

        factory = station_factory  # a simulated station opened commanded: its robot stands still until moved
        motion = URMotionDriver(config, duration_s=args.duration, mode=args.motion_mode)
    return StationApp(config, out, processes=args.processes, preview=not args.no_preview, station_factory=factory,
                      motion=motion)  # fmt: skip
