"""The terminal UI: the coach and stream statistics as pure functions, the capture session against in-test
drivers, and the Textual app driven by its Pilot (simulated station: preview, record, calibrate, quit; a device
that fails while recording)."""

from __future__ import annotations

import asyncio
import dataclasses
import multiprocessing
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import se3
from calib.problems import MIN_AXIS_SPREAD_DEG
from calib.simulation import World
from drivers.base import Sample
from drivers.errors import DriverIOError
from station.calibration.calibrate import MIN_ROTATION_RANGE_DEG
from station.capture.live import LiveStream, window_stats
from station.capture.session import CaptureSession, RecorderStarted, RecordingFinished, recording_path
from station.config import StationConfig, load_config
from station.devices import Station
from station.recording.reader import open_recording
from station.tui.app import StationApp
from station.tui.coach import (
    BAD,
    OK,
    TODO,
    BoardCoverage,
    MotionCoverage,
    coach_lines,
    hand_held_next_rotation,
    motion_blur_px,
    motion_coverage,
)
from station.tui.widgets import CoachPanel, ResultPanel, StreamPanel, stream_row
from tests.station.support.calibration_worker import wait_for_calibration
from tests.station.support.synthetic_recording import write_synthetic_recording
from tests.station.support.tick_devices import TickDriver, camera, robot
from tests.waiting import wait_until, wait_until_async

ROOT = Path(__file__).resolve().parents[2]
SIM_CONFIG = ROOT / "station" / "configs" / "sim.toml"
# light (the fake controller draws its own loopback address, as in every simulated station)
LIGHT = [
    "devices.camera.options.width=640",
    "devices.camera.options.height=480",
    "devices.camera.options.fps=15",
    "devices.robot.options.frequency=125",
    "devices.robot.options.rt_priority=0",
]


# -- pure functions -----------------------------------------------------------------------------------------------
def _trajectory(rotvecs: np.ndarray, rate_hz: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    n = len(rotvecs)
    t_ns = (np.arange(n) * 1e9 / rate_hz).astype(np.int64) + 10**18
    pos = np.zeros((n, 3))
    poses = se3.matrix_from_pos_quat(pos, Rotation.from_rotvec(rotvecs).as_quat())
    return t_ns, poses


def test_motion_coverage_single_axis_has_no_spread() -> None:
    t = np.linspace(0.0, 10.0, 1000)
    amplitude = np.deg2rad(20.0)
    rv = np.zeros((len(t), 3))
    rv[:, 2] = amplitude * np.sin(2 * np.pi * 0.3 * t)
    m = motion_coverage(*_trajectory(rv))
    assert m.axis_spread_deg < 1.0
    assert m.rotation_range_deg == pytest.approx(40.0, abs=1.0)  # twice the 20 deg amplitude
    assert m.duration_s == pytest.approx(9.99, abs=0.02)
    assert m.poses == 1000


def test_motion_coverage_many_axes_and_messy_stamps() -> None:
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 20.0, 2000)
    phases = rng.uniform(0, 2 * np.pi, 3)
    rv = 0.4 * np.sin(np.outer(t, [0.5, 0.8, 1.1]) + phases)
    t_ns, poses = _trajectory(rv)
    # the tap sees samples in arrival order: a repeated and a late stamp are dropped, not fatal
    t_ns = np.concatenate([t_ns[:10], t_ns[9:10], t_ns[5:6], t_ns[10:]])
    poses = np.concatenate([poses[:10], poses[9:10], poses[5:6], poses[10:]])
    m = motion_coverage(t_ns, poses)
    assert m.poses == 2000
    assert m.axis_spread_deg > MIN_AXIS_SPREAD_DEG
    assert m.rotation_range_deg > MIN_ROTATION_RANGE_DEG


def test_motion_coverage_degenerate_input() -> None:
    assert motion_coverage(np.zeros(0, np.int64), np.zeros((0, 4, 4))) == MotionCoverage(0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="expected"):
        motion_coverage(np.zeros(3, np.int64), np.zeros((2, 4, 4)))


def _levels(lines: list[Any]) -> dict[str, str]:
    return {line.label: line.level for line in lines}


def test_coach_before_recording_says_press_r() -> None:
    lines = coach_lines(None, None, recording=False)
    assert [line.label for line in lines] == ["record"]
    assert "press r" in lines[0].text
    lines = coach_lines(None, None, recording=False, camera_corners=0)
    assert _levels(lines)["camera"] == BAD and "point the camera" in lines[0].text


