"""Universal Robots arm kinematics from the public Denavit-Hartenberg parameters of each model.

Forward kinematics, a numerical inverse near a given joint vector, the geometric Jacobian and distances from the
arm's three singularities. In ``common`` (layer 0) because both the motion planner (``calib.motion``) and the
obeying UR twin (``drivers.sim``) need it, and they never import each other.

Conventions
-----------
Standard (distal) DH as Universal Robots publish it: link ``i`` is ``Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``
with ``theta_i = q_i`` (all published theta offsets are 0). ``base_T_flange`` maps flange (tool0, no TCP offset)
coordinates to the robot's base frame, metres. Joint vectors are ``q_rad`` of shape ``(..., 6)``.
The Jacobian maps joint speeds (rad/s) to the flange's twist in the base frame, ``[v (m/s); omega (rad/s)]``,
``v`` being the velocity of the flange origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from common.errors import HandEyeError

FloatArray = npt.NDArray[np.float64]

_HALF_PI = np.pi / 2


class UnreachablePoseError(HandEyeError):
    """A flange pose the arm cannot reach near the given joints (outside the workspace, or through a singularity)."""


@dataclass(frozen=True)
class DH:
    """One UR model: DH parameters (metres, rad) and the controller's joint position and speed limits."""

    name: str
    a_m: tuple[float, float, float, float, float, float]
    d_m: tuple[float, float, float, float, float, float]
    alpha_rad: tuple[float, float, float, float, float, float]
    #: joint position range (rad), symmetric: every UR joint turns +-360 deg
    q_limit_rad: tuple[float, float, float, float, float, float] = (2 * np.pi,) * 6
    #: maximum joint speeds (rad/s) from the model's data sheet
    qd_limit_rad_s: tuple[float, float, float, float, float, float] = (np.pi,) * 6

    @property
    def reach_m(self) -> float:
        """Shoulder to wrist-centre length when stretched (|a2| + |a3|), a scale for the workspace."""
        return abs(self.a_m[1]) + abs(self.a_m[2])


_ALPHA = (_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0)
_DEG = np.pi / 180


def _model(
    name: str, a2: float, a3: float, d: tuple[float, float, float, float, float, float], qd_deg: tuple[float, ...]
) -> DH:
    return DH(
        name=name,
        a_m=(0.0, a2, a3, 0.0, 0.0, 0.0),
        d_m=d,
        alpha_rad=_ALPHA,
        qd_limit_rad_s=tuple(v * _DEG for v in qd_deg),  # type: ignore[arg-type]
    )


#: The public DH parameters of Universal Robots' arms (their "parameters for calculations of kinematics and
#: dynamics" page), CB3 (``UR3``, ``UR5``, ``UR10``) and e-Series; the joint speed limits of each data sheet.
UR_MODELS: dict[str, DH] = {
    m.name: m
    for m in (
        _model("UR3", -0.24365, -0.21325, (0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819), (180,) * 3 + (360,) * 3),
        _model("UR5", -0.425, -0.39225, (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823), (180,) * 6),
        _model("UR10", -0.612, -0.5723, (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922), (120, 120) + (180,) * 4),
        _model("UR3e", -0.24355, -0.2132, (0.15185, 0.0, 0.0, 0.13105, 0.08535, 0.0921), (180,) * 3 + (360,) * 3),
        _model("UR5e", -0.425, -0.3922, (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996), (180,) * 6),
        _model("UR10e", -0.6127, -0.57155, (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655), (120, 120) + (180,) * 4),
        _model("UR16e", -0.4784, -0.36, (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655), (120, 120) + (180,) * 4),
    )
}


def get_model(model: str | DH) -> DH:
    """The DH parameters of ``model`` (a name of :data:`UR_MODELS` or a :class:`DH` itself)."""
    if isinstance(model, DH):
        return model
    try:
        return UR_MODELS[model]
    except KeyError:
        raise HandEyeError(f"unknown UR model {model!r} (known: {', '.join(UR_MODELS)})") from None


