"""The planner's constraints, each a normalised margin over time (>= 0 holds, < 0 violated).

Names are the :class:`~calib.motion.limits.MotionLimits` fields they check, so the plan can say which limit binds.
Camera-side ones project the board through the rough X and the intrinsics; flange-side ones use central
differences of the poses; kinematic ones solve the UR arm's joints along the motion (:mod:`common.ur_kinematics`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.motion.limits import MotionLimits, PlanningProblem
from calib.motion.trajectory import Excitation
from common import ur_kinematics as urk

FloatArray = NDArray[np.float64]

#: central-difference step for speeds and accelerations (s)
DIFF_STEP_S = 0.01
#: a margin of 100 px counts as 1 (the view margin's scale)
_PX_SCALE = 100.0


@dataclass(frozen=True)
class Sampled:
    """An excitation sampled on a grid: what every constraint and the information need."""

    t_s: FloatArray
    target_T_eyes: FloatArray  # (N, 4, 4) at t
    base_T_flanges: FloatArray  # (N, 4, 4) at t
    omega_body: FloatArray  # (N, 3) flange, rad/s
    velocity: FloatArray  # (N, 3) flange origin, base frame, m/s
    angular_acceleration: FloatArray  # (N, 3) rad/s^2
    acceleration: FloatArray  # (N, 3) m/s^2
    pixels: FloatArray  # (N, 4, 2) the board outline's corners in the image
    pixel_speed: FloatArray  # (N, 4) px/s
    depth_m: FloatArray  # (N,) camera to board centre
    view_cos: FloatArray  # (N,) cosine of the angle between the board normal and the line of sight


def sample(ex: Excitation, problem: PlanningProblem, t_s: FloatArray) -> Sampled:
    """An excitation on the grid ``t_s``."""
    return sample_motion(ex.base_T_flanges, problem, t_s)


def sample_motion(flanges_at: Callable[[FloatArray], FloatArray], problem: PlanningProblem, t_s: FloatArray) -> Sampled:
    """Any flange motion ``flanges_at(t) -> (N, 4, 4)`` on the grid ``t_s``, seen through the rough X and Y."""
    h = DIFF_STEP_S
    t = np.asarray(t_s, dtype=np.float64)
    flanges = flanges_at(np.concatenate([t - h, t, t + h])).reshape(3, len(t), 4, 4)
    return sample_flanges(flanges, problem, t)


def sample_flanges(flanges: FloatArray, problem: PlanningProblem, t_s: FloatArray) -> Sampled:
    """:class:`Sampled` from the flange poses (3, N, 4, 4) at ``t_s - h``, ``t_s``, ``t_s + h`` (h =
    :data:`DIFF_STEP_S`)."""
    h = DIFF_STEP_S
    t = np.asarray(t_s, dtype=np.float64)
    eyes = se3.inv(problem.base_T_target) @ flanges @ problem.hand_T_eye
    fm, f0, fp = flanges
    w_plus = small_rotvec(np.swapaxes(f0[:, :3, :3], 1, 2) @ fp[:, :3, :3]) / h
    w_minus = small_rotvec(np.swapaxes(fm[:, :3, :3], 1, 2) @ f0[:, :3, :3]) / h
    p_m, p_0, p_p = fm[:, :3, 3], f0[:, :3, 3], fp[:, :3, 3]
    outline = problem.board_outline()
    pix = _project(problem.K, eyes, outline)  # (3, N, 4, 2)
    centre = np.asarray(problem.board_center, dtype=np.float64)
    e0 = eyes[1]
    sight = centre[None, :] - e0[:, :3, 3]
    depth = np.linalg.norm(sight, axis=1)
    view_cos = np.abs(sight[:, 2]) / np.maximum(depth, 1e-12)  # the board normal is the target frame's z
    return Sampled(
        t_s=t,
        target_T_eyes=e0,
        base_T_flanges=f0,
        omega_body=0.5 * (w_plus + w_minus),
        velocity=(p_p - p_m) / (2 * h),
        angular_acceleration=(w_plus - w_minus) / h,
        acceleration=(p_p - 2 * p_0 + p_m) / h**2,
        pixels=pix[1],
        pixel_speed=np.linalg.norm(pix[2] - pix[0], axis=-1) / (2 * h),
        depth_m=depth,
        view_cos=view_cos,
    )


def small_rotvec(rot: FloatArray) -> FloatArray:
    """Rotation vectors (..., 3) of rotations a few degrees at most (one difference step): the skew part,
    corrected to first order (``sin(theta) -> theta``), ten times cheaper than a general logarithm."""
    v = 0.5 * np.stack(
        [rot[..., 2, 1] - rot[..., 1, 2], rot[..., 0, 2] - rot[..., 2, 0], rot[..., 1, 0] - rot[..., 0, 1]], -1
    )
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.asarray(v * np.where(s > 1e-12, np.arcsin(np.clip(s, 0.0, 1.0)) / np.maximum(s, 1e-300), 1.0))


def _project(k: FloatArray, target_T_eyes: FloatArray, points: FloatArray) -> FloatArray:
    """Pixels (..., M, 2) of target-frame ``points`` (M, 3) seen from cameras ``target_T_eyes`` (..., 4, 4);
    points behind the camera go far outside the image."""
    rot = target_T_eyes[..., :3, :3]
    pos = target_T_eyes[..., :3, 3]
    cam = (points[None, :, :] - pos[..., None, :]) @ rot  # (..., M, 3): R^T (p - t) per point
    z = cam[..., 2]
    zs = np.where(z > 1e-3, z, 1e-3)
    u = k[0, 0] * cam[..., 0] / zs + k[0, 2]
    v = k[1, 1] * cam[..., 1] / zs + k[1, 2]
    behind = z <= 1e-3
    u = np.where(behind, -1e4, u)
    v = np.where(behind, -1e4, v)
    return np.stack([u, v], axis=-1)


def camera_margins(s: Sampled, problem: PlanningProblem, limits: MotionLimits) -> dict[str, FloatArray]:
    """Normalised margins of the camera-side limits (each (N,))."""
    u, v = s.pixels[..., 0], s.pixels[..., 1]
    edge = np.minimum.reduce([u, v, problem.width_px - 1 - u, problem.height_px - 1 - v])  # (N, 4)
    view_px = edge.min(axis=1)
    blur_px = s.pixel_speed.max(axis=1) * limits.exposure_s
    return {
        "view_margin_px": (view_px - limits.view_margin_px) / _PX_SCALE,
        "max_view_angle_rad": s.view_cos - np.cos(limits.max_view_angle_rad),
        "min_standoff_m": (s.depth_m - limits.min_standoff_m) / limits.min_standoff_m,
        "max_standoff_m": (limits.max_standoff_m - s.depth_m) / limits.max_standoff_m,
        "blur_limit_px": (limits.blur_limit_px - blur_px) / limits.blur_limit_px,
    }


def flange_margins(s: Sampled, start: FloatArray, limits: MotionLimits) -> dict[str, FloatArray]:
    """Normalised margins of the flange's workspace box, speed and acceleration limits (each (N,))."""
    offset = np.abs(s.base_T_flanges[:, :3, 3] - start[None, :3, 3]) / np.asarray(limits.workspace_half_extent_m)
    return {
        "workspace_half_extent_m": 1.0 - offset.max(axis=1),
        "max_speed_m_s": 1.0 - np.linalg.norm(s.velocity, axis=1) / limits.max_speed_m_s,
        "max_angular_speed_rad_s": 1.0 - np.linalg.norm(s.omega_body, axis=1) / limits.max_angular_speed_rad_s,
        "max_acceleration_m_s2": 1.0 - np.linalg.norm(s.acceleration, axis=1) / limits.max_acceleration_m_s2,
        "max_angular_acceleration_rad_s2": 1.0
        - np.linalg.norm(s.angular_acceleration, axis=1) / limits.max_angular_acceleration_rad_s2,
    }


