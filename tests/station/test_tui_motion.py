"""The TUI's ``m`` key (:mod:`station.tui.motion`) with an in-test motion driver on the in-test devices: the plan and
its predicted one-sigmas shown before anything moves, cancel, confirm (the motion starts once the recording
writes), abort by any key, completion (the recording ends, the calibration starts), a refused plan; and the
achieved one-sigmas beside the predicted ones at 80x24 without scrolling."""

from __future__ import annotations

import asyncio
import dataclasses
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from station.config import load_config
from station.errors import MotionError
from station.tui.app import StationApp
from station.tui.messages import CalibrationFinished
from station.tui.motion import (
    ConfirmMotionScreen,
    MotionEnd,
    MotionOffer,
    MotionRunningScreen,
    offer_lines,
    sigma_comparison,
)
from station.tui.outcome import achieved_sigmas
from station.tui.widgets import MessagesPanel, ResultPanel
from tests.station.support.calibration_worker import wait_for_calibration
from tests.station.support.tui_screens import screen_as_result_arrives, screen_text
from tests.station.test_tui import SIM_CONFIG, _fake_station, _until
from tests.station.test_tui_layout import HEADLINE, _outcome

PREDICTED = {"translation_mm": [0.061, 0.072, 0.055], "rotation_deg": [0.011, 0.013, 0.012], "offset_ms": 0.101}
OFFER = MotionOffer("plan-7f3a", "excitation", 1.5, "auto (nominal mount)", PREDICTED, ("TCP speed", "board in view"))


# -- pure -----------------------------------------------------------------------------------------------------------
def test_offer_lines_say_the_plan_and_its_predicted_sigmas() -> None:
    lines = offer_lines(OFFER)
    assert lines[0] == "plan        plan-7f3a: excitation, 1.5 s"
    assert "binding     TCP speed, board in view" in lines
    assert "  t mm      [0.061 0.072 0.055]" in lines and "  offset ms 0.101" in lines
    assert all(len(line) <= 70 for line in lines)
    bare = offer_lines(dataclasses.replace(OFFER, predicted=None, binding=()))
    assert bare[-1] == "predicted one-sigma: none for this motion"


def test_sigma_comparison_puts_achieved_beside_predicted() -> None:
    achieved = {"translation_mm": [0.074, 0.088, 0.086], "rotation_deg": [0.016, 0.018, 0.018], "offset_ms": 0.153}
    lines = sigma_comparison(PREDICTED, achieved)
    assert lines[0].split() == ["one-sigma", "predicted", "achieved"]
    assert lines[1].split() == ["t", "mm", "[0.061", "0.072", "0.055]", "[0.074", "0.088", "0.086]"]
    assert lines[3].split() == ["offset", "ms", "0.101", "0.153"]
    assert lines[4] == f"  achieved / predicted: at most {0.086 / 0.055:.2f}"
    assert all(len(line) <= 70 for line in lines)
    assert "unknown" in sigma_comparison(PREDICTED, None)[1]


def test_achieved_sigmas_in_the_predicted_units() -> None:
    u = type("U", (), {"translation_m": [1e-4, 2e-4, 3e-4], "rotation_rad": [1e-3, 0.0, 0.0], "time_offset_s": 2e-4})
    got = achieved_sigmas(u())
    assert got is not None
    assert got["translation_mm"] == pytest.approx([0.1, 0.2, 0.3]) and got["offset_ms"] == pytest.approx(0.2)
    assert got["rotation_deg"][0] == pytest.approx(0.0573, abs=1e-4)
    assert achieved_sigmas(None) is None


# -- an in-test driver ----------------------------------------------------------------------------------------------
class FakeRun:
    """Plan time runs with the clock from :meth:`start` to the offer's duration, or to an abort."""

    def __init__(self, offer: MotionOffer, mode: Callable[[], str]) -> None:
        self.offer = offer
        self._mode = mode
        self.mode_at_start: str | None = None
        self.aborted = threading.Event()
        self.cancelled = False
        self.finished = False
        self._t: float | None = None
        self._end: MotionEnd | None = None
        self._thread: threading.Thread | None = None

    def start(self, request_stop: Callable[[], None]) -> None:
        self.mode_at_start = self._mode()
        t0 = time.monotonic()

        def move() -> None:
            while not self.aborted.is_set() and (t := time.monotonic() - t0) < self.offer.duration_s:
                self._t = t
                self.aborted.wait(0.01)
            at = min(time.monotonic() - t0, self.offer.duration_s)
            self._end = (MotionEnd("aborted", "abort requested", at, 0.004) if self.aborted.is_set()
                         else MotionEnd("completed", None, self.offer.duration_s))  # fmt: skip
            self._t = None
            request_stop()

        self._thread = threading.Thread(target=move, name="fake-motion", daemon=True)
        self._thread.start()

    @property
    def plan_t(self) -> float | None:
        return self._t

    def abort(self) -> None:
        self.aborted.set()

    def finish(self) -> MotionEnd:
        self.aborted.set()  # as the real one: a motion still running when the recording ended is aborted
        assert self._thread is not None
        self._thread.join(10.0)
        self.finished = True
        assert self._end is not None
        return self._end

    def cancel(self) -> None:
        self.cancelled = True