def test_coach_parallel_axes_asks_for_more_axes() -> None:
    early = coach_lines(MotionCoverage(500, 8.0, 3.2, 45.0), None, recording=True)
    levels = _levels(early)
    assert levels["axes"] == TODO and levels["rotation"] == OK and levels["duration"] == TODO
    axes = next(line for line in early if line.label == "axes")
    assert "rotate about more different axes" in axes.text and "3.2 deg" in axes.text
    assert early[-1].label == "verdict" and early[-1].level == TODO and "axes" in early[-1].text
    # long enough but still parallel axes and little rotation: now a problem, not a to-do
    late = _levels(coach_lines(MotionCoverage(3000, 30.0, 3.2, 12.0), None, recording=True))
    assert late["axes"] == BAD and late["rotation"] == BAD and late["duration"] == OK


def test_coach_enough_motion() -> None:
    board = BoardCoverage(checked=25, seen=24, last_corners=35, frames_recorded=750)
    lines = coach_lines(MotionCoverage(3000, 25.0, 76.0, 90.0), board, recording=True, camera_corners=35)
    assert all(line.level == OK for line in lines), lines
    assert "enough motion" in lines[-1].text
    assert board.expected_detections == 720
    # after the recording stopped, a short one is said to fall short
    short = coach_lines(MotionCoverage(300, 4.0, 76.0, 90.0), None, recording=False)
    assert short[-1].level == TODO and "short of the guide" in short[-1].text
    poor = coach_lines(MotionCoverage(3000, 30.0, 4.0, 90.0), None, recording=False)
    assert poor[-1].level == BAD and "falls short" in poor[-1].text


def test_coach_board_out_of_view() -> None:
    board = BoardCoverage(checked=10, seen=1, last_corners=0, frames_recorded=300)
    levels = _levels(coach_lines(MotionCoverage(3000, 25.0, 76.0, 90.0), board, recording=True))
    assert levels["board"] == BAD and levels["verdict"] == TODO


def test_coach_motion_blur_is_the_focal_length_times_the_angular_speed_times_the_exposure() -> None:
    t_ns = np.arange(0, 3_000_000_000, 10_000_000, dtype=np.int64)  # 100 Hz, 3 s
    rates = np.where(t_ns < 1_500_000_000, 0.1, 0.3)  # rad/s about an oblique axis, faster in the last 1.5 s
    angles = np.concatenate([[0.0], np.cumsum(rates[1:] * 0.01)])
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    poses = se3.make_poses(Rotation.from_rotvec(angles[:, None] * axis).as_matrix(), np.zeros((len(t_ns), 3)))
    # the newest 2 s: mostly the fast part; 914 px * 0.3 rad/s * 8 ms = 2.19 px
    assert motion_blur_px(t_ns, poses, 914.0, 0.008) == pytest.approx(914.0 * 0.3 * 0.008, rel=1e-6)
    assert motion_blur_px(t_ns, poses, 914.0, 0.0) is None and motion_blur_px(t_ns[:2], poses[:2], 914.0, 0.008) is None
    fast = coach_lines(MotionCoverage(3000, 25.0, 76.0, 90.0), None, recording=True, blur_px=2.19)
    levels = _levels(fast)
    assert levels["blur"] == TODO and "move slower" in fast[0].text and "limit 2" in fast[0].text
    assert levels["verdict"] == OK  # blur does not hold the verdict back: the blurred frames are left out
    slow = coach_lines(MotionCoverage(3000, 25.0, 76.0, 90.0), None, recording=True, blur_px=0.7)
    assert _levels(slow)["blur"] == OK and "~0.7 px per exposure" in slow[0].text
    assert "blur" not in _levels(coach_lines(MotionCoverage(3000, 25.0, 76.0, 90.0), None, recording=False,
                                             blur_px=3.0))  # fmt: skip


def test_window_stats_and_stream_row() -> None:
    stamp = (np.arange(101) * 2_000_000).astype(np.int64)  # 500 Hz
    rate, latency = window_stats(stamp + 3_000_000, stamp)
    assert rate == pytest.approx(500.0) and latency == pytest.approx(3.0)
    assert window_stats(np.zeros(0, np.int64), np.zeros(0, np.int64)) == (None, None)
    snap = {"device": "robot", "samples": 10, "dropped_queue_full": 2, "malformed": 1, "driver": {"dropped": 3}}
    row = stream_row("/robot/pose", snap, {"rate_hz": 499.0, "gaps": 4, "max_gap_ms": 6.0}, 500.0)
    assert (row.samples, row.drops, row.gaps, row.rate_hz, row.nominal_rate_hz) == (10, 6, 4, 499.0, 500.0)
    stale = stream_row("/robot/pose", snap, {"rate_hz": 499.0, "age_s": 3.0}, 500.0)
    assert stale.rate_hz is None  # a stream that stopped shows no rate


