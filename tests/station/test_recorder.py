"""The recorder against small in-test drivers: all samples recorded, drops counted, failures stop it cleanly.

The failure paths run on both sources: the production one (:class:`Acquisition`, each device read in a process of
its own, as ``station record`` and the TUI record) and the in-process reader threads of the tests and a benchmark
mode (:class:`InProcessAcquisition`)."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from station.capture import writer_thread
from station.capture.acquisition import Acquisition
from station.capture.inprocess import InProcessAcquisition
from station.capture.recorder import Recorder, RecordingResult
from station.capture.writer_thread import SPILL_SAMPLES, TimingLog
from station.config import RecorderConfig
from station.devices import StreamSpec
from station.errors import HandEyeError, StationError
from station.recording.inspect import timing_summary
from station.recording.reader import open_recording
from station.recording.topics import CAMERA_IMAGE, ROBOT_POSE
from station.recording.writer import RecordingWriter
from tests.diskfull import DiskFullFile
from tests.station.support.recording_checker import run_checker
from tests.station.support.tick_devices import SilentDriver, TickDriver, camera, robot
from tests.waiting import wait_until

SOURCES = ("acquisition", "inprocess")


def _source(kind: str, streams: Sequence[StreamSpec]) -> Acquisition | InProcessAcquisition:
    """An unstarted source of ``streams``: device processes (``acquisition``) or reader threads (``inprocess``)."""
    return Acquisition(streams) if kind == "acquisition" else InProcessAcquisition(streams)


def _record(
    kind: str,
    streams: Sequence[StreamSpec],
    writer: RecordingWriter,
    duration_s: float,
    config: RecorderConfig | None = None,
) -> RecordingResult:
    """Record ``streams`` from a source of ``kind`` for ``duration_s`` (or until a failure), every sample from the
    first one on (``start_ns=0``: the device processes open before the recorder subscribes; the pre-roll has
    what they sent meanwhile)."""
    return _recorded(kind, streams, writer, duration_s, config)[0]


def _recorded(
    kind: str,
    streams: Sequence[StreamSpec],
    writer: RecordingWriter,
    duration_s: float,
    config: RecorderConfig | None = None,
    recorder: type[Recorder] = Recorder,
) -> tuple[RecordingResult, Recorder]:
    """:func:`_record` with a recorder of type ``recorder``; the result and the recorder."""
    with _source(kind, streams).start() as source:
        rec = recorder(source, writer, config=config, start_ns=0)
        return rec.run(duration_s), rec


def test_records_every_sample_of_every_device(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    hand, eye = TickDriver("pose", 400.0, count=300), TickDriver("image", 30.0, count=20)
    with InProcessAcquisition([robot(hand, 400.0), camera(eye)]).start() as source:
        rec = Recorder(source, RecordingWriter(path), {"station": {"name": "test"}})
        result = rec.run(duration_s=1.2)
    assert result.ok and result.stop_reason == "duration"
    assert hand.closed == 1 and eye.closed == 1
    r = open_recording(path)
    assert r.topics[ROBOT_POSE].count == 300 and r.topics["/robot/raw"].count == 300
    assert r.topics[CAMERA_IMAGE].count == 20 and r.topics["/camera/calibration"].count == 1
    poses = r.read_pose_stream(ROBOT_POSE)
    np.testing.assert_array_equal(poses.seq, np.arange(300))
    np.testing.assert_allclose(poses.poses[:, 0, 3], 0.001 * np.arange(300))
    assert np.all(poses.log_ns - poses.t_ns == 2_000_000)
    stats = r.stats()
    assert stats is not None and stats[ROBOT_POSE]["samples"] == 300 and stats[ROBOT_POSE]["dropped_queue_full"] == 0
    assert stats[ROBOT_POSE]["latency_ms_median"] == pytest.approx(2.0)
    assert r.metadata_json("station")["hand_topic"] == ROBOT_POSE
    assert [d["name"] for d in r.metadata_json("station")["devices"]] == ["robot", "camera"]
    check = run_checker(path)
    assert check.returncode == 0, check.stderr
    assert "file in log_time order: yes" in check.stdout


def test_request_stop_from_another_thread(tmp_path: Path) -> None:
    path = tmp_path / "stop.mcap"
    with InProcessAcquisition([robot(TickDriver())]).start() as source:
        rec = Recorder(source, RecordingWriter(path))

        def stop_once_recording() -> None:
            wait_until(lambda: rec.snapshot()[ROBOT_POSE]["received"] > 10, 30.0, "11 samples received")
            rec.request_stop()

        stopper = threading.Thread(target=stop_once_recording, name="test-stopper")
        stopper.start()
        result = rec.run(duration_s=None)
        stopper.join()
    assert result.ok and result.stop_reason == "stopped"
    assert open_recording(path).topics[ROBOT_POSE].count > 10


@pytest.mark.parametrize("kind", SOURCES)
def test_a_failing_device_stops_everything_and_keeps_the_data(kind: str, tmp_path: Path) -> None:
    path = tmp_path / "fail.mcap"
    eye = TickDriver("image", 30.0)
    result = _record(kind, [robot(TickDriver(fail_after=150)), camera(eye)], RecordingWriter(path), 30.0)
    assert result.stop_reason == "device" and result.duration_s < 10.0
    assert result.error is not None and "device 'robot'" in result.error and "checksum error" in result.error
    assert eye.closed == (1 if kind == "inprocess" else 0)  # a device process closes its own copy
    r = open_recording(path)  # finalised: no recovery needed
    assert r.topics[ROBOT_POSE].count == 150
    assert result.streams[ROBOT_POSE]["samples"] == 150


@pytest.mark.parametrize("kind", SOURCES)
def test_a_silent_device_counts_as_failed(kind: str, tmp_path: Path) -> None:
    writer = RecordingWriter(tmp_path / "silent.mcap")
    result = _record(kind, [robot(SilentDriver())], writer, 30.0, RecorderConfig(stall_timeout_s=0.4))
    assert result.stop_reason == "device" and "device 'robot' sent nothing for" in (result.error or "")
    assert 0.4 < result.duration_s < 10.0
    assert open_recording(tmp_path / "silent.mcap").complete


@pytest.mark.parametrize("kind", SOURCES)
def test_a_device_that_does_not_open_closes_the_others(kind: str) -> None:
    first = TickDriver()
    source = _source(kind, [robot(first), camera(TickDriver("image", fail_open=True))])
    with pytest.raises(HandEyeError, match=r"device 'camera' .* did not open: .*127\.0\.0\.99"):
        source.start()
    if isinstance(source, InProcessAcquisition):
        assert first.closed == 1
    else:  # the robot's process opened its device, was told to stop and said it closed the device
        assert source.channels[ROBOT_POSE].state == "closed" and source.pids() == {}


class SlowWriter(RecordingWriter):
    """A writer that takes 4 ms per pose, so a 1 kHz device overruns a small queue."""

    def write_pose(self, *args: Any, **kwargs: Any) -> None:
        time.sleep(0.004)
        super().write_pose(*args, **kwargs)


@pytest.mark.realtime
@pytest.mark.parametrize("kind", SOURCES)
def test_a_slow_writer_drops_and_counts_but_never_blocks_the_device(kind: str, tmp_path: Path) -> None:
    driver = TickDriver("pose", 1000.0, count=800)
    config = RecorderConfig(queue_size=16)
    result = _record(kind, [robot(driver, 1000.0)], SlowWriter(tmp_path / "slow.mcap"), 1.0, config)
    s = result.streams[ROBOT_POSE]
    if kind == "inprocess":
        assert driver.emitted == 800  # the device thread kept reading at full rate
    assert s["dropped_queue_full"] > 100
    assert s["received"] == 800 and s["samples"] + s["dropped_queue_full"] == 800


class CountingSlowWriter(SlowWriter):
    """A slow writer that counts the poses it wrote."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.poses_written = 0

    def write_pose(self, *args: Any, **kwargs: Any) -> None:
        super().write_pose(*args, **kwargs)
        self.poses_written += 1


