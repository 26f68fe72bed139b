"""Target detection on boards rendered with a homography from a known pose (``tests/calib/rendering.py``):
accuracy, rejections, batches."""

from __future__ import annotations

from collections import Counter

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import DetectionError
from calib.vision.board import BoardSpec
from calib.vision.detection import detect_stream
from calib.vision.target import (
    COLLINEAR,
    DECODE_FAILED,
    NO_BOARD,
    PNP_FAILED,
    REPROJECTION,
    TOO_FEW_CORNERS,
    DetectionConfig,
    TargetDetector,
)
from tests.calib.rendering import CHARUCO, CHESS, SIZE_720P, jpeg, look_at, pinhole, pose_errors, random_pose, render

# -- fixtures ---------------------------------------------------------------------------------------------
K_720P = pinhole(SIZE_720P)


@pytest.fixture(scope="module")
def tilted_view() -> tuple[np.ndarray, np.ndarray]:
    """A 1280x720 frame of the ChArUco board and its true pose."""
    pose = look_at(CHARUCO, 0.5, np.deg2rad([20.0, -15.0, 5.0]))
    return render(CHARUCO, K_720P, SIZE_720P, pose, np.random.default_rng(11)), pose


def _projected_corners(pose: np.ndarray) -> np.ndarray:
    rvec = cv2.Rodrigues(pose[:3, :3])[0]
    uv, _ = cv2.projectPoints(CHARUCO.object_points(), rvec, pose[:3, 3], K_720P, None)
    return uv.reshape(-1, 2)


def _keep_only(image: np.ndarray, pose: np.ndarray, ids: list[int], pad_squares: float) -> np.ndarray:
    """The frame with everything but a box around corners ``ids`` (grown by ``pad_squares``) painted grey."""
    uv = _projected_corners(pose)
    square_px = float(np.linalg.norm(uv[1] - uv[0]))
    lo = np.floor(uv[ids].min(axis=0) - pad_squares * square_px).astype(int)
    hi = np.ceil(uv[ids].max(axis=0) + pad_squares * square_px).astype(int)
    out = np.full_like(image, 120)
    out[lo[1] : hi[1], lo[0] : hi[0]] = image[lo[1] : hi[1], lo[0] : hi[0]]
    return out


# -- one frame --------------------------------------------------------------------------------------------
def test_charuco_pose_is_accurate_at_720p() -> None:
    rng = np.random.default_rng(3)
    detector = TargetDetector(CHARUCO, K_720P)
    worst_deg = worst_mm = 0.0
    for _ in range(6):
        pose = random_pose(CHARUCO, rng)
        det = detector.detect(jpeg(render(CHARUCO, K_720P, SIZE_720P, pose, rng)))
        assert det.ok, det.reason
        assert det.eye_T_target is not None and det.target_T_eye is not None
        np.testing.assert_allclose(det.eye_T_target @ det.target_T_eye, np.eye(4), atol=1e-12)
        err_deg, err_mm = pose_errors(det.eye_T_target, pose)
        worst_deg, worst_mm = max(worst_deg, err_deg), max(worst_mm, err_mm)
        assert det.reprojection_rms_px < 0.5
        assert det.image_size == SIZE_720P
        np.testing.assert_allclose(det.object_points, CHARUCO.object_points()[det.corner_ids])
        assert np.median(np.linalg.norm(det.image_points - _projected_corners(pose)[det.corner_ids], axis=1)) < 0.2
    assert worst_deg < 0.2 and worst_mm < 1.0, (worst_deg, worst_mm)


def test_markers_at_half_resolution_keep_the_accuracy() -> None:
    rng = np.random.default_rng(4)
    size = (1920, 1080)
    K = pinhole(size)
    full = TargetDetector(CHARUCO, K, config=DetectionConfig(marker_scale=1.0))
    half = TargetDetector(CHARUCO, K)  # auto: markers at half resolution for 1080p
    assert half._marker_scale(np.zeros((1080, 1920), np.uint8)) == 0.5
    for _ in range(3):
        pose = random_pose(CHARUCO, rng, max_tilt_deg=30.0)
        frame = jpeg(render(CHARUCO, K, size, pose, rng))
        a, b = full.detect(frame), half.detect(frame)
        assert a.ok and b.ok and a.eye_T_target is not None and b.eye_T_target is not None
        assert max(pose_errors(b.eye_T_target, pose)) < max(0.2, 1.5 * max(pose_errors(a.eye_T_target, pose)))


def test_bgr_and_grey_arrays_and_png_give_the_same_corners(tilted_view: tuple[np.ndarray, np.ndarray]) -> None:
    image, _ = tilted_view
    detector = TargetDetector(CHARUCO, K_720P)
    ok, png = cv2.imencode(".png", image)
    assert ok
    results = [detector.detect(x) for x in (image, cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), png.tobytes())]
    for det in results:
        np.testing.assert_allclose(det.image_points, results[0].image_points)


