"""Every simulated station in ``station/configs/`` (UR over RTDE, KUKA FRI-like UDP, NDI tracker on a pty) records and
calibrates to its ground truth."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.options import CalibrationOptions
from drivers.kuka_udp import KukaUDPDriver
from station.calibration.calibrate import calibrate_recording
from station.calibration.options import RecordingOptions
from station.capture.inprocess import InProcessAcquisition
from station.capture.recorder import Recorder, RecordingResult
from station.config import load_config
from station.devices import open_station
from station.errors import ConfigError
from station.recording.reader import open_recording
from station.recording.writer import RecordingWriter
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]
SIM_CONFIGS = sorted((ROOT / "station" / "configs").glob("sim*.toml"))
# a small camera; each twin draws a loopback address of its own (the simulated stations' default), so no other
# test's twin is ever met
SMALL = ["devices.camera.options.width=640", "devices.camera.options.height=480"]
MOTION_S = 12.0  # of hand motion seen by the camera: enough rotation about enough axes to calibrate
DEADLINE_S = 180.0
#: the offset search range, as a user who knows the offset is small gives it (``--max-offset``): the twins' offsets
#: are milliseconds, and the simulated orbit repeats itself closely at 2.4 s and 6.5 s, which the default range (half
#: the recording, so ~8.6 s when a camera slowed by a loaded machine makes the recording ~17 s) takes in and refuses
#: as ambiguous (second peak 0.94-0.96 of the first)
SEARCH = RecordingOptions(calibration=CalibrationOptions(max_offset_s=1.0))


def test_there_is_a_simulated_station_per_hand_driver() -> None:
    drivers = {load_config(p).device("hand").driver for p in SIM_CONFIGS}
    assert drivers == {"ur_rtde", "kuka_udp", "ndi_serial"}


def _record_until_enough(config_path: Path, out: Path) -> RecordingResult:
    """Record the station until both streams hold ``MOTION_S`` seconds of samples (deadline ``DEADLINE_S``)."""
    config = load_config(config_path, SMALL)
    with open_station(config) as station, InProcessAcquisition(station.streams).start() as source:
        recorder = Recorder(source, RecordingWriter(out), station.metadata)
        need = {s.topics.main: MOTION_S * (s.nominal_rate_hz or 1.0) * 0.9 for s in station.streams}
        done: list[RecordingResult] = []
        thread = threading.Thread(target=lambda: done.append(recorder.run(None)), name="test-recorder")
        thread.start()

        def enough() -> bool:
            counts = {topic: s["samples"] for topic, s in recorder.snapshot().items()}
            return all(counts[topic] >= n for topic, n in need.items())

        try:  # a recorder that stops by itself ends the wait too: its result says why
            wait_until(lambda: not thread.is_alive() or enough(), DEADLINE_S, f"{MOTION_S} s of samples", poll_s=0.2)
        finally:
            recorder.request_stop()
            thread.join(30.0)
    assert done, "the recorder did not finish"
    result = done[0]
    assert result.ok, result.error
    assert all(result.streams[topic]["samples"] >= n for topic, n in need.items()), (
        f"not enough samples within {DEADLINE_S} s: {result.streams}"
    )
    return result


@pytest.mark.slow
@pytest.mark.parametrize("config_path", SIM_CONFIGS, ids=lambda p: p.name)
def test_simulated_station_records_and_calibrates(config_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    result = _record_until_enough(config_path, out)
    rec = open_recording(out)
    assert rec.complete and rec.hand_topic is not None
    hand = result.streams[rec.hand_topic]
    assert hand["samples"] == rec.topics[rec.hand_topic].count  # what the recorder counted is in the file
    cal = calibrate_recording(out, SEARCH, processes=1)
    truth = cal.truth
    assert truth is not None
    rot_deg = float(np.degrees(se3.rotation_error_rad(cal.calibration.hand_T_eye, truth.hand_T_eye)))
    trans_mm = float(se3.translation_error(cal.calibration.hand_T_eye, truth.hand_T_eye) * 1e3)
    offset_ms = (cal.calibration.time_offset_s - truth.time_offset_s) * 1e3
    # The hand stamps also carry the link's least delay (about 0.1 ms over RTDE, 0.4 ms over UDP, 1.5-2 ms for a
    # TX poll answered over the pty, more on a loaded machine): every hand twin tells how its device times map
    # onto the host clock, so the truth is the measured stamp error, not the configured one.
    assert "hand_stamp_error_nominal_s" in truth.values, sorted(truth.values)
    assert rot_deg < 0.1 and trans_mm < 1.0 and abs(offset_ms) < 1.0, (rot_deg, trans_mm, offset_ms)


@pytest.mark.parametrize("name", ["sim.toml", "sim_kuka.toml"])
def test_two_simulated_stations_run_side_by_side(name: str) -> None:
    # Each twin draws a loopback address of its own: the second station's twin neither fails to bind nor serves
    # the first station's driver (two test suites, or two `station demo`, on one machine).
    config = load_config(ROOT / "station" / "configs" / name, SMALL)
    with open_station(config) as first, open_station(config) as second:
        robots = [next(s.driver for s in station.streams if s.role == "hand") for station in (first, second)]
        with robots[0], robots[1]:
            hosts = [r.local_address[0] if isinstance(r, KukaUDPDriver) else r.host for r in robots]
            assert hosts[0] != hosts[1], hosts
            assert all(robot.read(10.0).seq >= 0 for robot in robots)


@pytest.mark.parametrize(
    ("option", "value"), [("host", "0.0.0.0"), ("peer_host", "192.168.1.2"), ("peer_host", "controller")]
)
def test_the_kuka_twin_and_its_driver_stay_on_loopback(option: str, value: str) -> None:
    config = load_config(ROOT / "station" / "configs" / "sim_kuka.toml", [f"devices.robot.options.{option}={value}"])
    with pytest.raises(ConfigError, match=f"a simulated device needs a loopback (IP )?{option}.*{value}"):
        open_station(config)
