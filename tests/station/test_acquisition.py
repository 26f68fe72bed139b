"""Acquisition in processes of their own: the channel loses nothing until it is full (then counts), a recording
takes every sample from the moment it was asked for without reopening a device and the streams go on after it,
device processes die with a killed parent, and the calibration runs niced in a process of its own."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import station.capture.acquisition as acquisition
from benchmarks.support import descendants
from calib.simulation import World
from drivers.base import Sample
from station.capture.acquisition import Acquisition
from station.capture.session import CaptureSession, RecordingFinished
from station.config import load_config
from station.devices import Station
from station.errors import StationError
from station.recording.reader import open_recording
from station.tui.background import WarmCalibration, calibrate_in_background
from tests.processes import PROJECT_ROOT, process_gone, process_refs
from tests.station.support.recorder_process import start_recorder
from tests.station.support.tick_devices import TickDriver, camera, robot
from tests.waiting import wait_until

SIM_CONFIG = PROJECT_ROOT / "station" / "configs" / "sim.toml"


class _ListSink:
    """Keeps what it is handed; ``stall_s``: sleep that long on the first sample (a consumer that is away)."""

    def __init__(self, stall_s: float = 0.0) -> None:
        self.samples: list[Sample] = []
        self.failures: list[str] = []
        self.stall_s = stall_s

    def put_sample(self, topic: str, sample: Sample) -> None:
        if self.stall_s and not self.samples:
            time.sleep(self.stall_s)
        self.samples.append(sample)

    def device_failed(self, topic: str, message: str) -> None:
        self.failures.append(message)


def test_the_channel_hands_over_every_sample_in_order() -> None:
    spec = robot(TickDriver("pose", rate_hz=2000.0), rate=2000.0)
    sink = _ListSink()
    with Acquisition([spec]).start() as acq:
        acq.subscribe(sink, 0)  # from the first sample on
        wait_until(lambda: len(sink.samples) >= 3000, 20.0, "3000 samples")
        pid = acq.pids()["/robot/pose"]
        assert pid != os.getpid() and not process_gone(pid)
    seq = np.array([s.seq for s in sink.samples])
    assert seq[0] == 0 and np.all(np.diff(seq) == 1), "a sample was lost or reordered in the channel"
    remote = acq.streams[0].driver
    assert remote.stats.samples >= len(seq) and remote.describe()["driver"] == "tick"
    assert process_gone(pid)


def test_a_full_channel_drops_and_counts(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(acquisition, "CHANNEL_S", 0.0)  # the smallest outbox: 64 samples
    spec = robot(TickDriver("pose", rate_hz=2000.0), rate=2000.0)
    sink = _ListSink(stall_s=1.5)  # away for 3000 samples: pipe and outbox overflow
    with Acquisition([spec]).start() as acq:
        acq.subscribe(sink, 0)
        remote = acq.streams[0].driver
        wait_until(lambda: len(sink.samples) > 3500, 20.0, "the consumer to catch up")
        wait_until(lambda: remote.stats.as_dict().get("samples", 0) > 3500, 5.0, "the child's statistics")
    dropped = _dropped(acq)
    seq = np.array([s.seq for s in sink.samples])
    missing = int(seq[-1] - seq[0] + 1 - len(seq))
    assert dropped > 0 and missing == dropped, (dropped, missing)
    assert np.all(np.diff(seq) > 0)  # what arrives is in order


def _dropped(acq: Acquisition) -> int:
    channel = acq.channels["/robot/pose"]
    return int(channel.dropped_channel)


def _station() -> Station:
    streams = [robot(TickDriver("pose", 500.0), 500.0), camera(TickDriver("image", 30.0))]
    return Station(load_config(SIM_CONFIG), streams, {})


def test_a_recording_takes_every_sample_from_the_request_without_reopening(tmp_path: Path) -> None:
    events: list[Any] = []
    session = CaptureSession(_station(), events.append)
    thread = threading.Thread(target=session.run, name="test-session")
    thread.start()
    try:
        wait_until(lambda: session.mode == "preview" and session.taps["/robot/pose"].samples > 200, 20.0, "the preview")
        pids = session.acquisition.pids()
        path = tmp_path / "run.mcap"
        session.start_recording(path)
        wait_until(lambda: session.mode == "recording" and session.snapshot()["/robot/pose"]["samples"] > 200, 20.0,
              "the recording")  # fmt: skip
        requested = session.requested_ns
        assert requested is not None
        preroll = list(session.acquisition.channels["/robot/pose"]._preroll)
        session.stop_recording()
        wait_until(lambda: any(isinstance(e, RecordingFinished) for e in events), 20.0, "the file")
        after = session.taps["/robot/pose"].samples
        wait_until(lambda: session.mode == "preview" and session.taps["/robot/pose"].samples > after + 100, 20.0,
              "the streams to go on after the recording")  # fmt: skip
        assert session.acquisition.pids() == pids  # the same device processes throughout: nothing reopened
    finally:
        session.shutdown()
        thread.join(20.0)
    assert not thread.is_alive()
    finished = next(e for e in events if isinstance(e, RecordingFinished))
    assert finished.error is None and finished.kept
    poses = open_recording(path).read_pose_stream("/robot/pose")
    assert np.all(np.diff(poses.seq) == 1), "a sample of the recording was lost"
    first_seq, first_host = int(poses.seq[0]), int(poses.log_ns[0])
    assert first_seq > 200  # the device was not opened again (its counter would restart at 0)
    assert first_host >= requested
    before = next(s for s in preroll if s.seq == first_seq - 1)  # the sample just before the first recorded one
    assert before.host_ns < requested, "a sample received after the request is missing from the file"


KILL_SCRIPT = """
import sys, threading, time
from station.capture.session import CaptureSession
from station.config import load_config
from station.devices import Station
from tests.station.support.tick_devices import TickDriver, camera, robot
station = Station(load_config(sys.argv[1]), [robot(TickDriver("pose", 500.0), 500.0),
                  camera(TickDriver("image", 30.0))], {})
