"""``station calibrate-poses HAND_FILE EYE_FILE``: the CHESS pipeline on two pose files; with ``--stops``, hand-eye
calibration from static stops (one pose pair per stop, :mod:`calib.stops`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from common.atomic import write_atomic
from station.calibration import options as calib_options
from station.commands import flags

if TYPE_CHECKING:
    from calib.result import Calibration

EXIT_UNRELIABLE = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from calib.options import DEFAULT_METHOD, METHODS, SETUPS

    parser.add_argument(
        "hand_file", type=Path, help="hand poses base_T_hand / base_T_flange (TUM or CSV: t x y z qx qy qz qw)"
    )
    parser.add_argument(
        "eye_file", type=Path, help="eye poses target_T_eye (eye-in-hand) or camera_T_target (eye-to-hand)"
    )
    parser.add_argument(
        "--stops",
        action="store_true",
        help="the files hold static stops, one pose per stop, no time axis: a TUM/CSV table with a row per stop, "
        "or per-stop ViSP pose-vector YAML files (a folder or a quoted glob pattern); the eye may also be the "
        "stops' images (a folder or pattern of .png/.jpg) with --intrinsics and --target",
    )
    parser.add_argument("--intrinsics", type=Path, metavar="FILE", help="camera intrinsics for --stops images")
    parser.add_argument("--target", type=Path, metavar="TOML", help="the board of --stops images: a [target] table")
    parser.add_argument(
        "--setup",
        choices=SETUPS,
        default=SETUPS[0],
        help="eye-in-hand (camera on the flange, default) or eye-to-hand (camera fixed, board on the flange: "
        "the result is base_T_camera and flange_T_target)",
    )
    parser.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD, help=f"default: {DEFAULT_METHOD}")
    parser.add_argument(
        "--max-offset",
        type=float,
        metavar="S",
        help="search the time offset within ±S seconds (default 10, at most half the shorter stream)",
    )
    parser.add_argument(
        "--time-offset", type=float, metavar="S", help="use this known time offset instead of estimating it"
    )
    parser.add_argument("--drift", action="store_true", help="also estimate a linear clock drift (refined only)")
    parser.add_argument("--min-rotation", type=float, default=2.0, metavar="DEG", help="smallest motion used")
    parser.add_argument("--out", type=Path, help="write the result as JSON here")
    flags.add_accept_unreliable(parser, "write the result JSON")
    flags.add_overwrite(parser, "the result JSON")
    calib_options.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from calib.pipeline import calibrate
    from calib.posefile import read_pose_file
    from calib.setups import Setup
    from station.commands import checks

    checks.positive("--max-offset", args.max_offset)
    checks.seconds("--time-offset", args.time_offset)
    checks.non_negative("--min-rotation", args.min_rotation)
    inputs = [p for p in (args.hand_file, args.eye_file, args.intrinsics, args.target) if p is not None]
    checks.new_file("--out", args.out, args.overwrite, inputs=inputs)
    options = calib_options.calibration_options(args, strict=True)
    if args.stops:
        from station.calibration.stops import calibrate_stop_files

        cal = calibrate_stop_files(
            args.hand_file, args.eye_file, Setup(args.setup), options, intrinsics=args.intrinsics, target=args.target
        )
        return _present(cal, args)
    hand = read_pose_file(args.hand_file).stream
    eye = read_pose_file(args.eye_file).stream
    cal = calibrate(hand, eye, options, setup=Setup(args.setup))
    return _present(cal, args)


def _present(cal: Calibration, args: argparse.Namespace) -> int:
    from station.report.text import format_calibration

    print(format_calibration(cal))
    problems = cal.quality.problems()
    for problem in problems:
        print(f"UNRELIABLE: {problem.message}", file=sys.stderr)
    if problems and not args.accept_unreliable:
        print(f"refusing the result (it would be written with {flags.ACCEPT_UNRELIABLE})", file=sys.stderr)
        return EXIT_UNRELIABLE
    if args.out is not None:
        doc = cal.to_dict()
        doc.setdefault("inputs", {"hand": {}, "eye": {}})
        doc["inputs"]["hand"]["file"] = str(args.hand_file)
        doc["inputs"]["eye"]["file"] = str(args.eye_file)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(args.out, json.dumps(doc, indent=2) + "\n")
        print(f"result written to {args.out}")
    return 0
