"""Vectorised SE(3) helpers on ``(..., 4, 4)`` float64 arrays.

Rotations go through :class:`scipy.spatial.transform.Rotation`; quaternions are Hamilton, scalar last
(``quat_xyzw``). Screw parameters follow the paper's eq. (4): the rotation angle ``theta`` in [0, pi] and the
translation ``d`` along the unit rotation axis ``l``.
"""

from __future__ import annotations

import inspect

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]


def as_poses(poses: ArrayLike) -> FloatArray:
    """Return ``poses`` as a float64 array of shape ``(..., 4, 4)`` (no copy when already so)."""
    arr = np.asarray(poses, dtype=np.float64)
    if arr.shape[-2:] != (4, 4):
        raise ValueError(f"expected poses of shape (..., 4, 4), got {arr.shape}")
    return arr


def make_poses(rotations: ArrayLike, translations: ArrayLike) -> FloatArray:
    """Build ``(..., 4, 4)`` poses from rotation matrices ``(..., 3, 3)`` and translations ``(..., 3)``."""
    rot = np.asarray(rotations, dtype=np.float64)
    trans = np.asarray(translations, dtype=np.float64)
    lead = np.broadcast_shapes(rot.shape[:-2], trans.shape[:-1])
    out = np.zeros((*lead, 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = trans
    out[..., 3, 3] = 1.0
    return out


def inv(poses: ArrayLike) -> FloatArray:
    """Inverse of rigid transforms ``(..., 4, 4)``."""
    poses = as_poses(poses)
    rot_t = np.swapaxes(poses[..., :3, :3], -1, -2)
    return make_poses(rot_t, -np.einsum("...ij,...j->...i", rot_t, poses[..., :3, 3]))


def matrix_from_pos_quat(pos: ArrayLike, quat_xyzw: ArrayLike) -> FloatArray:
    """Poses from positions ``(..., 3)`` and quaternions ``(..., 4)`` (x, y, z, w; any sign, normalised here)."""
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    flat = quat.reshape(-1, 4)
    rot = Rotation.from_quat(flat).as_matrix().reshape(*quat.shape[:-1], 3, 3)
    return make_poses(rot, pos)


def pos_quat_from_matrix(poses: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Positions ``(..., 3)`` and unit quaternions ``(..., 4)`` (x, y, z, w) with w >= 0."""
    poses = as_poses(poses)
    lead = poses.shape[:-2]
    quat = Rotation.from_matrix(poses[..., :3, :3].reshape(-1, 3, 3)).as_quat(canonical=True)
    return poses[..., :3, 3].copy(), quat.reshape(*lead, 4)


def matrix_from_pos_rotvec(pos: ArrayLike, rotvec: ArrayLike) -> FloatArray:
    """Poses from positions ``(..., 3)`` and rotation vectors ``(..., 3)`` (axis * angle, radians)."""
    rv = np.asarray(rotvec, dtype=np.float64)
    rot = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(*rv.shape[:-1], 3, 3)
    return make_poses(rot, pos)


#: scipy >= 1.16 can skip its validity checks in ``Rotation.from_matrix`` (they cost more than the conversion)
_SKIP_CHECKS = {"assume_valid": True} if "assume_valid" in inspect.signature(Rotation.from_matrix).parameters else {}


def rotvec_from_matrix(rotations: ArrayLike) -> FloatArray:
    """Rotation vectors ``(..., 3)`` of rotation matrices ``(..., 3, 3)`` (angle in [0, pi]).

    The matrices are taken as proper rotations (streams are checked when built, :class:`calib.streams.PoseStream`,
    and everything here is their products): scipy's determinant and orthogonality checks, which took half the
    time of a million-pose calibration, are skipped. On rotations orthogonal to 1e-12 (float64 products) the result
    is the same to the bit; a matrix off by more loses scipy's re-orthogonalisation, an error of about that
    amount.
    """
    rot = np.asarray(rotations, dtype=np.float64)
    quat = Rotation.from_matrix(rot.reshape(-1, 3, 3), **_SKIP_CHECKS).as_quat()
    return _rotvec_from_quat(quat).reshape(*rot.shape[:-2], 3)


def quat_from_matrix(rotations: ArrayLike) -> FloatArray:
    """Unit quaternions ``(..., 4)`` (x, y, z, w; either sign) of rotation matrices ``(..., 3, 3)``, taken as proper
    rotations like :func:`rotvec_from_matrix` (scipy's checks skipped)."""
    rot = np.asarray(rotations, dtype=np.float64)
    return Rotation.from_matrix(rot.reshape(-1, 3, 3), **_SKIP_CHECKS).as_quat().reshape(*rot.shape[:-2], 4)


def _components(arr: FloatArray) -> FloatArray:
    """The last axis first, each component contiguous: elementwise arithmetic on long batches of 3- and 4-vectors
    runs about twice as fast on these rows as on the strided columns."""
    return np.ascontiguousarray(np.moveaxis(arr, -1, 0))


def quat_conj_mul(p_xyzw: FloatArray, q_xyzw: FloatArray) -> FloatArray:
    """``conj(p) (x) q`` (Hamilton product, scalar last): the quaternion of ``R_p^T R_q``, broadcast over leading
    axes."""
    px, py, pz, pw = _components(np.asarray(p_xyzw, dtype=np.float64))
    qx, qy, qz, qw = _components(np.asarray(q_xyzw, dtype=np.float64))
    out = np.empty((*np.broadcast_shapes(px.shape, qx.shape), 4))
    # vec = pw qv - qw pv - pv x qv, w = pw qw + pv . qv
    out[..., 0] = pw * qx - qw * px - (py * qz - pz * qy)
    out[..., 1] = pw * qy - qw * py - (pz * qx - px * qz)
    out[..., 2] = pw * qz - qw * pz - (px * qy - py * qx)
    out[..., 3] = pw * qw + px * qx + py * qy + pz * qz
    return out


def rotate_inverse(quat_xyzw: FloatArray, vectors: FloatArray) -> FloatArray:
    """``R^T v`` for the rotations of unit quaternions ``(..., 4)`` and vectors ``(..., 3)``:
    ``v + 2 w (u x v) + 2 u x (u x v)`` with ``u = -vec(q)``."""
    qx, qy, qz, w = _components(np.asarray(quat_xyzw, dtype=np.float64))
    vx, vy, vz = _components(np.asarray(vectors, dtype=np.float64))
    ux, uy, uz = -qx, -qy, -qz
    cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx  # u x v
    out = np.empty((*np.broadcast_shapes(qx.shape, vx.shape), 3))
    out[..., 0] = vx + 2.0 * (w * cx + (uy * cz - uz * cy))
    out[..., 1] = vy + 2.0 * (w * cy + (uz * cx - ux * cz))
    out[..., 2] = vz + 2.0 * (w * cz + (ux * cy - uy * cx))
    return out


def rotvec_from_quat(quat_xyzw: ArrayLike) -> FloatArray:
    """Rotation vectors ``(..., 3)`` of unit quaternions ``(..., 4)`` (either sign), angle in [0, pi]."""
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    return _rotvec_from_quat(quat.reshape(-1, 4)).reshape(*quat.shape[:-1], 3)


def _rotvec_from_quat(quat_xyzw: FloatArray) -> FloatArray:
    """Rotation vectors ``(N, 3)`` of unit quaternions ``(N, 4)``, angle in [0, pi].

    What scipy's ``as_rotvec`` computes, in numpy: a sixth of its time on a million rotations (it was the
    largest single cost of a million-pose calibration); the same to about 1e-15 rad.
    """
    v, w = quat_xyzw[:, :3], quat_xyzw[:, 3]
    s = np.linalg.norm(v, axis=1)
    aw = np.abs(w)  # q and -q are one rotation: the one with w >= 0 has its angle in [0, pi]
    angle = 2.0 * np.arctan2(s, aw)
    small = s < 1e-6  # angle / s -> 2 / |w| (1 + s^2 / 3 ...), |w| = 1 to 1e-12 there
    scale = np.empty_like(s)
    scale[small] = 2.0 / aw[small]
    scale[~small] = angle[~small] / s[~small]
    scale[w < 0] *= -1.0
    return scale[:, None] * v


def hat(vec: ArrayLike) -> FloatArray:
    """Skew-symmetric matrices ``[v]x`` ``(..., 3, 3)`` of vectors ``(..., 3)``."""
    v = np.asarray(vec, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _left_jacobian_inv(phi: FloatArray) -> FloatArray:
    """Inverse left Jacobian of SO(3) at rotation vectors ``phi`` ``(N, 3)``."""
    theta = np.linalg.norm(phi, axis=-1)
    k = hat(phi)
    k2 = k @ k
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    # coefficient of [phi]x^2: 1/theta^2 - (1 + cos)/(2 theta sin)
    coef = np.where(small, 1.0 / 12.0, 1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th)))
    return np.eye(3) - 0.5 * k + coef[..., None, None] * k2


def _left_jacobian(phi: FloatArray) -> FloatArray:
    """Left Jacobian of SO(3) at rotation vectors ``phi`` ``(N, 3)``."""
    theta = np.linalg.norm(phi, axis=-1)
    k = hat(phi)
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def log(poses: ArrayLike) -> FloatArray:
    """Twist coordinates ``(..., 6)`` = (v, omega) of ``poses`` (``poses = exp(twist)``)."""
    poses = as_poses(poses)
    lead = poses.shape[:-2]
    flat = poses.reshape(-1, 4, 4)
    phi = rotvec_from_matrix(flat[:, :3, :3])
    v = np.einsum("nij,nj->ni", _left_jacobian_inv(phi), flat[:, :3, 3])
    return np.concatenate([v, phi], axis=-1).reshape(*lead, 6)


def exp(twists: ArrayLike) -> FloatArray:
    """Poses ``(..., 4, 4)`` from twist coordinates ``(..., 6)`` = (v, omega)."""
    xi = np.asarray(twists, dtype=np.float64)
    lead = xi.shape[:-1]
    flat = xi.reshape(-1, 6)
    rot = Rotation.from_rotvec(flat[:, 3:]).as_matrix()
    trans = np.einsum("nij,nj->ni", _left_jacobian(flat[:, 3:]), flat[:, :3])
    return make_poses(rot, trans).reshape(*lead, 4, 4)


def relative(a_T_b: ArrayLike, a_T_c: ArrayLike) -> FloatArray:
    """``b_T_c = inv(a_T_b) @ a_T_c``, broadcast over leading axes."""
    return inv(a_T_b) @ as_poses(a_T_c)


def rotation_angle(rotations: ArrayLike) -> FloatArray:
    """Rotation angle in [0, pi] of rotation matrices ``(..., 3, 3)``, eq. (4), computed stably."""
    rot = np.asarray(rotations, dtype=np.float64)
    return np.linalg.norm(rotvec_from_matrix(rot), axis=-1)


def screw_parameters(poses: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Screw invariants of rigid motions, eqs. (3)-(4).

    Returns
    -------
    theta : (...,) rotation angle in [0, pi] (rad)
    d : (...,) translation along the rotation axis, ``t . l`` (translation units)
    axis : (..., 3) unit rotation axis ``l`` (``[0, 0, 0]`` for a pure translation)
    Both ``theta`` and ``d`` are invariant under conjugation ``Y @ T @ inv(Y)``.
    """
    poses = as_poses(poses)
    rv = rotvec_from_matrix(poses[..., :3, :3])
    theta = np.linalg.norm(rv, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.where(theta[..., None] > 1e-12, rv / theta[..., None], 0.0)
    d = np.einsum("...i,...i->...", poses[..., :3, 3], axis)
    return theta, d, axis


def rotation_error_rad(rot_a: ArrayLike, rot_b: ArrayLike) -> FloatArray:
    """Angle of ``rot_a^T rot_b`` (rad) for rotation matrices or poses ``(..., 3|4, 3|4)``."""
    a = np.asarray(rot_a, dtype=np.float64)[..., :3, :3]
    b = np.asarray(rot_b, dtype=np.float64)[..., :3, :3]
    return rotation_angle(np.swapaxes(a, -1, -2) @ b)


def translation_error(pose_a: ArrayLike, pose_b: ArrayLike) -> FloatArray:
    """Euclidean distance between the translations of two pose arrays."""
    a = as_poses(pose_a)
    b = as_poses(pose_b)
    return np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)


def mean_pose(poses: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """Chordal L2 mean of the rotations and arithmetic mean of the translations of ``(N, 4, 4)`` poses."""
    poses = as_poses(poses).reshape(-1, 4, 4)
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    rot = Rotation.from_matrix(poses[:, :3, :3]).mean(weights=w).as_matrix()
    trans = np.average(poses[:, :3, 3], axis=0, weights=w)
    return make_poses(rot, trans)


def interpolate_poses(t_s: ArrayLike, poses: ArrayLike, t_query_s: ArrayLike) -> FloatArray:
    """Linear interpolation of a pose trajectory: SLERP on rotations and lerp on translations.

    ``t_s`` (N,) strictly increasing, ``poses`` (N, 4, 4), ``t_query_s`` (M,) inside ``[t_s[0], t_s[-1]]``
    (values outside are clamped to the ends). Returns (M, 4, 4).
    """
    t = np.asarray(t_s, dtype=np.float64)
    q = np.clip(np.asarray(t_query_s, dtype=np.float64), t[0], t[-1])
    poses = as_poses(poses)
    idx = np.clip(np.searchsorted(t, q, side="right") - 1, 0, len(t) - 2)
    frac = (q - t[idx]) / (t[idx + 1] - t[idx])
    # whole rows gathered, then sliced (gathering strided 3x3 blocks of a long stream costs several times more)
    start, end = np.take(poses, idx, axis=0), np.take(poses, idx + 1, axis=0)
    r0 = np.ascontiguousarray(start[:, :3, :3])
    r1 = np.ascontiguousarray(end[:, :3, :3])
    delta = rotvec_from_matrix(np.swapaxes(r0, -1, -2) @ r1)
    rot = r0 @ Rotation.from_rotvec(delta * frac[:, None]).as_matrix()
    trans = (1.0 - frac)[:, None] * start[:, :3, 3] + frac[:, None] * end[:, :3, 3]
    return make_poses(rot, trans)
