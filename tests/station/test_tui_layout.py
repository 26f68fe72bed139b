"""The terminal UI's layout at 80x24, 100x30 and 160x48: every stream row and the whole calibration summary are
visible without wrapped cells (the result scrolls where the terminal is short, and its verdict, X, offset and
sigmas are on screen when it arrives), no "nan" on screen; text
snapshots of each size in ``snapshots/`` (regenerate with ``STATION_UPDATE_SNAPSHOTS=1``)."""

from __future__ import annotations

import asyncio
import dataclasses
import difflib
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rich.text import Text

from station.config import StationConfig, load_config
from station.tui.app import StationApp
from station.tui.coach import BoardCoverage, MotionCoverage
from station.tui.messages import CalibrationFinished
from station.tui.outcome import CalibrationOutcome
from station.tui.widgets import CoachPanel, MessagesPanel, StreamPanel, StreamRow
from tests.station.support.tui_screens import held_station, screen_as_result_arrives, screen_text

ROOT = Path(__file__).resolve().parents[2]
SIM_CONFIG = ROOT / "station" / "configs" / "sim.toml"
SNAPSHOTS = Path(__file__).parent / "snapshots"
SIZES = ((80, 24), (100, 30), (160, 48))

ROWS = [
    StreamRow("/robot/pose", "robot", 29_987, 499.9, 500.0, 3, 6.0, 13, 1.4, 0.0),
    StreamRow("/camera/image", "camera", 1_800, 30.0, 30.0, 0, 33.4, 0, 38.2, 0.0),
]

# what calibrate_and_report returns for a simulated recording whose intrinsics came from its own frames
SUMMARY = """recording  sim-20261216-101500.mcap  (/robot/pose, /camera/image)
detection  1620 of 1800 frames usable (90 %), 12.3 frames/s on 2 processes
intrinsics calibrated from the recording: fx 912.4 fy 911.8 px
reprojection through the chain: rms 0.41 px over 1620 frames
hand  /robot/pose: 29987 poses, 499.90 Hz, 60.0 s
eye   /camera/image: 1800 poses, 30.00 Hz, 60.0 s
method  refined: CHESS + joint refinement (default)
time offset  +24.670 ms ± 0.153 ms   (correlation peak 0.96, ambiguity 0.37)
             an eye sample stamped t was taken at hand-stream time t + offset
hand_T_eye (pose of the eye in the hand frame)
  translation  [   32.081,   -51.130,    87.019] mm  ± [0.074, 0.088, 0.086]
  rotation     87.8156 deg about [0.13673, -0.22158, 0.96551]  ± [0.0163, 0.0182, 0.0176] deg
  quaternion   [x y z w] = [0.09482027, -0.15366430, 0.66958083, 0.72045674]
  rpy (xyz)    [-4.2309, -20.3893, 86.5690] deg
residuals    rotation median 0.3201 / rms 0.3548 deg, translation median 0.751 / rms 0.876 mm over 449 samples
motions used 10000  (17260 pairs: 110 below 2 deg, 30 rejected for inconsistent invariants (|dtheta| > 1.04 deg \
or |d(2 sin(theta/2) d)| > 4.85 mm), 7120 over the cap, 10000 kept)
rotation axes spread 82.0 deg"""

COMPARISON = """translation estimate [ 32.081, -51.130,  87.019] mm
            truth    [ 32.000, -51.000,  87.000] mm   error 0.155 mm
rotation    estimate [ 12.007, -19.458,  84.787] deg
            truth    [ 12.032, -19.481,  84.798] deg  error 0.0333 deg
time offset estimate +24.670 ms   truth +25.000 ms   error -0.330 ms"""


# what result_headline returns for it
HEADLINE = (
    "hand_T_eye  t [ 32.081, -51.130,  87.019] mm   ± [0.074, 0.088, 0.086]",
    "            r [ 12.007, -19.458,  84.787] deg  ± [0.016, 0.018, 0.018]",
    "offset      +24.670 ms ± 0.153 ms   (one sigma after ±)",
    "vs truth    error 0.155 mm, 0.0333 deg, -0.330 ms",
)


def _outcome(tmp: Path) -> CalibrationOutcome:
    report = Path("runs") / "report-sim" / "index.html"  # relative: the snapshots hold no path of this machine
    return CalibrationOutcome(
        tmp / "sim-20261216-101500.mcap", SUMMARY, (), COMPARISON,
        ("ros2 run tf2_ros static_transform_publisher --x 0.012345 --y -0.045678 --z 0.123456 --qx 0.0888 "
         "--qy -0.7111 --qz 0.0088 --qw 0.7 --frame-id tool0 --child-frame-id camera",
         "UR TCP offset p[0.012345, -0.045678, 0.123456, 0.2011, -1.6092, 0.0201]"),
        report, report.parent / "result.json", None, HEADLINE,
    )  # fmt: skip


