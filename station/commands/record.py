"""``station record --config sim --duration 30 --out run.mcap``: record the devices into MCAP.

``--config`` is a TOML file, or the name of a configuration shipped with the package (``sim``, ``sim_kuka``, ...:
:func:`station.config.config_source`), so an installed station records anywhere."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from station.commands.flags import add_overwrite

if TYPE_CHECKING:
    from station.capture.recorder import RecordingResult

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


@contextmanager
def _stop_on_signals(stop: Any) -> Iterator[None]:
    """SIGINT / SIGTERM stop the recording cleanly instead of raising (main thread only)."""

    def handler(signum: int, frame: FrameType | None) -> None:
        print(f"\nstopping ({signal.Signals(signum).name}): finalising the recording...", file=sys.stderr)
        stop()
        # a second Ctrl-C interrupts the finalising (the file stays readable with --recover)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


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


def record_and_print(
    config: Any, out: Path, duration_s: float | None, *, force: bool, progress: Any, motion: Any = None
) -> RecordingResult:
    """:func:`~station.capture.headless.record_session` with its start line and end table on stdout; Ctrl-C stops.

    Raises :class:`StationError` when a device failed, after the table (the file keeps what was recorded).
    """
    from station.capture.headless import record_session
    from station.errors import StationError

    until = f"{duration_s:g} s" if duration_s else "Ctrl-C"
    if motion is not None:
        until = "the motion ends (Ctrl-C aborts it)"

    def started(topics: Sequence[str]) -> None:
        print(f"recording {', '.join(topics)} to {out} until {until}", flush=True)

    finished: list[Any] = []
    result = record_session(
        config, out, duration_s, force=force, progress=progress, on_start=started, stop_on=_stop_on_signals,
        motion=motion, motion_done=finished.append,
    )  # fmt: skip
    print(format_result(result.streams, result.duration_s, out))
    if result.detection is not None:
        print(format_detection(result.detection))
    if finished:
        report = finished[0].finish()  # a failed motion raises here, after the table: the file is kept
        print(format_motion(report, motion.source))
    if result.error is not None:
        raise StationError(result.error)
    return result


def format_detection(stats: dict[str, Any]) -> str:
    """One line on the board detected while recording (the ``board_detection_stats`` record)."""
    policy = stats.get("worker_policy")
    worker = f"{stats['worker_cpu_s']:.1f} s CPU, {policy} nice +{stats['worker_nice']}" if policy else "not started"
    line = (
        f"  detected {stats['frames_detected']} of {stats['frames_offered']} frames while recording "
        f"({stats['frames_skipped']} left to station calibrate; worker {worker})"
    )
    return line + (f"; {stats['failure']}" if stats.get("failure") else "")


def format_motion(report: Any, source: str) -> str:
    """One line on how a motion ended (:class:`~station.motion.execute.ExecutionReport`)."""
    line = f"motion {report.outcome}: plan {report.plan_id} ({source}) by {report.mode}"
    if report.reason:
        line += f"; {report.reason}"
    if report.stop_distance_m is not None:
        line += f"; at rest {1000 * report.stop_distance_m:.1f} mm after the abort"
    return line


def _print_progress(elapsed_s: float, snapshot: dict[str, dict[str, Any]]) -> None:
    parts = [f"{topic} {s['samples']}" + (f" ({s['dropped_queue_full']} dropped)" if s["dropped_queue_full"] else "")
             for topic, s in snapshot.items()]  # fmt: skip
    print(f"  {elapsed_s:6.1f} s: " + ", ".join(parts), file=sys.stderr, flush=True)


def format_result(streams: dict[str, dict[str, Any]], duration_s: float, path: Path) -> str:
    """The end-of-recording table: per stream samples, rate vs nominal, gaps, drops."""
    lines = [f"recorded {duration_s:.1f} s to {path}"]
    lines.append(
        f"  {'stream':<16} {'samples':>8} {'rate Hz':>9} {'nominal':>8} {'%':>7} {'gaps':>5} {'max gap':>9} "
        f"{'drops':>6}"
    )
    for topic, s in streams.items():
        nominal = s.get("nominal_rate_hz")
        pct = s.get("rate_pct_of_nominal")
        drops = s.get("dropped_queue_full", 0) + s.get("driver", {}).get("dropped", 0)
        lines.append(
            f"  {topic:<16} {s.get('samples', 0):>8} {s.get('rate_hz', 0.0):>9.2f} "
            f"{'-' if nominal is None else f'{nominal:g}':>8} {'-' if pct is None else f'{pct:.1f}':>7} "
            f"{s.get('gaps', 0):>5} {1000 * s.get('max_gap_s', 0.0):>7.1f}ms {drops:>6}"
        )
    return "\n".join(lines)
