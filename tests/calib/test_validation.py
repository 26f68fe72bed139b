"""eq. (18) camera-pose prediction and reprojection through the chain, on simulated ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib import se3
from calib.errors import CalibrationError, PoseDataError
from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.simulation import World, simulate_streams
from calib.streams import PoseStream
from calib.validation import (
    eye_times_on_hand_clock,
    predict_camera_poses,
    predict_from_streams,
    reprojection_through_chain,
)
from common.units import NS_PER_S

OFFSET_S = 0.037
K = np.array([[610.0, 0.0, 322.0], [0.0, 612.0, 241.0], [0.0, 0.0, 1.0]])
D = np.array([0.08, -0.15, 0.001, -0.0005, 0.03])


@pytest.fixture(scope="module")
def clean() -> tuple[PoseStream, PoseStream, World]:
    world = World()
    hand, eye, _ = simulate_streams(
        world, np.random.default_rng(1), duration_s=15.0, time_offset_s=OFFSET_S, eye_noise=(0.0, 0.0)
    )
    return hand, eye, world


def _perturbed(x: np.ndarray, trans_m: float, rot_rad: float) -> np.ndarray:
    return x @ se3.matrix_from_pos_rotvec([trans_m, 0.0, 0.0], [0.0, rot_rad, 0.0])


def test_true_calibration_predicts_noise_free_poses(clean: tuple[PoseStream, PoseStream, World]) -> None:
    hand, eye, world = clean
    val = predict_from_streams(hand, eye, world.X, OFFSET_S, horizons_s=(0.1, 0.5, 2.0))
    assert [h.horizon_s for h in val.horizons] == [0.1, 0.5, 2.0]
    for h in val.horizons:
        assert len(h) > 300
        assert np.all(np.abs(h.dt_s - h.horizon_s) <= 0.6 / eye.rate_hz + 1e-9)
        # only the SLERP interpolation of the 500 Hz hand at the eye instants remains
        assert h.summary()["rotation_deg"]["max"] < 1e-4
        assert h.summary()["translation_mm"]["max"] < 1e-3
        # the camera really moved over the horizon, so the check has teeth
        assert np.median(h.motion_rotation_deg) > 2.0 and np.median(h.motion_translation_mm) > 10.0


def test_wrong_hand_eye_or_offset_is_caught(clean: tuple[PoseStream, PoseStream, World]) -> None:
    hand, eye, world = clean
    wrong_x = predict_from_streams(hand, eye, _perturbed(world.X, 0.002, np.deg2rad(0.5)), OFFSET_S)
    med_rot = [h.summary()["rotation_deg"]["median"] for h in wrong_x.horizons]
    med_trans = [h.summary()["translation_mm"]["median"] for h in wrong_x.horizons]
    assert med_rot[-1] > 0.1 and med_trans[-1] > 1.0
    # the error of X acts on the motion, which grows with the horizon
    assert med_rot == sorted(med_rot) and med_trans == sorted(med_trans)
    wrong_offset = predict_from_streams(hand, eye, world.X, OFFSET_S + 0.030)
    assert wrong_offset.horizons[0].summary()["translation_mm"]["median"] > 0.5
    assert wrong_offset.horizons[0].summary()["rotation_deg"]["median"] > 0.05


def test_max_pairs_keeps_an_even_subset_of_the_pairs(clean: tuple[PoseStream, PoseStream, World]) -> None:
    hand, eye, world = clean
    x = _perturbed(world.X, 0.004, 0.02)
    full = predict_from_streams(hand, eye, x, OFFSET_S, horizons_s=(0.1, 0.5))
    thin = predict_from_streams(hand, eye, x, OFFSET_S, horizons_s=(0.1, 0.5), max_pairs=50)
    for f, t in zip(full.horizons, thin.horizons, strict=True):
        assert len(f) > 300 and len(t) == 50
        at = np.searchsorted(f.t_s, t.t_s)
        np.testing.assert_array_equal(f.t_s[at], t.t_s)  # the same pairs, with the same errors
        np.testing.assert_allclose(f.rotation_error_deg[at], t.rotation_error_deg, rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.translation_error_mm[at], t.translation_error_mm, rtol=0, atol=1e-12)
        assert t.t_s[0] == f.t_s[0] and t.t_s[-1] == f.t_s[-1]  # spread over the whole span
        assert np.max(np.diff(at)) <= np.ceil(len(f) / 49)


def test_batch_matches_a_loop_over_eq_18(clean: tuple[PoseStream, PoseStream, World]) -> None:
    hand, eye, world = clean
    x = _perturbed(world.X, 0.004, 0.02)
    origin = int(hand.t_ns[0])
    t_eye = eye.t_s(origin) + OFFSET_S
    val = predict_camera_poses(hand.t_s(origin), hand.poses, t_eye, eye.poses, x, horizons_s=(0.5,))
    h = val.horizons[0]
    for i in np.random.default_rng(4).choice(len(h), 15, replace=False):
        k = int(np.argmin(np.abs(t_eye - h.t_s[i])))
        j = int(np.argmin(np.abs(t_eye - (h.t_s[i] + h.dt_s[i]))))
        hk = se3.interpolate_poses(hand.t_s(origin), hand.poses, [t_eye[k]])[0]
        hj = se3.interpolate_poses(hand.t_s(origin), hand.poses, [t_eye[j]])[0]
        pred = eye.poses[k] @ np.linalg.inv(x) @ (np.linalg.inv(hk) @ hj) @ x
        assert abs(np.rad2deg(se3.rotation_error_rad(eye.poses[j], pred)) - h.rotation_error_deg[i]) < 1e-9
        assert abs(se3.translation_error(eye.poses[j], pred) * 1e3 - h.translation_error_mm[i]) < 1e-9


def test_calibrated_result_predicts_about_as_well_as_truth() -> None:
    world = World()
    hand, eye, truth = simulate_streams(world, np.random.default_rng(2), duration_s=15.0, time_offset_s=OFFSET_S)
    cal = calibrate(hand, eye, CalibrationOptions(method="chess", time_offset_s=OFFSET_S))
    ours = predict_from_streams(hand, eye, cal.hand_T_eye, cal.time_offset_s).summary()
    ref = predict_from_streams(hand, eye, truth.hand_T_eye, OFFSET_S).summary()
    for a, b in zip(ours, ref, strict=True):
        assert a["rotation_deg"]["median"] < 1.5 * b["rotation_deg"]["median"]
        assert a["translation_mm"]["median"] < 1.5 * b["translation_mm"]["median"] + 0.2
        # eye noise is 0.2 deg on each of the two poses
        assert 0.1 < b["rotation_deg"]["median"] < 0.6


def test_gaps_and_short_streams_limit_the_pairs(clean: tuple[PoseStream, PoseStream, World]) -> None:
    hand, eye, world = clean
    t = hand.t_s()
    holey = hand.select((t < t[0] + 5.0) | (t > t[0] + 8.0))
    val = predict_from_streams(holey, eye, world.X, OFFSET_S, horizons_s=(0.5, 30.0))
    h = val.horizons[0]
    start = (holey.t_ns[0] - hand.t_ns[0]) / NS_PER_S
    inside = (h.t_s > 5.0 - start) & (h.t_s < 8.0 - start)
    assert not np.any(inside) and len(h) > 200
    assert len(val.horizons[1]) == 0  # longer than the recording
    assert np.isnan(val.horizons[1].summary()["rotation_deg"]["median"])


def test_bad_inputs_raise_with_numbers(clean: tuple[PoseStream, PoseStream, World]) -> None:
    hand, eye, world = clean
    t = hand.t_s()
    with pytest.raises(CalibrationError, match="positive"):
        predict_camera_poses(t, hand.poses, eye.t_s(), eye.poses, world.X, horizons_s=(0.0,))
    with pytest.raises(PoseDataError, match=r"\(10, 4, 4\)"):
        predict_camera_poses(t[:10], hand.poses[:11], eye.t_s(), eye.poses, world.X)
    with pytest.raises(PoseDataError, match="increase strictly"):
        predict_camera_poses(t[::-1], hand.poses, eye.t_s(), eye.poses, world.X)
    with pytest.raises(PoseDataError, match="proper rotation"):
        predict_camera_poses(t, hand.poses, eye.t_s(), eye.poses, 2.0 * np.eye(4))


def test_eye_times_on_hand_clock_applies_offset_and_drift() -> None:
    t_ns = np.array([0, NS_PER_S, 10 * NS_PER_S], dtype=np.int64) + 5 * NS_PER_S
    out = eye_times_on_hand_clock(t_ns, 5 * NS_PER_S, 0.02, clock_drift=1e-4, drift_ref_ns=6 * NS_PER_S)
    np.testing.assert_allclose(out, [0.02 - 1e-4, 1.02, 10.02 + 9e-4], atol=1e-12)


# --- reprojection through the chain --------------------------------------------------------------------------------


def _board(rows: int = 6, cols: int = 9, square: float = 0.025) -> np.ndarray:
    # a board around the point the simulated camera looks at
    grid = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2) * square
    return np.column_stack([grid + np.array([0.02, 0.03]), np.zeros(len(grid))])


def _detections(world: World, t_s: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Corners projected frame by frame with OpenCV's own extrinsics (independent of the chain code)."""
    board = _board()
    objs, imgs = [], []
    for pose in world.target_T_eye(t_s):
        eye_T_target = np.linalg.inv(pose)
        rvec, _ = cv2.Rodrigues(eye_T_target[:3, :3])
        pts, _ = cv2.projectPoints(board, rvec, eye_T_target[:3, 3], K, D)
        objs.append(board.copy())
        imgs.append(pts.reshape(-1, 2))
    return world.base_T_hand(t_s), objs, imgs


