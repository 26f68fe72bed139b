"""Devices that stall, disconnect and come back in the middle of a recording, on the production path: each device
read in a process of its own (``Acquisition``) and written by the ``Recorder`` as ``station record`` does. The other
streams go on, the gap is in the file as a gap, the driver reconnects (or resyncs), and the recording's summary
(``recording_stats``) says so; a device that is gone for good stops the recording with the file complete."""

from __future__ import annotations

import os
import signal
import socket
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.support import descendants
from calib.simulation import World
from common.units import NS_PER_S
from drivers.kuka_udp import KukaUDPDriver
from drivers.ndi_serial import NDISerialDriver
from drivers.sim import free_loopback_address
from drivers.sim.kuka_streamer import KukaStreamer
from drivers.sim.ndi_tracker import NDITracker
from drivers.sim.synthetic_camera import SyntheticCameraDriver
from drivers.sim.ur_controller import Disconnect, FakeURController, Stall
from drivers.ur_rtde import URRTDEDriver
from station.capture.acquisition import Acquisition
from station.capture.recorder import Recorder, RecordingResult
from station.config import RecorderConfig
from station.devices import StreamSpec
from station.recording.reader import open_recording
from station.recording.topics import StreamTopics
from station.recording.writer import RecordingWriter
from tests.station.support.tick_devices import TickDriver, camera, robot
from tests.waiting import wait_until

CAMERA = "/camera/image"
ROBOT = "/robot/pose"


def _record(
    streams: list[StreamSpec],
    path: Path,
    during: Any,
    until: Any,
    timeout_s: float = 30.0,
    forked: Any = None,
    stall_timeout_s: float = 5.0,
) -> RecordingResult:
    """Record ``streams`` into ``path`` from their device processes; ``during(acquisition)`` runs in a thread
    once the recording runs (the fault), the recording stops when ``until(recorder)`` holds (or the deadline).
    ``forked()`` runs once the device processes are forked (a twin started there keeps its socket to itself)."""
    writer = RecordingWriter(path)
    with Acquisition(streams, read_timeout_s=0.25).start() as acq:
        if forked is not None:
            forked()
        recorder = Recorder(acq, writer, config=RecorderConfig(stall_timeout_s=stall_timeout_s))
        result: list[RecordingResult] = []
        runner = threading.Thread(target=lambda: result.append(recorder.run()), name="test-recorder")
        runner.start()
        try:
            wait_until(lambda: all(s["samples"] > 10 for s in recorder.snapshot().values()), 30.0, "every stream")
            during(acq)
            try:
                wait_until(lambda: until(recorder) or not runner.is_alive(), timeout_s, "the fault to pass")
            except AssertionError as exc:
                raise AssertionError(f"{exc}: {recorder.snapshot()}") from None
        finally:
            recorder.request_stop()
            runner.join(30.0)
    assert result, "the recorder did not finish"
    return result[0]


def _summary(path: Path) -> dict[str, Any]:
    rec = open_recording(path)  # complete: finalised, no recovery needed
    stats = rec.stats()
    assert rec.complete and stats is not None and "recording_stats" in rec.metadata
    return stats


def _camera_went_on(path: Path, stats: dict[str, Any], away: str) -> None:
    """The camera (tick driver, 30 Hz) recorded on while the device on ``away`` was gone: over the longest gap of
    ``away`` (host receive times) it kept at least half its frames, and its own longest gap is far shorter."""
    rec = open_recording(path)
    away_ns = rec.read_pose_stream(away).log_ns
    i = int(np.argmax(np.diff(away_ns)))
    gone_from, back_at = int(away_ns[i]), int(away_ns[i + 1])
    frames = np.array([img.log_ns for img in rec.iter_images(CAMERA)], dtype=np.int64)
    during = np.count_nonzero((frames > gone_from) & (frames < back_at))
    gone_s = (back_at - gone_from) / NS_PER_S
    assert during >= 0.5 * 30.0 * gone_s, f"{during} frames while {away} was away for {gone_s:.2f} s"
    assert np.max(np.diff(frames)) / NS_PER_S < 0.5 * gone_s
    assert len(frames) == stats[CAMERA]["samples"] > 30