def kinematic_margins(model: str, q: FloatArray, t_s: FloatArray, limits: MotionLimits) -> dict[str, FloatArray]:
    """Normalised margins of the joint limits, joint speeds and singularity distances along joints ``q`` (N, 6)."""
    dh = urk.get_model(model)
    q_lim = np.asarray(dh.q_limit_rad)
    qd = np.gradient(q, t_s, axis=0) if len(t_s) > 1 else np.zeros_like(q)
    qd_lim = limits.joint_speed_fraction * np.asarray(dh.qd_limit_rad_s)
    sing = urk.singularity_distances(dh, q)
    return {
        "joint_limits": 1.0 - (np.abs(q) / q_lim).max(axis=1),
        "joint_speed_fraction": 1.0 - (np.abs(qd) / qd_lim).max(axis=1),
        "min_wrist_sin": (sing.wrist - limits.min_wrist_sin) / limits.min_wrist_sin,
        "min_elbow_sin": (sing.elbow - limits.min_elbow_sin) / limits.min_elbow_sin,
        "min_shoulder_m": (sing.shoulder_m - limits.min_shoulder_m) / limits.min_shoulder_m,
    }


def describe_violation(name: str, margins: FloatArray, t_s: FloatArray) -> str:
    """``"view_margin_px at t = 3.20 s (margin -0.12)"``: where a constraint is worst."""
    i = int(np.argmin(margins))
    return f"{name} at t = {t_s[i]:.2f} s (normalised margin {margins[i]:+.3f})"