def test_reprojection_is_zero_for_the_true_chain() -> None:
    world = World()
    t = np.linspace(5.0, 20.0, 40)
    hands, objs, imgs = _detections(world, t)
    val = reprojection_through_chain(hands, world.X, world.target_pose, K, D, objs, imgs, t_s=t)
    assert val.per_frame_rms_px.shape == (40,)
    assert val.overall_rms_px < 1e-6 and np.nanmax(val.per_frame_rms_px) < 1e-6
    assert np.all(val.n_points == 54) and val.behind_camera.sum() == 0
    assert len(val.point_errors_px) == 40 * 54 and np.array_equal(val.t_s, t)
    assert val.summary()["points"] == 40 * 54


def test_reprojection_grows_with_a_wrong_chain() -> None:
    world = World()
    t = np.linspace(5.0, 20.0, 30)
    hands, objs, imgs = _detections(world, t)
    wrong = reprojection_through_chain(hands, _perturbed(world.X, 0.003, 0.0), world.target_pose, K, D, objs, imgs)
    assert 1.0 < wrong.overall_rms_px < 20.0  # 3 mm at ~0.45 m with f = 610 px is about 4 px
    late = world.base_T_hand(t + 0.05)
    stale = reprojection_through_chain(late, world.X, world.target_pose, K, D, objs, imgs)
    assert stale.overall_rms_px > 1.0


