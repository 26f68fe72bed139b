"""What the terminal UI (:mod:`station.tui`) shows: stream statistics, the capture coach, the calibration texts.

The coach and the stream statistics are pure functions over numbers and arrays, tested without a terminal;
:func:`calibrate_and_report` runs the calibration service and turns its result into texts; the widgets only
format. Nothing here touches a device or starts a thread: :mod:`station.tui` runs these in its workers and feeds
the widgets from the UI thread.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich import box
from rich.table import Table
from rich.text import Text
from textual.widgets import Static

from calib import se3
from calib.pipeline import rotation_axis_spread_deg
from calib.streams import NS_PER_S, PoseStream
from station.calibration.calibrate import (
    MIN_AXIS_SPREAD_DEG,
    MIN_ROTATION_RANGE_DEG,
    MIN_USABLE_FRACTION,
    MIN_USABLE_FRAMES,
)

#: a guide, not a limit of the calibration: the demo records 20 s, shorter runs give fewer motion pairs
RECOMMENDED_DURATION_S = 20.0
#: the coach evaluates at most this many poses (evenly thinned): its numbers are for guidance
_COACH_MAX_POSES = 4000

#: a stream silent for longer than this (s) shows no rate
STALE_S = 2.0

OK, TODO, BAD = "ok", "todo", "bad"
_LEVEL_STYLE = {OK: ("bold green", "●"), TODO: ("bold yellow", "●"), BAD: ("bold red", "●")}


# -- motion coverage and the coach ------------------------------------------------------------------------------
@dataclass(frozen=True)
class MotionCoverage:
    """What the hand motion recorded so far offers the calibration.

    Attributes
    ----------
    poses : number of hand poses evaluated.
    duration_s : time spanned by them, s.
    axis_spread_deg : spread of the relative-motion rotation axes over 0.5 s
        (:func:`calib.pipeline.rotation_axis_spread_deg`), deg.
    rotation_range_deg : twice the largest angle between a hand orientation and the mean orientation, deg
        (the quantity :mod:`station.calibration.calibrate` checks against ``MIN_ROTATION_RANGE_DEG``).
    """

    poses: int
    duration_s: float
    axis_spread_deg: float
    rotation_range_deg: float


def motion_coverage(t_ns: NDArray[np.int64], base_T_hands: NDArray[np.float64]) -> MotionCoverage:
    """The :class:`MotionCoverage` of hand poses ``base_T_hands`` (N, 4, 4) stamped ``t_ns`` (N,) int64 ns.

    Samples with a repeated or decreasing stamp are dropped (the live tap sees them in arrival order).
    Fewer than two poses give zeros.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    poses = np.asarray(base_T_hands, dtype=np.float64)
    if t.ndim != 1 or poses.shape != (len(t), 4, 4):
        raise ValueError(f"expected t_ns (N,) and poses (N, 4, 4), got {t.shape} and {poses.shape}")
    if len(t) > 1:
        keep = np.concatenate([[True], t[1:] > np.maximum.accumulate(t)[:-1]])
        t, poses = t[keep], poses[keep]
    if len(t) < 2:
        return MotionCoverage(len(t), 0.0, 0.0, 0.0)
    step = max(1, len(t) // _COACH_MAX_POSES)
    t, poses = t[::step], poses[::step]
    stream = PoseStream(t, poses, "hand (live)")
    spread = rotation_axis_spread_deg(stream)
    mean = se3.mean_pose(poses)
    max_angle = float(np.rad2deg(np.max(se3.rotation_error_rad(mean, poses))))
    return MotionCoverage(len(t), float(t[-1] - t[0]) / NS_PER_S, spread, 2.0 * max_angle)


@dataclass(frozen=True)
class BoardCoverage:
    """Board detections on the frames the coach sampled (about one a second) while recording.

    ``frames_recorded`` is the camera's frame count, to estimate how many frames will detect.
    """

    checked: int
    seen: int
    last_corners: int
    frames_recorded: int

    @property
    def fraction(self) -> float:
        return self.seen / self.checked if self.checked else 0.0

    @property
    def expected_detections(self) -> int:
        return int(round(self.fraction * self.frames_recorded))


@dataclass(frozen=True)
class CoachLine:
    """One checklist line: ``level`` is ``ok``, ``todo`` or ``bad``; ``text`` says what to do."""

    level: str
    label: str
    text: str


def coach_lines(
    motion: MotionCoverage | None, board: BoardCoverage | None, recording: bool, camera_corners: int | None = None
) -> list[CoachLine]:
    """The checklist of what the calibration needs, from the coverage of the recording so far.

    ``camera_corners`` (board corners found in the newest frame, None when there is no frame) adds a first line
    about the camera's view; it does not enter the verdict.

    Thresholds are those :func:`station.calibration.calibrate.calibrate_recording` refuses a result with
    (``MIN_AXIS_SPREAD_DEG``, ``MIN_ROTATION_RANGE_DEG``, ``MIN_USABLE_FRAMES``, ``MIN_USABLE_FRACTION``);
    the duration is a recommendation (:data:`RECOMMENDED_DURATION_S`). The last line is the verdict.
    """
    camera: list[CoachLine] = []
    if camera_corners is not None:
        camera.append(
            CoachLine(OK, "camera", f"board in view ({camera_corners} corners)")
            if camera_corners > 0
            else CoachLine(BAD, "camera", "no usable board in view: point the camera at the board")
        )
    if not recording and motion is None:
        return [
            *camera,
            CoachLine(TODO, "record", "press r to record; move the hand about several different axes, board in view"),
        ]
    m = motion or MotionCoverage(0, 0.0, 0.0, 0.0)
    lines: list[CoachLine] = []
    long_enough = m.duration_s >= RECOMMENDED_DURATION_S
    short = TODO if not long_enough else BAD  # falling short early is expected; at the end it is a problem
    lines.append(
        CoachLine(OK, "duration", f"{m.duration_s:.0f} s recorded (recommended {RECOMMENDED_DURATION_S:.0f} s)")
        if long_enough
        else CoachLine(
            TODO, "duration", f"{m.duration_s:.0f} of {RECOMMENDED_DURATION_S:.0f} s recommended: keep going"
        )
    )
    rng = f"range {m.rotation_range_deg:.1f} deg (need {MIN_ROTATION_RANGE_DEG:.0f})"
    lines.append(
        CoachLine(OK, "rotation", f"{rng}: enough")
        if m.rotation_range_deg >= MIN_ROTATION_RANGE_DEG
        else CoachLine(short, "rotation", f"{rng}: tilt the hand further")
    )
    spread = f"rotation axes spread {m.axis_spread_deg:.1f} deg (need {MIN_AXIS_SPREAD_DEG:.0f})"
    lines.append(
        CoachLine(OK, "axes", f"{spread}: enough")
        if m.axis_spread_deg >= MIN_AXIS_SPREAD_DEG
        else CoachLine(short, "axes", f"{spread}: rotate about more different axes")
    )
    if board is not None and board.checked:
        need = f"need {MIN_USABLE_FRAMES} and {MIN_USABLE_FRACTION:.0%}"
        text = f"board in {board.seen}/{board.checked} sampled frames, ~{board.expected_detections} detections ({need})"
        if board.fraction >= MIN_USABLE_FRACTION and board.expected_detections >= MIN_USABLE_FRAMES:
            lines.append(CoachLine(OK, "board", text))
        elif board.fraction < MIN_USABLE_FRACTION and board.checked >= 5:
            lines.append(CoachLine(BAD, "board", text + ": keep the board in view"))
        else:
            lines.append(CoachLine(TODO, "board", text))
    if all(line.level == OK for line in lines):
        verdict = CoachLine(OK, "verdict", "enough motion: press r to stop, then c to calibrate")
    elif not recording and all(line.level != BAD for line in lines):
        verdict = CoachLine(TODO, "verdict", "the last recording is short of the guide: c to try it, r to record again")
    elif not recording:
        verdict = CoachLine(BAD, "verdict", "the last recording falls short: press r to record a longer, richer one")
    else:
        todo = [line.label for line in lines if line.level != OK]
        verdict = CoachLine(TODO, "verdict", f"not yet: {', '.join(todo)}")
    return [*camera, *lines, verdict]


# -- live stream statistics ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StreamRow:
    """One line of the stream table, from the recorder's snapshot and the live tap's window."""

    topic: str
    device: str
    samples: int
    rate_hz: float | None
    nominal_rate_hz: float | None
    gaps: int
    max_gap_ms: float
    drops: int
    latency_ms: float | None
    age_s: float | None


def window_stats(host_ns: NDArray[np.int64], stamp_ns: NDArray[np.int64]) -> tuple[float | None, float | None]:
    """(rate Hz over the window from the stamps, median latency ``host - stamp`` ms) of recent samples."""
    if len(stamp_ns) < 2:
        return None, (float(np.median(host_ns - stamp_ns)) / 1e6 if len(stamp_ns) else None)
    span = float(stamp_ns.max() - stamp_ns.min()) / NS_PER_S
    rate = (len(stamp_ns) - 1) / span if span > 0 else None
    return rate, float(np.median(host_ns - stamp_ns)) / 1e6


def stream_row(
    topic: str, snap: Mapping[str, Any], live: Mapping[str, Any], nominal_rate_hz: float | None
) -> StreamRow:
    """Merge one topic of :meth:`station.capture.recorder.Recorder.snapshot` with the tap's ``live`` window numbers."""
    driver = snap.get("driver", {})
    age = live.get("age_s")
    stale = age is not None and age > STALE_S  # a stream that stopped has no rate, whatever its window says
    return StreamRow(
        topic=topic,
        device=str(snap.get("device", "?")),
        samples=int(snap.get("samples", 0)),
        rate_hz=None if stale else live.get("rate_hz"),
        nominal_rate_hz=nominal_rate_hz,
        gaps=int(live.get("gaps", 0)),
        max_gap_ms=float(live.get("max_gap_ms", 0.0)),
        drops=int(snap.get("dropped_queue_full", 0))
        + int(driver.get("dropped", 0))
        + int(snap.get("malformed", 0))
        + int(driver.get("dropped_channel", 0)),
        latency_ms=live.get("latency_ms"),
        age_s=live.get("age_s"),
    )


def _rate_style(row: StreamRow) -> str:
    if row.rate_hz is None or (row.age_s is not None and row.age_s > 1.0):
        return "bold red"
    if row.nominal_rate_hz and row.rate_hz < 0.95 * row.nominal_rate_hz:
        return "yellow"
    return "green"


#: the stream table's columns in display order: (name, justify, least content width of the panel to show it);
#: the least important (device, nominal rate, latency, time since the last sample) go first when it is narrow
_STREAM_COLUMNS = (
    ("stream", "left", 0), ("device", "left", 92), ("samples", "right", 0), ("rate Hz", "right", 0),
    ("nominal", "right", 100), ("gaps", "right", 0), ("max gap", "right", 0), ("drops", "right", 0),
    ("latency", "right", 70), ("last", "right", 76),
)  # fmt: skip


def stream_table(rows: Sequence[StreamRow], width: int = 200) -> Table:
    """The stream panel's table: samples, rate vs nominal, gaps, drops, latency, time since the last sample.

    One line per stream whatever the ``width`` (characters): cells never wrap, and the least important columns
    are left out where they would not fit.
    """
    columns = [c for c in _STREAM_COLUMNS if width >= c[2]]
    table = Table(expand=True, show_edge=False, pad_edge=False, box=box.SIMPLE_HEAD, padding=(0, 1))
    for name, justify, _ in columns:
        table.add_column(name, justify=justify, no_wrap=True, overflow="ellipsis")  # type: ignore[arg-type]
    for r in rows:
        pct = f" ({100 * r.rate_hz / r.nominal_rate_hz:.0f}%)" if r.rate_hz and r.nominal_rate_hz else ""
        cells: dict[str, str | Text] = {
            "stream": r.topic,
            "device": r.device,
            "samples": f"{r.samples}",
            "rate Hz": Text("-" if r.rate_hz is None else f"{r.rate_hz:.1f}{pct}", style=_rate_style(r)),
            "nominal": "-" if r.nominal_rate_hz is None else f"{r.nominal_rate_hz:g}",
            "gaps": Text(f"{r.gaps}", style="yellow" if r.gaps else ""),
            "max gap": f"{r.max_gap_ms:.1f} ms",
            "drops": Text(f"{r.drops}", style="bold red" if r.drops else ""),
            "latency": "-" if r.latency_ms is None else f"{r.latency_ms:.1f} ms",
            "last": "-" if r.age_s is None else f"{r.age_s:.1f} s",
        }
        table.add_row(*(cells[name] for name, _, _ in columns))
    return table


def fit_lines(text: Text, width: int) -> Text:
    """``text`` with every line longer than ``width`` broken at spaces, its continuation indented under the
    line's value (after its label and the spaces that follow it), so that nothing wraps at the terminal's edge.
    Table-like lines are kept short by their formatters; this handles the prose lines."""
    if width < 20:
        return text
    out = Text()
    for line in text.split("\n", allow_blank=True):
        plain = line.plain
        if len(plain) <= width:
            out.append_text(line)
            out.append("\n")
            continue
        indent = _hanging_indent(plain, width)
        start, first = 0, True
        while start < len(plain):
            room = width if first else width - indent
            if len(plain) - start <= room:
                end = len(plain)
            else:
                cut = plain.rfind(" ", start + 1, start + room + 1)
                end = cut if cut > start else start + room
            piece = line[start:end]
            if not first:
                out.append(" " * indent)
            out.append_text(piece)
            out.append("\n")
            start, first = end, False
            while start < len(plain) and plain[start] == " ":
                start += 1
    out.rstrip()
    return out


def _hanging_indent(line: str, width: int) -> int:
    stripped = line.lstrip(" ")
    lead = len(line) - len(stripped)
    label_end = stripped.find("  ")
    if label_end < 0:
        return lead if 0 < lead <= width // 2 else min(lead + 2, width // 2)
    value = label_end
    while value < len(stripped) and stripped[value] == " ":
        value += 1
    indent = lead + value
    return indent if indent <= width // 2 else lead + 2


# -- calibration ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationOutcome:
    """What the calibration worker hands the UI: texts to show and the files written."""

    path: Path
    summary: str
    problems: tuple[str, ...]
    comparison: str | None
    exports: tuple[str, ...]
    report: Path | None
    result_json: Path | None
    report_error: str | None


_NAN = re.compile(r"[+-]?\bnan\b(?: ?(?:px|ms|mm|deg|ppm)\b)?", re.IGNORECASE)


def unknown_for_nan(text: str) -> str:
    """``text`` with every number that is not one ("nan", "± nan px") said as "unknown" (no "nan" on screen)."""
    return _NAN.sub("unknown", text)


def calibrate_and_report(
    path: Path,
    out_dir: Path,
    *,
    processes: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> CalibrationOutcome:
    """Calibrate the recording at ``path``, write its report to ``out_dir/report-<stem>/`` (and ``result.json``
    there when the result is reliable) and return the texts to show.

    Raises the project's errors (:class:`StationError`, :class:`calib.errors.CalibrationError`) unchanged.
    """
    from station.calibration.calibrate import calibrate_recording
    from station.report.exports import export_texts
    from station.report.html import write_report
    from station.report.scoring import format_comparison_compact
    from station.report.text import format_calibration

    result = calibrate_recording(path, processes=processes, progress=progress)
    cal = result.calibration
    det = result.detections
    intr = result.intrinsics
    head = [
        f"recording  {path.name}  ({result.hand_topic}, {result.eye_topic})",
        f"detection  {det.summary()}, {det.frames_per_s:.1f} frames/s on {det.processes} processes",
        f"intrinsics {result.intrinsics_source}: fx {intr.fx:.1f} fy {intr.fy:.1f} px",
    ]
    if result.reprojection is not None:
        r = result.reprojection.summary()
        head.append(f"reprojection through the chain: rms {r['overall_rms_px']:.2f} px over {r['frames']} frames")
    summary = unknown_for_nan("\n".join([*head, format_calibration(cal)]))
    comparison = None
    if result.truth is not None:
        comparison = format_comparison_compact(cal.hand_T_eye, cal.time_offset_s, result.truth.hand_T_eye,
                                               result.truth.time_offset_s)  # fmt: skip
    texts = export_texts(cal.hand_T_eye)
    folder = out_dir / f"report-{path.stem}"
    report = result_json = None
    report_error = None
    try:
        report = write_report(folder, cal, exports=texts, **result.report_inputs())
        if not result.problems:
            result_json = folder / "result.json"
            result_json.write_text(json.dumps(result.to_dict(), indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        report_error = f"cannot write the report to {folder}: {exc.strerror or exc}"
    exports = tuple(texts[k] for k in ("ros2", "ur_tcp") if k in texts)
    return CalibrationOutcome(path, summary, tuple(result.problems), comparison, exports, report, result_json,
                              report_error)  # fmt: skip


# -- widgets ------------------------------------------------------------------------------------------------------
class StreamPanel(Static):
    """The live statistics of every stream (redrawn by the app's timer, never per sample), one line per stream."""

    rows: list[StreamRow]

    def show(self, rows: Sequence[StreamRow]) -> None:
        # a layout pass only when the number of lines changes: a full layout at 5 Hz is wasted work
        same_height = len(getattr(self, "rows", ())) == len(rows)
        self.rows = list(rows)
        self.update(stream_table(rows, self.content_size.width or 200), layout=not same_height)

    def on_resize(self) -> None:
        if getattr(self, "rows", None) is not None:
            self.update(stream_table(self.rows, self.content_size.width or 200))


class _FittedText(Static):
    """A text that is re-broken (:func:`fit_lines`) to the widget's width whenever that changes."""

    _text: Text | None = None

    def _fit(self) -> None:
        if self._text is not None:
            width = self.content_size.width or 76
            self.update(fit_lines(self._text, width))

    def on_resize(self) -> None:
        self._fit()


class CoachPanel(_FittedText):
    """The capture checklist with traffic lights."""

    def show(self, lines: Sequence[CoachLine], motion: MotionCoverage | None) -> None:
        self.lines = list(lines)
        text = Text()
        for line in lines:
            style, dot = _LEVEL_STYLE[line.level]
            text.append(f" {dot} ", style=style)
            text.append(f"{line.label:<9}", style="bold" if line.label == "verdict" else "")
            text.append(" " + line.text + "\n", style=style if line.label == "verdict" else "")
        if motion is not None and motion.poses:
            text.append(f"   ({motion.poses} hand poses evaluated)", style="dim")
        self._text = text
        self._fit()

    @property
    def plain(self) -> str:
        return "\n".join(f"{line.label}: {line.text}" for line in getattr(self, "lines", []))


class ResultPanel(_FittedText):
    """The calibration result, its problems first; keeps its plain text for tests and copy-paste."""

    plain: str = ""

    def show_text(self, text: Text) -> None:
        self.plain = text.plain
        self._text = text
        self._fit()
