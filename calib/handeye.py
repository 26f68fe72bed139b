"""Step 5 of CHESS: the hand-eye solver of [13] as the paper's Algorithm 1, eqs. (13)-(16).

``A @ X = X @ B`` with hand motions ``A``, eye motions ``B`` and ``X = hand_T_eye``:

1. rotation from ``K(a, b) q = 0`` (eqs. (13)-(14)): every pair gives a 4x4 block ``L(a) - R(b)`` of the quaternion
   product ``a q - q b``; the 4x4 normal matrix ``sum_i w_i K_i^T K_i`` is accumulated and ``q`` is its
   eigenvector of smallest eigenvalue (the smallest right singular vector of the stacked ``K``);
2. translation from eq. (15) in its finite-motion form ``(R_A - I) t = R t_B - t_A`` (least squares);
3. alternately, the rotation refined with ``t`` fixed, eqs. (14), (16): ``R`` maps each pair's rotation vector
   ``omega_B`` to ``omega_A`` and ``t_B`` to ``(R_A - I) t + t_A``, a weighted orthogonal Procrustes problem
   (Kabsch) whose two terms are weighted by the inverse variance of their current residuals; then the
   translation again, until the update is below ``tol``.

"Translation from the rotations of the non-interpolated stream": with ``interpolated="hand"`` the hand's
rotations ``R_A`` in eqs. (15)-(16) are replaced by ``R R_B R^T`` (the eye's measured rotations mapped through
the current estimate); with ``interpolated="eye"`` (or ``None``) the measured hand rotations are used.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import InsufficientMotionError, NotConvergedError, PoseDataError
from calib.pairs import MotionPairs
from calib.problems import SOLVABLE_AXIS_SPREAD_DEG

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
#: Which stream was interpolated: "hand", "eye" or None (plain strings are accepted and checked at run time).
Interpolated = Literal["hand", "eye"] | None

#: Rotations smaller than this carry no usable axis (rad).
_MIN_AXIS_ANGLE_RAD = 1e-6
#: Floor on residual variances used as Procrustes weights (noise-free data has residuals ~1e-16).
_VAR_FLOOR = 1e-24


@dataclass(frozen=True, eq=False)
class HandEyeSolution:
    """Result of :func:`solve_handeye_screw`.

    Attributes
    ----------
    hand_T_eye : (4, 4) the estimate of X (``p_hand = hand_T_eye @ p_eye``), metres.
    iterations : alternations of translation / rotation performed.
    converged : whether the last update was below ``tol``.
    rotation_residual_rad : (N,) angle of ``inv(A X) @ (X B)`` per pair.
    translation_residual_m : (N,) ``|t(A X) - t(X B)|`` per pair.
    interpolated : which stream's rotations were replaced in eqs. (15)-(16).
    last_update : (rotation change rad, translation change m) of the final iteration.
    """

    hand_T_eye: FloatArray
    iterations: int
    converged: bool
    rotation_residual_rad: FloatArray
    translation_residual_m: FloatArray
    interpolated: Interpolated = None
    last_update: tuple[float, float] = (0.0, 0.0)


def motion_residuals(pairs: MotionPairs, hand_T_eye: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Per-pair residuals of ``A X = X B``: rotation angle (rad, ``(N,)``) and translation distance (m, ``(N,)``)."""
    x = se3.as_poses(hand_T_eye)
    ax = pairs.A @ x
    xb = x @ pairs.B
    return se3.rotation_error_rad(ax, xb), se3.translation_error(ax, xb)


def estimate_base_T_target(base_T_hands: ArrayLike, target_T_eyes: ArrayLike, hand_T_eye: ArrayLike) -> FloatArray:
    """``base_T_target`` (4, 4): chordal mean of ``base_T_hand @ X @ inv(target_T_eye)`` over synchronised samples."""
    hands = se3.as_poses(base_T_hands).reshape(-1, 4, 4)
    eyes = se3.as_poses(target_T_eyes).reshape(-1, 4, 4)
    if len(hands) != len(eyes) or len(hands) == 0:
        raise PoseDataError(f"need as many hand as eye poses (at least 1), got {len(hands)} and {len(eyes)}")
    return se3.mean_pose(hands @ se3.as_poses(hand_T_eye) @ se3.inv(eyes))


