"""A recording made by a command (``station record``, its ``--motion``, ``station demo``): the devices recorded
into a file with a start line and an end table on stdout, Ctrl-C stopping it cleanly."""

from __future__ import annotations

import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from station.capture.recorder import RecordingResult


def record_and_print(
    config: Any,
    out: Path,
    duration_s: float | None,
    *,
    force: bool,
    progress: Any,
    motion: Any = None,
    played: Any = None,
) -> RecordingResult:
    """:func:`~station.capture.headless.record_session` with its start line and end table on stdout; Ctrl-C stops.

    Raises :class:`StationError` when a device failed, after the table (the file keeps what was recorded).
    """
    from station.capture.headless import record_session
    from station.errors import StationError

    until = f"{duration_s:g} s" if duration_s else "Ctrl-C"
    if motion is not None:
        until = "the motion ends (Ctrl-C aborts it)"
    if played is not None:
        until = f"the plan has played ({played.recording_s:.1f} s once every stream delivers)"

    def started(topics: Sequence[str]) -> None:
        print(f"recording {', '.join(topics)} to {out} until {until}", flush=True)

    finished: list[Any] = []
    result = record_session(
        config, out, duration_s, force=force, progress=progress, on_start=started, stop_on=_stop_on_signals,
        motion=motion, motion_done=finished.append, played=played, played_done=finished.append,
    )  # fmt: skip
    print(format_result(result.streams, result.duration_s, out))
    if result.detection is not None:
        print(format_detection(result.detection))
    if finished and motion is not None:
        report = finished[0].finish()  # a failed motion raises here, after the table: the file is kept
        print(format_motion(report, motion.source))
    if finished and played is not None:
        from station.motion.played import PLAY_LEAD_S, PLAYER

        finished[0].finish()  # a plan that did not play raises here, after the table: the file is kept
        print(f"motion played: plan {played.plan.plan_id} ({played.source}) by {PLAYER}, "
              f"{played.plan.duration_s:.1f} s from {PLAY_LEAD_S:g} s after every stream delivered")  # fmt: skip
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
