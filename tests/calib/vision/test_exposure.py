"""The camera's exposure at the pose level: stamps to mid-exposure, blurred frames left out, rolling-shutter poses
re-solved at the middle row's instant. Synthetic corners (projected, no rendering) from a known motion."""

from __future__ import annotations

import dataclasses
from collections import Counter

import cv2
import numpy as np

from calib import se3
from calib.camera_timing import BLUR_LIMIT_PX, CameraTiming
from calib.vision.detection import DetectionSet
from calib.vision.exposure import (
    MOTION_BLUR,
    ROLLING_SHUTTER,
    correct_rolling_shutter,
    leave_out_blurred,
    motion_blur_px,
    to_mid_exposure,
)

K = np.array([[914.0, 0.0, 639.5], [0.0, 914.0, 359.5], [0.0, 0.0, 1.0]])
D = np.zeros(5)
BOARD = np.array([[x * 0.03, y * 0.03, 0.0] for y in range(1, 6) for x in range(1, 8)])  # 35 inner corners
FPS = 30.0


def eye_T_target(t_s: np.ndarray, speed: float) -> np.ndarray:
    """The board 0.5 m ahead, turning about the camera's y axis at ``speed`` rad/s and sliding along x."""
    t = np.atleast_1d(t_s)
    rot = np.stack([cv2.Rodrigues(np.array([0.1 * np.sin(3 * s), speed * s, 0.0]))[0] for s in t])
    poses = se3.make_poses(rot, np.column_stack([-0.12 + 0.05 * t, -0.09 + 0.02 * np.sin(2 * t), 0.5 + 0 * t]))
    return poses


def detections(speed: float, timing: CameraTiming, n: int = 40) -> tuple[DetectionSet, np.ndarray]:
    """Corners of ``n`` frames stamped at the middle row's mid-exposure, each row seen at its own instant;
    and the true eye_T_target at the stamps."""
    t = np.arange(n) / FPS
    image_points, poses = [], eye_T_target(t, speed)
    for tk in t:
        uv = np.empty((len(BOARD), 2))
        row = np.full(len(BOARD), (timing.height_px - 1) / 2.0)
        for _ in range(4):  # the row a corner is seen in depends on when it is seen
            at = eye_T_target(tk + (row - (timing.height_px - 1) / 2.0) * timing.line_delay_s, speed)
            cam = np.einsum("nij,nj->ni", at[:, :3, :3], BOARD) + at[:, :3, 3]
            uv = (cam @ K.T)[:, :2] / (cam @ K.T)[:, 2:3]
            row = uv[:, 1]
        image_points.append(uv)
    target_T_eyes = []
    for uv in image_points:
        _, rvec, tvec = cv2.solvePnP(BOARD, uv, K, D, flags=cv2.SOLVEPNP_IPPE)
        rvec, tvec = cv2.solvePnPRefineLM(BOARD, uv, K, D, rvec, tvec)
        target_T_eyes.append(se3.inv(se3.make_poses(cv2.Rodrigues(rvec)[0], tvec.ravel())))
    det = DetectionSet(
        t_ns=np.round(t * 1e9).astype(np.int64), target_T_eyes=np.array(target_T_eyes), rms_px=np.zeros(n),
        n_corners=np.full(n, len(BOARD)), reasons=Counter(), frames_total=n, image_points=image_points,
        object_points=[BOARD.copy() for _ in range(n)], corner_ids=[np.arange(len(BOARD)) for _ in range(n)],
        image_size=(1280, 720), elapsed_s=1.0,
    )  # fmt: skip
    return det, poses


def pose_errors(det: DetectionSet, truth: np.ndarray) -> tuple[float, float]:
    est = se3.inv(det.target_T_eyes)[2:-2]  # inner frames: both neighbours
    rot = float(np.degrees(np.median(se3.rotation_error_rad(est, truth[2:-2]))))
    return rot, float(1e3 * np.median(np.linalg.norm(est[:, :3, 3] - truth[2:-2, :3, 3], axis=1)))


def test_stamps_move_to_the_middle_of_the_exposure() -> None:
    det, _ = detections(0.2, CameraTiming())
    timing = CameraTiming(6e-3, "rolling", 30e-6, "start_of_readout", 720)
    moved = to_mid_exposure(det, timing)
    np.testing.assert_array_equal(moved.t_ns - det.t_ns, round(timing.mid_exposure_offset_s() * 1e9))
    assert to_mid_exposure(det, CameraTiming()) is det


def test_rolling_shutter_poses_are_re_solved_at_the_middle_row() -> None:
    timing = CameraTiming(0.0, "rolling", 30e-6, "start_of_exposure", 720)
    det, truth = detections(0.6, timing)
    before = pose_errors(det, truth)
    corrected, n = correct_rolling_shutter(det, timing, K, D)
    after = pose_errors(corrected, truth)
    assert n == len(det)
    assert before[0] > 0.05  # the skew of a single PnP pose of a rolling-shutter frame
    assert after[0] < 0.1 * before[0] and after[1] < 0.1 * before[1], (before, after)
    assert correct_rolling_shutter(det, CameraTiming(), K, D) == (det, 0)  # a global shutter is left alone


def test_the_rolling_shutter_correction_is_the_same_on_any_number_of_threads() -> None:
    """Each frame is re-solved from the previous iteration's poses alone: splitting the frames over threads changes
    nothing (bit for bit), whatever the split (more threads than frames included)."""
    timing = CameraTiming(0.0, "rolling", 30e-6, "start_of_exposure", 720)
    det, _ = detections(0.6, timing)
    one, n_one = correct_rolling_shutter(det, timing, K, D, threads=1)
    for threads in (2, 3, 1000):
        many, n_many = correct_rolling_shutter(det, timing, K, D, threads=threads)
        assert n_many == n_one
        np.testing.assert_array_equal(many.target_T_eyes, one.target_T_eyes)