class _Steps(TickDriver):
    """A tick driver whose pose stamps advance ``step_ns`` per sample, with one gap of ``gap_ns`` at ``gap_at``."""

    def __init__(self, step_ns: int, gap_at: int, gap_ns: int) -> None:
        super().__init__("pose", rate_hz=5000.0)
        self.step_ns, self.gap_at, self.gap_ns = step_ns, gap_at, gap_ns

    def _read(self, timeout_s: float) -> Sample | None:
        s = super()._read(timeout_s)
        if s is None:
            return None
        k = self.emitted - 1
        stamp = 10**18 + k * self.step_ns + (self.gap_ns if k >= self.gap_at else 0)
        return Sample(s.host_ns, stamp, s.device_ns, s.seq, s.kind, s.payload)


def test_live_stream_counts_gaps_and_thins_poses() -> None:
    inner = _Steps(step_ns=2_000_000, gap_at=50, gap_ns=20_000_000)  # 500 Hz stamps, one 22 ms step
    tap = LiveStream(nominal_rate_hz=500.0)
    with inner:
        tap.collect_poses(True)
        for _ in range(200):
            tap.observe(inner.read(1.0))
        live = tap.live()
        t_ns, poses = tap.hand_poses()
    assert tap.samples == 200
    assert live["gaps"] == 1 and live["max_gap_ms"] == pytest.approx(22.0)
    assert live["rate_hz"] == pytest.approx(199 / (0.398 + 0.020), rel=1e-6)
    # kept at most every 10 ms: (398 + 20) ms of stamps -> about 42 poses
    assert 38 <= len(t_ns) <= 44 and np.all(np.diff(t_ns) >= 10_000_000)
    assert poses.shape == (len(t_ns), 4, 4)
    tap.reset_window()
    assert tap.live()["gaps"] == 0 and tap.live()["rate_hz"] is None


def test_recording_path_never_reuses_a_name(tmp_path: Path) -> None:
    first = recording_path(tmp_path, "sim")
    first.write_bytes(b"")
    second = recording_path(tmp_path, "sim")
    assert second != first and second.name.startswith(first.stem)


# -- the session against in-test drivers ----------------------------------------------------------------------------
class _Pluggable(TickDriver):
    """A tick driver that fails with an I/O error once ``unplugged`` is set (and on every read after that).

    It reads in a device process of its own (forked): ``unplugged`` is a process-shared event."""

    name = "tick"

    def __init__(self, kind: str = "pose", rate_hz: float = 200.0) -> None:
        super().__init__(kind, rate_hz=rate_hz)
        self.unplugged = multiprocessing.get_context("fork").Event()

    def _read(self, timeout_s: float) -> Sample | None:
        if self.unplugged.is_set():
            raise DriverIOError("tick: cable pulled (read returned EIO)")
        return super()._read(timeout_s)


def _fake_station(config: StationConfig) -> tuple[Station, _Pluggable]:
    hand = _Pluggable("pose", 200.0)
    eye = TickDriver("image", rate_hz=30.0)
    return Station(config, [robot(hand), camera(eye)], {}), hand


def test_session_device_failure_stops_the_recording_and_keeps_the_file(tmp_path: Path) -> None:
    station, hand = _fake_station(load_config(SIM_CONFIG))
    events: list[Any] = []
    session = CaptureSession(station, events.append)
    thread = threading.Thread(target=session.run, name="test-session")
    thread.start()
    try:
        wait_until(lambda: session.mode == "preview" and session.snapshot().get("/robot/pose", {}).get("samples", 0)
                   > 20, 10.0, "the preview")  # fmt: skip
        path = tmp_path / "run.mcap"
        session.start_recording(path)
        wait_until(lambda: session.mode == "recording" and session.snapshot()["/robot/pose"]["samples"] > 100, 10.0,
                   "the recording")  # fmt: skip
        hand.unplugged.set()
        wait_until(lambda: any(isinstance(e, RecordingFinished) for e in events), 10.0, "the end of the recording")
    finally:
        session.shutdown()
        thread.join(10.0)
    assert not thread.is_alive() and session.mode == "closed"
    started = [e for e in events if isinstance(e, RecorderStarted)]
    assert started[0].mode == "preview" and started[1] == RecorderStarted("recording", path)
    finished = next(e for e in events if isinstance(e, RecordingFinished))
    assert finished.kept and finished.path == path
    assert finished.error is not None and "device 'robot' (tick) failed: tick: cable pulled" in finished.error
    rec = open_recording(path)  # finalised, readable without --recover
    poses = rec.read_pose_stream("/robot/pose")
    assert len(poses.t_ns) > 100
    t_ns, _ = session.taps["/robot/pose"].hand_poses()
    assert len(t_ns) > 0  # the coach kept (thinned) poses of the recording