session = CaptureSession(station, lambda e: None)
threading.Thread(target=session.run, name="session").start()
while session.mode != "preview":
    time.sleep(0.02)
print(" ".join(str(p) for p in session.acquisition.pids().values()), flush=True)
time.sleep(120)
"""


@pytest.mark.realtime
def test_kill_9_of_the_ui_leaves_no_device_process() -> None:
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(SIM_CONFIG)], cwd=PROJECT_ROOT, env=env,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None
        pids = process_refs([int(p) for p in proc.stdout.readline().split()])
        assert len(pids) == 2 and not any(process_gone(p) for p in pids)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10.0)
        if proc.stdout is not None:
            proc.stdout.close()
    wait_until(lambda: all(process_gone(p) for p in pids), 10.0, "the device processes to die with their parent")


def test_calibration_runs_niced_in_a_process_of_its_own(good_recording: tuple[Path, World], tmp_path: Path) -> None:
    path, _ = good_recording
    seen: list[tuple[int, int]] = []

    def progress(stage: str, done: int, total: int) -> None:
        import multiprocessing

        for child in multiprocessing.active_children():
            if child.name == "station-calibration" and child.pid is not None:
                seen.append((child.pid, os.getpriority(os.PRIO_PROCESS, child.pid)))

    outcome = calibrate_in_background(path, tmp_path, processes=1, progress=progress)
    assert outcome.report is not None and outcome.report.is_file()
    assert "time offset" in outcome.summary and "nan" not in outcome.summary.lower()
    assert seen, "no progress came from the calibration process"
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    assert all(pid != os.getpid() and nice >= min(19, mine + 10) for pid, nice in seen), seen


def test_a_calibration_between_recordings_runs_at_the_callers_priority_until_a_recording_starts(
    good_recording: tuple[Path, World], tmp_path: Path
) -> None:
    path, _ = good_recording
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    recording = [False]
    before: list[int] = []
    after: list[int] = []

    def nices() -> list[int]:
        import multiprocessing

        return [os.getpriority(os.PRIO_PROCESS, c.pid) for c in multiprocessing.active_children()
                if c.name == "station-calibration" and c.pid is not None]  # fmt: skip

    def progress(stage: str, done: int, total: int) -> None:
        if not recording[0]:
            before.extend(nices())
            recording[0] = True  # a recording starts while it calibrates

    outcome = calibrate_in_background(path, tmp_path, processes=1, progress=progress,
                                      on_result=lambda _: after.extend(nices()),
                                      recording=lambda: recording[0])  # fmt: skip
    assert outcome.report is not None
    assert before == [mine]  # between recordings: the caller's priority
    assert after and all(n >= min(19, mine + 10) for n in after), after  # lowered once the recording started


def test_a_warm_calibration_process_calibrates_and_shows_the_result_before_its_report(
    good_recording: tuple[Path, World], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    source, _ = good_recording
    path = tmp_path / "rec.mcap"
    warm = WarmCalibration()  # as the TUI starts it with a recording
    assert warm.proc.pid is not None and os.getpriority(os.PRIO_PROCESS, warm.proc.pid) >= 0
    wait_until(warm.poll_ready, 120.0, "the warm process's imports")
    warm.follow(path)  # it reads the recording as it is written (station.recording.follow)
    data = source.read_bytes()
    with open(path, "wb") as f:
        for k in range(4):
            f.write(data[k * len(data) // 4 : (k + 1) * len(data) // 4])
            f.flush()
    workers: set[int] = set()
    nices: list[int] = []

    def progress(stage: str, done: int, total: int) -> None:
        import multiprocessing

        workers.update(c.pid for c in multiprocessing.active_children()
                       if c.name == "station-calibration" and c.pid is not None)  # fmt: skip
        nices.extend(os.getpriority(os.PRIO_PROCESS, pid) for pid in workers)

    early: list[Any] = []
    with caplog.at_level(logging.DEBUG, logger="station.tui.background"):
        outcome = calibrate_in_background(path, tmp_path, processes=1, progress=progress, warm=warm,
                                          on_result=early.append, recording=lambda: False)  # fmt: skip
    assert any(m.startswith("calibration: rec.mcap read while it was written") for m in caplog.messages)
    assert workers == {warm.proc.pid}  # no second process was started
    # its imports ran in a niced thread of their own; no recording runs: it calibrated at the caller's priority
    assert nices == [os.getpriority(os.PRIO_PROCESS, 0)] * len(nices) and nices
    assert warm.proc.exitcode == 0
    assert len(early) == 1 and early[0].report_pending and early[0].report is None
    assert early[0].headline == outcome.headline and early[0].summary == outcome.summary
    assert not outcome.report_pending and outcome.report is not None and outcome.report.is_file()
    assert outcome.result_json is not None and outcome.result_json.is_file()


def test_a_warm_calibration_process_that_is_not_ready_or_unused_is_ended(tmp_path: Path) -> None:
    warm = WarmCalibration()
    # not ready yet (its imports take seconds): ended, and the calibration runs in a process of its own
    with pytest.raises(StationError, match="no recording at"):
        calibrate_in_background(tmp_path / "missing.mcap", tmp_path, processes=1, warm=warm)
    assert warm.taken and warm.proc.exitcode is not None
    unused = WarmCalibration()
    wait_until(unused.poll_ready, 120.0, "the warm process's imports")
    unused.close()  # the app quits without calibrating
    assert unused.proc.exitcode == 0


@pytest.mark.realtime
def test_kill_9_of_station_record_leaves_no_device_process(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    proc = start_recorder(out)
    try:
        # the device processes, the camera's render worker and the fake controller, and data on the disk
        wait_until(lambda: len(descendants(proc.pid)) >= 4 and out.stat().st_size > 100_000, 30.0, "the recording")
        children = process_refs(descendants(proc.pid))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=10)
    wait_until(lambda: all(process_gone(p) for p in children), 10.0, "every child to die with the recorder")
    rec = open_recording(out, recover=True)
    assert rec.topics["/robot/pose"].count > 0 and rec.topics["/camera/image"].count > 0


def test_the_calibration_process_limits_its_threads_whatever_its_caller_set(monkeypatch: pytest.MonkeyPatch) -> None:
    from common.threads import THREAD_VARIABLES

    for name in THREAD_VARIABLES:  # a caller that is not the station command (a script, a benchmark)
        monkeypatch.delenv(name, raising=False)
    warm = WarmCalibration()
    try:
        wait_until(warm.poll_ready, 120.0, "the warm process's imports")
        # numpy, SciPy and OpenCV loaded, no BLAS or OpenMP pool: its only thread waits for a recording
        assert len(os.listdir(f"/proc/{warm.proc.pid}/task")) == 1
    finally:
        warm.close()