@pytest.mark.parametrize("client", ["stream", "ur_rtde"])
def test_an_rtde_controller_that_stalls_then_drops_the_connection(tmp_path: Path, client: str) -> None:
    faults = [Stall(at_s=1.5, duration_s=0.8), Disconnect(at_s=3.0)]
    path = tmp_path / "ur.mcap"
    with FakeURController(frequency_hz=500.0, faults=faults).start() as controller:  # its own loopback address
        driver = URRTDEDriver(host=controller.address, frequency=500.0, reconnect_interval_s=0.2, client=client)
        streams = [robot(driver, 500.0), camera(TickDriver("image", 30.0))]

        at_reconnect: list[int] = []

        def back(recorder: Recorder) -> bool:  # a hundred samples after the reconnect
            s = recorder.snapshot()[ROBOT]
            if s["driver"].get("reconnects", 0) >= 1 and not at_reconnect:
                at_reconnect.append(s["samples"])
            return bool(at_reconnect) and s["samples"] > at_reconnect[0] + 100

        result = _record(streams, path, lambda acq: None, back)
    assert result.ok and result.stop_reason == "stopped", result.error
    stats = _summary(path)
    robot_stats = stats[ROBOT]
    assert robot_stats["driver"]["reconnects"] >= 1  # the summary says it reconnected
    assert robot_stats["gaps"] >= 2 and robot_stats["max_gap_s"] > 0.7  # the stall and the reconnect, as gaps
    t = open_recording(path).read_pose_stream(ROBOT).t_ns
    # (not strictly increasing everywhere: a burst read late at the start is mapped to one instant by the clock
    # map, counted as stamp_non_increasing; the calibration's loader drops repeated stamps and says so)
    assert np.count_nonzero(np.diff(t) > 0.5 * NS_PER_S) >= 1
    _camera_went_on(path, stats, ROBOT)


def _free_udp_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def test_a_kuka_stream_that_goes_silent_then_comes_back(tmp_path: Path) -> None:
    driver_host, streamer_host = free_loopback_address(), free_loopback_address()
    driver_port, streamer_port = _free_udp_port(driver_host), _free_udp_port(streamer_host)
    world = World.random(np.random.default_rng(4))

    def pose_at(t_ns: np.ndarray) -> np.ndarray:
        return world.base_T_hand((np.asarray(t_ns, dtype=np.int64) - world.epoch_ns) / NS_PER_S)

    def streamer(first_seq: int) -> KukaStreamer:
        target = (driver_host, driver_port)
        return KukaStreamer(target, pose_at, period_s=0.002, bind=(streamer_host, streamer_port), first_seq=first_seq)

    driver = KukaUDPDriver(host=driver_host, port=driver_port, peer_host=streamer_host, peer_port=streamer_port)
    streams = [robot(driver, 500.0), camera(TickDriver("image", 30.0))]
    path = tmp_path / "kuka.mcap"
    first = streamer(1)
    second: list[KukaStreamer] = []

    def silence(acq: Acquisition) -> None:
        first.stop()  # silent: no datagram for a second and a half
        # its next counter, read once its thread has stopped: every datagram sent, and the cycles a starved
        # streamer skipped (they advance the counter unsent)
        next_seq = 1 + first.stats.sent + first.stats.late_skipped
        wait_until(lambda: (acq.live(ROBOT).live()["age_s"] or 0.0) > 1.5, 10.0, "1.5 s of silence")
        second.append(streamer(next_seq + 999).start())  # the same controller, its counter gone on meanwhile

    try:
        # started once the device processes are forked: a forked child would hold on to the streamer's port
        until = lambda r: bool(second) and second[0].stats.sent > 500  # noqa: E731
        result = _record(streams, path, silence, until, forked=first.start)
    finally:
        first.stop()
        for s in second:
            s.stop()
    assert result.ok, result.error
    stats = _summary(path)
    assert stats[ROBOT]["gaps"] >= 1 and stats[ROBOT]["max_gap_s"] > 1.4
    assert stats[ROBOT]["driver"]["timeouts"] >= 1 and stats[ROBOT]["driver"]["dropped"] >= 999
    _camera_went_on(path, stats, ROBOT)


