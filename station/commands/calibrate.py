"""``station calibrate run.mcap``: board detection, intrinsics, CHESS, validation, report and exports."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from station.calibration import options as calib_options
from station.commands import flags

if TYPE_CHECKING:
    from calib.corner_pipeline import LineDelay
    from station.calibration.calibrate import RecordingCalibration
    from station.calibration.options import RecordingOptions

EXIT_UNRELIABLE = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "recording", type=Path, help="a recording: the station's MCAP, any MCAP, a ROS 2 bag (folder) or a ROS 1 .bag"
    )
    parser.add_argument("--out", type=Path, help="write the result as JSON here")
    parser.add_argument("--report", type=Path, metavar="DIR", help="write the HTML report (and figures) here")
    parser.add_argument("--exports", type=Path, metavar="DIR", help="write ROS / URDF / UR / 4x4 exports here")
    add_recording_arguments(parser)
    parser.add_argument(
        "--processes",
        type=int,
        help="worker processes of the board detection and the report's figures, threads of the rolling-shutter "
        "correction (default: all cores)",
    )
    flags.add_accept_unreliable(parser, "write the result JSON")
    flags.add_overwrite(parser, "the result JSON, the report's and the exports' files")
    add_export_frame_arguments(parser)


def add_recording_arguments(parser: argparse.ArgumentParser) -> None:
    """How to calibrate a recording: every option of :class:`~station.calibration.options.RecordingOptions`
    (``station calibrate`` and ``station calibrate-many``; :func:`recording_options` reads them)."""
    from calib.options import DEFAULT_METHOD, DEFAULT_RECORDING_REFINE, METHODS, REFINE_LEVELS, SETUPS

    parser.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD, help=f"default: {DEFAULT_METHOD}")
    parser.add_argument("--max-offset", type=float, metavar="S", help="search the time offset within ±S seconds")
    parser.add_argument(
        "--refine", choices=REFINE_LEVELS, default=None,
        help="refine on every detected board corner at its own capture time, or on the per-frame PnP poses "
        f"(default: {DEFAULT_RECORDING_REFINE}; poses with --drift, which the corner level does not estimate)",
    )  # fmt: skip
    parser.add_argument(
        "--line-delay-us", metavar="US|auto",
        help="rolling shutter line delay (us per image row; 0: global shutter), or 'auto' to estimate it (--refine "
        "corners); default: the recording's camera metadata, else estimated by --refine corners and 0 for poses",
    )  # fmt: skip
    parser.add_argument("--drift", action="store_true", help="also estimate a linear clock drift (refined only)")
    parser.add_argument(
        "--stops",
        choices=("auto",),
        help="a stop-and-go recording: calibrate from the segments where both streams are still, each averaged "
        "(no time offset needed)",
    )
    add_input_arguments(parser)
    parser.add_argument(
        "--intrinsics",
        type=Path,
        metavar="FILE",
        help="camera intrinsics (OpenCV YAML/XML or this tool's JSON) when the recording has none",
    )
    parser.add_argument("--recover", action="store_true", help="read a recording whose recorder was killed")
    parser.add_argument(
        "--redetect", action="store_true",
        help="detect the board in every frame again, even where the recording holds the detections made while "
        "recording (default: read those, detect only the frames without one)",
    )  # fmt: skip
    parser.add_argument(
        "--setup",
        choices=SETUPS,
        help="eye-in-hand (camera on the flange) or eye-to-hand (camera fixed, board on the flange); "
        "default: the recording's, else eye-in-hand",
    )
    calib_options.add_arguments(parser)
    add_camera_arguments(parser)


def add_export_frame_arguments(parser: argparse.ArgumentParser) -> None:
    """The frame names written into the exports (outputs; the frames read from a TF tree are ``--hand-tf``)."""
    parser.add_argument(
        "--export-parent-frame",
        metavar="NAME",
        help="parent frame of the transform in the exports (default tool0; base_link for eye-to-hand)",
    )
    parser.add_argument(
        "--export-child-frame",
        default="camera_optical_frame",
        metavar="NAME",
        help="child frame of the transform in the exports (default camera_optical_frame)",
    )
    flags.deprecated_alias(parser, "--hand-frame", "--export-parent-frame", "export_parent_frame")
    flags.deprecated_alias(parser, "--eye-frame", "--export-child-frame", "export_child_frame")


def add_camera_arguments(parser: argparse.ArgumentParser) -> None:
    """The camera's timing, for recordings that do not say it (or say it wrong: the flag wins, with a warning);
    ``--line-delay-us`` (beside ``--refine``) is the other."""
    parser.add_argument(
        "--exposure-ms", type=float, metavar="MS",
        help="exposure time of the camera (default: the recording's camera metadata, else 0)",
    )  # fmt: skip
    parser.add_argument(
        "--timestamp-source", choices=("start_of_exposure", "start_of_readout", "end_of_frame"),
        help="what the frame stamps mark (default: the recording's camera metadata, else start_of_exposure)",
    )  # fmt: skip
    parser.add_argument(
        "--blur-limit-px", type=float, metavar="PX",
        help="leave out frames whose board corners move more than this during the exposure (default 2)",
    )  # fmt: skip


def camera_options(args: argparse.Namespace) -> Any:
    """The :class:`~station.calibration.timing.CameraTimingOptions` of :func:`add_camera_arguments`' options."""
    from calib.camera_timing import BLUR_LIMIT_PX
    from station.calibration.timing import CameraTimingOptions, line_delay_argument

    limit = BLUR_LIMIT_PX if args.blur_limit_px is None else args.blur_limit_px
    delay = None if args.line_delay_us is None else line_delay_argument(args.line_delay_us)
    return CameraTimingOptions(args.exposure_ms, delay, limit, args.timestamp_source)


