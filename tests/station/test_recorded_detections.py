"""``station calibrate`` on a recording that holds the detections made while recording (``/camera/detections``):
it reads them instead of detecting again, detects only the frames without one, and ``--redetect`` detects all;
also on a recording whose detections the recorder's live worker made (station.capture.live_detection)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calib import se3
from calib.simulation import World
from drivers.base import Driver, ImagePayload, PosePayload, Sample, host_time_ns
from station.calibration.calibrate import calibrate_recording
from station.calibration.options import RecordingOptions
from station.capture.inprocess import InProcessAcquisition
from station.capture.recorder import Recorder
from station.config import RecorderConfig
from station.devices import StreamSpec
from station.recording.detections import read_detections
from station.recording.reader import open_recording
from station.recording.topics import (
    CAMERA_IMAGE,
    META_DETECTION_STATS,
    META_GROUND_TRUTH,
    META_TARGET,
    ROBOT_POSE,
    StreamTopics,
)
from station.recording.writer import RecordingWriter
from station.sources.inputs import RecordingInputs
from tests.station.support.synthetic_recording import write_synthetic_recording

WORLD_SEED = 31


def _recording(tmp_path: Path, name: str, **kwargs: object) -> Path:
    path = tmp_path / name
    write_synthetic_recording(path, World.random(np.random.default_rng(WORLD_SEED)), **kwargs)  # type: ignore[arg-type]
    return path


@pytest.fixture(scope="module")
def detected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The good recording of tests/station/conftest.py with every frame's detection in it."""
    return _recording(tmp_path_factory.mktemp("det"), "detected.mcap", detected=1.0)


def test_the_detections_read_back_as_written(detected: Path) -> None:
    rec = open_recording(detected)
    found = read_detections(rec, CAMERA_IMAGE)
    assert found is not None
    images = list(rec.iter_images(CAMERA_IMAGE))
    assert [(d.frame_host_ns, d.frame_stamp_ns, d.frame_seq) for d in found.detections] == [
        (i.log_ns, i.t_ns, i.seq) for i in images
    ]
    ok = [d for d in found.detections if d.ok]
    assert len(ok) > 0.9 * len(images)
    for d in ok:
        assert d.eye_T_target is not None and d.reason is None and np.isfinite(d.rms_px)
        assert len(d.corner_ids) == len(d.image_points) == len(d.object_points) >= 6