class NotesTheFailure(Recorder):
    """Notes how many poses its (counting) writer had written when it was told of a device failure."""

    written_at_failure: int | None = None

    def device_failed(self, topic: str, message: str) -> None:
        if self.written_at_failure is None:
            assert isinstance(self._writer, CountingSlowWriter)
            self.written_at_failure = self._writer.poses_written
        super().device_failed(topic, message)


@pytest.mark.parametrize("kind", SOURCES)
def test_samples_queued_when_a_device_fails_are_all_written(kind: str, tmp_path: Path) -> None:
    path = tmp_path / "queued.mcap"
    writer = CountingSlowWriter(path)
    driver = TickDriver("pose", rate_hz=1000.0, fail_after=300)
    config = RecorderConfig(queue_size=1000)
    result, rec = _recorded(kind, [robot(driver, 1000.0)], writer, 30.0, config, NotesTheFailure)
    assert result.stop_reason == "device" and isinstance(rec, NotesTheFailure)
    written = rec.written_at_failure
    assert written is not None and written < 300  # most were still queued
    s = result.streams[ROBOT_POSE]
    assert s["received"] == 300 and s["dropped_queue_full"] == 0
    r = open_recording(path)  # finalised: no recovery needed
    assert r.topics[ROBOT_POSE].count == 300
    np.testing.assert_array_equal(r.read_pose_stream(ROBOT_POSE).seq, np.arange(300))


