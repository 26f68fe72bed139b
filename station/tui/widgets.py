"""The terminal UI's widgets and the stream statistics they show; they only format (no device, no thread).

:mod:`.app` feeds them from the UI thread. The coach panel and the result panel own their state in ``reactive``
attributes and draw themselves when it changes (as Textual's own example apps do): the app routes the messages
to them. :mod:`.coach` says what to do next, :mod:`.outcome` runs a calibration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rich import box
from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.reactive import reactive, var
from textual.widgets import ProgressBar, Static

from station.tui.coach import BAD, OK, TODO, BoardCoverage, CoachLine, MotionCoverage, coach_lines
from station.tui.motion import MotionEnd, MotionOffer, sigma_comparison

if TYPE_CHECKING:
    from station.tui.messages import CoachUpdate
    from station.tui.outcome import CalibrationOutcome

#: a stream silent for longer than this (s) shows no rate
STALE_S = 2.0
#: the messages panel keeps the newest this many lines
MESSAGES_KEPT = 4

_LEVEL_STYLE = {OK: ("bold green", "●"), TODO: ("bold yellow", "●"), BAD: ("bold red", "●")}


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
    """The capture coach: what it knows (reactive attributes: the hand's pose coverage, the board seen in the frames
    checked while recording, the corners in the newest frame, a hand-held marker's next rotation, the motion blur,
    whether a recording is under way), drawn as a checklist with traffic lights (:func:`coach_lines`) whenever
    it changes."""

    motion: reactive[MotionCoverage | None] = reactive(None)
    board: reactive[BoardCoverage] = reactive(BoardCoverage(0, 0, 0, 0))
    corners: reactive[int | None] = reactive(None)
    next_rotation: reactive[str | None] = reactive(None)
    blur_px: reactive[float | None] = reactive(None)
    recording: reactive[bool] = reactive(False)
    #: the newest frame the coach checked (the next check skips it when no newer one came)
    last_frame: var[int | None] = var(None)

    def observe(self, update: CoachUpdate, recording: bool, frames_recorded: int | None) -> None:
        """The coach worker's numbers; ``frames_recorded``: the eye's frames in the recording (None: not known)."""
        if update.motion is not None:
            self.motion = update.motion
        self.next_rotation = update.next_rotation
        self.blur_px = update.blur_px
        if update.corners is not None and update.frame_id != self.last_frame:
            self.last_frame = update.frame_id
            self.corners = update.corners
            if recording:
                b = self.board
                self.board = BoardCoverage(b.checked + 1, b.seen + (update.corners > 0), update.corners,
                                           b.frames_recorded)  # fmt: skip
        if recording and frames_recorded is not None:
            self.board = dataclasses.replace(self.board, frames_recorded=frames_recorded)
        self.recording = recording

    def new_recording(self) -> None:
        """A recording starts: its coverage starts empty (drawn at the coach's next update, in its mode)."""
        self.set_reactive(CoachPanel.motion, None)
        self.set_reactive(CoachPanel.board, BoardCoverage(0, 0, 0, 0))

    def watch_motion(self) -> None:
        self._draw()

    def watch_board(self) -> None:
        self._draw()

    def watch_corners(self) -> None:
        self._draw()

    def watch_next_rotation(self) -> None:
        self._draw()

    def watch_blur_px(self) -> None:
        self._draw()

    def watch_recording(self) -> None:
        self._draw()

    def _draw(self) -> None:
        board = self.board if self.board.checked else None
        lines = coach_lines(self.motion, board, self.recording, camera_corners=self.corners,
                            next_rotation=self.next_rotation, blur_px=self.blur_px)  # fmt: skip
        self.show(lines, self.motion)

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


class CalibrationRow(Horizontal):
    """The calibration's line: which recording it is about, and while it runs a progress bar. Its ``progress``
    (stage, done, total) is drawn by :meth:`draw`, which the app's redraw timer calls: the calibration reports up to
    20 times a second, the row is redrawn at the panels' rate."""

    progress: var[tuple[str, int, int] | None] = var(None)

    def compose(self) -> ComposeResult:
        yield Static("calibration: press c after a recording", id="calib_label")
        yield ProgressBar(total=None, show_eta=False, id="calib_bar")

    def on_mount(self) -> None:
        self.query_one("#calib_bar", ProgressBar).display = False

    def start(self) -> None:
        """A calibration starts: the bar shows, not yet knowing how much there is to do."""
        self.progress = ("start", 0, 0)
        bar = self.query_one("#calib_bar", ProgressBar)
        bar.update(total=None, progress=0)
        bar.display = True

    def finish(self, label: Text) -> None:
        """The calibration ended: the bar goes, ``label`` says how."""
        self.query_one("#calib_bar", ProgressBar).display = False
        self.progress = None
        self.query_one("#calib_label", Static).update(label)

    def draw(self) -> None:
        if self.progress is None:
            return
        stage, done, total = self.progress
        self.query_one("#calib_bar", ProgressBar).update(total=total or None, progress=done)
        what = {"detect": "detecting the board", "intrinsics": "calibrating the camera"}.get(stage, stage)
        self.query_one("#calib_label", Static).update(f"calibration: {what} {done}/{total or '?'}")


class MessagesPanel(Static):
    """The newest warnings and errors (:data:`MESSAGES_KEPT` lines), hidden until the first arrives."""

    lines: reactive[tuple[Text, ...]] = reactive((), init=False)

    def add(self, line: Text) -> None:
        self.lines = (*self.lines, line)[-MESSAGES_KEPT:]

    def watch_lines(self, lines: tuple[Text, ...]) -> None:
        self.update(Text("\n").join(lines))
        self.add_class("shown")

    @property
    def plain(self) -> str:
        return "\n".join(line.plain for line in self.lines)


class ResultPanel(_FittedText):
    """The calibration: its ``outcome`` (set ``motion`` first when a motion of ``m`` was recorded: its predicted
    beside the achieved one-sigmas) or its ``refusal``, each drawn when it is set; :meth:`show_text` for a line
    meanwhile. Keeps its plain text for tests and copy-paste."""

    outcome: reactive[CalibrationOutcome | None] = reactive(None, always_update=True, init=False)
    refusal: reactive[str | None] = reactive(None, always_update=True, init=False)
    motion: var[tuple[MotionOffer, MotionEnd] | None] = var(None)

    plain: str = ""

    def watch_outcome(self, outcome: CalibrationOutcome | None) -> None:
        if outcome is not None:
            self.show_text(result_text(outcome, self.motion))

    def watch_refusal(self, error: str | None) -> None:
        if error is not None:
            text = Text(f"CALIBRATION REFUSED: {error}\n\n", style="bold red")
            text.append("record again, longer and with more varied rotations (see the coach), then press c")
            self.show_text(text)

    def show_text(self, text: Text) -> None:
        self.plain = text.plain
        self._text = text
        self._fit()


def result_text(o: CalibrationOutcome, motion: tuple[MotionOffer, MotionEnd] | None = None) -> Text:
    """The result: :func:`result_head`, the problems, the report and result files, the comparison with the
    ground truth, the summary and the exports."""
    text = result_head(o, motion)
    for p in o.problems:
        text.append(f"  - {p}\n", "bold red")
    if o.report_pending:
        text.append("report     being written...\n", "italic")
    if o.report is not None:
        text.append(f"report     {o.report}\n", "bold")
    if o.result_json is not None:
        text.append(f"result     {o.result_json}\n", "bold")
    elif o.report is not None:
        text.append("result.json not written: the result is unreliable\n", "yellow")
    if o.report_error is not None:
        text.append(o.report_error + "\n", "bold red")
    if o.comparison is not None:
        text.append("against the recording's ground truth:\n", "bold")
        text.append(o.comparison + "\n")
    text.append("\n" + o.summary + "\n")
    text.append("exports\n", "bold")
    for line in o.exports:
        text.append(f"  {line}\n")
    return text


def result_head(o: CalibrationOutcome, motion: tuple[MotionOffer, MotionEnd] | None = None) -> Text:
    """What an 80x24 terminal must show without scrolling: the verdict, X, the offset, their one-sigmas (and
    after a motion of ``m``, how it ended and its predicted beside the achieved one-sigmas)."""
    text = Text()
    if o.problems:
        text.append(f"verdict     UNRELIABLE: {len(o.problems)} problem{'s' if len(o.problems) > 1 else ''} below "
                    "(station calibrate would refuse it without --accept-unreliable)\n", "bold red")  # fmt: skip
    else:
        text.append("verdict     OK (every check passed)\n", "bold green")
    for line in o.headline:
        text.append(line + "\n", "bold")
    if motion is not None:
        offer, end = motion
        text.append(f"{'motion':<11} {end.describe(offer).removeprefix('motion ')}\n", "bold")
        for line in sigma_comparison(offer.predicted, o.sigmas):
            text.append(line + "\n", "bold")
    return text