def add_input_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that say what to read from a recording (shared with ``station export``)."""
    parser.add_argument("--hand-topic", help="hand pose topic (default: the recording's, else the only pose topic)")
    parser.add_argument("--eye-topic", help="camera image topic (default: the recording's, else the only one)")
    parser.add_argument(
        "--hand-tf",
        nargs=2,
        metavar=("PARENT", "CHILD"),
        help="read the hand pose PARENT_T_CHILD from the recording's TF tree (/tf, /tf_static)",
    )
    flags.deprecated_alias(parser, "--hand-frames", "--hand-tf", "hand_tf", nargs=2, metavar=("PARENT", "CHILD"))
    parser.add_argument(
        "--stamp", choices=("header", "log"), default="header", help="message header stamps (default) or receive times"
    )
    parser.add_argument(
        "--recorded-stamps", action="store_true",
        help="a station recording's hand stamps as recorded (the driver's online clock mapping), not its device "
        "clock fitted over the whole recording (the default)",
    )  # fmt: skip
    parser.add_argument(
        "--target", type=Path, metavar="TOML", help="the board: a [target] table as in station/configs/*.toml"
    )


def input_options(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of :func:`station.sources.open_inputs` from :func:`add_input_arguments`' options."""
    return {
        "hand_topic": args.hand_topic,
        "eye_topic": args.eye_topic,
        "hand_frames": tuple(args.hand_tf) if args.hand_tf else None,
        "stamps": args.stamp,
        "target_path": args.target,
        "recorded_stamps": args.recorded_stamps,
    }


def recording_options(args: argparse.Namespace, *, strict: bool) -> RecordingOptions:
    """The :class:`~station.calibration.options.RecordingOptions` of :func:`add_recording_arguments`' flags, built
    once (``strict`` False: accept an unreliable time offset). Paths as given."""
    from calib.setups import Setup
    from station.calibration.options import RecordingOptions

    line_delay = line_delay_option(args.line_delay_us)  # checks --line-delay-us first
    camera = camera_options(args)
    inputs = input_options(args)
    return RecordingOptions(
        calibration=calib_options.calibration_options(args, strict=strict),
        setup=None if args.setup is None else Setup(args.setup),
        hand_topic=inputs["hand_topic"],
        eye_topic=inputs["eye_topic"],
        hand_frames=inputs["hand_frames"],
        stamps=inputs["stamps"],
        target_path=inputs["target_path"],
        recorded_stamps=inputs["recorded_stamps"],
        recover=args.recover,
        intrinsics_path=args.intrinsics,
        camera=camera,
        refine=args.refine,
        line_delay=line_delay,
        stops=args.stops,
        redetect=args.redetect,
    )