def _link_transforms(dh: DH, q_rad: FloatArray) -> FloatArray:
    """``(..., 6, 4, 4)``: each link's ``Rz(q) Tz(d) Tx(a) Rx(alpha)``."""
    q = np.asarray(q_rad, dtype=np.float64)
    ct, st = np.cos(q), np.sin(q)
    a = np.asarray(dh.a_m)
    d = np.asarray(dh.d_m)
    ca, sa = np.cos(np.asarray(dh.alpha_rad)), np.sin(np.asarray(dh.alpha_rad))
    t = np.zeros((*q.shape, 4, 4))
    t[..., 0, 0] = ct
    t[..., 0, 1] = -st * ca
    t[..., 0, 2] = st * sa
    t[..., 0, 3] = a * ct
    t[..., 1, 0] = st
    t[..., 1, 1] = ct * ca
    t[..., 1, 2] = -ct * sa
    t[..., 1, 3] = a * st
    t[..., 2, 1] = sa
    t[..., 2, 2] = ca
    t[..., 2, 3] = d
    t[..., 3, 3] = 1.0
    return t


def _frames(dh: DH, q_rad: FloatArray) -> FloatArray:
    """``(..., 7, 4, 4)``: ``base_T_link_i`` for i = 0 (the base itself) .. 6 (the flange)."""
    links = _link_transforms(dh, q_rad)
    out = np.empty((*links.shape[:-3], 7, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    for i in range(6):
        out[..., i + 1, :, :] = out[..., i, :, :] @ links[..., i, :, :]
    return out


def _as_joints(q_rad: npt.ArrayLike) -> FloatArray:
    q = np.asarray(q_rad, dtype=np.float64)
    if q.shape[-1:] != (6,):
        raise HandEyeError(f"joint positions must have shape (..., 6), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise HandEyeError("joint positions must be finite")
    return q


def forward(model: str | DH, q_rad: npt.ArrayLike) -> FloatArray:
    """``base_T_flange`` ``(..., 4, 4)`` of joint positions ``q_rad`` ``(..., 6)``."""
    dh = get_model(model)
    return _frames(dh, _as_joints(q_rad))[..., 6, :, :]


def jacobian(model: str | DH, q_rad: npt.ArrayLike) -> FloatArray:
    """Geometric Jacobian ``(..., 6, 6)``: joint speeds to the flange twist ``[v; omega]`` in the base frame."""
    dh = get_model(model)
    return _jacobian_of_frames(_frames(dh, _as_joints(q_rad)))


def manipulability(model: str | DH, q_rad: npt.ArrayLike) -> FloatArray:
    """Yoshikawa's measure ``sqrt(det(J J^T))`` ``(...,)``, with the linear rows in units of the arm's reach."""
    dh = get_model(model)
    jac = jacobian(dh, q_rad).copy()
    jac[..., :3, :] /= dh.reach_m
    return np.abs(np.linalg.det(jac))


@dataclass(frozen=True)
class SingularityDistances:
    """How far joint positions are from each of the UR arm's three singularities (arrays ``(...,)``).

    ``wrist`` = ``|sin q5|`` (axes 4 and 6 align at 0), ``elbow`` = ``|sin q3|`` (arm stretched or folded),
    ``shoulder_m`` = ``sqrt(r^2 - d4^2)`` with ``r`` the wrist point's distance from joint 1's axis (metres; 0 when
    the wrist point lies in the plane of joints 1 and 2's axes).
    """

    wrist: FloatArray
    elbow: FloatArray
    shoulder_m: FloatArray


def singularity_distances(model: str | DH, q_rad: npt.ArrayLike) -> SingularityDistances:
    """Distances of ``q_rad`` ``(..., 6)`` from the wrist, elbow and shoulder singularities."""
    dh = get_model(model)
    q = _as_joints(q_rad)
    frames = _frames(dh, q)
    # the wrist point (origin of frame 5, on the axes of joints 5 and 6) on the cylinder of radius d4 around joint
    # 1's axis is the shoulder singularity: joint 1 then moves it only along the tangent, the arm loses a direction
    wrist_point = frames[..., 5, :3, 3]
    radial_sq = wrist_point[..., 0] ** 2 + wrist_point[..., 1] ** 2
    shoulder = np.sqrt(np.maximum(radial_sq - dh.d_m[3] ** 2, 0.0))
    return SingularityDistances(wrist=np.abs(np.sin(q[..., 4])), elbow=np.abs(np.sin(q[..., 2])), shoulder_m=shoulder)


def _rotvec_from_matrix(rot: FloatArray) -> FloatArray:
    """Rotation vectors ``(..., 3)`` of rotation matrices ``(..., 3, 3)`` (numpy only: the inverse's inner loop),
    through the quaternion of the largest component (Shepperd's method: accurate up to and at pi)."""
    m = rot
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    diag = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
    choice = np.argmax(np.concatenate([diag, tr[..., None]], axis=-1), axis=-1)
    q = np.empty((*m.shape[:-2], 4))  # (x, y, z, w), unnormalised
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        sel = choice == i
        qi = np.empty((*m.shape[:-2], 4))
        qi[..., i] = 1.0 + 2.0 * m[..., i, i] - tr
        qi[..., j] = m[..., j, i] + m[..., i, j]
        qi[..., k] = m[..., k, i] + m[..., i, k]
        qi[..., 3] = m[..., k, j] - m[..., j, k]
        q = np.where(sel[..., None], qi, q) if i else qi
    qw = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], 1.0 + tr], axis=-1
    )
    q = np.where((choice == 3)[..., None], qw, q)
    q = q * np.where(q[..., 3:] < 0, -1.0, 1.0)  # w >= 0: the angle in [0, pi]
    vec = q[..., :3]
    norm = np.linalg.norm(vec, axis=-1)
    angle = 2.0 * np.arctan2(norm, q[..., 3])
    scale = np.where(norm > 1e-300, angle / np.maximum(norm, 1e-300), 2.0 / np.maximum(q[..., 3], 1e-300))
    return np.asarray(vec * scale[..., None], dtype=np.float64)