class FakeDriver:
    def __init__(self, offer: MotionOffer = OFFER, refuse: str | None = None) -> None:
        self.offer = offer
        self.refuse = refuse
        self.runs: list[FakeRun] = []
        self.completed: list[Path] = []
        self.app: StationApp | None = None

    def prepare(self) -> MotionOffer:
        return self.offer

    def recorded(self, offer: MotionOffer, path: Path) -> None:
        self.completed.append(path)

    def begin(self, station: Any, offer: MotionOffer) -> FakeRun:
        if self.refuse:
            raise MotionError(self.refuse)
        assert self.app is not None and self.app.session is not None
        session = self.app.session
        run = FakeRun(offer, lambda: session.mode)
        self.runs.append(run)
        return run


def _app(tmp_path: Path, driver: FakeDriver) -> StationApp:
    config = load_config(SIM_CONFIG)
    station, _ = _fake_station(config)
    app = StationApp(config, tmp_path, processes=1, station_factory=lambda c: station, motion=driver)
    driver.app = app
    return app


async def _confirm_screen(app: StationApp, pilot: Any) -> str:
    await _until(pilot, lambda: app.session is not None and app.session.mode == "preview", 10.0, "the preview")
    await pilot.press("m")
    await _until(pilot, lambda: isinstance(app.screen, ConfirmMotionScreen), 10.0, "the confirmation screen")
    await _until(pilot, lambda: "y: record and execute" in screen_text(app), 10.0, "the plan drawn")
    return screen_text(app)


def _messages(app: StationApp) -> str:
    """The messages panel's lines (while the app runs)."""
    return app.query_one("#errors", MessagesPanel).plain


# -- the app --------------------------------------------------------------------------------------------------------
def test_m_shows_the_plan_and_cancel_moves_nothing(tmp_path: Path) -> None:
    driver = FakeDriver()
    app = _app(tmp_path, driver)
    shown: list[str] = []

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            shown.append(await _confirm_screen(app, pilot))
            await pilot.press("n")
            await _until(pilot, lambda: not isinstance(app.screen, ConfirmMotionScreen), 5.0, "the screen closed")
            await pilot.press("m")
            await _until(pilot, lambda: isinstance(app.screen, ConfirmMotionScreen), 10.0, "the screen again")
            await pilot.press("escape")
            await _until(pilot, lambda: not isinstance(app.screen, ConfirmMotionScreen), 5.0, "the screen closed")
            assert app.session is not None and app.session.mode == "preview"  # nothing recorded
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    asyncio.run(scenario())
    screen = shown[0]
    for line in offer_lines(OFFER):
        assert line.strip() in screen, f"{line!r} not on the 80x24 screen:\n{screen}"
    assert "y: record and execute" in screen and "any other key: cancel" in screen
    assert driver.runs == [] and list(tmp_path.glob("*.mcap")) == []


@pytest.mark.parametrize("key", ["escape", "r"])
def test_confirmed_motion_records_and_any_key_aborts_it(tmp_path: Path, key: str) -> None:
    driver = FakeDriver(dataclasses.replace(OFFER, duration_s=60.0))
    app = _app(tmp_path, driver)
    during: list[str] = []

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await _confirm_screen(app, pilot)
            await pilot.press("y")
            await _until(pilot, lambda: bool(driver.runs) and (driver.runs[0].plan_t or 0.0) > 0.2, 15.0,
                         "the motion under way")  # fmt: skip
            assert isinstance(app.screen, MotionRunningScreen)
            await _until(pilot, lambda: "of 60.0 s" in screen_text(app), 5.0, "the progress on screen")
            during.append(screen_text(app))
            await pilot.press(key)
            await _until(pilot, lambda: app.motions != {}, 20.0, "the motion's end")
            assert not isinstance(app.screen, MotionRunningScreen)
            during.append(_messages(app))
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    asyncio.run(scenario())
    run = driver.runs[0]
    assert run.mode_at_start == "recording"  # the robot moved only once the recording wrote
    assert run.aborted.is_set() and run.finished
    assert "any key or Esc aborts" in during[0] and "REC" in during[0]
    [(path, (offer, end))] = app.motions.items()
    assert end.outcome == "aborted" and offer.plan_id == "plan-7f3a"
    assert path.is_file() and path == app.last_recording
    assert "calibrate" not in app._jobs and driver.completed == []  # an aborted motion is not calibrated unasked
    assert "motion plan-7f3a aborted at" in during[1]


