"""The planner's objective and its exact gradient with respect to the amplitudes, in one pass.

:func:`objective_and_gradient` evaluates the objective of :mod:`calib.motion.planner` (the 8-norm of the
predicted sigmas over their targets, the mean log, the penalty of the constraint margins on the grid) and its
derivative by each of the :func:`~calib.motion.trajectory.n_parameters` amplitudes, hand-derived and vectorised:

* forward, the motion: the coordinates ``g(t)`` are linear in the amplitudes; the flange and camera poses follow
  through the derivative of the Rodrigues formula; speeds and accelerations through the central differences; the
  board outline's pixels through the projection; so the margins' tangents, taken only at the samples whose margin
  is in the penalty and at the information's instants;
* reverse, the information: from the value, the adjoints of the information, the detection-bias gradients and the
  persisting errors' middle (through ``d A^-1 = -A^-1 dA A^-1`` and ``d lambda_i = v_i^T dC v_i`` of the principal
  sigmas), then each frame's adjoints of its Jacobian, its corners' information, pixel sum and tilt, pulled back
  through every corner's projection to the camera pose (:func:`_corner_pullback`), and contracted at last with the
  poses' tangents by the 6 coordinates and the Jacobian's by the amplitudes. So no tangent of a corner's
  derivative or of a frame's information is formed: a value and gradient cost about four objectives.

L-BFGS-B then needs one evaluation per step instead of one per amplitude and one more (finite differences).
Piecewise pieces (the worst corner of the view margin, the worst axis of the workspace box, ``min(0, margin)``)
take the derivative of the active piece. Tested against central differences (tests/calib/motion/test_gradient.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.motion import constraints as cons
from calib.motion.information import (
    DENSE_MIDDLE_FRAMES,
    CornerFrames,
    bias_gradients,
    corner_frames,
    correlated_middle,
    correlated_scores,
    fast_sigmas,
    frame_information_matrix,
    sigma_targets,
)
from calib.motion.limits import CornerNoise, MotionLimits, PlanningProblem
from calib.motion.trajectory import N_COORDS, N_HARMONICS, Excitation, rodrigues

FloatArray = NDArray[np.float64]


#: contraction orders of :func:`_einsum` by subscripts and operand shapes: the planner evaluates the same products
#: on the same shapes every step, and finding the order costs about as much as a small product
_PATHS: dict[tuple[str, tuple[tuple[int, ...], ...]], list[object]] = {}


def _einsum(subscripts: str, *operands: FloatArray) -> FloatArray:
    """``np.einsum`` contracting pairwise in the best order (BLAS where it can): the tangents' products are large."""
    if len(operands) <= 2:
        return np.asarray(np.einsum(subscripts, *operands), dtype=np.float64)
    key = (subscripts, tuple(np.shape(x) for x in operands))
    path = _PATHS.get(key)
    if path is None:
        if len(_PATHS) > 256:  # shapes follow the grid; a long-lived process plans many
            _PATHS.clear()
        path = _PATHS[key] = np.einsum_path(subscripts, *operands, optimize="greedy")[0]
    return np.asarray(np.einsum(subscripts, *operands, optimize=path), dtype=np.float64)


#: below this angle (rad) the derivative coefficients of the Rodrigues formula are their series
_SERIES_ANGLE = 1e-3


