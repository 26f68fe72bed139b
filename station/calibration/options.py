"""The options of a calibration, built once from the command line and passed whole: the pipeline's
:class:`calib.options.CalibrationOptions` (:func:`calibration_options`) and, for a recording, the
:class:`RecordingOptions` around them (``station calibrate``, ``station calibrate-many``).

The flags shared by ``station calibrate``, ``calibrate-many`` and ``calibrate-poses`` are here too: known
components of X (``--fix``), and the pose conventions of the input streams (``--invert-hand``, ``--invert-eye``,
``--auto-convention``)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from calib.options import CalibrationOptions
from station.errors import ConfigError

if TYPE_CHECKING:
    from calib.corner_pipeline import LineDelay
    from calib.setups import Setup
    from station.calibration.timing import CameraTimingOptions


@dataclass(frozen=True)
class RecordingOptions:
    """How to calibrate a recording (:func:`station.calibration.calibrate.calibrate_recording`); small and
    picklable (``calibrate-many`` sends it to its workers, so its paths should be absolute there).

    calibration : the pipeline's options.
    setup : None: the recording's set-up, else eye-in-hand.
    hand_topic, eye_topic, hand_frames, stamps, target_path, recover : what to read
        (:func:`station.sources.open_inputs`).
    intrinsics_path : the camera's intrinsics when the recording has none (None: the recording's, else
        calibrated from its own board views).
    camera : the command line's camera timing (:mod:`station.calibration.timing`; None: the recording's).
    refine : ``"corners"`` or ``"poses"`` (None: :data:`calib.options.DEFAULT_RECORDING_REFINE`,
        ``"poses"`` with a clock drift); ``line_delay``: the corner level's (None: the camera timing's, else
        estimated).
    stops : ``"auto"``: calibrate from the still segments of a stop-and-go recording.
    redetect : detect the board in every frame, even where the recording holds the detections made while
        recording (:mod:`station.calibration.recorded`).
    recorded_stamps : the hand stamps as recorded (the driver's online clock mapping) instead of its device clock
        fitted over the whole recording (:mod:`station.recording.clock`).
    """

    calibration: CalibrationOptions = field(default_factory=CalibrationOptions)
    setup: Setup | None = None
    hand_topic: str | None = None
    eye_topic: str | None = None
    hand_frames: tuple[str, str] | None = None
    stamps: str = "header"
    target_path: Path | None = None
    recover: bool = False
    intrinsics_path: Path | None = None
    camera: CameraTimingOptions | None = None
    refine: str | None = None
    line_delay: LineDelay | None = None
    stops: str | None = None
    redetect: bool = False
    recorded_stamps: bool = False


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


#: fields of CalibrationOptions and the flags (argparse names) that set them, on the commands that have them
_TIME_FLAGS = {"max_offset_s": "max_offset", "time_offset_s": "time_offset", "estimate_drift": "drift",
               "min_rotation_deg": "min_rotation"}  # fmt: skip


def calibration_options(args: argparse.Namespace, *, strict: bool) -> CalibrationOptions:
    """The pipeline's options from the parsed command line: ``--method``, ``--max-offset``, ``--drift`` (and
    ``--time-offset``, ``--min-rotation`` where the command has them), :func:`add_arguments`' flags and
    ``strict`` (False: accept an unreliable time offset)."""
    from calib.observability import parse_fix

    fixed = tuple(parse_fix(spec) for spec in args.fix)
    if fixed and args.method != "refined":
        raise ConfigError(f"--fix needs --method refined (got {args.method})")
    given = {name: getattr(args, flag) for name, flag in _TIME_FLAGS.items() if hasattr(args, flag)}
    return CalibrationOptions(
        method=args.method,
        strict=strict,
        fixed=fixed,
        invert_hand=args.invert_hand,
        invert_eye=args.invert_eye,
        auto_convention=args.auto_convention,
        **given,
    )
