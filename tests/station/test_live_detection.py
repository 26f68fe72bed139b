"""Detection while recording: the recorder's worker detects the recorded frames and the file holds them as
``/camera/detections`` (station.capture.live_detection); the worker never holds up the writer."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.vision.intrinsics import Intrinsics
from calib.vision.target import DetectionConfig
from drivers.base import ImagePayload, Sample
from drivers.sim.render import BoardRenderer, CharucoSpec, default_intrinsics, encode_jpeg
from station.calibration.recorded import detection_settings
from station.capture.inprocess import InProcessAcquisition
from station.capture.live_detection import LiveDetection
from station.capture.recorder import Recorder
from station.config import RecorderConfig
from station.devices import StreamSpec
from station.recording.detections import RecordedDetection, read_detections
from station.recording.reader import open_recording
from station.recording.topics import CAMERA_IMAGE, META_DETECTION_STATS, META_TARGET, StreamTopics
from station.recording.writer import RecordingWriter
from tests.station.support.recording_checker import run_checker
from tests.station.support.tick_devices import TickDriver, robot

SPEC = CharucoSpec()
W, H = 640, 480
K = default_intrinsics(W, H)


def _views(n: int) -> tuple[list[bytes], np.ndarray]:
    """``n`` JPEG frames of the board seen from slowly changing poses, and the poses (eye_T_target, (n, 4, 4))."""
    renderer = BoardRenderer(SPEC, K, W, H, noise_sigma=1.0, rng=np.random.default_rng(2))
    poses = []
    for k in range(n):
        rot = se3.matrix_from_pos_rotvec(np.zeros(3), np.array([0.15 + 0.01 * k, -0.1, 0.05]))
        pose = rot.copy()
        pose[:3, 3] = rot[:3, :3] @ np.array([-0.12, -0.09, 0.0]) + np.array([0.0, 0.0, 0.45 + 0.002 * k])
        poses.append(pose)
    return [encode_jpeg(renderer.render(p)) for p in poses], np.array(poses)


class BoardCamera(TickDriver):
    """A camera of pre-rendered board frames (one after the other, on the host clock)."""

    def __init__(self, frames: list[bytes], rate_hz: float = 15.0) -> None:
        super().__init__("image", rate_hz, count=len(frames))
        self.frames = frames

    def _read(self, timeout_s: float) -> Sample | None:
        sample = super()._read(timeout_s)
        if sample is None:
            return None
        payload = ImagePayload("camera", "jpeg", self.frames[self.emitted - 1], W, H)
        return dataclasses.replace(sample, payload=payload)


def _camera(driver: TickDriver) -> StreamSpec:
    return StreamSpec("camera", "eye", driver, StreamTopics("/camera", "image"), 15.0,
                      Intrinsics.from_matrix(K, np.zeros(5), (W, H)))  # fmt: skip


def _record(path: Path, frames: list[bytes], config: RecorderConfig | None = None) -> None:
    hand, eye = TickDriver("pose", 100.0, count=300), BoardCamera(frames)
    with InProcessAcquisition([robot(hand, 100.0), _camera(eye)]).start() as source:
        meta = {META_TARGET: SPEC.as_dict(), "station": {"name": "test"}}
        result = Recorder(source, RecordingWriter(path), meta, config=config, start_ns=0).run(
            duration_s=len(frames) / 15.0 + 0.5
        )
    assert result.ok, result.error


def test_the_recorded_frames_are_detected_into_their_own_topic(tmp_path: Path) -> None:
    frames, poses = _views(20)
    path = tmp_path / "live.mcap"
    _record(path, frames, RecorderConfig(detect_catch_up_s=60.0))  # a loaded machine: let it catch up
    rec = open_recording(path)
    images = list(rec.iter_images(CAMERA_IMAGE))
    assert len(images) == 20
    found = read_detections(rec, CAMERA_IMAGE)
    assert found is not None
    assert found.record["settings"] == detection_settings(DetectionConfig())
    np.testing.assert_array_equal(found.K, K)
    assert [(d.frame_host_ns, d.frame_stamp_ns, d.frame_seq) for d in found.detections] == [
        (i.log_ns, i.t_ns, i.seq) for i in images
    ]
    for d, truth in zip(found.detections, poses, strict=True):
        assert d.ok and d.eye_T_target is not None and len(d.corner_ids) == (SPEC.squares_x - 1) * (SPEC.squares_y - 1)
        assert np.linalg.norm(d.eye_T_target[:3, 3] - truth[:3, 3]) < 2e-3
    assert any(d.tracked for d in found.detections)  # predicted along the stream
    stats = rec.metadata_json(META_DETECTION_STATS)
    assert stats["frames_offered"] == stats["frames_detected"] == 20 and stats["frames_skipped"] == 0
    check = run_checker(path)
    assert check.returncode == 0, check.stderr
    assert "file in log_time order: yes" in check.stdout


def test_no_detection_when_the_recorder_is_told_not_to(tmp_path: Path) -> None:
    frames, _ = _views(3)
    path = tmp_path / "off.mcap"
    _record(path, frames, RecorderConfig(detect=False))
    rec = open_recording(path)
    assert read_detections(rec, CAMERA_IMAGE) is None and "/camera/detections" not in rec.topics


def test_offering_never_blocks_and_a_full_backlog_skips_frames() -> None:
    frames, _ = _views(1)
    bound = 3 * len(frames[0])  # three frames' bytes
    live = LiveDetection(SPEC.as_dict(), K, np.zeros(5), backlog_bytes=bound).start()
    try:
        t0 = time.perf_counter()
        for k in range(200):  # far faster than any detection: the backlog fills at once
            live.offer(1_000 + k, 1_000 + k, k, frames[0])
            assert live.waiting_bytes <= bound
        assert time.perf_counter() - t0 < 1.0
        assert live.offered == 200 and live.skipped >= 200 - 3 - 2  # the feeder may hold one, the pipe one
        live.close_input()
        assert live.wait_done(120.0)
        got = live.take()
    finally:
        live.stop()
    assert 1 <= len(got) <= 5 and all(d.ok for d in got)
    assert live.stats()["frames_skipped"] == 200 - len(got)
    assert live.stats()["backlog_bytes_limit"] == bound and 0 < live.stats()["backlog_bytes_peak"] <= bound


@pytest.mark.parametrize(
    ("frame_bytes", "bound", "waiting"),
    [(100_000, 1_000_000, 10), (1_000_000, 4_000_000, 4), (2_000_000, 1_000_000, 1)],
    ids=["720p-jpeg", "4k-jpeg", "one-frame-over-the-bound"],
)
def test_the_backlog_is_bounded_in_bytes_whatever_the_frame_size(frame_bytes: int, bound: int, waiting: int) -> None:
    # not started: nothing takes the frames from the backlog (one frame may always wait, whatever its size)
    live = LiveDetection(SPEC.as_dict(), K, np.zeros(5), backlog_bytes=bound)
    frame = bytes(frame_bytes)
    for k in range(20):
        live.offer(k, k, k, frame)
    assert live.waiting == waiting and live.skipped == 20 - waiting
    assert live.waiting_bytes == waiting * frame_bytes
    live.stop()
    stats = live.stats()
    assert stats["frames_skipped"] == 20 and stats["backlog_bytes_peak"] == waiting * frame_bytes
    assert live.waiting == 0 and live.waiting_bytes == 0


def test_the_recorder_bounds_the_backlog_as_configured(monkeypatch: pytest.MonkeyPatch) -> None:
    from station.capture import live_detection

    seen: list[int] = []
    real = live_detection.LiveDetection

    class Spy(real):  # type: ignore[misc, valid-type]
        def __init__(self, *args: object, backlog_bytes: int, **kwargs: object) -> None:
            seen.append(backlog_bytes)
            super().__init__(*args, backlog_bytes=backlog_bytes, **kwargs)  # type: ignore[arg-type]

        def start(self) -> LiveDetection:
            return self  # no worker: the bound is what is checked

    monkeypatch.setattr(live_detection, "LiveDetection", Spy)
    specs = [_camera(BoardCamera([]))]
    meta = {META_TARGET: SPEC.as_dict()}
    from station.config import load_config

    config = load_config(Path("sim"), ["recorder.detect_backlog_mib=5"]).recorder  # as [recorder] sets it
    started = live_detection.start_live_detection(specs, meta, config)
    assert started is not None and seen == [5 * 1024 * 1024]
    started[0].stop()


def test_detections_in_bursts_and_the_stats_after_them_keep_the_file_in_log_time_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The writer stamps detections and stats just after the newest message written: a burst of detections (a
    worker catching up on a loaded machine) followed by stats in the same pass did put the stats before them."""
    from station.capture import live_detection, writer_thread

    class Bursty(live_detection.LiveDetection):  # type: ignore[misc, name-defined]
        """No worker (one that may not start on a loaded machine): each frame offered is "not found" at once, and
        the results are handed over two or more at a time until the input closes."""

        def start(self) -> LiveDetection:
            return self

        def offer(self, host_ns: int, stamp_ns: int, seq: int, data: bytes) -> None:
            self.offered += 1
            self.detected += 1
            ids, px, xyz = np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 3))
            self._results.append(RecordedDetection(host_ns, stamp_ns, seq, False, "no board", False, ids, px, xyz,
                                                   None, 0.0, None))  # fmt: skip

        def take(self) -> list[RecordedDetection]:
            return super().take() if len(self._results) >= 2 or self._closed else []

        def wait_done(self, timeout_s: float) -> bool:
            return True

    monkeypatch.setattr(live_detection, "LiveDetection", Bursty)
    monkeypatch.setattr(writer_thread, "STATS_INTERVAL_S", 0.0)  # stats after every pass of the writer
    frames, _ = _views(20)
    path = tmp_path / "bursts.mcap"
    _record(path, frames, RecorderConfig(detect_catch_up_s=60.0))
    found = read_detections(open_recording(path), CAMERA_IMAGE)
    assert found is not None and len(found.detections) == 20
    check = run_checker(path)
    assert check.returncode == 0, check.stderr
    assert "file in log_time order: yes" in check.stdout, check.stdout