def _app(tmp: Path) -> Callable[[Callable[[StationConfig], Any]], StationApp]:
    """The app on ``configs/sim.toml`` writing to ``tmp``, given its station factory."""
    return lambda factory: StationApp(load_config(SIM_CONFIG), tmp, processes=1, station_factory=factory)


def _coach(app: StationApp, motion: MotionCoverage, board: BoardCoverage | None = None) -> None:
    """The streams of :data:`ROWS` and the coach as after a recording (``board``: what it saw of the board)."""
    app.query_one("#streams", StreamPanel).show(ROWS)
    coach = app.query_one("#coach", CoachPanel)
    coach.motion = motion
    if board is not None:
        coach.board = board
        coach.corners = board.last_corners


def render_screens(tmp: Path) -> dict[tuple[int, int], list[str]]:
    """Per size, the screen the app shows when the result arrives, then the screens from the top to the bottom of
    the result (the result box scrolled page by page)."""
    out: dict[tuple[int, int], list[str]] = {}
    for size in SIZES:
        gate = threading.Event()
        app = _app(tmp)(held_station(gate))
        app.sub_title = "sim (configs/sim.toml)"
        screens: list[str] = []

        async def scenario(
            app: StationApp = app,
            screens: list[str] = screens,
            size: tuple[int, int] = size,
            gate: threading.Event = gate,
        ) -> None:
            async with app.run_test(size=size) as pilot:
                _coach(app, MotionCoverage(6000, 60.0, 76.4, 64.0), BoardCoverage(60, 54, 35, 1800))
                app.query_one("#streams", StreamPanel).border_title = "streams: recording"
                app.on_calibration_finished(CalibrationFinished(_outcome(tmp).path, _outcome(tmp), None))
                await pilot.pause()
                await pilot.pause()
                screens.append(screen_text(app))  # as the result arrives: nobody scrolled
                box = app.query_one("#body")
                box.scroll_home(animate=False)
                await pilot.pause()
                screens.append(screen_text(app))
                for _ in range(40):  # page down to the end of the result
                    if box.scroll_y >= box.max_scroll_y:
                        break
                    before = box.scroll_y
                    box.scroll_to(y=before + max(1, box.size.height - 1), animate=False, immediate=True)
                    await pilot.pause()
                    if box.scroll_y == before:
                        break
                    screens.append(screen_text(app))
                gate.set()
                await pilot.press("q")

        asyncio.run(scenario())
        out[size] = screens
    return out


@pytest.fixture(scope="module")
def screens(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, int], list[str]]:
    return render_screens(tmp_path_factory.mktemp("layout"))


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_result_is_on_screen_when_it_arrives(
    screens: dict[tuple[int, int], list[str]], size: tuple[int, int]
) -> None:
    """The verdict, X, the offset, their one-sigmas and the truth errors without the operator scrolling."""
    arrived = screens[size][0]
    lines = arrived.splitlines()
    assert len(lines) == size[1] and all(len(line) <= size[0] for line in lines)
    assert any("calibrated sim-20261216-101500.mcap" in line for line in lines), arrived  # which recording
    assert any("verdict" in line and "OK" in line for line in lines), arrived
    for expected in HEADLINE:
        assert any(_words_in_order(expected.split(), line) for line in lines), f"{expected!r} at {size}:\n{arrived}"


