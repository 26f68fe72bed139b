"""The TUI's ``m`` key on the simulated station opened commanded (``station tui --motion``): the planner's plan,
confirmed, executed by the real ur_rtde ``RTDEControlInterface`` on the obeying UR twin while the app records, the
camera rendering the robot's actual pose; aborted by a key (the robot at rest within the stopping distance), or
completed and calibrated with the achieved one-sigmas beside the predicted ones."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from station.config import load_config
from station.recording.reader import open_recording
from station.tui.app import StationApp
from station.tui.motion import ConfirmMotionScreen, MotionRunningScreen
from station.tui.ur_motion import URMotionDriver, station_factory
from station.tui.widgets import ResultPanel
from tests.station.support.calibration_worker import wait_for_calibration
from tests.station.support.tui_screens import screen_text
from tests.station.test_tui import LIGHT, SIM_CONFIG, _until

pytest.importorskip("rtde_control")


#: the light camera, but the controller twin and the motion process at the configured SCHED_FIFO priority: with
#: normal scheduling on a loaded machine (load 28 on 2 cores) the twin fell 85-156 mm behind the servo targets and
#: stopped protectively, as a UR would
LIGHT_RT = [item for item in LIGHT if "rt_priority" not in item]
SMALL_CAMERA = ("devices.camera.options.width=320", "devices.camera.options.height=240")
#: the ideal camera (no exposure blur, global shutter): under load the blurred renders of sim.toml's 8 ms rolling
#: shutter came at 1-3 fps during the motion and the calibration saw the board only while the robot stood still
IDEAL_CAMERA = (
    "devices.camera.options.exposure_ms=0",
    'devices.camera.options.shutter="global"',
    "devices.camera.options.line_delay_us=0",
    'devices.camera.options.timestamp="start_of_exposure"',
)


def _app(tmp_path: Path, duration_s: float, camera: tuple[str, ...] = ()) -> StationApp:
    config = load_config(SIM_CONFIG, [*LIGHT_RT, *camera])
    driver = URMotionDriver(config, duration_s=duration_s)
    return StationApp(config, tmp_path, processes=1, station_factory=station_factory, motion=driver)


async def _plan_and_confirm(app: StationApp, pilot: Any, shown: list[str]) -> None:
    await _until(pilot, lambda: app.session is not None and app.session.mode == "preview", 60.0, "the preview")
    await pilot.press("m")
    # planning takes seconds on 2 idle cores, minutes on a loaded machine (38 s for 20 s of plan at load 27)
    await _until(pilot, lambda: isinstance(app.screen, ConfirmMotionScreen) or bool(app.errors), 600.0,
                 "the plan on screen")  # fmt: skip
    assert not app.errors, app.errors
    await _until(pilot, lambda: "y: record and execute" in screen_text(app), 10.0, "the plan drawn")
    shown.append(screen_text(app))
    await pilot.press("y")
    await _until(pilot, lambda: isinstance(app.screen, MotionRunningScreen), 10.0, "the motion screen")


def _moved_mm(path: Path) -> float:
    rec = open_recording(path)
    hand = rec.read_pose_stream(rec.hand_topic)
    p = hand.poses[:, :3, 3]
    return float(np.max(np.linalg.norm(p - p[0], axis=1)) * 1e3)


def test_m_on_the_simulated_station_and_a_key_aborts_it(tmp_path: Path) -> None:
    app = _app(tmp_path, duration_s=10.0)
    shown: list[str] = []

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await _plan_and_confirm(app, pilot, shown)
            screen = app.screen
            assert isinstance(screen, MotionRunningScreen)
            await _until(pilot, lambda: (screen._plan_t() or 0.0) > 2.0, 90.0, "2 s of the plan executed")
            await pilot.press("escape")
            await _until(pilot, lambda: app.motions != {}, 60.0, "the motion's end and the recording's")
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 30.0, "the app to quit")

    asyncio.run(scenario())
    assert "predicted one-sigma" in shown[0] and "t mm" in shown[0] and "y: record and execute" in shown[0]
    [(path, (offer, end))] = app.motions.items()
    assert end.outcome == "aborted", end
    assert end.ended_at_plan_s is not None and 2.0 < end.ended_at_plan_s < offer.duration_s
    assert end.stop_distance_m is not None
    print(
        f"aborted at {end.ended_at_plan_s:.2f} of {offer.duration_s:.1f} s, at rest {end.stop_distance_m * 1e3:.1f} mm "
        f"further (limit {app.config.motion.stopping_distance_m * 1e3:.0f} mm), hand moved {_moved_mm(path):.1f} mm"
    )
    assert 0.0 <= end.stop_distance_m <= app.config.motion.stopping_distance_m
    rec = open_recording(path)
    motion = rec.metadata_json("station")["motion"]
    assert motion["plan_id"] == offer.plan_id and motion["source"] == offer.source
    assert _moved_mm(path) > 5.0  # the recorded hand is the robot that obeyed


@pytest.mark.slow
def test_m_on_the_simulated_station_completes_and_calibrates(tmp_path: Path) -> None:
    # a small ideal camera: at 640x480 on a loaded machine (load 26-28) the camera came at ~9 of 15 fps with 2 s
    # gaps and the calibration was refused ("valid grid samples: hand 2479, eye 0"); at 320x240 it calibrates
    app = _app(tmp_path, duration_s=12.0, camera=(*IDEAL_CAMERA, *SMALL_CAMERA))
    shown: list[str] = []

    async def scenario() -> None:
        async with app.run_test(size=(80, 24)) as pilot:
            await _plan_and_confirm(app, pilot, shown)
            await _until(pilot, lambda: app.motions != {}, 150.0, "the motion's end and the recording's")
            await _until(pilot, lambda: "calibrate" in app._jobs, 10.0, "the calibration after the motion")
            worker = app._jobs["calibrate"]
            # 12 s of 320x240 frames: 11.8 s of CPU, about 80 s of wall time at load 10
            await wait_for_calibration(pilot, worker, cpu_budget_s=40.0)
            await _until(pilot, lambda: not app.query_one("#result", ResultPanel).plain.startswith("calibrating "),
                         10.0, "the result on screen")  # fmt: skip
            await pilot.pause()
            await pilot.pause()
            shown.append(screen_text(app))
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 30.0, "the app to quit")

    asyncio.run(scenario())
    [(path, (offer, end))] = app.motions.items()
    assert end.outcome == "completed", end
    assert _moved_mm(path) > 5.0
    assert open_recording(path).metadata_json("station")["motion"]["plan_id"] == offer.plan_id
    result = shown[1]
    print(
        f"completed {offer.plan_id} ({offer.duration_s:.1f} s), hand moved {_moved_mm(path):.1f} mm; predicted "
        f"{offer.predicted}; achieved {None if app.outcome is None else app.outcome.sigmas}\n{result}"
    )
    # calibrated: the verdict, the motion and predicted beside achieved on the 80x24 screen as the result arrives
    assert app.outcome is not None and app.outcome.path == path, result
    assert app.outcome.sigmas is not None
    lines = result.splitlines()
    assert len(lines) == 24 and any("verdict" in line for line in lines), result
    assert "one-sigma   predicted             achieved" in result, result
    assert f"motion      {offer.plan_id} completed" in result, result
    assert "achieved / predicted: at most" in result, result
