"""The TUI's ``m`` key driver on the simulated UR station (:mod:`station.tui.ur_motion`), without the TUI: the offer,
the run over ur_rtde's real ``RTDEControlInterface`` against the obeying twin, and how it ends."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from station.config import StationConfig, load_config
from station.errors import MotionError
from station.recording.topics import META_STATION
from station.tui.ur_motion import URMotionDriver, station_factory
from tests.station.support.recorder_process import SIM
from tests.waiting import wait_until

pytest.importorskip("rtde_control")


def _config() -> StationConfig:
    # no nominal mount: the driver offers the bootstrap wiggle (planning from a mount takes a minute on a busy machine)
    return load_config(SIM, ['motion.nominal_mount=""', "devices.camera.options.width=320",
                             "devices.camera.options.height=240"])  # fmt: skip


def test_the_bootstrap_offer_runs_on_the_commanded_station_and_completes() -> None:
    config = _config()
    driver = URMotionDriver(config)
    offer = driver.prepare()
    assert offer.kind == "bootstrap" and offer.source == "bootstrap" and offer.predicted is None
    assert offer.duration_s == pytest.approx(float(offer.request.plan.t_s[-1]))
    with station_factory(config) as station:
        run = driver.begin(station, offer)
        motion = station.metadata[META_STATION]["motion"]
        assert motion["plan_id"] == offer.plan_id and motion["source"] == "bootstrap"
        assert run.plan_t is None
        stopped = threading.Event()
        run.start(stopped.set)
        wait_until(lambda: (run.plan_t or 0.0) > 0.5, 120.0, "the motion under way")
        wait_until(stopped.is_set, 120.0, "the motion's end")
        end = run.finish()
        assert end.outcome == "completed", end
        assert end.ended_at_plan_s == pytest.approx(offer.duration_s)
        assert "motion" not in station.metadata[META_STATION]  # the next recording moves nothing
        # the world moved with the commands: the shared pose ring ends where the plan ends
        last = station.ring.poses_at(np.array([2**62]))[0]  # held at the newest record
        assert np.linalg.norm(last[:3, 3] - offer.request.plan.base_T_flanges[-1][:3, 3]) < 1e-3


def test_a_station_not_opened_commanded_is_refused_and_a_cancel_releases_it() -> None:
    from station.devices import open_station

    config = _config()
    driver = URMotionDriver(config)
    offer = driver.prepare()
    with open_station(config) as station:
        with pytest.raises(MotionError, match="not opened commanded"):
            driver.begin(station, offer)
    with station_factory(config) as station:
        run = driver.begin(station, offer)
        run.cancel()
        assert "motion" not in station.metadata[META_STATION]


def test_after_a_completed_bootstrap_the_next_offer_plans_from_its_recording(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The chaining only (calibrating and planning are tested on their own; planning takes a minute here)."""
    from station.motion import request as rq
    from station.tui import ur_motion

    config = _config()
    driver = URMotionDriver(config, duration_s=20.0)
    boot = driver.prepare()
    assert boot.kind == "bootstrap"
    path = tmp_path / "boot.mcap"
    calls: list[tuple[Any, ...]] = []
    monkeypatch.setattr(ur_motion, "bootstrap_rig", lambda p: calls.append(("rig", p)) or "RIG")

    def planned(config: Any, duration_s: Any, mode: str, rig: Any, source: str) -> Any:
        calls.append(("plan", duration_s, mode, rig, source))
        return dataclasses.replace(boot.request, kind="excitation", source=source)

    monkeypatch.setattr(rq, "planned_request", planned)
    driver.recorded(boot, path)
    offer = driver.prepare()
    assert calls == [("rig", path), ("plan", 20.0, "servoL", "RIG", "auto (after the bootstrap boot.mcap)")]
    assert offer.kind == "excitation" and offer.source == "auto (after the bootstrap boot.mcap)"
    assert driver.prepare().kind == "bootstrap"  # the bootstrap recording is used once
    driver.recorded(offer, path)  # a completed plan is no bootstrap
    assert driver.bootstrap is None


def test_only_a_bootstrap_recording_becomes_the_rig(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The chain bootstrap -> calibrate -> plan (the rig's calibration and the planner stubbed: the wiring only)."""
    from station.motion import request as rq
    from station.tui import ur_motion as drv

    config = _config()
    driver = URMotionDriver(config)
    boot = driver.prepare()
    assert boot.source == "bootstrap"
    driver.recorded(dataclasses.replace(boot, source="plan file x.json"), tmp_path / "other.mcap")
    assert driver.bootstrap is None  # only a bootstrap's recording becomes the rig
    rigs: list[Path] = []
    planned: list[tuple[Any, str]] = []
    monkeypatch.setattr(drv, "bootstrap_rig", lambda path: rigs.append(path) or "the rig")
    monkeypatch.setattr(rq, "planned_request", lambda c, d, m, rig, source: planned.append((rig, source))
                        or dataclasses.replace(boot.request, source=source, kind="excitation"))  # fmt: skip
    driver.recorded(boot, tmp_path / "boot.mcap")
    offer = driver.prepare()
    assert rigs == [tmp_path / "boot.mcap"] and planned == [("the rig", "auto (after the bootstrap boot.mcap)")]
    assert offer.kind == "excitation" and offer.source == "auto (after the bootstrap boot.mcap)"