def test_without_intrinsics_only_corners_are_returned(tilted_view: tuple[np.ndarray, np.ndarray]) -> None:
    image, _ = tilted_view
    det = TargetDetector(CHARUCO).detect(image)
    assert det.ok and det.n_corners == CHARUCO.n_corners
    assert det.eye_T_target is None and det.target_T_eye is None and np.isnan(det.reprojection_rms_px)


@pytest.mark.parametrize("roll_deg", [0.0, 90.0, 180.0, 250.0])
def test_chessboard_pose_keeps_one_board_frame_under_any_roll(roll_deg: float) -> None:
    rng = np.random.default_rng(int(roll_deg))
    centre = se3.make_poses(np.eye(3), [CHESS.size_m[0] / 2.0, CHESS.size_m[1] / 2.0, 0.0])
    roll = se3.make_poses(Rotation.from_rotvec([0.0, 0.0, np.deg2rad(roll_deg)]).as_matrix(), np.zeros(3))
    pose = look_at(CHESS, 0.55, np.deg2rad([12.0, -22.0, 0.0])) @ centre @ roll @ se3.inv(centre)
    det = TargetDetector(CHESS, K_720P).detect(jpeg(render(CHESS, K_720P, SIZE_720P, pose, rng)))
    assert det.ok, det.reason
    assert det.n_corners == 54 and np.array_equal(det.corner_ids, np.arange(54))
    assert det.eye_T_target is not None
    err_deg, err_mm = pose_errors(det.eye_T_target, pose)
    assert err_deg < 0.2 and err_mm < 1.0, (err_deg, err_mm)


# -- rejections -------------------------------------------------------------------------------------------
def test_undecodable_bytes_and_bad_arrays() -> None:
    detector = TargetDetector(CHARUCO, K_720P)
    for bad in (b"", b"definitely not a JPEG", np.zeros((10, 10), np.float32), np.zeros((4, 4, 2), np.uint8)):
        det = detector.detect(bad)
        assert not det.ok and det.reason == DECODE_FAILED and det.image_size is None


def test_blank_frame_has_no_board() -> None:
    det = TargetDetector(CHARUCO, K_720P).detect(jpeg(np.full((720, 1280), 128, np.uint8)))
    assert not det.ok and det.reason == NO_BOARD and det.image_size == SIZE_720P
    det = TargetDetector(CHESS, K_720P).detect(np.full((480, 640), 128, np.uint8))
    assert det.reason == NO_BOARD


def test_board_cut_to_a_few_corners(tilted_view: tuple[np.ndarray, np.ndarray]) -> None:
    image, pose = tilted_view
    det = TargetDetector(CHARUCO, K_720P).detect(_keep_only(image, pose, [8, 9, 15, 16], 1.2))
    assert det.reason == TOO_FEW_CORNERS
    assert 0 < det.n_corners < 6
    # the same corners are enough when fewer are asked for
    det4 = TargetDetector(CHARUCO, K_720P, config=DetectionConfig(min_corners=4)).detect(
        _keep_only(image, pose, [8, 9, 15, 16], 1.2)
    )
    assert det4.ok and det4.n_corners == det.n_corners


def test_one_row_of_corners_is_collinear(tilted_view: tuple[np.ndarray, np.ndarray]) -> None:
    image, pose = tilted_view
    det = TargetDetector(CHARUCO, K_720P).detect(_keep_only(image, pose, list(range(14, 21)), 1.0))
    assert det.reason == COLLINEAR
    assert det.n_corners >= 6 and len(set(det.object_points[:, 1])) == 1


def test_wrong_intrinsics_give_a_reprojection_error(tilted_view: tuple[np.ndarray, np.ndarray]) -> None:
    image, _ = tilted_view
    det = TargetDetector(CHARUCO, K_720P, [2.0, 0.0, 0.0, 0.0, 0.0]).detect(image)
    assert det.reason == REPROJECTION and det.reprojection_rms_px > 1.5
    assert TargetDetector(CHARUCO, K_720P).detect(image).ok


def test_absurd_distortion_makes_pnp_fail(tilted_view: tuple[np.ndarray, np.ndarray]) -> None:
    image, _ = tilted_view
    det = TargetDetector(CHARUCO, K_720P, [1e9, 1e9, 0.0, 0.0, 0.0]).detect(image)
    assert det.reason == PNP_FAILED