def test_a_tracker_that_stops_answering_for_a_while(tmp_path: Path) -> None:
    world = World.random(np.random.default_rng(5))

    def pose_at(t_ns: np.ndarray) -> np.ndarray:
        return world.base_T_hand((np.asarray(t_ns, dtype=np.int64) - world.epoch_ns) / NS_PER_S)

    path = tmp_path / "ndi.mcap"
    with NDITracker(pose_at, rate_hz=60.0) as tracker:
        driver = NDISerialDriver(port=tracker.port, rate_hz=60.0)
        streams = [
            StreamSpec("tracker", "hand", driver, StreamTopics("/tracker", "pose"), 60.0),
            camera(TickDriver("image", 30.0)),
        ]
        stalled: list[int] = []

        def pull_the_cable(acq: Acquisition) -> None:
            stalled.append(acq.live("/tracker/pose").samples)
            tracker.stall(1.5)

        def back(recorder: Recorder) -> bool:
            return bool(stalled) and tracker.stats.stalled_commands > 0 and recorder.snapshot()["/tracker/pose"][
                "samples"] > stalled[0] + 120  # fmt: skip

        result = _record(streams, path, pull_the_cable, back)
    assert result.ok, result.error
    stats = _summary(path)
    tracker_stats = stats["/tracker/pose"]
    assert tracker_stats["gaps"] >= 1 and tracker_stats["max_gap_s"] > 1.0
    assert tracker_stats["driver"]["timeouts"] >= 1
    _camera_went_on(path, stats, "/tracker/pose")


def _board_ahead(t_ns: np.ndarray) -> np.ndarray:
    eye_T_target = np.repeat(np.eye(4)[None], len(t_ns), 0)
    eye_T_target[:, 2, 3] = 0.5
    return eye_T_target


def _camera_streams(**camera_options: Any) -> list[StreamSpec]:
    cam = SyntheticCameraDriver(pose_at=_board_ahead, width=160, height=120, fps=30.0, render_process=True,
                                **camera_options)  # fmt: skip
    return [robot(TickDriver("pose", 200.0), 200.0), StreamSpec("camera", "eye", cam, StreamTopics("/camera", "image"),
                                                                30.0)]  # fmt: skip


def _unplug(acq: Acquisition) -> None:
    worker = descendants(acq.pids()[CAMERA])  # the render worker: the camera's frames come from it
    assert worker
    for pid in worker:
        os.kill(pid, signal.SIGKILL)


def test_a_camera_that_is_unplugged_comes_back_and_the_recording_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "camera.mcap"
    at_fault: list[int] = []

    def back(recorder: Recorder) -> bool:  # 40 frames more than when it went away (a few were on their way)
        frames = int(recorder.snapshot()[CAMERA]["samples"])
        at_fault.append(at_fault[0] if at_fault else frames)
        return frames >= at_fault[0] + 40

    # a worker process starts in 1-3 s on an idle machine, in tens of seconds on a loaded one (the default
    # reopen_timeout_s, 4 s, is the recorder's default stall limit's)
    result = _record(_camera_streams(reopen_timeout_s=60.0), path, _unplug, back, timeout_s=90.0, stall_timeout_s=70.0)
    assert result.ok and result.stop_reason != "device", result
    stats = _summary(path)
    assert stats[CAMERA]["driver"]["reconnects"] == 1, stats[CAMERA]
    # the outage, as a gap: longer than 3 frame periods (a running 30 fps camera's spacing is one; the worker's
    # restart on a quiet machine took 0.2 s, a gap of 6 periods, 0.199997 s, which a bound of 0.2 s failed)
    assert stats[CAMERA]["max_gap_s"] > 3 / 30.0 and stats[CAMERA]["driver"]["dropped"] > 0
    _camera_went_on_after(path)
    assert stats[ROBOT]["max_gap_s"] < 0.5 * stats[CAMERA]["max_gap_s"]  # the robot went on meanwhile


def _camera_went_on_after(path: Path) -> None:
    """Frames after the camera's longest gap: the recording went on with the camera back."""
    frames = np.array([img.log_ns for img in open_recording(path).iter_images(CAMERA)], dtype=np.int64)
    i = int(np.argmax(np.diff(frames)))
    assert len(frames) - (i + 1) >= 30, (len(frames), i)


def test_a_camera_that_is_gone_stops_the_recording_and_keeps_a_complete_file(tmp_path: Path) -> None:
    path = tmp_path / "camera.mcap"
    result = _record(_camera_streams(reopen_timeout_s=0), path, _unplug, lambda r: False)
    assert result.stop_reason == "device" and "camera" in (result.error or ""), result
    stats = _summary(path)  # stopped cleanly: the file is complete with its summary
    assert stats[ROBOT]["samples"] > 10 and stats[CAMERA]["samples"] > 10