def test_an_unreliable_result_is_on_screen_with_its_problems_at_80x24(tmp_path: Path) -> None:
    """The verdict says UNRELIABLE and the numbers stay on screen above the problems, with the messages panel
    (which takes rows off the body) shown too."""
    problems = ("time offset ambiguous: correlation peak 0.41 < 0.5", "rotation axes spread 18.0 deg < 30 deg")
    outcome = dataclasses.replace(_outcome(tmp_path), problems=problems, result_json=None, verdict="UNRELIABLE")

    def setup(app: StationApp) -> None:
        _coach(app, MotionCoverage(6000, 60.0, 18.0, 64.0))
        app.query_one("#errors", MessagesPanel).add(Text("WARNING station.capture: 3 frames dropped"))

    finished = CalibrationFinished(outcome.path, outcome, None)
    shown = screen_as_result_arrives(_app(tmp_path), finished, setup)
    lines = shown.splitlines()
    assert len(lines) == 24 and all(len(line) <= 80 for line in lines)
    assert any("verdict" in line and "UNRELIABLE: 2 problems" in line for line in lines), shown
    for expected in HEADLINE:
        assert any(_words_in_order(expected.split(), line) for line in lines), f"{expected!r}:\n{shown}"
    assert any("time offset ambiguous" in line for line in lines), shown
    assert any("3 frames dropped" in line for line in lines), shown


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_every_stream_row_is_on_one_line(screens: dict[tuple[int, int], list[str]], size: tuple[int, int]) -> None:
    first = screens[size][1]
    lines = first.splitlines()
    assert len(lines) == size[1] and all(len(line) <= size[0] for line in lines)
    top = next(i for i, line in enumerate(lines) if "streams: recording" in line)
    panel = lines[top : next(i for i in range(top, len(lines)) if lines[i].lstrip().startswith("╰"))]
    assert "samples" in panel[1] and "rate Hz" in panel[1]  # the header, on one line
    for topic, samples, rate in (("/robot/pose", "29987", "499.9"), ("/camera/image", "1800", "30.0")):
        row = [line for line in panel if topic in line]
        assert len(row) == 1, f"{topic} at {size}: {row}\n{first}"
        assert samples in row[0] and rate in row[0], f"{topic} row wrapped or cut at {size}: {row[0]!r}\n{first}"
    assert "nan" not in first.lower()


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_whole_result_is_readable_by_scrolling(
    screens: dict[tuple[int, int], list[str]], size: tuple[int, int]
) -> None:
    shown = [line for screen in screens[size] for line in screen.splitlines()]
    inner = size[0] - 8  # borders, padding and the scroll bar
    # table-like lines (the comparison with the truth) and every line that fits are never broken
    for line in COMPARISON.splitlines() + [x for x in SUMMARY.splitlines() if len(x) <= inner]:
        assert any(_words_in_order(line.split(), s) for s in shown), f"not on one line at {size}: {line!r}"
    # the longer prose lines are broken at spaces, continued with an indent, and nothing is lost
    result = [_inside(s) for s in shown if s.startswith("│")]
    text = " ".join(dict.fromkeys(result))  # pages overlap by a line or more: each line once
    assert _words_in_order(SUMMARY.split(), text), f"the summary is not complete at {size}"
    assert "nan" not in "\n".join(shown).lower()


def _inside(line: str) -> str:
    return line.strip().strip("│▁▂▃▄▅▆▇█ ")


def _words_in_order(words: list[str], line: str) -> bool:
    pos = 0
    for w in words:
        pos = line.find(w, pos)
        if pos < 0:
            return False
        pos += len(w)
    return True


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_snapshot(screens: dict[tuple[int, int], list[str]], size: tuple[int, int]) -> None:
    path = SNAPSHOTS / f"tui_{size[0]}x{size[1]}.txt"
    text = "\n\f\n".join(s.rstrip("\n") for s in screens[size]) + "\n"
    text = "\n".join(line.rstrip() for line in text.splitlines()) + "\n"
    if os.environ.get("STATION_UPDATE_SNAPSHOTS") or not path.exists():
        if not os.environ.get("STATION_UPDATE_SNAPSHOTS"):
            pytest.fail(f"no snapshot {path.name}: run with STATION_UPDATE_SNAPSHOTS=1 once and review it")
        path.parent.mkdir(exist_ok=True)
        path.write_text(text, encoding="utf-8")
        return
    expected = path.read_text(encoding="utf-8")
    if text != expected:
        diff = "".join(difflib.unified_diff(expected.splitlines(True), text.splitlines(True), "snapshot", "now"))
        pytest.fail(f"the screen at {size[0]}x{size[1]} changed (STATION_UPDATE_SNAPSHOTS=1 to accept):\n{diff}")


def test_a_refused_calibration_is_on_screen_at_80x24(tmp_path: Path) -> None:
    """The refusal and what to do about it, scrolled into view as it arrives (the coach and streams are above)."""
    error = "/camera/image: angular speed std 0.0010 rad/s (need 0.01): the streams barely move"
    finished = CalibrationFinished(tmp_path / "still.mcap", None, error)
    shown = screen_as_result_arrives(
        _app(tmp_path), finished, lambda app: _coach(app, MotionCoverage(6000, 60.0, 76.4, 64.0),
                                                     BoardCoverage(60, 54, 35, 1800))
    )  # fmt: skip
    lines = shown.splitlines()
    assert any("calibration of still.mcap refused" in line for line in lines), shown
    assert any("CALIBRATION REFUSED: /camera/image: angular speed std" in line for line in lines), shown
    assert any("record again, longer" in line for line in lines), shown