def test_bad_detector_arguments_are_refused() -> None:
    with pytest.raises(DetectionError, match="positive focal"):
        TargetDetector(CHARUCO, np.eye(3) * -1.0)
    with pytest.raises(DetectionError, match="without a camera matrix"):
        TargetDetector(CHARUCO, None, np.zeros(5))
    with pytest.raises(DetectionError, match="4, 5, 8, 12 or 14"):
        TargetDetector(CHARUCO, K_720P, np.zeros(3))
    with pytest.raises(DetectionError, match="min_corners"):
        DetectionConfig(min_corners=3)


# -- streams ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_stream() -> list[tuple[int, bytes]]:
    """20 JPEG frames at 640x480: a board in most, blank frames and one corrupt frame among them."""
    rng = np.random.default_rng(21)
    size = (640, 480)
    K = pinhole(size)
    frames = []
    for k in range(20):
        if k % 7 == 3:
            data = jpeg(np.full((480, 640), 120, np.uint8))
        elif k == 11:
            data = b"\xff\xd8 truncated"
        else:
            data = jpeg(render(CHARUCO, K, size, random_pose(CHARUCO, rng, 30.0), rng, supersample=2))
        frames.append((1_000_000_000 + k * 33_333_333, data))
    return frames


def test_parallel_detection_equals_sequential(small_stream: list[tuple[int, bytes]]) -> None:
    K = pinhole((640, 480))
    calls: list[tuple[int, int]] = []
    seq = detect_stream(small_stream, CHARUCO, K, processes=1, chunk_size=4)
    par = detect_stream(small_stream, CHARUCO, K, processes=2, chunk_size=3, progress=lambda d, t: calls.append((d, t)))
    assert par.processes == 2 and seq.processes == 1
    assert par.frames_total == seq.frames_total == 20
    np.testing.assert_array_equal(par.t_ns, seq.t_ns)
    assert par.target_T_eyes is not None and seq.target_T_eyes is not None
    np.testing.assert_allclose(par.target_T_eyes, seq.target_T_eyes, atol=1e-9)
    np.testing.assert_allclose(par.rms_px, seq.rms_px, atol=1e-9)
    for a, b in zip(par.image_points, seq.image_points, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)
    assert par.reasons == seq.reasons
    assert par.reasons[NO_BOARD] == 3 and par.reasons[DECODE_FAILED] == 1
    assert len(par) + sum(par.reasons.values()) == 20
    assert par.image_size == (640, 480)
    assert calls[-1] == (20, 20) and [c[0] for c in calls] == sorted(c[0] for c in calls) and len(calls) == 7
    stream = par.to_stream("eye")
    assert len(stream) == len(par) and "16 of 20 frames usable" in stream.notes[0]


def test_stream_from_an_iterator_without_intrinsics(small_stream: list[tuple[int, bytes]]) -> None:
    calls: list[tuple[int, int]] = []
    out = detect_stream(
        iter(small_stream), CHARUCO, processes=1, progress=lambda d, t: calls.append((d, t)), chunk_size=16
    )
    assert out.target_T_eyes is None and len(out) == 16
    assert calls == [(16, 0), (20, 0)]
    assert all(len(v[0]) == len(v[1]) for v in out.views())
    with pytest.raises(DetectionError, match="without intrinsics"):
        out.to_stream()
    assert out.reasons == Counter({NO_BOARD: 3, DECODE_FAILED: 1})
    assert "16 of 20 frames usable (rejected: 3 no board, 1 decode failed)" == out.summary()


def test_stream_arguments_are_checked(small_stream: list[tuple[int, bytes]]) -> None:
    with pytest.raises(DetectionError, match="processes"):
        detect_stream(small_stream, CHARUCO, processes=0)
    empty = detect_stream([], CHARUCO, processes=2)
    assert len(empty) == 0 and empty.frames_total == 0 and empty.image_size is None


def test_pose_through_a_distorted_lens_rendered_by_the_simulated_camera() -> None:
    """Cross-check with the simulated camera's independent renderer, with strong barrel distortion."""
    render_mod = pytest.importorskip("drivers.sim.render")
    spec = BoardSpec.from_metadata(render_mod.CharucoSpec().as_dict())
    D = np.array([-0.25, 0.08, 0.0005, -0.0003, 0.0])
    renderer = render_mod.BoardRenderer(
        render_mod.CharucoSpec(), K_720P, *SIZE_720P, D=D, blur_sigma_px=0.6, noise_sigma=2.0
    )
    detector = TargetDetector(spec, K_720P, D)
    rng = np.random.default_rng(12)
    for _ in range(4):
        pose = random_pose(spec, rng)
        det = detector.detect(jpeg(renderer.render(pose)))
        assert det.ok and det.eye_T_target is not None, det.reason
        err_deg, err_mm = pose_errors(det.eye_T_target, pose)
        assert err_deg < 0.2 and err_mm < 1.0, (err_deg, err_mm)