def axis_spread_deg(rotvecs: ArrayLike, weights: ArrayLike | None = None) -> float:
    """How far rotation axes spread, deg: ``2 atan(sqrt(l2 / l1))`` of the two largest eigenvalues of the rotation
    vectors' scatter matrix ``sum_i w_i r_i r_i^T`` (an axis has no sign; each counts with its squared angle, so
    the axes of small rotations, which noise turns, count little).

    For two axes turned by equal angles this is the angle between them; 0 for rotation about a single axis, 90 for
    axes spread evenly over a plane or wider. The one spread of the project: the [13] solver's guard
    (:func:`solve_handeye_screw`), a result's ``rotation_axis_spread_deg`` and the capture coach's, judged against
    :data:`calib.problems.MIN_AXIS_SPREAD_DEG`.
    """
    rv = np.asarray(rotvecs, dtype=np.float64).reshape(-1, 3)
    scatter = rv.T @ rv if weights is None else np.einsum("n,ni,nj->ij", np.asarray(weights, np.float64), rv, rv)
    eig = np.sort(np.linalg.eigvalsh(scatter))[::-1]
    if eig[0] <= 0:
        return 0.0
    return float(np.rad2deg(2.0 * np.arctan(np.sqrt(max(eig[1], 0.0) / eig[0]))))


def _k_normal_matrix(qa: FloatArray, qb: FloatArray, w: FloatArray) -> FloatArray:
    """``sum_i w_i K_i^T K_i`` (4x4) of eq. (13), quaternions scalar-first ``(N, 4)``."""
    d0 = qa[:, 0] - qb[:, 0]
    dv = qa[:, 1:] - qb[:, 1:]
    k = np.zeros((len(qa), 4, 4))
    k[:, 0, 0] = d0
    k[:, 0, 1:] = -dv
    k[:, 1:, 0] = dv
    k[:, 1:, 1:] = se3.hat(qa[:, 1:] + qb[:, 1:]) + d0[:, None, None] * np.eye(3)
    rows = k.reshape(-1, 4)  # a BLAS product: the three-operand einsum was 10x slower at 10,000 pairs
    return rows.T @ (rows * np.repeat(w, 4)[:, None])


