"""The hand's device clock fitted over the whole recording (station.recording.clock) when a recording is read for a
calibration: the stamps, the ground truth measured on them, the result JSON, and ``--recorded-stamps``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from calib.simulation import World
from drivers.clock import MAX_DRIFT, fit_device_clock
from station import cli
from station.errors import ConfigError, RecordingFormatError
from station.recording.clock import RecordedClock, fit_recorded_clock, fitted_pose_stream
from station.recording.reader import open_recording
from station.recording.topics import ROBOT_POSE
from station.recording.truth import recorded_truth
from station.sources import open_inputs
from tests.station.support.synthetic_recording import DEFAULT_TIME_OFFSET_S, write_synthetic_recording

HAND_RATE_HZ = 100.0
DURATION_S = 8.0
LEAST_DELAY_NS = 200_000


def _loaded_start_delays(rng: np.random.Generator) -> np.ndarray:
    """Each hand sample's delay to the host (ns): at least 0.2 ms, and over the first second a backlog read late by
    a loaded host (3 ms late at first, on time after a second)."""
    n = len(np.arange(0, DURATION_S, 1 / HAND_RATE_HZ))
    delays = LEAST_DELAY_NS + rng.exponential(300_000, n)
    late = int(HAND_RATE_HZ)
    delays[:late] += np.linspace(3_000_000, 0, late)
    return delays.astype(np.int64)


@pytest.fixture(scope="module")
def loaded_start(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """A synthetic recording whose robot clock is recorded (``/robot/raw``) and whose first second reached the host
    late; (path, each hand sample's true time in ns)."""
    world = World.random(np.random.default_rng(41))
    path = tmp_path_factory.mktemp("clock") / "loaded_start.mcap"
    write_synthetic_recording(path, world, duration_s=DURATION_S, hand_rate_hz=HAND_RATE_HZ,
                              hand_delays_ns=_loaded_start_delays(np.random.default_rng(42)))  # fmt: skip
    t0 = world.epoch_ns + 5 * 1_000_000_000
    return path, (t0 + np.arange(0, DURATION_S, 1 / HAND_RATE_HZ) * 1e9).astype(np.int64)


def test_the_hand_is_stamped_from_its_clock_fitted_over_the_whole_recording(
    loaded_start: tuple[Path, np.ndarray],
) -> None:
    path, true_ns = loaded_start
    fitted = open_inputs(path)
    recorded = open_inputs(path, recorded_stamps=True)
    # the online mapping (the recorded stamps) was fooled by the late start: some stamps before the samples were true
    recorded_ms = (recorded.hand.t_ns - true_ns) / 1e6
    assert recorded_ms.min() < -0.1 and recorded.hand_clock is None
    # the whole-recording fit carries the least delay only, from the first sample on
    fitted_ms = (fitted.hand.t_ns - true_ns) / 1e6
    assert np.all(np.abs(fitted_ms - LEAST_DELAY_NS / 1e6) < 0.03), (fitted_ms.min(), fitted_ms.max())
    assert fitted.hand_clock is not None and any("fitted over the whole recording" in n for n in fitted.notes)
    doc = fitted.hand_clock_doc()
    (session,) = doc["sessions"]
    assert doc["stamps"] == "fitted" and doc["topic"] == ROBOT_POSE and doc["min_delay_ns"] == 0
    assert abs(session["drift_ppm"]) < 10 and session["samples"] == len(true_ns)
    assert 0 < session["delay_us"]["median"] < session["delay_us"]["p95"] < session["delay_us"]["max"]
    assert doc["recorded_minus_fitted_us"]["max_abs"] > 100  # how far the online stamps were off
    assert recorded.hand_clock_doc() == {"stamps": "recorded", "why": "--recorded-stamps"}
    # the recording's reader gives the same fitted stamps; the file's own are untouched
    rec = open_recording(path)
    np.testing.assert_array_equal(fitted_pose_stream(rec, ROBOT_POSE).t_ns, fitted.hand.t_ns)
    np.testing.assert_array_equal(rec.read_pose_stream(ROBOT_POSE).t_ns, recorded.hand.t_ns)


def test_the_truth_is_measured_on_the_stamps_the_calibration_uses(loaded_start: tuple[Path, np.ndarray]) -> None:
    path, true_ns = loaded_start
    rec = open_recording(path)
    fitted, recorded = recorded_truth(rec), recorded_truth(rec, stamps="recorded")
    assert fitted is not None and recorded is not None
    assert fitted.values["hand_stamps"] == "fitted" and recorded.values["hand_stamps"] == "recorded"
    # e_h: the median error of the hand stamps the calibration reads, each way
    for truth, stamps in ((fitted, open_inputs(path).hand.t_ns), (recorded, rec.read_pose_stream(ROBOT_POSE).t_ns)):
        e_h = float(np.median(stamps - true_ns)) / 1e9
        assert truth.values["hand_stamp_error_s"] == pytest.approx(e_h, abs=1e-9)
        assert truth.time_offset_s == pytest.approx(e_h + DEFAULT_TIME_OFFSET_S, abs=1e-9)
    assert fitted.values["hand_stamp_error_recorded_s"] == recorded.values["hand_stamp_error_s"]
    for flag, truth in ((False, fitted), (True, recorded)):  # the calibration's inputs carry the same truth
        given = open_inputs(path, recorded_stamps=flag).truth
        assert given is not None and given.values["hand_stamps"] == truth.values["hand_stamps"]
        assert given.time_offset_s == truth.time_offset_s


def test_the_result_json_says_which_mapping_was_used(
    loaded_start: tuple[Path, np.ndarray], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = loaded_start
    out = tmp_path / "result.json"
    assert cli.main(["calibrate", str(path), "--out", str(out), "--refine", "poses"]) == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    clock = doc["recording"]["hand_clock"]
    assert clock["stamps"] == "fitted" and len(clock["sessions"]) == 1
    assert {"offset_s", "drift_ppm", "delay_us"} <= set(clock["sessions"][0])
    assert "fitted over the whole recording" in capsys.readouterr().out
    # the flag calibrates with the recorded stamps, and says so
    argv = ["calibrate", str(path), "--out", str(out), "--overwrite", "--refine", "poses", "--recorded-stamps"]
    assert cli.main(argv) == 0, capsys.readouterr().err
    recorded = json.loads(out.read_text())
    assert recorded["recording"]["hand_clock"] == {"stamps": "recorded", "why": "--recorded-stamps"}
    assert recorded["time_offset_s"] != doc["time_offset_s"]


def test_files_without_a_device_clock_keep_their_stamps(good_recording: tuple[Path, World]) -> None:
    path, _ = good_recording
    inputs = open_inputs(path)
    assert inputs.hand_clock is None and inputs.hand_clock_doc()["stamps"] == "recorded"
    assert "no clock fit" in inputs.hand_clock_doc()["why"]
    assert fit_recorded_clock(open_recording(path), ROBOT_POSE) is None
    np.testing.assert_array_equal(inputs.hand.t_ns, open_inputs(path, recorded_stamps=True).hand.t_ns)


def test_recorded_stamps_with_receive_times_is_refused(good_recording: tuple[Path, World]) -> None:
    with pytest.raises(ConfigError, match=r"--recorded-stamps .* no meaning with --stamp log"):
        open_inputs(good_recording[0], stamps="log", recorded_stamps=True)


def test_a_drift_held_at_the_limit_is_said_in_the_notes() -> None:
    # 2.5 s whose least delay fell by 2 ms (-800 ppm of apparent drift): held at the limit, and the line says so
    device_ns = np.arange(625, dtype=np.int64) * 4_000_000
    host_ns = device_ns + 3600 * 10**9 + np.linspace(2_000_000, 0, 625).astype(np.int64)
    fit = fit_device_clock(device_ns, host_ns)
    clock = RecordedClock(ROBOT_POSE, "ur_rtde", fit, host_ns, fit.stamp_ns, device_ns, host_ns)
    assert f"{-MAX_DRIFT * 1e6:+.2f} ppm (held at the 200 ppm limit)" in clock.summary()
    quiet = fit_device_clock(device_ns, device_ns + 3600 * 10**9)
    assert "held" not in RecordedClock(ROBOT_POSE, "ur_rtde", quiet, host_ns, quiet.stamp_ns, device_ns,
                                       host_ns).summary()  # fmt: skip


def test_a_clock_mapping_without_a_whole_delay_is_one_line(tmp_path: Path) -> None:
    from station.recording.topics import META_STATION, raw_topic_of
    from station.recording.writer import RecordingWriter

    # a file whose device's min_delay_ns is a string: a clear error (int() of it was a ValueError's traceback)
    path = tmp_path / "bad.mcap"
    writer = RecordingWriter(path)
    mapping = {"method": "min_delay_envelope", "min_delay_ns": "2 ms"}
    writer.write_metadata(
        META_STATION, {"devices": [{"topic": ROBOT_POSE, "driver": "ur_rtde", "clock_mapping": mapping}]}
    )
    for k in range(3):
        writer.write_raw(raw_topic_of(ROBOT_POSE), 10**9 + k * 10**7, 10**9 + k * 10**7, k * 10**7, k, {})
    writer.finish()
    with pytest.raises(RecordingFormatError, match=r"min_delay_ns '2 ms' \(need whole ns\)"):
        fit_recorded_clock(open_recording(path), ROBOT_POSE)


def test_the_raw_clock_is_read_once_for_the_fit_and_the_truth(
    loaded_start: tuple[Path, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    from station.recording import reader

    path, _ = loaded_start
    expected = open_inputs(path)
    reads: list[str] = []
    raw_clock_rows = reader.raw_clock_rows

    def counted(topic: str, messages: object) -> object:
        reads.append(topic)
        return raw_clock_rows(topic, messages)  # type: ignore[arg-type]

    monkeypatch.setattr(reader, "raw_clock_rows", counted)
    inputs = open_inputs(path)
    assert reads == ["/robot/raw"]  # the clock fit and the ground truth share one decoding of the raw samples
    assert inputs.hand_clock is not None and inputs.truth is not None
    assert expected.truth is not None and np.array_equal(inputs.hand.t_ns, expected.hand.t_ns)
    assert inputs.truth.time_offset_s == expected.truth.time_offset_s and inputs.truth.values == expected.truth.values
    rec = open_recording(path)
    table = rec.raw_clock_table("/robot/raw")
    assert np.array_equal(rec.device_clock(ROBOT_POSE), table[:, 2:4]) and table.shape[1] == 4


@pytest.mark.parametrize("repeated_log", [False, True])
def test_a_sample_takes_the_fitted_stamp_of_its_raw_sample_or_keeps_its_own(repeated_log: bool) -> None:
    """By log time and recorded stamp: raw samples out of order, samples without a raw one, and raw samples that
    share a log time (then matched one by one)."""
    device_ns = np.arange(6, dtype=np.int64) * 4_000_000
    log_ns = device_ns + 10**12
    recorded = log_ns - 1_000
    if repeated_log:
        log_ns[4] = log_ns[3]  # two raw samples received at once: distinct recorded stamps
    fit = fit_device_clock(device_ns, log_ns)
    fitted = fit.stamp_ns + 7
    clock = RecordedClock(ROBOT_POSE, "ur_rtde", fit, log_ns[::-1].copy(), recorded[::-1].copy(), device_ns, log_ns)
    clock = RecordedClock(ROBOT_POSE, "ur_rtde", dataclasses.replace(fit, stamp_ns=fitted[::-1].copy()),
                          clock.log_ns, clock.recorded_ns, device_ns, log_ns)  # fmt: skip
    queries_log = np.array([log_ns[2], log_ns[0], log_ns[5] + 1, log_ns[4], log_ns[3]])
    queries_stamp = np.array([recorded[2], recorded[0], recorded[5], recorded[4], recorded[1]])
    t_ns, missing = clock.restamp(queries_log, queries_stamp)
    # (log[3], recorded[1]) has no raw sample (wrong stamp for its log time); log[5] + 1 neither
    np.testing.assert_array_equal(t_ns, [fitted[2], fitted[0], recorded[5], fitted[4], recorded[1]])
    assert missing == 2 and t_ns.dtype == np.int64
