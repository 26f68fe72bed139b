"""Step 8 of CHESS: the classic hand-eye solvers of OpenCV behind one interface, for comparison.

* ``cv2.calibrateHandEye`` (Tsai, Park, Horaud, Andreff, Daniilidis): inputs ``gripper2base = base_T_hand`` and
  ``target2cam = inv(target_T_eye)``; output ``cam2gripper = hand_T_eye``. ``base_T_target`` then follows as the
  chordal mean of ``base_T_hand @ X @ inv(target_T_eye)``.
* ``cv2.calibrateRobotWorldHandEye`` (Shah, Li): inputs ``world2cam = inv(target_T_eye)`` and
  ``base2gripper = inv(base_T_hand)``; outputs ``base2world = inv(base_T_target)`` and
  ``gripper2cam = inv(hand_T_eye)``.

These take synchronised *absolute* poses and build their motion pairs internally (Tsai, Park and Horaud use all
``i < j`` pairs, O(M^2)), so a long recording is first reduced to a well-spread subset: greedy farthest-point
sampling on the rotations, which is deterministic and keeps the rotation diversity that constrains X.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import CalibrationError, InsufficientMotionError, PoseDataError
from calib.handeye import estimate_base_T_target
from calib.options import CLASSIC_METHODS

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

_HAND_EYE = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
_ROBOT_WORLD = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}


@dataclass(frozen=True, eq=False)
class ClassicSolution:
    """Result of one classic solver.

    Attributes
    ----------
    hand_T_eye : (4, 4) X, ``p_hand = hand_T_eye @ p_eye``.
    base_T_target : (4, 4) target pose in the robot base frame.
    method : one of :data:`CLASSIC_METHODS`.
    used_indices : (K,) indices of the poses the solver was given (after subsampling).
    """

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    method: str
    used_indices: NDArray[np.int64]


def select_diverse_poses(base_T_hands: ArrayLike, max_poses: int) -> NDArray[np.int64]:
    """Indices (sorted) of at most ``max_poses`` poses chosen by farthest-point sampling on the rotations.

    Starts from the first pose and repeatedly adds the pose whose rotation is farthest (geodesic angle) from
    every pose chosen so far. Deterministic; O(M * max_poses).
    """
    hands = se3.as_poses(base_T_hands).reshape(-1, 4, 4)
    m = len(hands)
    if m <= max_poses:
        return np.arange(m, dtype=np.int64)
    quat = Rotation.from_matrix(hands[:, :3, :3]).as_quat()
    chosen = [0]
    # |q_i . q_j| = cos(angle / 2): farthest = smallest max-|dot| to the chosen set
    closeness = np.abs(quat @ quat[0])
    for _ in range(max_poses - 1):
        nxt = int(np.argmin(closeness))
        chosen.append(nxt)
        closeness = np.maximum(closeness, np.abs(quat @ quat[nxt]))
    return np.sort(np.asarray(chosen, dtype=np.int64))


def solve_classic(
    base_T_hands: ArrayLike, target_T_eyes: ArrayLike, method: str, *, max_poses: int = 80
) -> ClassicSolution:
    """Solve hand-eye (and robot-world) with an OpenCV method on synchronised absolute poses.

    Parameters
    ----------
    base_T_hands : (M, 4, 4) hand poses, metres.
    target_T_eyes : (M, 4, 4) eye poses at the same instants.
    method : one of :data:`CLASSIC_METHODS`.
    max_poses : cap on the poses handed to OpenCV (see :func:`select_diverse_poses`).

    Raises
    ------
    InsufficientMotionError : fewer than 3 poses.
    CalibrationError : OpenCV failed or returned a non-finite result.
    """
    key = method.lower()
    if key not in CLASSIC_METHODS:
        raise ValueError(f"unknown classic method {method!r}; choose one of {', '.join(CLASSIC_METHODS)}")
    hands = np.asarray(base_T_hands, dtype=np.float64)
    eyes = np.asarray(target_T_eyes, dtype=np.float64)
    if hands.ndim != 3 or hands.shape[1:] != (4, 4) or eyes.shape != hands.shape:
        raise PoseDataError(
            f"need base_T_hands and target_T_eyes of equal shape (M, 4, 4), got {hands.shape}, {eyes.shape}"
        )
    if not (np.all(np.isfinite(hands)) and np.all(np.isfinite(eyes))):
        raise PoseDataError("poses contain NaN or infinite values")
    if len(hands) < 3:
        raise InsufficientMotionError(f"{method} needs at least 3 synchronised poses, got {len(hands)}")
    if max_poses < 3:
        raise ValueError(f"max_poses must be >= 3, got {max_poses}")
    idx = select_diverse_poses(hands, max_poses)
    hands, eyes = hands[idx], eyes[idx]
    logger.debug("%s: %d of the poses used", key, len(idx))

    try:
        if key in _HAND_EYE:
            eye_T_target = se3.inv(eyes)
            rot, trans = cv2.calibrateHandEye(
                list(hands[:, :3, :3]),
                list(hands[:, :3, 3:4]),
                list(eye_T_target[:, :3, :3]),
                list(eye_T_target[:, :3, 3:4]),
                method=_HAND_EYE[key],
            )
            x = se3.make_poses(np.asarray(rot), np.asarray(trans).reshape(3))
            base_T_target = None
        else:
            eye_T_target = se3.inv(eyes)
            hand_T_base = se3.inv(hands)
            r_bw, t_bw, r_gc, t_gc = cv2.calibrateRobotWorldHandEye(
                list(eye_T_target[:, :3, :3]),
                list(eye_T_target[:, :3, 3:4]),
                list(hand_T_base[:, :3, :3]),
                list(hand_T_base[:, :3, 3:4]),
                method=_ROBOT_WORLD[key],
            )
            x = se3.inv(se3.make_poses(np.asarray(r_gc), np.asarray(t_gc).reshape(3)))
            base_T_target = se3.inv(se3.make_poses(np.asarray(r_bw), np.asarray(t_bw).reshape(3)))
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV {key} failed on {len(idx)} poses: {exc}") from exc
    if not np.all(np.isfinite(x)):
        raise CalibrationError(f"OpenCV {key} returned a non-finite hand_T_eye on {len(idx)} poses")
    # OpenCV may return a rotation a little off orthonormal: project it back.
    u, _, vt = np.linalg.svd(x[:3, :3])
    x[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    if base_T_target is None:
        base_T_target = estimate_base_T_target(hands, eyes, x)
    return ClassicSolution(x, base_T_target, key, idx)