def _hat(v: FloatArray) -> FloatArray:
    """Skew matrices (..., 3, 3) of vectors (..., 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)


def _swap(m: FloatArray) -> FloatArray:
    return np.swapaxes(m, -1, -2)


@dataclass(frozen=True)
class EyeTangents:
    """Camera poses along the motion and their derivatives.

    ``eyes`` (T, 4, 4) ``target_T_eye``; ``local`` (6, T, 4, 4) their derivatives by the coordinates ``g(t)``;
    ``basis`` (P, T) the derivative of amplitude ``p``'s coordinate by it (``g`` is linear in the amplitudes, each
    moving one coordinate, :data:`COORD_OF`), so the derivative by amplitude ``p`` is ``basis[p] * local[c(p)]``.
    """

    eyes: FloatArray
    local: FloatArray
    basis: FloatArray

    def by_params(self, local: FloatArray) -> FloatArray:
        """Derivatives (P, T, ...) by the amplitudes of a quantity whose derivatives by the coordinates are
        ``local`` (6, T, ...)."""
        extra = (None,) * (local.ndim - 2)
        return np.asarray(local[COORD_OF] * self.basis[(slice(None), slice(None), *extra)], dtype=np.float64)


#: the coordinate of g each amplitude moves (``params`` is (coordinate, harmonic, sin|cos) in C order)
COORD_OF = np.arange(N_COORDS * N_HARMONICS * 2) // (N_HARMONICS * 2)


def eyes_with_tangents(ex: Excitation, t_s: FloatArray) -> EyeTangents:
    """``target_T_eye`` at ``t_s`` and its derivatives (:class:`EyeTangents`)."""
    t = np.asarray(t_s, dtype=np.float64)
    tau = ex.warp.tau(t)
    w = 2.0 * np.pi * ex.frequencies_hz()  # (6, K)
    phase = w[None, :, :] * tau[:, None, None]  # (T, 6, K)
    # g_c(t) = ramp(t) sum_k a_ck sin(w tau) + b_ck (cos(w tau) - 1): linear in the amplitudes
    basis = np.stack([np.sin(phase), np.cos(phase) - 1.0], axis=-1) * ex.ramp(t)[:, None, None, None]
    p = ex.params.reshape(N_COORDS, N_HARMONICS, 2)
    g = np.einsum("tckj,ckj->tc", basis, p)

    theta_v = g[:, :3]
    theta = np.linalg.norm(theta_v, axis=1)
    big = theta >= _SERIES_ANGLE
    safe = np.where(big, theta, 1.0)
    a = np.where(theta < 1e-8, 1.0 - theta**2 / 6.0, np.sin(theta) / safe)
    b = np.where(theta < 1e-8, 0.5 - theta**2 / 24.0, (1.0 - np.cos(theta)) / safe**2)
    # d a / d theta_i = ca theta_i, d b / d theta_i = cb theta_i
    ca = np.where(big, (safe * np.cos(safe) - np.sin(safe)) / safe**3, -1.0 / 3.0 + theta**2 / 30.0)
    cb = np.where(big, (safe * np.sin(safe) - 2.0 * (1.0 - np.cos(safe))) / safe**4, -1.0 / 12.0 + theta**2 / 180.0)
    hat = _hat(theta_v)  # (T, 3, 3)
    hat2 = hat @ hat
    units = _hat(np.eye(3))[:, None]  # (3, 1, 3, 3): the derivative of hat by each component
    proj = theta_v.T[:, :, None, None]  # (3, T, 1, 1)
    d_rot = (
        ca[:, None, None] * proj * hat
        + a[:, None, None] * units
        + cb[:, None, None] * proj * hat2
        + b[:, None, None] * (units @ hat + hat @ units)
    )  # (3, T, 3, 3)
    motion = np.zeros((len(t), 4, 4))
    motion[:, :3, :3] = rodrigues(theta_v)
    motion[:, :3, 3] = g[:, 3:]
    motion[:, 3, 3] = 1.0
    d_motion = np.zeros((N_COORDS, len(t), 4, 4))
    d_motion[:3, :, :3, :3] = d_rot
    d_motion[3:, :, :3, 3] = np.eye(3)[:, None, :]
    tz = np.eye(4)
    tz[2, 3] = ex.pivot_depth_m
    pivot = ex.target_T_eye0 @ tz
    tz[2, 3] = -ex.pivot_depth_m
    coeff = np.moveaxis(basis, 0, -1).reshape(-1, len(t))  # (P, T)
    return EyeTangents(pivot @ motion @ tz, pivot @ d_motion @ tz, coeff)


def _small_rotvec_tangent(rot: FloatArray, d_rot: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`calib.motion.constraints.small_rotvec` (..., 3) and its tangents (P, ..., 3)."""

    def vee(m: FloatArray) -> FloatArray:
        return 0.5 * np.stack(
            [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
        )

    v, dv = vee(rot), vee(d_rot)
    s = np.linalg.norm(v, axis=-1)
    sc = np.clip(s, 0.0, 1.0 - 1e-12)
    big = s >= _SERIES_ANGLE
    safe = np.where(big, sc, 0.5)
    f = np.where(s > 1e-12, np.arcsin(sc) / np.maximum(s, 1e-300), 1.0)
    # f'(s) / s, with f = arcsin(s) / s
    fs = np.where(big, (safe / np.sqrt(1.0 - safe**2) - np.arcsin(safe)) / safe**3, 1.0 / 3.0 + 0.3 * s**2)
    dot = _einsum("...i,p...i->p...", v, dv)
    return v * f[..., None], dv * f[..., None] + v * (fs * dot)[..., None]


def _norm_tangent(x: FloatArray, dx: FloatArray) -> FloatArray:
    """Tangents (P, ...) of ``|x|`` over the last axis (0 where ``x`` is 0: its margins are far from a limit)."""
    n = np.linalg.norm(x, axis=-1)
    return _einsum("...i,p...i->p...", x, dx) / np.where(n > 1e-300, n, np.inf)


def _project_tangent(k: FloatArray, eyes: FloatArray, d_eyes: FloatArray, points: FloatArray) -> FloatArray:
    """Tangents (P, ..., M, 2) of :func:`calib.motion.constraints._project`."""
    rot, pos = eyes[..., :3, :3], eyes[..., :3, 3]
    rel = points[None, :, :] - pos[..., None, :]
    cam = rel @ rot
    d_cam = -d_eyes[..., None, :3, 3] @ rot + rel @ d_eyes[..., :3, :3]
    z = cam[..., 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    du = k[0, 0] * (d_cam[..., 0] / zs - cam[..., 0] * d_cam[..., 2] / zs**2) * front
    dv = k[1, 1] * (d_cam[..., 1] / zs - cam[..., 1] * d_cam[..., 2] / zs**2) * front
    return np.stack([du, dv], axis=-1)


def _take(values: FloatArray, index: NDArray[np.intp]) -> FloatArray:
    """``values`` (P, N, C) at ``index`` (N,) along the last axis: the tangent of the active piece."""
    return np.take_along_axis(values, np.broadcast_to(index[None, :, None], (len(values), len(index), 1)), -1)[..., 0]


def _margin_tangents(
    s: cons.Sampled,
    d: dict[str, FloatArray],
    problem: PlanningProblem,
    limits: MotionLimits,
) -> dict[str, FloatArray]:
    """Tangents (P, N) of :func:`~calib.motion.constraints.camera_margins` and
    :func:`~calib.motion.constraints.flange_margins`, from those of the samples ``d``."""
    u, v = s.pixels[..., 0], s.pixels[..., 1]
    du, dv = d["pixels"][..., 0], d["pixels"][..., 1]
    n = len(s.t_s)
    candidates = np.stack([u, v, problem.width_px - 1 - u, problem.height_px - 1 - v], -1).reshape(n, -1)
    d_candidates = np.stack([du, dv, -du, -dv], -1).reshape(len(du), n, -1)
    d_view = _take(d_candidates, np.argmin(candidates, axis=1))
    d_blur = _take(d["pixel_speed"], np.argmax(s.pixel_speed, axis=1)) * limits.exposure_s
    start = problem.base_T_flange_start[:3, 3]
    half = np.asarray(limits.workspace_half_extent_m)
    off = s.base_T_flanges[:, :3, 3] - start
    d_off = np.sign(off) * d["position"] / half
    return {
        "view_margin_px": d_view / cons._PX_SCALE,
        "max_view_angle_rad": d["view_cos"],
        "min_standoff_m": d["depth_m"] / limits.min_standoff_m,
        "max_standoff_m": -d["depth_m"] / limits.max_standoff_m,
        "blur_limit_px": -d_blur / limits.blur_limit_px,
        "workspace_half_extent_m": -_take(d_off, np.argmax(np.abs(off) / half, axis=1)),
        "max_speed_m_s": -_norm_tangent(s.velocity, d["velocity"]) / limits.max_speed_m_s,
        "max_angular_speed_rad_s": -_norm_tangent(s.omega_body, d["omega_body"]) / limits.max_angular_speed_rad_s,
        "max_acceleration_m_s2": -_norm_tangent(s.acceleration, d["acceleration"]) / limits.max_acceleration_m_s2,
        "max_angular_acceleration_rad_s2": -_norm_tangent(s.angular_acceleration, d["angular_acceleration"])
        / limits.max_angular_acceleration_rad_s2,
    }


def sample_with_tangents(
    ex: Excitation, problem: PlanningProblem, t_s: FloatArray
) -> tuple[cons.Sampled, dict[str, FloatArray]]:
    """:func:`calib.motion.constraints.sample` and the tangents (P, ...) of its fields (and of the camera and
    flange poses at ``t_s``: ``eyes``, ``flanges``)."""
    h = cons.DIFF_STEP_S
    t = np.asarray(t_s, dtype=np.float64)
    n = len(t)
    et = eyes_with_tangents(ex, np.concatenate([t - h, t, t + h]))
    eyes = et.eyes
    y, x_inv = ex.base_T_target, se3.inv(ex.hand_T_eye)
    flanges = (y @ eyes @ x_inv).reshape(3, n, 4, 4)
    d_eyes_local = et.local
    d_fl = et.by_params(y @ d_eyes_local @ x_inv).reshape(-1, 3, n, 4, 4)
    s = cons.sample_flanges(flanges, problem, t)
    fm, f0, fp = flanges[0, :, :3, :3], flanges[1, :, :3, :3], flanges[2, :, :3, :3]
    dm, d0, dp = d_fl[:, 0, :, :3, :3], d_fl[:, 1, :, :3, :3], d_fl[:, 2, :, :3, :3]
    _, dw_plus = _small_rotvec_tangent(_swap(f0) @ fp, _swap(d0) @ fp + _swap(f0) @ dp)
    _, dw_minus = _small_rotvec_tangent(_swap(fm) @ f0, _swap(dm) @ f0 + _swap(fm) @ d0)
    dw_plus, dw_minus = dw_plus / h, dw_minus / h
    dpos = d_fl[..., :3, 3]  # (P, 3, N, 3)
    # linear in the camera pose's tangent: by the 6 coordinates, then by the amplitudes
    d_pix = et.by_params(_project_tangent(problem.K, eyes, d_eyes_local, problem.board_outline())).reshape(
        -1, 3, n, 4, 2
    )
    pix = np.asarray(cons._project(problem.K, eyes.reshape(3, n, 4, 4), problem.board_outline()))
    diff = pix[2] - pix[0]
    e0 = eyes.reshape(3, n, 4, 4)[1]
    sight = np.asarray(problem.board_center, dtype=np.float64)[None, :] - e0[:, :3, 3]
    d_sight = -et.by_params(d_eyes_local[..., :3, 3]).reshape(-1, 3, n, 3)[:, 1]
    depth = np.linalg.norm(sight, axis=1)
    d_depth = _norm_tangent(sight, d_sight)
    d_view_cos = (
        np.sign(sight[:, 2]) * d_sight[..., 2] / np.maximum(depth, 1e-12)
        - np.abs(sight[:, 2]) * d_depth / np.maximum(depth, 1e-12) ** 2
    )
    tangents = {
        "eyes_local": d_eyes_local.reshape(N_COORDS, 3, n, 4, 4)[:, 1],
        "basis": et.basis.reshape(-1, 3, n)[:, 1],
        "flanges": d_fl[:, 1],
        "position": dpos[:, 1],
        "omega_body": 0.5 * (dw_plus + dw_minus),
        "velocity": (dpos[:, 2] - dpos[:, 0]) / (2 * h),
        "angular_acceleration": (dw_plus - dw_minus) / h,
        "acceleration": (dpos[:, 2] - 2 * dpos[:, 1] + dpos[:, 0]) / h**2,
        "pixels": d_pix[:, 1],
        "pixel_speed": _norm_tangent(diff, d_pix[:, 2] - d_pix[:, 0]) / (2 * h),
        "depth_m": d_depth,
        "view_cos": d_view_cos,
    }
    return s, tangents


def _corner_pullback(eyes: FloatArray, adj: FrameAdjoints, problem: PlanningProblem) -> tuple[FloatArray, FloatArray]:
    """The adjoints of the camera poses' rotations (K, 3, 3) and positions (K, 3) from those of the
    :class:`~calib.motion.information.CornerFrames` (``information``, ``pixel_sum``, ``tilt``; the corners in view
    held fixed: the set changes only at a step): a tangent ``(d_rot, d_pos)`` of the poses moves the objective by
    ``<d_rot, G> + <d_pos, h>``. Backwards through each corner's projection derivative ``P_kj``, so no tangent of
    ``P_kj`` is formed."""
    k_mat = problem.K
    pts = problem.board_points
    rot, pos = eyes[:, :3, :3], eyes[:, :3, 3]
    rel = pts[None, :, :] - pos[:, None, :]
    cam = np.einsum("kji,kmj->kmi", rot, rel)
    z = cam[..., 2]
    zs = np.where(z > 1e-3, z, 1e-3)
    fx, fy = float(k_mat[0, 0]), float(k_mat[1, 1])
    u = fx * cam[..., 0] / zs + k_mat[0, 2]
    v = fy * cam[..., 1] / zs + k_mat[1, 2]
    seen = (z > 1e-3) & (u >= 0) & (v >= 0) & (u <= problem.width_px - 1) & (v <= problem.height_px - 1)
    x, y = cam[..., 0], cam[..., 1]
    d_proj = np.zeros((*z.shape, 2, 3))
    d_proj[..., 0, 0] = fx / zs
    d_proj[..., 0, 2] = -fx * x / zs**2
    d_proj[..., 1, 1] = fy / zs
    d_proj[..., 1, 2] = -fy * y / zs**2
    rt = np.broadcast_to(_swap(rot)[:, None], (*z.shape, 3, 3))
    d_pose = np.concatenate([_hat(cam), -rt], axis=-1)  # (K, M, 3, 6)
    mask = seen[..., None, None]
    p = (d_proj @ d_pose) * mask  # (K, M, 2, 6)
    m_bar = 0.5 * (adj.information + _swap(adj.information))  # M_k is symmetric
    # d M_k = sum_j (dP^T P + P^T dP) / s^2, d pixel_sum = sum_j dP: the adjoint of each dP_kj
    x_bar = (2.0 / problem.corners.pixel_px**2 * (p @ m_bar[:, None]) + adj.pixel_sum[:, None]) * mask
    # dP = d(d_proj) d_pose + d_proj d(d_pose); both linear in the camera point's tangent d_cam (and d_rot)
    y1 = x_bar @ _swap(d_pose)  # (K, M, 2, 3): of d(d_proj)
    y2 = _swap(d_proj) @ x_bar  # (K, M, 3, 6): of d(d_pose) = [hat(d_cam), -d_rot^T]
    b = np.stack(
        [
            -fx * y1[..., 0, 2] / zs**2,
            -fy * y1[..., 1, 2] / zs**2,
            -fx * y1[..., 0, 0] / zs**2
            + 2 * fx * x * y1[..., 0, 2] / zs**3
            - fy * y1[..., 1, 1] / zs**2
            + 2 * fy * y * y1[..., 1, 2] / zs**3,
        ],
        axis=-1,
    )
    ya = y2[..., :3]
    b = b + np.stack([ya[..., 2, 1] - ya[..., 1, 2], ya[..., 0, 2] - ya[..., 2, 0], ya[..., 1, 0] - ya[..., 0, 1]], -1)
    # d_cam_kj = d_rot^T rel_kj - rot^T d_pos
    g = np.einsum("kml,kmi->kli", rel, b) - _swap(y2[..., 3:].sum(axis=1))
    h = -np.einsum("kli,ki->kl", rot, b.sum(axis=1))
    g[:, 2, :2] += adj.tilt  # tilt = the rotation's third row's first two entries
    return g, h


def _jacobian_tangent(
    rot_f: FloatArray,
    d_rot_f: FloatArray,
    d_pos_f: FloatArray,
    omega: FloatArray,
    d_omega: FloatArray,
    d_velocity: FloatArray,
    hand_T_eye: FloatArray,
    base_T_target: FloatArray,
    estimate_offset: bool,
) -> FloatArray:
    """Tangents (P, K, 6, n) of :func:`calib.motion.information.lean_motion_jacobian`."""
    rx, px = hand_T_eye[:3, :3], hand_T_eye[:3, 3]
    ry = base_T_target[:3, :3]
    d_rot_p = ry.T @ d_rot_f @ rx
    d_pos_p = (d_rot_f @ px + d_pos_f) @ ry
    shape = (*d_rot_f.shape[:2], 6, 12 + int(estimate_offset))
    d_jac = np.zeros(shape)
    d_jac[..., 3:6, 0:3] = d_rot_p
    d_jac[..., 0:3, 9:12] = -_swap(d_rot_p)
    d_jac[..., 3:6, 9:12] = _hat(d_pos_p)
    if estimate_offset:
        d_jac[..., 0:3, 12] = d_omega @ rx
        w_x = np.cross(omega, px)
        d_jac[..., 3:6, 12] = (
            _einsum("pkij,kj->pki", d_rot_f, w_x) + _einsum("kij,pkj->pki", rot_f, np.cross(d_omega, px)) + d_velocity
        ) @ ry
    return d_jac


def objective_and_gradient(
    ex: Excitation,
    problem: PlanningProblem,
    limits: MotionLimits,
    grid: FloatArray,
    info_w: FloatArray,
    weight: float,
    penalty_start: float = 0.0,
) -> tuple[float, FloatArray]:
    """The planner's objective ``value + weight * penalty`` of ``ex`` on ``grid`` (information from the instants
    with ``info_w`` > 0, each standing for that many frames; the penalty on margins below ``penalty_start``) and
    its gradient (P,) by ``ex.params``."""
    whole = cons.sample(ex, problem, grid)
    margins = cons.camera_margins(whole, problem, limits) | cons.flange_margins(
        whole, problem.base_T_flange_start, limits
    )
    short = {k: np.minimum(m - penalty_start, 0.0) for k, m in margins.items()}
    penalty = float(sum(np.mean(v**2) for v in short.values()))
    # the tangents only where they are needed: the information's instants and the samples with a margin in the
    # penalty (elsewhere the penalty is flat)
    active = np.logical_or.reduce([v < 0 for v in short.values()])
    need = (info_w > 0) | active
    s, d = sample_with_tangents(ex, problem, grid[need])
    d_margins = _margin_tangents(s, d, problem, limits)
    d_penalty = sum(d_margins[k] @ (2.0 * short[k][need]) for k in margins) / len(grid)

    stopgo = ex.warp.n_stops > 0
    offset = not stopgo
    keep = (info_w > 0)[need]
    w = info_w[need][keep]
    c = problem.corners
    # the information, its floor and the persisting errors' middle as flange_information computes them
    eyes = se3.inv(problem.base_T_target) @ s.base_T_flanges[keep] @ problem.hand_T_eye
    frames = corner_frames(eyes, problem.K, problem.board_points, problem.width_px, problem.height_px, c.pixel_px)
    info, jac = frame_information_matrix(
        s.base_T_flanges[keep], s.omega_body[keep], s.velocity[keep], problem.hand_T_eye, problem.base_T_target,
        frames, estimate_offset=offset, weight=w,
    )  # fmt: skip
    bias = middle = None
    if offset and c.bias_floor_px > 0:
        bias = bias_gradients(jac, frames, c.bias_floor_px, c.pixel_px, w)
    if offset and (max(c.shift_px) > 0 or c.timing_s > 0):
        scores = correlated_scores(jac, frames, c.pixel_px)
        middle = correlated_middle(scores, s.t_s[keep], np.array([*c.shift_px, c.timing_s]), c.corr_s, w)
    # reverse mode from here: the value's adjoints of the information, the floor's gradients and the middle, then
    # each frame's adjoints of its Jacobian, corner information, pixel sum and tilt, contracted at last with their
    # tangents (the corners' by the camera pose's 6 coordinates, the Jacobian's by the amplitudes)
    value, adj = _value_and_adjoints(info, bias, middle, offset)
    n_params = len(d["basis"])
    d_value = np.zeros(n_params)
    if adj is not None:
        frame_adj = _frame_adjoints(adj, frames, jac, w, s.t_s[keep], c, offset)
        g_rot, h_pos = _corner_pullback(eyes, frame_adj, problem)
        local = d["eyes_local"][:, keep]  # the camera poses' tangents by the 6 coordinates
        by_coord = np.einsum("ckab,kab->ck", local[..., :3, :3], g_rot) + np.einsum(
            "cka,ka->ck", local[..., :3, 3], h_pos
        )  # (6, K)
        d_value = np.sum(by_coord[COORD_OF] * d["basis"][:, keep], axis=1)
        rot_f = s.base_T_flanges[keep, :3, :3]
        d_jac = _jacobian_tangent(
            rot_f, d["flanges"][:, keep][..., :3, :3], d["flanges"][:, keep][..., :3, 3], s.omega_body[keep],
            d["omega_body"][:, keep], d["velocity"][:, keep], problem.hand_T_eye, problem.base_T_target, offset,
        )  # fmt: skip
        d_value = d_value + d_jac.reshape(n_params, -1) @ frame_adj.jacobian.ravel()
    total = value + weight * penalty
    return float(total), np.asarray(d_value + weight * d_penalty, dtype=np.float64)


@dataclass(frozen=True)
class Adjoints:
    """The objective's derivatives by the information (n, n), the floor's bias gradients (n, 2) and the persisting
    errors' middle (n, n) (None where the objective has none), each symmetric where its matrix is."""

    information: FloatArray
    bias: FloatArray | None
    middle: FloatArray | None


@dataclass(frozen=True)
class FrameAdjoints:
    """The objective's derivatives by each frame's Jacobian (K, 6, n), corner information ``M_k`` (K, 6, 6), pixel
    sum (K, 2, 6) and board tilt (K, 2)."""

    jacobian: FloatArray
    information: FloatArray
    pixel_sum: FloatArray
    tilt: FloatArray


def _frame_adjoints(
    adj: Adjoints,
    frames: CornerFrames,
    jac: FloatArray,
    w: FloatArray,
    t_k: FloatArray,
    c: CornerNoise,
    offset: bool,
) -> FrameAdjoints:
    """:class:`FrameAdjoints` from :class:`Adjoints`, backwards through ``info = sum_k w_k J_k^T M_k J_k``,
    :func:`calib.motion.information.bias_gradients` and the dense :func:`~calib.motion.information.correlated_middle`
    of :func:`~calib.motion.information.correlated_scores`."""
    m_k = frames.information
    a_info = adj.information
    mj = m_k @ jac  # (K, 6, n)
    j_bar = 2.0 * w[:, None, None] * (mj @ a_info)
    m_bar = w[:, None, None] * (jac @ a_info @ _swap(jac))
    ps_bar = np.zeros_like(frames.pixel_sum)
    tilt_bar = np.zeros_like(frames.tilt)
    s2 = c.pixel_px**2
    if adj.bias is not None:
        for col, rotate in enumerate((False, True)):
            tilt = frames.tilt if not rotate else np.stack([-frames.tilt[:, 1], frames.tilt[:, 0]], axis=1)
            shift = c.bias_floor_px * tilt  # (K, 2)
            pose_g = np.einsum("kai,ka->ki", frames.pixel_sum, shift) / s2  # (K, 6)
            b_col = adj.bias[:, col]
            j_bar += w[:, None, None] * pose_g[:, :, None] * b_col[None, None, :]
            g_bar = w[:, None] * (jac @ b_col)  # (K, 6)
            ps_bar += shift[:, :, None] * g_bar[:, None, :] / s2
            shift_bar = c.bias_floor_px * np.einsum("kai,ki->ka", frames.pixel_sum, g_bar) / s2
            if rotate:
                tilt_bar += np.stack([shift_bar[:, 1], -shift_bar[:, 0]], axis=1)
            else:
                tilt_bar += shift_bar
    if adj.middle is not None:
        if len(t_k) > DENSE_MIDDLE_FRAMES:
            raise ValueError(f"the gradient's grid has {len(t_k)} information instants (at most {DENSE_MIDDLE_FRAMES})")
        pose = _swap(frames.pixel_sum) / s2  # (K, 6, 2)
        if offset:
            pose = np.concatenate([pose, mj[:, :, 12:13]], axis=2)  # M_k J_k[:, 12]
        scores = _swap(jac) @ pose  # (K, n, m)
        rho = np.exp(-np.abs(np.subtract.outer(t_k, t_k)) / max(c.corr_s, 1e-9)) * np.outer(w, w)
        sizes = np.asarray([*c.shift_px, c.timing_s], dtype=np.float64)[: scores.shape[2]]
        pose_bar = np.zeros_like(pose)
        for m, size in enumerate(sizes):
            s_bar = 2.0 * size**2 * (rho @ scores[:, :, m] @ adj.middle)  # (K, n)
            j_bar += pose[:, :, m, None] * s_bar[:, None, :]
            pose_bar[:, :, m] = np.einsum("kin,kn->ki", jac, s_bar)
        ps_bar += _swap(pose_bar[:, :, :2]) / s2
        if offset:
            p_bar = pose_bar[:, :, 2]  # (K, 6), of M_k J_k[:, 12]
            m_bar += p_bar[:, :, None] * jac[:, None, :, 12]
            j_bar[:, :, 12] += np.einsum("kij,ki->kj", m_k, p_bar)
    return FrameAdjoints(j_bar, m_bar, ps_bar, tilt_bar)


def _value_and_adjoints(
    info: FloatArray, bias: FloatArray | None, middle: FloatArray | None, offset: bool
) -> tuple[float, Adjoints | None]:
    """``log || sigma / target ||_8 + 0.05 mean log(sigma / target)`` of the covariance (with the floor and the
    persisting errors, :func:`calib.motion.information.covariance_with_floor`) and its :class:`Adjoints` (None
    where the information cannot be inverted: the value is then :func:`fast_sigmas`' flat one)."""
    targets = sigma_targets(offset)
    try:
        dd = np.sqrt(np.clip(np.diag(info), 1e-300, None))
        a = np.linalg.inv(info / np.outer(dd, dd) + 1e-12 * np.eye(len(dd))) / np.outer(dd, dd)
    except np.linalg.LinAlgError:  # fast_sigmas' constant 1e3 sigmas: flat
        ratios = np.maximum(fast_sigmas(info, estimate_offset=offset, bias=bias, middle=middle) / targets, 1e-9)
        return float(np.log(np.sum(ratios**8) ** 0.125) + 0.05 * np.mean(np.log(ratios))), None
    cov = a
    if middle is not None:
        cov = cov + a @ middle @ a
    shift = None
    if bias is not None:
        shift = a @ bias
        cov = cov + shift @ shift.T
    sig, vecs = [], []
    for block in (slice(0, 3), slice(3, 6)):
        lam, vec = np.linalg.eigh(cov[block, block])
        sig.extend(np.sqrt(np.clip(lam, 0.0, None)))
        vecs.append(vec)
    if offset:
        sig.append(float(np.sqrt(max(cov[12, 12], 0.0))))
    sd = np.asarray(sig)
    raw = sd / targets
    ratios = np.maximum(raw, 1e-9)
    value = float(np.log(np.sum(ratios**8) ** 0.125) + 0.05 * np.mean(np.log(ratios)))
    d_ratios = ratios**7 / np.sum(ratios**8) + 0.05 / (len(ratios) * ratios)
    # d value / d sigma, and d sigma / d cov = v v^T / (2 sigma) (d lambda = v^T dC v)
    d_var = np.where(sd > 0, d_ratios / targets * (raw > 1e-9) / (2.0 * np.where(sd > 0, sd, 1.0)), 0.0)
    c_bar = np.zeros_like(cov)
    for i, block in enumerate((slice(0, 3), slice(3, 6))):
        v = vecs[i]
        c_bar[block, block] = (v * d_var[3 * i : 3 * i + 3]) @ v.T
    if offset:
        c_bar[12, 12] = d_var[6]
    # cov = a + a B a + (a b)(a b)^T, a = info^-1: the adjoint of a, then d a = -a d info a
    a_bar = c_bar.copy()
    middle_bar = bias_bar = None
    if middle is not None:
        a_bar += c_bar @ a @ middle + middle @ a @ c_bar
        middle_bar = a @ c_bar @ a
    if bias is not None and shift is not None:
        a_bar += c_bar @ shift @ bias.T + bias @ shift.T @ c_bar
        bias_bar = 2.0 * a @ c_bar @ shift
    info_bar = -a @ a_bar @ a
    return value, Adjoints(0.5 * (info_bar + info_bar.T), bias_bar, middle_bar)
