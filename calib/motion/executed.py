"""The planner's model on a motion that was executed: its prediction at the recorded hand poses and detected frames.

A recording's achieved one-sigma is compared with what the planner's model (:func:`calib.motion.planner.
flange_information`) gives on the motion that actually ran, so that what the execution changed (frames lost, the
motion tracked) is told apart from what the model leaves out. The bookkeeping has to be the refinement's own:

* the board's corners once each (:func:`board_points`: a ChArUco frame's object points come from OpenCV's matching
  in float32, a tracked frame's from the board in float64, so ``np.unique`` over the detections counts a corner
  twice and doubles the information);
* each frame counts the corners that were detected in it, not every corner in view (:func:`executed_information`;
  the twin's detector finds 34.6 of 35 at 1280x720, about 23 at 320x240);
* the corner noise the refinement's information divides by (:func:`information_noise_px`: its residuals' Huber
  variance, which the heavier tails put above their MAD ``noise_px``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.motion.information import corner_frames
from calib.motion.limits import PlanningProblem
from calib.motion.planner import flange_information
from calib.refine_corners import HUBER_SIGMAS, CornerRefinement, corner_keys
from calib.uncertainty import observed_residuals

FloatArray = NDArray[np.float64]

#: half the interval (s) of the central differences that give the hand's velocities at the frames
VELOCITY_STEP_S = 0.01


def board_points(object_points: Sequence[FloatArray]) -> FloatArray:
    """(M, 3) the distinct board corners among per-frame object points (each (N_k, 3), any float precision)."""
    pts = np.vstack([np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in object_points])
    keys = corner_keys(pts)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.asarray(pts[np.sort(first)], dtype=np.float64)


def information_noise_px(fit: CornerRefinement, huber_sigmas: float = HUBER_SIGMAS) -> float:
    """The per-axis corner noise (px) the refinement's white information divides by: ``noise_px`` times the root
    of its Huber-weighted residual variance (:func:`calib.refine_corners._information_matrix`; ``huber_sigmas``
    the fit's threshold)."""
    spread = fit.refinement.spread
    r = np.asarray(spread.scaled_residuals, dtype=np.float64).ravel()
    j = np.asarray(spread.scaled_jacobian, dtype=np.float64).reshape(len(r), -1)
    w = np.minimum(1.0, huber_sigmas / np.maximum(np.abs(r), 1e-300))
    dof = max(observed_residuals(j, r) - j.shape[1], 1)
    return float(fit.noise_px * np.sqrt(np.sum(w * r**2) / dof))


@dataclass(frozen=True)
class ExecutedInformation:
    """The planner's information on an executed motion: ``information`` (n, n), the detection-bias gradients
    ``bias`` (n, 2) and the persisting errors' ``middle`` (n, n, or None) as
    :func:`calib.motion.planner.flange_information` gives them; ``t_s`` the frames' instants on the hand clock."""

    information: FloatArray
    bias: FloatArray | None
    middle: FloatArray | None
    t_s: FloatArray


def executed_information(
    problem: PlanningProblem,
    hand_t_s: FloatArray,
    base_T_hands: FloatArray,
    frame_t_s: FloatArray,
    detected: NDArray[np.int64] | None = None,
    share: FloatArray | None = None,
) -> ExecutedInformation:
    """The model of ``problem`` (its rig, camera, board and corner noise) on the hand motion ``base_T_hands`` (N, 4,
    4) at ``hand_t_s`` (N,), seen at the frame instants ``frame_t_s`` (K,) on the hand clock, each frame counting
    ``detected`` (K,) of its corners (default: every corner in view) and ``share`` (K,) of a view (default 1; a
    still stretch of n frames counts once, as the refinement counts it: ``1 / n`` each,
    :func:`calib.refine_corners.still_stretches`). Frames within :data:`VELOCITY_STEP_S` of the hand stream's ends
    are left out."""
    t = np.asarray(frame_t_s, dtype=np.float64)
    inside = (t > hand_t_s[0] + VELOCITY_STEP_S) & (t < hand_t_s[-1] - VELOCITY_STEP_S)
    t = t[inside]
    h = VELOCITY_STEP_S
    poses = se3.interpolate_poses(hand_t_s, base_T_hands, np.concatenate([t - h, t, t + h])).reshape(3, len(t), 4, 4)
    omega = se3.rotvec_from_matrix(np.swapaxes(poses[0, :, :3, :3], 1, 2) @ poses[2, :, :3, :3]) / (2 * h)
    velocity = (poses[2, :, :3, 3] - poses[0, :, :3, 3]) / (2 * h)
    weight = None
    if detected is not None:
        eyes = se3.inv(problem.base_T_target) @ poses[1] @ problem.hand_T_eye
        frames = corner_frames(eyes, problem.K, problem.board_points, problem.width_px, problem.height_px, 1.0)
        seen = np.asarray(detected, dtype=np.float64)[inside]
        weight = np.where(frames.corners > 0, seen / np.maximum(frames.corners, 1), 0.0)
    if share is not None:
        part = np.asarray(share, dtype=np.float64)[inside]
        weight = part if weight is None else weight * part
    problem = replace(problem, base_T_flange_start=poses[1, 0])
    info, bias, middle = flange_information(problem, t, poses[1], omega, velocity, weight, estimate_offset=True)
    return ExecutedInformation(info, bias, middle, t)