def _rotation_from_k(qa: FloatArray, qb: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    eigval, eigvec = np.linalg.eigh(_k_normal_matrix(qa, qb, w))
    q = eigvec[:, 0]  # (w, x, y, z)
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix(), eigval


class _Translation:
    """Least squares of eq. (15), finite form ``(R_A - I) t = R t_B - t_A``, for one set of pairs: the normal
    matrix is formed once when the hand rotations ``R_A`` do not depend on ``R`` (they do only for hand poses
    interpolated to the eye's instants, ``R_A = R R_B R^T``).

    Minimum-norm along directions the motion leaves undetermined (translation along the common axis of parallel
    rotation axes): those are left to the caller's observability analysis.
    """

    def __init__(self, pairs: MotionPairs, w: FloatArray, which: Interpolated) -> None:
        self.rot_a, self.t_a = pairs.A[:, :3, :3], pairs.A[:, :3, 3]
        self.rot_b, self.t_b = pairs.B[:, :3, :3], pairs.B[:, :3, 3]
        self.w = w
        self.w_rows = np.repeat(w, 3)[:, None]
        self.moving_a = which == "hand"
        if not self.moving_a:
            self.c = self.rot_a - np.eye(3)
            self.normal = self._normal(self.c)

    def hand_minus_identity(self, rot: FloatArray) -> FloatArray:
        """``R_A - I`` (N, 3, 3) for the rotation ``rot`` of X."""
        if not self.moving_a:
            return self.c
        return rot @ self.rot_b @ rot.T - np.eye(3)

    def _normal(self, c: FloatArray) -> FloatArray:
        rows = c.reshape(-1, 3)  # BLAS products: the three-operand einsums were 10-20x slower at 10,000 pairs
        return rows.T @ (rows * self.w_rows)

    def solve(self, rot: FloatArray) -> FloatArray:
        c = self.hand_minus_identity(rot)
        normal = self._normal(c) if self.moving_a else self.normal
        rhs = (self.t_b @ rot.T - self.t_a) * self.w[:, None]
        return np.asarray(np.linalg.lstsq(normal, c.reshape(-1, 3).T @ rhs.reshape(-1), rcond=1e-9)[0])


def _procrustes_rotation(h: FloatArray) -> FloatArray:
    """The rotation maximising ``trace(R^T h)``: Kabsch's solution of ``min sum w_k |dst_k - R src_k|^2`` for
    ``h = sum w_k dst_k src_k^T``."""
    u, _, vt = np.linalg.svd(h)
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return u @ fix @ vt


def solve_handeye_screw(
    pairs: MotionPairs,
    *,
    interpolated: Interpolated | str = None,
    max_iter: int = 50,
    tol: float = 1e-10,
    weights: ArrayLike | None = None,
    min_axis_spread_deg: float = SOLVABLE_AXIS_SPREAD_DEG,
    raise_on_nonconvergence: bool = False,
) -> HandEyeSolution:
    """Solve ``A X = X B`` for ``X = hand_T_eye`` with the alternating scheme of Algorithm 1.

    Parameters
    ----------
    pairs : hand motions ``A`` and eye motions ``B`` (N, 4, 4), from :func:`calib.pairs.select_motion_pairs`.
    interpolated : ``"hand"`` when the hand poses were interpolated to the eye's instants (use the eye's
        rotations in eqs. (15)-(16)), ``"eye"`` when the eye poses were recovered at the hand's instants, or None.
    max_iter : maximum alternations after the closed-form start.
    tol : convergence when the rotation update (rad) and the translation update (m) are both below ``tol``.
    weights : (N,) per-pair weights (default: ``pairs.weights`` or all ones).
    min_axis_spread_deg : the rotation axes must spread at least this much (:func:`axis_spread_deg`; two
        non-parallel axes are needed).
    raise_on_nonconvergence : raise :class:`NotConvergedError` instead of returning ``converged=False``.

    Raises
    ------
    InsufficientMotionError : fewer than 2 rotating pairs, or rotation axes (nearly) parallel.
    """
    if interpolated not in ("hand", "eye", None):
        raise ValueError(f"interpolated must be 'hand', 'eye' or None, got {interpolated!r}")
    which: Interpolated = "hand" if interpolated == "hand" else "eye" if interpolated == "eye" else None
    w = _checked_weights(pairs, weights)
    quat_a = se3.quat_from_matrix(pairs.A[:, :3, :3])
    quat_b = se3.quat_from_matrix(pairs.B[:, :3, :3])
    rv_a, rv_b = se3.rotvec_from_quat(quat_a), se3.rotvec_from_quat(quat_b)
    _require_axes(rv_a, w, min_axis_spread_deg)

    # Quaternions scalar-first with w >= 0 for both: theta_A = theta_B makes the signs consistent.
    qa = _canonical(quat_a)[:, [3, 0, 1, 2]]
    qb = _canonical(quat_b)[:, [3, 0, 1, 2]]
    rot, eigval = _rotation_from_k(qa, qb, w)  # eqs. (13)-(14)
    logger.debug("K^T K eigenvalues %s", np.array2string(eigval, precision=3))
    rot, t, iterations, converged, d_rot, d_t = _alternate(pairs, rv_a, rv_b, w, rot, which, max_iter, tol)
    x = se3.make_poses(rot, t)
    if not converged:
        msg = (
            f"hand-eye refinement did not converge in {max_iter} iterations: last update "
            f"{d_rot:.3g} rad, {d_t:.3g} m (tolerance {tol:g})"
        )
        if raise_on_nonconvergence:
            raise NotConvergedError(msg)
        logger.warning(msg)
    rot_res, trans_res = motion_residuals(pairs, x)
    return HandEyeSolution(x, iterations, converged, rot_res, trans_res, which, (d_rot, d_t))


def _canonical(quat_xyzw: FloatArray) -> FloatArray:
    """The sign of each quaternion (x, y, z, w) that scipy's ``as_quat(canonical=True)`` picks: w > 0, or for
    w = 0 the first non-zero component positive."""
    first = np.argmax(np.abs(quat_xyzw[:, [3, 0, 1, 2]]) > 0, axis=1)
    lead = quat_xyzw[np.arange(len(quat_xyzw)), np.array([3, 0, 1, 2])[first]]
    return np.where((lead < 0)[:, None], -quat_xyzw, quat_xyzw)


def _checked_weights(pairs: MotionPairs, weights: ArrayLike | None) -> FloatArray:
    """The per-pair weights (given, else ``pairs.weights``, else ones), checked along with the motions."""
    n = len(pairs)
    w = pairs.weights if weights is None else np.asarray(weights, dtype=np.float64)
    w = np.ones(n) if w is None else w
    if w.shape != (n,) or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise PoseDataError(f"weights must be ({n},) finite and non-negative")
    if not (np.all(np.isfinite(pairs.A)) and np.all(np.isfinite(pairs.B))):
        raise PoseDataError("motion pairs contain NaN or infinite values")
    return w


def _require_axes(rv_a: FloatArray, w: FloatArray, min_axis_spread_deg: float) -> None:
    """Refuse motions with fewer than two rotating pairs or axes spreading less than ``min_axis_spread_deg``."""
    rotating = (np.linalg.norm(rv_a, axis=1) > _MIN_AXIS_ANGLE_RAD) & (w > 0)
    if int(rotating.sum()) < 2:
        raise InsufficientMotionError(
            f"only {int(rotating.sum())} of {len(rv_a)} motion pairs rotate: need at least two with non-parallel axes"
        )
    spread = axis_spread_deg(rv_a[rotating], w[rotating])
    if spread < min_axis_spread_deg:
        raise InsufficientMotionError(
            f"rotation axes span only {spread:.3g} deg (need {min_axis_spread_deg:.3g}): need two non-parallel axes"
        )


def _alternate(
    pairs: MotionPairs,
    rv_a: FloatArray,
    rv_b: FloatArray,
    w: FloatArray,
    rot: FloatArray,
    which: Interpolated,
    max_iter: int,
    tol: float,
) -> tuple[FloatArray, FloatArray, int, bool, float, float]:
    """Algorithm 1's loop from the rotation ``rot``: translation by eq. (15), then rotation by eqs. (14), (16)
    with the translation fixed, until the updates fall below ``tol``. Returns the rotation, the translation,
    the iterations, whether it converged and the last rotation (rad) and translation (m) updates."""
    t_a, t_b = pairs.A[:, :3, 3], pairs.B[:, :3, 3]
    translation = _Translation(pairs, w, which)
    # Kabsch's sum over the rotation vectors and the translations, sum w_k dst_k src_k^T: the rotation vectors'
    # part does not change between iterations (only its weight 1 / var_rot does)
    h_rot = (rv_a * w[:, None]).T @ rv_b
    t = translation.solve(rot)  # eq. (15)
    converged = False
    iterations = 0
    d_rot = d_t = previous_step = float("inf")
    for iterations in range(1, max_iter + 1):  # noqa: B007 - the count is reported
        # eqs. (14), (16) with t fixed: R omega_B = omega_A and R t_B = (R_A - I) t + t_A
        u_a = np.einsum("nij,j->ni", translation.hand_minus_identity(rot), t) + t_a
        var_rot = max(float(np.average(np.sum((rv_a - rv_b @ rot.T) ** 2, axis=1), weights=w)), _VAR_FLOOR)
        var_t = max(float(np.average(np.sum((u_a - t_b @ rot.T) ** 2, axis=1), weights=w)), _VAR_FLOOR)
        new_rot = _procrustes_rotation(h_rot / var_rot + (u_a * w[:, None]).T @ t_b / var_t)
        new_t = translation.solve(new_rot)
        d_rot = float(se3.rotation_error_rad(rot, new_rot))
        d_t = float(np.linalg.norm(new_t - t))
        rot, t = new_rot, new_t
        step = max(d_rot, d_t)
        # Converged below tol, or stalled at the floating-point floor (a step near tol that no longer shrinks:
        # on noise-free data the reweighting jitters at ~1e-9 and never gets below a 1e-10 tolerance).
        if step < tol or (step < 100 * tol and step >= 0.5 * previous_step):
            converged = True
            break
        previous_step = step
    return rot, t, iterations, converged, d_rot, d_t