def line_delay_option(text: str | None) -> LineDelay | None:
    """``--line-delay-us``: None (not given: estimated), ``auto`` (estimated) or microseconds per row (kept)."""
    from calib.corner_pipeline import LineDelay
    from station.errors import ConfigError

    if text is None or text.strip().lower() == "auto":
        return None
    try:
        value_us = float(text)
    except ValueError:
        raise ConfigError(f"--line-delay-us must be microseconds per row or 'auto', got {text!r}") from None
    if not (0.0 <= value_us < 1000.0):
        raise ConfigError(f"--line-delay-us must be between 0 and 1000 us per row, got {text}")
    return LineDelay(value_us * 1e-6, estimate=False, source="given")


def run(args: argparse.Namespace) -> int:
    from station.calibration.reading import ReadAhead
    from station.commands import checks
    from station.commands.progress import ProgressLine
    from station.errors import ConfigError

    checks.positive("--max-offset", args.max_offset)
    if args.processes is not None and args.processes < 1:
        raise ConfigError(f"--processes must be at least 1, got {args.processes}")
    if not args.recording.exists():
        raise ConfigError(f"{args.recording}: no such recording")
    inputs = tuple(p for p in (args.recording, args.intrinsics, args.target) if p is not None)
    check_outputs(args.out, args.report, args.exports, args.overwrite, inputs=inputs)
    options = recording_options(args, strict=not args.accept_unreliable)
    progress = ProgressLine()
    # the recording read in a process of its own while this one imports the pipeline (about a second each)
    ahead = ReadAhead(args.recording, options, args.processes, progress)
    try:
        from station.calibration.calibrate import calibrate_recording

        result = calibrate_recording(args.recording, options, processes=args.processes, progress=progress,
                                     read_ahead=ahead)  # fmt: skip
    finally:
        ahead.close()  # a failure before the reading was taken
    return present(
        result,
        args.out,
        args.report,
        args.exports,
        args.accept_unreliable,
        args.export_parent_frame,
        args.export_child_frame,
        processes=args.processes,
    )


def check_outputs(
    out: Path | None, report: Path | None, exports: Path | None, overwrite: bool, *, inputs: tuple[Path, ...] = ()
) -> None:
    """Before any work: ``--out`` a new file (or ``overwrite``), ``--report`` and ``--exports`` folders without
    the files they would get (or ``overwrite``)."""
    from station.commands import checks
    from station.report.exports import EXPORT_FILE_PATTERNS

    checks.new_file("--out", out, overwrite, inputs=inputs)
    if report is not None:
        from station.report.html import REPORT_FILES

        checks.new_files_in("--report", report, REPORT_FILES, overwrite)
    checks.new_files_in("--exports", exports, EXPORT_FILE_PATTERNS, overwrite)


def present(
    result: RecordingCalibration,
    out: Path | None,
    report: Path | None,
    exports_dir: Path | None,
    accept_unreliable: bool,
    parent_frame: str | None = None,
    child_frame: str = "camera_optical_frame",
    *,
    processes: int | None = None,
) -> int:
    """Print the summary, write JSON / report / exports; returns the exit code (3 when unreliable and not
    ``accept_unreliable``). The outputs were checked before the work (:func:`check_outputs`).

    ``parent_frame``: the exports' parent frame (default ``tool0``, ``base_link`` for an eye-to-hand result).
    """
    from station.report.outputs import write_outputs
    from station.report.text import format_recording_calibration

    print(format_recording_calibration(result, parent_frame, child_frame))
    for problem in result.problems:
        print(f"UNRELIABLE: {problem}", file=sys.stderr)
    written = write_outputs(result, out, report, exports_dir, accept_unreliable, parent_frame, child_frame, processes)
    if written.report is not None:
        print(f"report     {written.report}")
    if written.exports is not None:
        print(f"exports    {written.exports}")
    if written.refused:
        print(f"refusing the result (it would be written with {flags.ACCEPT_UNRELIABLE})", file=sys.stderr)
        return EXIT_UNRELIABLE
    if written.result is not None:
        print(f"result     {written.result}")
    return 0