def test_the_calibration_process_imports_its_modules_before_it_lowers_its_priority() -> None:
    import inspect
    import re

    from station.tui import background, outcome

    imported = re.findall(r"^ +from (\S+) import", inspect.getsource(outcome.calibrate_and_report), re.MULTILINE)
    assert tuple(imported) == outcome.SERVICE_MODULES
    child = inspect.getsource(background._child)
    assert child.index("load_modules()") < child.index("_lower_priority(nice)")
    warm = inspect.getsource(background._warm_child)  # beside a recording: its imports in a thread niced first
    assert "_load_modules_niced(nice)" in warm and "load_modules()" not in warm
    niced = inspect.getsource(background._load_modules_niced)
    assert niced.index("_lower_priority(nice)") < niced.index("load_modules()")


# -- the app --------------------------------------------------------------------------------------------------------
def _until(pilot: Any, cond: Callable[[], bool], timeout_s: float, what: str) -> Awaitable[None]:
    """:func:`tests.waiting.wait_until_async` with the pilot's pause: the app runs while the test waits."""
    return wait_until_async(pilot.pause, cond, timeout_s, what)


def _rows(app: StationApp) -> list[Any]:
    return list(getattr(app.query_one("#streams", StreamPanel), "rows", []))


@pytest.mark.slow
def test_app_guided_capture_on_the_simulated_station(tmp_path: Path) -> None:
    config = load_config(SIM_CONFIG, LIGHT)
    app = StationApp(config, tmp_path, processes=1)

    async def scenario() -> None:
        async with app.run_test(size=(160, 48)) as pilot:
            await _until(pilot, lambda: len(_rows(app)) == 2 and all((r.rate_hz or 0) > 0 for r in _rows(app)),
                         30.0, "live rates in the preview")  # fmt: skip
            assert {r.topic for r in _rows(app)} == {"/robot/pose", "/camera/image"}
            await pilot.press("r")
            session = app.session
            assert session is not None
            await _until(pilot, lambda: session.mode == "recording", 10.0, "the recording to start")
            panel = app.query_one("#coach", CoachPanel)
            await _until(pilot, lambda: panel.motion is not None and panel.motion.duration_s >= 4.0, 20.0,
                         "4 s of hand poses")  # fmt: skip
            coach = app.query_one("#coach", CoachPanel).plain
            assert "rotation axes spread" in coach and "duration" in coach
            await pilot.press("r")
            await _until(pilot, lambda: app.last_recording is not None, 15.0, "the recording to be finalised")
            path = app.last_recording
            assert path is not None and path.parent == tmp_path and path.suffix == ".mcap"
            rec = open_recording(path)
            assert len(rec.read_pose_stream("/robot/pose").t_ns) > 300  # 125 Hz for about 4 s
            await pilot.press("c")
            worker = app._jobs["calibrate"]
            # CPU, not wall time (tests/station/support/calibration_worker.py): 2.4-3.5 s refused, 10.4 s
            # calibrated (2-3 s of it the process's start-up, ~5 s the report's figures); at load 11 the
            # calibrated case took 132 s for the whole test, and the 45 s wall-time wait failed at load 8-14
            await wait_for_calibration(pilot, worker, cpu_budget_s=30.0)
            await _until(pilot, lambda: not app.query_one("#result", ResultPanel).plain.startswith("calibrating "),
                         10.0, "the result on screen")  # fmt: skip
            # 4 s of live motion may or may not calibrate: what each outcome shows is tested on recordings that
            # decide it (test_app_shows_the_calibration_of_a_recording, test_app_shows_a_refused_calibration)
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")
        assert app.return_code == 0
        assert app.session is not None and app.session.mode == "closed"

    asyncio.run(scenario())