@pytest.mark.parametrize("kind", SOURCES)
def test_disk_full_stops_cleanly_and_leaves_a_recoverable_file(kind: str, tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    sink = DiskFullFile(path, limit=60_000)
    writer = RecordingWriter(sink, chunk_size=4096)
    result = _record(kind, [robot(TickDriver("pose", 500.0)), camera(TickDriver("image", 30.0))], writer, 30.0)
    sink.close()
    assert result.stop_reason == "disk" and result.duration_s < 20.0
    assert "disk is full" in (result.error or "") and "--recover" in (result.error or "")
    r = open_recording(path, recover=True)
    assert not r.complete and r.topics[ROBOT_POSE].count > 50
    assert r.calibration_target() is None and r.hand_topic == ROBOT_POSE
    check = run_checker(path, "--recover")
    assert check.returncode == 0, check.stderr


def test_timing_summary_counts_gaps_and_missing_sequence_numbers() -> None:
    stamps = np.arange(0, 100, dtype=np.int64) * 10_000_000  # 100 Hz
    stamps[50:] += 30_000_000  # one 40 ms interval
    seq = np.arange(100)
    seq[70:] += 5
    s = timing_summary(stamps + 1_000_000, stamps, seq, nominal_rate_hz=100.0)
    assert s["gaps"] == 1 and s["max_gap_s"] == pytest.approx(0.04)
    assert s["seq_missing"] == 5 and s["seq_non_increasing"] == 0
    assert s["latency_ms_median"] == pytest.approx(1.0)
    assert s["rate_pct_of_nominal"] == pytest.approx(99 / 1.02, rel=1e-3)  # 99 intervals in 1.02 s, of 100 Hz
    assert timing_summary(stamps[:1], stamps[:1], seq[:1]) == {"samples": 1}


def test_duplicate_devices_are_refused(tmp_path: Path) -> None:
    with pytest.raises(StationError, match="unique"):
        Recorder(
            InProcessAcquisition([robot(TickDriver()), robot(TickDriver())]), RecordingWriter(tmp_path / "dup.mcap")
        )
    with pytest.raises(StationError, match="no devices"):
        Recorder(InProcessAcquisition([]), RecordingWriter(tmp_path / "none.mcap"))


def _times(n: int) -> np.ndarray:
    rng = np.random.default_rng(n)
    host = 1_798_000_000_000_000_000 + np.cumsum(rng.integers(1_900_000, 2_100_000, n))
    return np.stack([host, host - rng.integers(100_000, 300_000, n), np.arange(n) + 7], axis=1)


def test_the_sample_times_of_a_long_recording_go_to_a_temporary_file_not_to_memory() -> None:
    # 24 bytes a sample, kept for the summary: 43 MB an hour of a 500 Hz robot if held in memory
    log = TimingLog("robot")
    table = _times(3 * SPILL_SAMPLES + 5)
    for row in table.tolist():
        log.append(*row)
        assert log.in_memory < SPILL_SAMPLES
    assert len(log) == len(table) and log.in_memory == 5
    for got, want in zip(log.arrays(), table.T, strict=True):
        np.testing.assert_array_equal(got, want)
    log.append(1, 2, 3)  # appends go on after a read
    assert len(log) == len(table) + 1 and log.arrays()[2][-1] == 3


def test_the_summary_of_a_long_recording_reads_its_times_in_blocks() -> None:
    # the summary at the end: the same numbers as from the whole arrays, in memory of a block (loading 10 minutes
    # of a 500 Hz robot whole for it was ~17 MB of the recorder's peak at the end)
    import tracemalloc

    from station.recording.timing_stats import timing_summary_of_blocks

    log = TimingLog("robot")
    table = _times(12 * SPILL_SAMPLES + 11)  # 196 619 samples, 4.7 MB of times
    table[5 * SPILL_SAMPLES :, 1] += 40_000_000  # a gap across blocks
    table[7 * SPILL_SAMPLES - 1, 2] = table[7 * SPILL_SAMPLES - 2, 2]  # a repeated sequence number
    for row in table.tolist():
        log.append(*row)
    whole = timing_summary(table[:, 0], table[:, 1], table[:, 2], 500.0)
    tracemalloc.start()
    try:
        blocks = timing_summary_of_blocks(log.blocks, 500.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert blocks == whole
    assert whole["gaps"] == 1 and whole["seq_non_increasing"] == 1 and whole["samples"] == len(table)
    # timing_summary reads one block itself: the order statistics against numpy's, on the whole arrays
    latency_ms = (table[:, 0] - table[:, 1]) / 1e6
    dt_s = np.diff(table[:, 1]) / 1e9
    assert whole["latency_ms_median"] == round(float(np.median(latency_ms)), 4)
    assert whole["latency_ms_p99"] == round(float(np.percentile(latency_ms, 99)), 4)
    assert whole["median_rate_hz"] == pytest.approx(1.0 / float(np.median(dt_s)), abs=1e-4)
    assert whole["max_gap_s"] == pytest.approx(float(dt_s.max()), abs=1e-6)
    assert peak < table.nbytes / 2, f"{peak / 1e6:.1f} MB to summarise {table.nbytes / 1e6:.1f} MB of times"


def test_sample_times_stay_in_memory_when_no_temporary_file_can_be_written(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def full(*args: Any, **kwargs: Any) -> Any:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writer_thread.tempfile, "TemporaryFile", full)
    log = TimingLog("robot")
    table = _times(2 * SPILL_SAMPLES)
    for row in table.tolist():
        log.append(*row)
    assert log.in_memory == len(table)
    assert sum("cannot keep sample times in a temporary file" in r.message for r in caplog.records) == 1
    np.testing.assert_array_equal(np.stack(log.arrays(), axis=1), table)