def test_a_completed_motion_ends_the_recording_and_calibrates_it(tmp_path: Path) -> None:
    driver = FakeDriver(dataclasses.replace(OFFER, duration_s=1.0))
    app = _app(tmp_path, driver)

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await _confirm_screen(app, pilot)
            await pilot.press("y")
            await _until(pilot, lambda: "calibrate" in app._jobs, 30.0, "the calibration after the motion")
            worker = app._jobs["calibrate"]
            await wait_for_calibration(pilot, worker, cpu_budget_s=15.0)  # measured: 3.8 s of CPU
            await _until(pilot, lambda: not app.query_one("#result", ResultPanel).plain.startswith("calibrating "),
                         10.0, "the result on screen")  # fmt: skip
            shown.append(app.query_one("#result", ResultPanel).plain)
            shown.append(_messages(app))
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    shown: list[str] = []
    asyncio.run(scenario())
    [(path, (_, end))] = app.motions.items()
    assert end.outcome == "completed" and path.is_file() and driver.completed == [path]
    assert app.session is not None and app.last_recording == path
    # the tick devices do not move: the calibration is refused, and says so
    assert "CALIBRATION REFUSED" in shown[0] and path.name in app.errors[-1]
    assert "motion plan-7f3a completed (1.0 s)" in shown[1]


def test_a_refused_motion_moves_and_records_nothing(tmp_path: Path) -> None:
    driver = FakeDriver(refuse="the plan exceeds the TCP speed limit at t = 3.20 s")
    app = _app(tmp_path, driver)

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await _confirm_screen(app, pilot)
            await pilot.press("y")
            await _until(pilot, lambda: bool(app.errors), 10.0, "the error")
            assert app.session is not None and app.session.mode == "preview"
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    asyncio.run(scenario())
    assert app.errors[0] == "motion refused, nothing moved: the plan exceeds the TCP speed limit at t = 3.20 s"
    assert list(tmp_path.glob("*.mcap")) == []


def test_no_motion_driver_no_m_key(tmp_path: Path) -> None:
    config = load_config(SIM_CONFIG)
    station, _ = _fake_station(config)
    app = StationApp(config, tmp_path, processes=1, station_factory=lambda c: station)

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await _until(pilot, lambda: app.session is not None and app.session.mode == "preview", 10.0, "preview")
            assert "plan & move" not in screen_text(app)
            await pilot.press("m")
            await pilot.pause()
            assert not isinstance(app.screen, ConfirmMotionScreen)
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    asyncio.run(scenario())


def test_achieved_beside_predicted_on_screen_at_80x24(tmp_path: Path) -> None:
    """After a motion's calibration, the verdict, X, the offset, how the motion ended and the predicted beside the
    achieved one-sigmas are on the 80x24 screen as the result arrives."""
    achieved = {"translation_mm": [0.074, 0.088, 0.086], "rotation_deg": [0.016, 0.018, 0.018], "offset_ms": 0.153}
    outcome = dataclasses.replace(_outcome(tmp_path), sigmas=achieved)

    def make_app(factory: Any) -> StationApp:
        app = StationApp(load_config(SIM_CONFIG), tmp_path, processes=1, station_factory=factory, motion=FakeDriver())
        app.motions[outcome.path] = (OFFER, MotionEnd("completed", None, OFFER.duration_s))
        return app

    shown = screen_as_result_arrives(make_app, CalibrationFinished(outcome.path, outcome, None))
    lines = shown.splitlines()
    assert len(lines) == 24 and all(len(line) <= 80 for line in lines)
    expected = [*HEADLINE, "motion plan-7f3a completed (1.5 s)", *sigma_comparison(PREDICTED, achieved)]
    for want in expected:
        assert any(want.split() == _inside(line).split() for line in lines), f"{want!r}:\n{shown}"


def _inside(line: str) -> str:
    return line.strip().strip("│▁▂▃▄▅▆▇█ ").strip()


# -- station tui [--motion] ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("config", "flags", "has_m"),
    [("sim", [], False), ("sim", ["--motion"], True), ("sim_ndi", ["--motion"], False),
     ("ur_e_series_v4l2", [], True)],
)  # fmt: skip
def test_station_tui_has_the_m_key_on_ur_stations(config: str, flags: list[str], has_m: bool, tmp_path: Path) -> None:
    """A real UR station always, a simulated one with --motion (opened commanded); never a hand-held tracker."""
    from station.cli import build_parser
    from station.commands.tui import build_app
    from station.tui.ur_motion import URMotionDriver, station_factory

    argv = ["tui", "--config", config, *flags, "--duration", "12"]
    args = build_parser(argv).parse_args(argv)
    app = build_app(load_config(args.config, args.set), tmp_path, args)
    assert (app.motion_driver is not None) == has_m
    assert app.check_action("motion", ()) is has_m
    if has_m:
        assert isinstance(app.motion_driver, URMotionDriver) and app.motion_driver.duration_s == 12.0
        assert app.station_factory is station_factory
    else:
        assert app.station_factory is None