def test_calibrate_reads_them_and_does_not_decode_a_frame(detected: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    redetected = calibrate_recording(detected, RecordingOptions(redetect=True), processes=1)
    assert redetected.detections_from_recording == 0

    def no_images(self: RecordingInputs) -> None:
        raise AssertionError("every frame has a recorded detection: no image is read")

    monkeypatch.setattr(RecordingInputs, "frames", no_images)
    read = calibrate_recording(detected, processes=1)
    det = read.detections
    assert read.detections_from_recording == det.frames_total == redetected.detections.frames_total
    # recorded as this calibration detects them (one process): the same numbers, bit for bit
    assert np.array_equal(det.t_ns, redetected.detections.t_ns)
    assert det.target_T_eyes is not None and redetected.detections.target_T_eyes is not None
    assert np.array_equal(det.target_T_eyes, redetected.detections.target_T_eyes)
    assert np.array_equal(read.calibration.hand_T_eye, redetected.calibration.hand_T_eye)
    assert read.calibration.time_offset_s == redetected.calibration.time_offset_s
    assert read.to_dict()["detection"]["frames_from_recording"] == det.frames_total


def test_frames_without_a_detection_are_detected(tmp_path: Path) -> None:
    path = _recording(tmp_path, "half.mcap", detected=0.5)
    half = calibrate_recording(path, processes=1)
    n = half.detections.frames_total
    assert half.detections_from_recording == round(0.5 * n) and 0 < half.detections_from_recording < n
    full = calibrate_recording(path, RecordingOptions(redetect=True), processes=1)
    assert full.detections.frames_total == n and abs(len(full.detections) - len(half.detections)) <= 1
    # within the detection's noise of each other (prediction restarts at the first frame without a detection)
    assert np.linalg.norm(half.calibration.hand_T_eye[:3, 3] - full.calibration.hand_T_eye[:3, 3]) < 1e-3


def test_detections_made_with_other_intrinsics_are_not_used(tmp_path: Path) -> None:
    from drivers.sim.render import default_intrinsics

    other = default_intrinsics(640, 480).copy()
    other[0, 0] *= 1.01
    path = _recording(tmp_path, "other_k.mcap", detected=1.0, detected_K=other)
    result = calibrate_recording(path, processes=1)
    assert result.detections_from_recording == 0
    assert "other intrinsics" in result.to_dict()["detection"]["recorded_not_used"]


def test_a_recording_without_them_is_detected_as_before(good_recording: tuple[Path, World]) -> None:
    path, _ = good_recording
    assert read_detections(open_recording(path), CAMERA_IMAGE) is None
    result = calibrate_recording(path, processes=1)
    assert result.detections_from_recording == 0 and len(result.detections) > 0
    assert "recorded_not_used" not in result.to_dict()["detection"]


# -- the live worker's detections -----------------------------------------------------------------------------------
class _Replay(Driver):
    """Replays recorded samples ``(stamp_ns, seq, payload)`` with their stamps, ``speed`` times faster than
    recorded, on the host clock."""

    name = "replay"

    def __init__(self, kind: str, items: list[tuple[int, int, Any]], speed: float) -> None:
        super().__init__()
        self.kind, self.items, self.speed = kind, items, speed
        self.emitted = 0

    def _open(self) -> None:
        self._t0 = time.monotonic()

    def _close(self) -> None:
        pass

    def _read(self, timeout_s: float) -> Sample | None:
        if self.emitted >= len(self.items):
            time.sleep(timeout_s)
            return None
        stamp, seq, payload = self.items[self.emitted]
        due = self._t0 + (stamp - self.items[0][0]) / 1e9 / self.speed
        wait = due - time.monotonic()
        if wait > timeout_s:
            time.sleep(timeout_s)
            return None
        time.sleep(max(wait, 0.0))
        self.emitted += 1
        host = host_time_ns()
        return Sample(host, stamp, None, seq, self.kind, payload)


def _record_with_the_live_worker(source: Path, out: Path, speed: float = 4.0) -> None:
    """Record ``source``'s poses and frames again through the recorder, the live detection worker detecting the
    frames as it does while recording."""
    rec = open_recording(source)
    hand = rec.read_pose_stream(ROBOT_POSE)
    pos, quat = se3.pos_quat_from_matrix(hand.poses)
    poses = [(int(t), int(q), PosePayload("base", tuple(p), tuple(r))) for t, q, p, r in
             zip(hand.t_ns, hand.seq, pos.tolist(), quat.tolist(), strict=True)]  # fmt: skip
    cal = rec.camera_calibration()
    assert cal is not None
    intrinsics = cal.intrinsics
    width, height = intrinsics.image_size
    frames = [(i.t_ns, i.seq, ImagePayload("camera", i.format, i.data, width, height)) for i in rec.iter_images()]
    specs = [
        StreamSpec("robot", "hand", _Replay("pose", poses, speed), StreamTopics("/robot", "pose"), 100.0 * speed),
        StreamSpec("camera", "eye", _Replay("image", frames, speed), StreamTopics("/camera", "image"), 15.0 * speed,
                   intrinsics),
    ]  # fmt: skip
    meta = {
        META_TARGET: rec.metadata_json(META_TARGET),
        META_GROUND_TRUTH: rec.metadata_json(META_GROUND_TRUTH),
        "station": {"name": "replay", "simulated": True},
    }
    duration_s = (frames[-1][0] - poses[0][0]) / 1e9 / speed + 1.0
    config = RecorderConfig(detect_catch_up_s=300.0)  # a loaded machine: the worker at the lowest priority catches up
    with InProcessAcquisition(specs).start() as acq:
        result = Recorder(acq, RecordingWriter(out), meta, config=config).run(duration_s=duration_s)
    assert result.ok, result.error
    assert result.streams[CAMERA_IMAGE]["samples"] == len(frames) and result.streams[ROBOT_POSE]["samples"] == len(
        poses
    )


def test_the_live_workers_detections_calibrate_as_a_detection_at_calibration_time(
    good_recording: tuple[Path, World], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source, world = good_recording
    path = tmp_path / "live.mcap"
    _record_with_the_live_worker(source, path)
    rec = open_recording(path)
    stats = rec.metadata_json(META_DETECTION_STATS)
    n = rec.topics[CAMERA_IMAGE].count
    assert stats["frames_offered"] == stats["frames_detected"] == n and stats["failure"] is None, stats
    redetected = calibrate_recording(path, RecordingOptions(redetect=True), processes=1)
    assert redetected.detections_from_recording == 0

    def no_images(self: RecordingInputs) -> None:
        raise AssertionError("every frame has the live worker's detection: no image is read")

    monkeypatch.setattr(RecordingInputs, "frames", no_images)
    stored = calibrate_recording(path, processes=1)
    assert stored.detections_from_recording == stored.detections.frames_total == n
    # the worker detects along the stream as this calibration does with one process: the same numbers, bit for bit
    det, again = stored.detections, redetected.detections
    assert np.array_equal(det.t_ns, again.t_ns)
    assert det.target_T_eyes is not None and again.target_T_eyes is not None
    assert np.array_equal(det.target_T_eyes, again.target_T_eyes)
    assert np.array_equal(stored.calibration.hand_T_eye, redetected.calibration.hand_T_eye)
    assert stored.calibration.time_offset_s == redetected.calibration.time_offset_s
    assert se3.translation_error(stored.calibration.hand_T_eye, world.X) < 2e-3


def test_a_few_frames_left_to_detect_are_detected_here_as_the_pool_would(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from calib.vision.detection import detect_frames
    from station.calibration import recorded
    from station.sources import open_inputs
    from station.sources.intrinsics import resolve_intrinsics

    path = _recording(tmp_path, "most.mcap", detected=0.7)
    inputs = open_inputs(path)
    spec = inputs.board()
    intr, _, _ = resolve_intrinsics(inputs, None, spec, None, None)
    left = inputs.eye_count - round(0.7 * inputs.eye_count)
    assert recorded.CHUNK_FRAMES < left <= recorded.IN_PROCESS_MAX_FRAMES  # more than one chunk, few enough
    # no pool is started for them, and their detections are the pool's, bit for bit
    here = recorded.detect_recording(inputs, spec, intr, processes=2)
    assert here.detections.processes == 1 and here.from_recording == inputs.eye_count - left
    stored, _ = recorded.recorded_detections(inputs, spec, intr)
    frames = [(t, image) for t, image in inputs.frames() if int(t) not in stored]
    pool_t, pool = detect_frames(iter(frames), spec, intr.K, intr.D, processes=2)
    mine_t, mine = recorded._detect_here(iter(frames), spec, intr, None)
    assert mine_t == pool_t and len(mine) == len(pool) == left
    for a, b in zip(mine, pool, strict=True):
        assert (a.ok, a.reason, a.tracked) == (b.ok, b.reason, b.tracked)
        assert np.array_equal(a.image_points, b.image_points) and np.array_equal(a.corner_ids, b.corner_ids)
        assert (a.eye_T_target is None) == (b.eye_T_target is None)
        assert a.eye_T_target is None or np.array_equal(a.eye_T_target, b.eye_T_target)
    # more than that: the pool
    monkeypatch.setattr(recorded, "IN_PROCESS_MAX_FRAMES", left - 1)
    assert recorded.detect_recording(inputs, spec, intr, processes=2).detections.processes == 2
