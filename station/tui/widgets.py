"""The terminal UI's widgets and the stream statistics they show; they only format (no device, no thread).

:mod:`.app` feeds them from the UI thread; :mod:`.coach` says what to do next, :mod:`.outcome` runs a
calibration.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rich import box
from rich.table import Table
from rich.text import Text
from textual.widgets import Static

from station.tui.coach import BAD, OK, TODO, CoachLine, MotionCoverage

#: a stream silent for longer than this (s) shows no rate
STALE_S = 2.0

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