def _calibrate_in_app(
    tmp_path: Path, recording: Path, size: tuple[int, int] = (160, 48)
) -> tuple[StationApp, str, str]:
    """Open the app on the fake station, calibrate ``recording`` as if just recorded (``c``), quit; the app, the
    text of its result panel and the screen as the result arrived."""
    from tests.station.support.tui_screens import screen_text

    config = load_config(SIM_CONFIG)
    station, _ = _fake_station(config)
    app = StationApp(config, tmp_path, processes=1, station_factory=lambda c: station)
    shown: list[str] = []

    async def scenario() -> None:
        async with app.run_test(size=size) as pilot:
            await _until(pilot, lambda: app.session is not None and app.session.mode == "preview", 10.0, "preview")
            app.last_recording = recording
            await pilot.press("c")
            worker = app._jobs["calibrate"]
            await wait_for_calibration(pilot, worker, cpu_budget_s=30.0)  # the 8 s good recording: 10.1 s of CPU
            await _until(pilot, lambda: not app.query_one("#result", ResultPanel).plain.startswith("calibrating "),
                         10.0, "the result on screen")  # fmt: skip
            shown.append(app.query_one("#result", ResultPanel).plain)
            if app.outcome is not None and app.outcome.headline:  # the whole headline scrolled into view
                last = app.outcome.headline[-1].split()[:4]

                def on_screen() -> bool:
                    return any(all(w in line for w in last) for line in screen_text(app).splitlines())

                await _until(pilot, on_screen, 10.0, "the result on screen")
            shown.append(screen_text(app))
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    asyncio.run(scenario())
    return app, shown[0], shown[1]


@pytest.mark.slow
def test_app_shows_the_calibration_of_a_recording(good_recording: tuple[Path, World], tmp_path: Path) -> None:
    path, _ = good_recording
    app, shown, screen = _calibrate_in_app(tmp_path, path, size=(80, 24))
    assert "time offset" in shown, shown
    # at 80x24, as the result arrives and nobody scrolls: the verdict, X, the offset, their sigmas, the truth errors
    lines = screen.splitlines()
    assert len(lines) == 24 and all(len(line) <= 80 for line in lines)
    assert any("verdict" in line and "OK" in line for line in lines), screen
    assert any(" t [" in line and "mm" in line and "±" in line for line in lines), screen
    assert any(" r [" in line and "deg" in line and "±" in line for line in lines), screen
    assert any("offset" in line and "ms ±" in line for line in lines), screen
    assert any("vs truth" in line and "error" in line for line in lines), screen
    assert app.outcome is not None and app.outcome.problems == ()
    assert app.outcome.report is not None and app.outcome.report.is_file()
    assert app.outcome.report.parent == tmp_path / f"report-{path.stem}"
    assert "against the recording's ground truth" in shown  # a simulated recording has the truth


@pytest.mark.slow
def test_app_shows_a_refused_calibration(tmp_path: Path) -> None:
    path = tmp_path / "still.mcap"
    write_synthetic_recording(path, World(tilt_rad=0.0, roll_rad=0.0, standoff_amplitude_m=0.0, wobble_m=0.0))
    app, shown, _ = _calibrate_in_app(tmp_path, path)
    assert shown.startswith("CALIBRATION REFUSED: /robot/pose: angular speed std 0.0000 rad/s"), shown
    assert "the streams barely move" in shown and "record again" in shown
    assert app.outcome is None
    assert any("calibration of still.mcap" in e for e in app.errors)