def test_reprojection_handles_empty_frames_and_points_behind() -> None:
    world = World()
    t = np.array([6.0, 7.0, 8.0])
    hands, objs, imgs = _detections(world, t)
    objs[1], imgs[1] = np.zeros((0, 3)), np.zeros((0, 2))
    objs[2] = objs[2].copy()
    objs[2][:5, 2] = -5.0  # 5 m "behind" the board: behind the camera
    val = reprojection_through_chain(hands, world.X, world.target_pose, K, None, objs, imgs)
    assert np.isnan(val.per_frame_rms_px[1]) and val.n_points[1] == 0
    assert val.behind_camera.tolist() == [0, 0, 5] and val.n_points[2] == 49
    assert np.isfinite(val.overall_rms_px)


def test_reprojection_input_checks() -> None:
    world = World()
    t = np.array([6.0, 7.0])
    hands, objs, imgs = _detections(world, t)
    with pytest.raises(PoseDataError, match="2 hand poses but 1 object"):
        reprojection_through_chain(hands, world.X, world.target_pose, K, D, objs[:1], imgs)
    with pytest.raises(PoseDataError, match="54 object points but 53 image"):
        reprojection_through_chain(hands, world.X, world.target_pose, K, D, objs, [imgs[0][:-1], imgs[1]])
    with pytest.raises(CalibrationError, match="coefficients, got 3"):
        reprojection_through_chain(hands, world.X, world.target_pose, K, D[:3], objs, imgs)
    with pytest.raises(CalibrationError, match=r"\(3, 3\)"):
        reprojection_through_chain(hands, world.X, world.target_pose, K[:2], D, objs, imgs)
