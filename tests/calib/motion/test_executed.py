"""The planner's model on an executed motion keeps the refinement's bookkeeping: on a synthetic recording with
known white corner noise, a detector that misses some corners and object points in two precisions (as OpenCV's
ChArUco matching and the board give them), its information is the corner-level refinement's ``J^T W J`` within a
few percent, and both are the spread of the refinement's estimates over repeated noise."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calib import se3
from calib.motion.executed import board_points, executed_information, information_noise_px
from calib.motion.limits import CornerNoise, PlanningProblem
from calib.motion.planner import _initial_params
from calib.motion.trajectory import Excitation, TimeWarp
from calib.refine_corners import CornerObservations, refine_corners
from calib.streams import PoseStream

DURATION_S = 16.0
FPS = 10.0
EPOCH_NS = 1_767_225_600 * 10**9
PIXEL_PX = 0.1
DRAWS = 24


def _recording(problem: PlanningProblem) -> tuple[PoseStream, np.ndarray, np.ndarray, list[np.ndarray], np.ndarray]:
    ex = Excitation.around(
        problem.hand_T_eye, problem.base_T_target, problem.base_T_flange_start, problem.board_center, DURATION_S,
        _initial_params(np.random.default_rng(3)), TimeWarp(DURATION_S),
    )  # fmt: skip
    t_hand = np.arange(0.0, DURATION_S, 1 / 500)
    hand = PoseStream(EPOCH_NS + np.rint(t_hand * 1e9).astype(np.int64), ex.base_T_flanges(t_hand), "hand")
    t_eye = np.arange(0.5, DURATION_S - 0.5, 1 / FPS)
    eyes = se3.inv(problem.base_T_target) @ ex.base_T_flanges(t_eye) @ problem.hand_T_eye
    rng = np.random.default_rng(7)
    pts = problem.board_points
    keep = [rng.random(len(pts)) > rng.uniform(0.0, 0.4) for _ in t_eye]  # the detector misses up to 40 %
    # every other frame's object points as OpenCV's matching returns them (float32), the rest the board's
    obj = [(pts[k].astype(np.float32) if i % 2 else pts[k]).astype(np.float64) for i, k in enumerate(keep)]
    cam = np.einsum("kji,kmj->kmi", eyes[:, :3, :3], pts[None] - eyes[:, None, :3, 3])
    uv = cam[..., :2] / cam[..., 2:] * np.diag(problem.K)[:2] + problem.K[:2, 2]
    return hand, t_eye, uv, obj, np.array(keep)


def _fit(problem: PlanningProblem, hand: PoseStream, t_eye: np.ndarray, uv: np.ndarray, obj: list, keep: np.ndarray,
         rng: np.random.Generator):  # fmt: skip
    noisy = uv + PIXEL_PX * rng.standard_normal(uv.shape)
    stamps = EPOCH_NS + np.rint(t_eye * 1e9).astype(np.int64)
    corners = CornerObservations.from_views(stamps, [noisy[i][k] for i, k in enumerate(keep)], obj,
                                            (problem.width_px, problem.height_px))  # fmt: skip
    return refine_corners(hand, corners, problem.K, None, problem.hand_T_eye, problem.base_T_target, 0.0)


def test_board_points_are_each_corner_once(problem: PlanningProblem) -> None:
    pts = problem.board_points
    both = [pts, pts.astype(np.float32), pts[:5]]
    assert len(np.unique(np.vstack(both), axis=0)) == 2 * len(pts)  # what counting them naively gives
    np.testing.assert_allclose(board_points(both), pts, atol=1e-7)


def test_executed_information_is_the_refinements(problem: PlanningProblem) -> None:
    hand, t_eye, uv, obj, keep = _recording(problem)
    fit = _fit(problem, hand, t_eye, uv, obj, keep, np.random.default_rng(11))
    refinement = fit.refinement.spread.information
    noise = information_noise_px(fit)
    assert 0.9 * PIXEL_PX < noise < 1.1 * PIXEL_PX
    white = CornerNoise(noise, shift_px=(0.0, 0.0), timing_s=0.0)
    prob = replace(problem, board_points=board_points(obj), corners=white)
    model = executed_information(prob, hand.t_s(int(hand.t_ns[0])), hand.poses, t_eye, keep.sum(axis=1))
    # the same information in every direction: the generalised eigenvalues of the two matrices
    ratio = np.linalg.eigvals(np.linalg.solve(refinement, model.information)).real
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio
    # and both are the spread of the estimates: the errors whitened by either covariance have unit variance
    truth = np.zeros(13)
    errors = []
    for seed in range(DRAWS):
        f = _fit(problem, hand, t_eye, uv, obj, keep, np.random.default_rng(100 + seed))
        r = f.refinement
        xi_x = se3.log(se3.inv(problem.hand_T_eye) @ r.hand_T_eye)
        xi_y = se3.log(se3.inv(problem.base_T_target) @ r.base_T_target)
        errors.append(np.concatenate([xi_x, xi_y, [r.time_offset_s]]) - truth)
    e = np.array(errors)
    for info in (refinement, model.information):
        z = e @ np.linalg.cholesky(info)  # e^T I e = |L^T e|^2
        assert 0.75 < np.mean(z**2) < 1.3, np.mean(z**2)


def test_a_still_stretch_counts_once_in_both(problem: PlanningProblem) -> None:
    # the hand at rest for the first 3 s: its frames are one view (the same image, the same corners found), which
    # the refinement counts once; the model on the executed motion counts it once with each frame's share
    hand, t_eye, uv, obj, keep = _recording(problem)
    t_hand = hand.t_s(int(hand.t_ns[0]))
    rest = t_eye < 3.0
    m = int(np.flatnonzero(rest)[-1])
    poses = hand.poses.copy()
    poses[t_hand <= t_eye[m] + 0.02] = se3.interpolate_poses(t_hand, hand.poses, [t_eye[m] + 0.02])[0]
    still = PoseStream(hand.t_ns, poses, "hand")
    view = se3.inv(problem.base_T_target) @ poses[np.searchsorted(t_hand, t_eye[m])] @ problem.hand_T_eye
    cam = np.einsum("ji,mj->mi", view[:3, :3], problem.board_points - view[:3, 3])
    uv[rest] = cam[:, :2] / cam[:, 2:] * np.diag(problem.K)[:2] + problem.K[:2, 2]
    keep[rest] = keep[m]
    obj = [obj[m] if rest[i] else o for i, o in enumerate(obj)]
    fit = _fit(problem, still, t_eye, uv, obj, keep, np.random.default_rng(11))
    assert fit.still is not None and fit.still.merged == rest.sum() - 1
    white = CornerNoise(information_noise_px(fit), shift_px=(0.0, 0.0), timing_s=0.0)
    prob = replace(problem, board_points=board_points(obj), corners=white)
    share = np.where(rest, 1.0 / rest.sum(), 1.0)
    for counted, agrees in ((share, True), (None, False)):
        model = executed_information(prob, t_hand, poses, t_eye, keep.sum(axis=1), counted)
        ratio = np.linalg.eigvals(np.linalg.solve(fit.refinement.spread.information, model.information)).real
        assert np.all(np.abs(ratio - 1.0) < 0.05) == agrees, ratio