def test_app_shows_a_device_failure_and_keeps_the_file(tmp_path: Path) -> None:
    config = load_config(SIM_CONFIG)
    station, hand = _fake_station(config)
    app = StationApp(config, tmp_path, processes=1, station_factory=lambda c: station)

    async def scenario() -> None:
        async with app.run_test(size=(160, 48)) as pilot:
            await _until(pilot, lambda: app.session is not None and app.session.mode == "preview", 10.0, "preview")
            await pilot.press("c")  # nothing recorded yet: a warning, no worker
            assert "calibrate" not in app._jobs
            await pilot.press("r")
            session = app.session
            assert session is not None
            # unplug only once the recording recorder has received robot samples (it replaces the preview's)
            await _until(pilot, lambda: session.mode == "recording"
                         and session.snapshot().get("/robot/pose", {}).get("samples", 0) > 20, 10.0, "rec")  # fmt: skip
            hand.unplugged.set()
            await _until(pilot, lambda: app.last_recording is not None, 10.0, "the recording to end")
            await _until(pilot, lambda: any("recording stopped" in e for e in app.errors), 5.0, "the error")
            error = next(e for e in app.errors if "recording stopped" in e)
            assert "device 'robot' (tick) failed" in error and "kept" in error
            # the error panel shows it (one line per error)
            assert app.query_one("#errors").has_class("shown")
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    asyncio.run(scenario())
    assert app.last_recording is not None
    rec = open_recording(app.last_recording)  # finalised: no recovery needed
    stats = rec.stats()
    # every sample the recorder received before the failure is in the file
    assert stats is not None and stats["/robot/pose"]["received"] > 20
    robot_stats = stats["/robot/pose"]
    assert rec.topics["/robot/pose"].count == robot_stats["received"] - robot_stats["dropped_queue_full"]


# -- the hand-held guide (a tracked marker: ndi_serial) ------------------------------------------------------------
def test_coach_shows_the_next_rotation_while_recording_only() -> None:
    motion = MotionCoverage(500, 8.0, 3.2, 45.0)
    nxt = "next: turn about hand +x by 25 deg and back (rotation weakest; predicted 9.1 -> 3.2 of the target)"
    lines = coach_lines(motion, None, recording=True, next_rotation=nxt)
    assert [line.label for line in lines][-2:] == ["next", "verdict"] and lines[-2].text == nxt
    assert "next" not in [line.label for line in coach_lines(motion, None, recording=False, next_rotation=nxt)]


def test_hand_held_next_rotation_asks_for_another_axis_than_the_one_turned_about() -> None:
    t = np.linspace(0.0, 10.0, 1000)
    rv = np.zeros((len(t), 3))
    rv[:, 2] = np.deg2rad(20.0) * np.sin(2 * np.pi * 0.3 * t)  # about the hand's z only
    t_ns, poses = _trajectory(rv)
    text = hand_held_next_rotation(t_ns, poses)
    assert text is not None and text.startswith("next: turn about hand ")
    axis = text.removeprefix("next: turn about hand ").split(" by ")[0].split()
    assert axis != ["+z"] and axis != ["-z"], text  # not more of the same
    assert hand_held_next_rotation(t_ns[:5], poses[:5]) is None  # too few poses


class _TurningHand(TickDriver):
    """A tick pose driver whose orientation swings about its z axis (one axis only: the guide asks for others)."""

    def _read(self, timeout_s: float) -> Sample | None:
        sample = super()._read(timeout_s)
        if sample is None:
            return None
        k = sample.payload.extra["k"]
        angle = np.deg2rad(20.0) * np.sin(2 * np.pi * 0.3 * k / self.rate_hz)
        quat = tuple(float(q) for q in Rotation.from_rotvec([0.0, 0.0, angle]).as_quat())
        return dataclasses.replace(sample, payload=dataclasses.replace(sample.payload, quat_xyzw=quat))


def test_app_coach_guides_a_hand_held_marker_while_recording(tmp_path: Path) -> None:
    """sim_ndi.toml's hand is an ndi_serial tracker: while recording, the coach shows the next rotation."""
    config = load_config(ROOT / "station" / "configs" / "sim_ndi.toml")
    assert config.device("hand").driver == "ndi_serial"
    station = Station(config, [robot(_TurningHand("pose", rate_hz=100.0)), camera(TickDriver("image", 30.0))], {})
    app = StationApp(config, tmp_path, processes=1, station_factory=lambda c: station)
    seen: list[str] = []

    async def scenario() -> None:
        async with app.run_test(size=(100, 30)) as pilot:
            await _until(pilot, lambda: app.session is not None and app.session.mode == "preview", 10.0, "preview")
            assert "next:" not in app.query_one("#coach", CoachPanel).plain  # not before recording
            await pilot.press("r")
            await _until(pilot, lambda: "next: turn about hand" in app.query_one("#coach", CoachPanel).plain, 30.0,
                         "the next rotation in the coach")  # fmt: skip
            seen.append(app.query_one("#coach", CoachPanel).plain)
            await pilot.press("r")
            await _until(pilot, lambda: app.last_recording is not None, 15.0, "the recording to be finalised")
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 20.0, "the app to quit")

    asyncio.run(scenario())
    assert "deg and back" in seen[0], seen[0]
