"""Command-line options shared by ``station calibrate`` and ``station calibrate-poses``: known components of X
(``--fix``), and the pose conventions of the input streams (``--invert-hand``, ``--invert-eye``,
``--auto-convention``)."""

from __future__ import annotations

import argparse
from typing import Any

from station.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--fix",
        action="append",
        default=[],
        metavar="hand_T_eye.AXIS=M",
        help="keep a known translation component of hand_T_eye (hand frame, metres) fixed, e.g. "
        "hand_T_eye.z=0.05 for a known mounting height that planar motion cannot determine (repeatable)",
    )
    parser.add_argument(
        "--invert-hand", action="store_true", help="the hand poses are hand_T_base (inverse convention): invert them"
    )
    parser.add_argument(
        "--invert-eye",
        action="store_true",
        help="the eye poses are eye_T_target (inverse convention, as solvePnP returns): invert them",
    )
    parser.add_argument(
        "--auto-convention",
        action="store_true",
        help="when another pose convention fits clearly better, use it (with a warning) instead of refusing",
    )


def calibrate_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of :func:`calib.pipeline.calibrate` from the parsed options."""
    from calib.observability import FixSyntaxError, parse_fix

    try:
        fixed = tuple(parse_fix(spec) for spec in args.fix)
    except FixSyntaxError as exc:
        raise ConfigError(str(exc)) from None
    if fixed and args.method != "refined":
        raise ConfigError(f"--fix needs --method refined (got {args.method})")
    return {
        "fixed": fixed,
        "invert_hand": args.invert_hand,
        "invert_eye": args.invert_eye,
        "auto_convention": args.auto_convention,
    }