def _pose_error(base_T_target: FloatArray, base_T_current: FloatArray) -> FloatArray:
    """``(..., 6)`` twist in the base frame taking ``current`` to ``target``: ``[dp; rotvec]``."""
    dp = base_T_target[..., :3, 3] - base_T_current[..., :3, 3]
    r_err = base_T_target[..., :3, :3] @ np.swapaxes(base_T_current[..., :3, :3], -1, -2)
    return np.concatenate([dp, _rotvec_from_matrix(r_err)], axis=-1)


def _jacobian_of_frames(frames: FloatArray) -> FloatArray:
    z = frames[..., :6, :3, 2]  # axis of joint i is z of frame i-1
    p = frames[..., :6, :3, 3]
    p_flange = frames[..., 6, None, :3, 3]
    jac = np.empty((*frames.shape[:-3], 6, 6))
    jac[..., :3, :] = np.swapaxes(np.cross(z, p_flange - p), -1, -2)
    jac[..., 3:, :] = np.swapaxes(z, -1, -2)
    return jac


#: inverse kinematics converges when the position error is below this (m) and the rotation error below 1e-9 rad
IK_TOLERANCE_M = 1e-9
_IK_MAX_ITERATIONS = 60
_IK_DAMPING = 1e-6
_IK_STRIDE = 20


