"""``station calibrate`` on a recording that holds the detections made while recording (``/camera/detections``):
it reads them instead of detecting again, detects only the frames without one, and ``--redetect`` detects all."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib.simulation import World
from station.calibration.calibrate import calibrate_recording
from station.calibration.options import RecordingOptions
from station.recording.detections import read_detections
from station.recording.reader import open_recording
from station.recording.topics import CAMERA_IMAGE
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