def _frames(det: DetectionSet, keep: np.ndarray) -> DetectionSet:
    return dataclasses.replace(det, t_ns=det.t_ns[keep], target_T_eyes=det.target_T_eyes[keep],
                               rms_px=det.rms_px[keep], n_corners=det.n_corners[keep],
                               image_points=[det.image_points[i] for i in keep],
                               object_points=[det.object_points[i] for i in keep],
                               corner_ids=[det.corner_ids[i] for i in keep], frames_total=len(keep))  # fmt: skip


def test_the_rolling_shutter_poses_solved_before_give_the_poses_solved_at_once() -> None:
    """Frames solved while a recording is written (the first ones, then more) give at its end the poses of one
    solve of all of them, bit for bit; only the frames whose neighbours changed and the new ones are solved again."""
    timing = CameraTiming(0.0, "rolling", 30e-6, "start_of_exposure", 720)
    det, _ = detections(0.6, timing)
    m = len(det)
    at_once, n = correct_rolling_shutter(det, timing, K, D, threads=1)
    solved: dict[bytes, np.ndarray] = {}
    for upto in (m // 3, 2 * m // 3):
        correct_rolling_shutter(_frames(det, np.arange(upto)), timing, K, D, solved_before=solved)
    before = len(solved)
    assert before == 2 * (2 * m // 3) + 3 * 1  # 2 iterations; the first part's last frames solved again
    again, n_again = correct_rolling_shutter(det, timing, K, D, threads=2, solved_before=solved)
    assert n_again == n and again.target_T_eyes is not None and at_once.target_T_eyes is not None
    np.testing.assert_array_equal(again.target_T_eyes, at_once.target_T_eyes)
    assert len(solved) - before == 2 * (m - 2 * m // 3) + 3  # the new frames, the last one and the two before it


def test_a_rolling_shutter_frame_without_close_neighbours_is_left_out() -> None:
    timing = CameraTiming(0.0, "rolling", 30e-6, "start_of_exposure", 720)
    det, truth = detections(0.6, timing)
    # frames 10-14, 20-29 and 31-39 dropped: 15 and 19 have a neighbour on one side only, 30 has none
    keep = np.r_[0:10, 15:20, 30]
    sub = dataclasses.replace(det, t_ns=det.t_ns[keep], target_T_eyes=det.target_T_eyes[keep],
                              rms_px=det.rms_px[keep], n_corners=det.n_corners[keep],
                              image_points=[det.image_points[i] for i in keep],
                              object_points=[det.object_points[i] for i in keep],
                              corner_ids=[det.corner_ids[i] for i in keep], frames_total=len(keep))  # fmt: skip
    corrected, n = correct_rolling_shutter(sub, timing, K, D)
    assert n == len(keep) - 1 and len(corrected) == n  # frame 30: no neighbour within 4 periods
    assert corrected.reasons[ROLLING_SHUTTER] == 1 and det.t_ns[30] not in corrected.t_ns
    kept, n_kept = correct_rolling_shutter(sub, timing, K, D, leave_out=False)
    assert n_kept == n and len(kept) == len(keep)  # kept with its skewed pose
    np.testing.assert_allclose(kept.target_T_eyes[-1], sub.target_T_eyes[-1], atol=1e-12)
    # the one-sided frames at the edges of the gaps are corrected as well as the central ones
    est = se3.inv(corrected.target_T_eyes)
    err_mm = 1e3 * np.linalg.norm(est[:, :3, 3] - truth[keep[:-1], :3, 3], axis=1)
    raw = 1e3 * np.linalg.norm(se3.inv(sub.target_T_eyes)[:-1, :3, 3] - truth[keep[:-1], :3, 3], axis=1)
    assert np.max(err_mm) < 0.2 * np.median(raw), (err_mm, raw)


def test_motion_blur_is_measured_and_fast_frames_are_left_out() -> None:
    det, _ = detections(0.0, CameraTiming(), n=30)  # slow: the sideways slide only
    blur = motion_blur_px(det, K, 8e-3)
    assert blur.shape == (30,) and np.all(blur > 0)
    assert np.all(motion_blur_px(det, K, 0.0) == 0)
    fast, _ = detections(4.0, CameraTiming(), n=30)  # 4 rad/s: ~30 px of motion in 8 ms
    fast_blur = motion_blur_px(fast, K, 8e-3)
    assert np.median(fast_blur) > 10 * np.median(blur)
    kept, screen = leave_out_blurred(fast, K, 8e-3)
    assert screen.frames_left_out == int(np.sum(fast_blur > BLUR_LIMIT_PX)) > 0
    assert len(kept) == len(fast) - screen.frames_left_out and kept.reasons[MOTION_BLUR] == screen.frames_left_out
    assert screen.to_dict()["limit_px"] == BLUR_LIMIT_PX
    same, none = leave_out_blurred(det, K, 0.0)
    assert same is det and none.frames_left_out == 0


def test_blur_of_a_frame_without_neighbours_is_not_measured() -> None:
    det, _ = detections(0.5, CameraTiming(), n=6)
    t = det.t_ns.copy()
    t[3:] += 10**9  # a 1 s gap after frame 2 ...
    t[3] -= 5 * 10**8  # ... and frame 3 in its middle, 0.5 s from both its neighbours
    blur = motion_blur_px(dataclasses.replace(det, t_ns=t), K, 5e-3)
    assert np.isnan(blur[3]) and np.all(np.isfinite(np.delete(blur, 3)))
    kept, screen = leave_out_blurred(dataclasses.replace(det, t_ns=t), K, 5e-3)
    assert screen.frames_unknown == 1 and len(kept) == len(det)  # not measured: kept