def inverse(
    model: str | DH,
    base_T_flange: npt.ArrayLike,
    q_near: npt.ArrayLike,
    *,
    max_step_rad: float = 0.25,
) -> FloatArray:
    """Joint positions ``(..., 6)`` reaching ``base_T_flange`` ``(..., 4, 4)``, on the branch of ``q_near``.

    Damped Gauss-Newton on the pose error starting at ``q_near`` (``(6,)`` or ``(..., 6)``), each step clipped to
    ``max_step_rad``; from a seed close to the answer (the previous sample of a trajectory) it converges in two or
    three iterations. Raises :class:`UnreachablePoseError` naming the worst pose when it does not converge.
    """
    dh = get_model(model)
    q, size = inverse_each(dh, base_T_flange, q_near, max_step_rad=max_step_rad)
    if np.all(size < IK_TOLERANCE_M):
        return q
    worst = np.unravel_index(int(np.argmax(size)), size.shape) if size.ndim else ()
    raise UnreachablePoseError(
        f"{dh.name}: no joint solution near the seed for pose {worst} (residual {float(np.max(size)):.3g} "
        f"m or rad after {_IK_MAX_ITERATIONS} iterations): outside the workspace or through a singularity"
    )


def inverse_each(
    model: str | DH,
    base_T_flange: npt.ArrayLike,
    q_near: npt.ArrayLike,
    *,
    max_step_rad: float = 0.25,
) -> tuple[FloatArray, FloatArray]:
    """:func:`inverse` without raising: the joints ``(..., 6)`` and each pose's residual ``(...,)`` (m or rad;
    converged where below :data:`IK_TOLERANCE_M`), for many seeds or poses of which some may not converge."""
    dh = get_model(model)
    target = np.asarray(base_T_flange, dtype=np.float64)
    if target.shape[-2:] != (4, 4):
        raise HandEyeError(f"base_T_flange must have shape (..., 4, 4), got {target.shape}")
    q_seed = _as_joints(q_near)
    q = np.broadcast_to(q_seed, (*np.broadcast_shapes(target.shape[:-2], q_seed.shape[:-1]), 6)).copy()
    eye = np.eye(6)
    frames = _frames(dh, q)  # one pass of the links per iteration gives the pose and the Jacobian
    err = _pose_error(target, frames[..., 6, :, :])
    size = np.max(np.abs(err), axis=-1)
    for _ in range(_IK_MAX_ITERATIONS):
        if np.all(size < IK_TOLERANCE_M):
            break
        jac = _jacobian_of_frames(frames)
        jt = np.swapaxes(jac, -1, -2)
        step = np.linalg.solve(jac @ jt + _IK_DAMPING * eye, err[..., None])
        dq = (jt @ step)[..., 0]
        dq *= np.minimum(1.0, max_step_rad / np.maximum(np.max(np.abs(dq), axis=-1, keepdims=True), 1e-300))
        q = q + dq
        frames = _frames(dh, q)
        err = _pose_error(target, frames[..., 6, :, :])
        size = np.max(np.abs(err), axis=-1)
    return q, size


def inverse_along(model: str | DH, base_T_flanges: npt.ArrayLike, q_start: npt.ArrayLike) -> FloatArray:
    """Joint positions ``(N, 6)`` along a trajectory ``(N, 4, 4)``, each solved from the previous one.

    Follows one branch continuously from ``q_start`` (a joint vector near the first pose). Raises
    :class:`UnreachablePoseError` naming the first sample that cannot be reached.
    """
    dh = get_model(model)
    poses = np.asarray(base_T_flanges, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise HandEyeError(f"base_T_flanges must have shape (N, 4, 4), got {poses.shape}")
    # one branch followed sample by sample on a thinned trajectory, then every sample refined at once from the
    # joints interpolated between: a smooth trajectory moves little between thinned samples
    keep = np.unique(np.r_[np.arange(0, len(poses), _IK_STRIDE), len(poses) - 1])
    q_keep = np.empty((len(keep), 6))
    prev = _as_joints(q_start)
    for j, i in enumerate(keep):
        try:
            prev = inverse(dh, poses[i], prev)
        except UnreachablePoseError as exc:
            raise UnreachablePoseError(f"sample {i} of {len(poses)}: {exc}") from None
        q_keep[j] = prev
    seed = np.stack([np.interp(np.arange(len(poses)), keep, q_keep[:, k]) for k in range(6)], axis=-1)
    return inverse(dh, poses, seed)
