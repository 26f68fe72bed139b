"""Detection along a stream (calib.vision.tracking): predicted corners agree with detection from scratch, a wrong
prediction is refused, a lost board is found again."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.simulation import World
from calib.vision.board import BoardSpec
from calib.vision.detection import detect_stream
from calib.vision.target import NO_BOARD, DetectionConfig, TargetDetector
from calib.vision.tracking import SequenceDetector, predict_pose
from drivers.sim.render import BoardRenderer, CharucoSpec, default_intrinsics, encode_jpeg

SIZE = (1280, 720)
K = default_intrinsics(*SIZE)
SPEC = BoardSpec.from_metadata(CharucoSpec().as_dict())
PERIOD_NS = 33_333_333
Sequence = tuple[list[tuple[int, bytes]], np.ndarray]


@pytest.fixture(scope="module")
def sequence() -> tuple[list[tuple[int, bytes]], np.ndarray]:
    """24 consecutive 720p frames (30 fps) of the simulated world's motion and their true eye_T_target."""
    world = World()
    renderer = BoardRenderer(CharucoSpec(), K, *SIZE, blur_sigma_px=0.6, noise_sigma=2.0, rng=np.random.default_rng(4))
    t_ns = world.epoch_ns + 3_000_000_000 + np.arange(24) * PERIOD_NS
    eye_T_targets = se3.inv(world.target_T_eye((t_ns - world.epoch_ns) / 1e9))
    frames = [(int(t), encode_jpeg(renderer.render(p), 90)) for t, p in zip(t_ns, eye_T_targets, strict=True)]
    return frames, eye_T_targets


def test_tracked_corners_agree_with_detection_from_scratch(
    sequence: Sequence,
) -> None:
    frames, truth = sequence
    tracked = detect_stream(frames, SPEC, K, processes=1)
    scratch = detect_stream(frames, SPEC, K, processes=1, config=DetectionConfig(track=False))
    assert len(tracked) == len(scratch) == len(frames)
    assert scratch.frames_tracked == 0
    assert tracked.frames_tracked == len(frames) - 2  # frames 0 and 15 (track_refresh) from scratch
    for a, b, ia, ib in zip(tracked.image_points, scratch.image_points, tracked.corner_ids, scratch.corner_ids,
                            strict=True):  # fmt: skip
        np.testing.assert_array_equal(ia, ib)
        assert np.median(np.linalg.norm(a - b, axis=1)) < 0.05
    assert tracked.target_T_eyes is not None and scratch.target_T_eyes is not None
    for est in (tracked.target_T_eyes, scratch.target_T_eyes):
        rot = np.rad2deg(se3.rotation_error_rad(se3.inv(est), truth))
        assert np.median(rot) < 0.05
    rot_t = np.median(se3.rotation_error_rad(se3.inv(tracked.target_T_eyes), truth))
    rot_s = np.median(se3.rotation_error_rad(se3.inv(scratch.target_T_eyes), truth))
    assert rot_t < 1.3 * rot_s  # as accurate as from scratch (the same within the noise of 24 frames)


def test_a_prediction_one_square_off_is_refused(sequence: Sequence) -> None:
    frames, truth = sequence
    seq = SequenceDetector(TargetDetector(SPEC, K))
    first = seq.detect(frames[0][0], frames[0][1])
    assert first.ok and not first.tracked
    from calib.vision.target import decode_image

    gray = decode_image(frames[1][1])
    assert gray is not None
    shift = se3.make_poses(np.eye(3), np.array([SPEC.square_length_m, 0.0, 0.0]))
    near = se3.make_poses(np.eye(3), np.array([0.15 * SPEC.square_length_m, 0.0, 0.0]))
    assert seq._track(gray, truth[1] @ shift) is None  # the corners would slide to their neighbours
    found = seq._track(gray, truth[1] @ near)
    assert found is not None and found.tracked
    assert float(np.rad2deg(se3.rotation_error_rad(found.eye_T_target, truth[1]))) < 0.1


def test_a_lost_board_is_found_again(sequence: Sequence) -> None:
    frames, _ = sequence
    blank = encode_jpeg(np.full((SIZE[1], SIZE[0]), 128, np.uint8), 90)
    cut = [*frames[:5], (frames[5][0], blank), (frames[6][0], blank), *frames[7:12]]
    out = detect_stream(cut, SPEC, K, processes=1)
    assert out.reasons == {NO_BOARD: 2} and len(out) == 10
    assert out.frames_tracked == 10 - 2  # after the gap the board is detected from scratch once, then tracked


def test_prediction_extrapolates_the_motion() -> None:
    world = World()
    t = 3.0 + np.array([0.0, 1.0, 2.0, 4.0]) / 30
    poses = se3.inv(world.target_T_eye(t))
    t_ns = (t * 1e9).astype(np.int64)
    hist = [(int(t_ns[0]), poses[0]), (int(t_ns[1]), poses[1])]
    for k in (2, 3):  # the next frame and one after a dropped frame
        pred = predict_pose(int(t_ns[k]), hist)
        assert pred is not None
        still = float(se3.translation_error(poses[1], poses[k]))
        assert float(se3.translation_error(pred, poses[k])) < 0.2 * still
    assert predict_pose(0, []) is None
