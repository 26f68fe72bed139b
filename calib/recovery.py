"""Step 4 of CHESS: recover the slower stream's poses at the faster stream's instants, eqs. (7)-(12).

Both streams are on one time base (the caller synchronised them). For a query instant ``tau_b`` and a few
slow samples ``tau_i`` around it, the relative motion of the slow stream ``inv(S(tau_i)) @ S(tau_b)`` and of
the fast stream ``inv(F(tau_i)) @ F(tau_b)`` are conjugate through the rigid hand-eye transform, so their screw
invariants are equal (eq. 3). Every neighbour gives two scalar equations in the unknown ``S(tau_b)``:

* rotation, eq. (10): the scalar part of the relative rotation quaternion, ``s_i . q_b``, equals
  ``+-cos(theta_F,i / 2)``. The sign is taken from the SLERP guess, so the equation is linear, ``b_i . q = c_i``.
* translation, eqs. (11)-(12): the dual scalar part, up to the factor ``-1/2``, is
  ``t_rel . vec(r_rel) = sin(theta / 2) d``. With the rotation known it is linear in ``t_b``:
  ``(R_i vec(r_rel,i)) . (t_b - t_i) = sin(theta_F,i / 2) d_F,i``.

Both use the "body" form ``inv(T_i) @ T_b`` for both streams (the paper's ``q(tau_i) q(tau_b)^-1`` for poses
``cam_T_grid``): with ``base_T_hand = base_T_target @ target_T_eye @ inv(X)`` the hand's body motion is
``X @ (eye body motion) @ inv(X)``, a conjugation, whichever stream is the slow one.

The neighbours of one instant lie along a short arc of the trajectory, so they pin the pose down well along the
direction of motion and only weakly (through the curvature of the path) across it. Each solve is therefore a
Tikhonov-regularised least squares that pulls the poorly constrained directions toward the SLERP/lerp guess; the
regularisation weight is relative to the mean information the neighbours give (see
:func:`recover_screw_consistent`). All query instants are solved at once with batched 3x3 systems.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import PoseDataError
from calib.streams import gap_free

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Absolute floor in denominators.
_TINY = 1e-30
#: Equations are normalised by sin(theta/2); below this (about 0.1 deg) the neighbour barely moved.
_MIN_SIN_HALF = 1e-3


@dataclass(frozen=True, eq=False)
class RecoveredPoses:
    """Poses of the slow stream at query instants.

    Attributes
    ----------
    t_s : (Q,) query instants, seconds on the common time base.
    poses : (Q, 4, 4) recovered ``fixed_T_moving`` of the slow stream (same frames as its samples).
    valid : (Q,) False where the instant lies outside the slow stream's coverage or inside a gap longer than
        ``gap_s``; the pose there is a clamped guess and must not be used.
    method : ``"screw"`` or ``"linear"``.
    rotation_rms : (Q,) or None, RMS over the neighbours of the eq. (10) residual expressed as the error of the
        relative rotation angle (rad, after normalising each equation by ``sin(theta / 2) / 2``).
    translation_rms_m : (Q,) or None, RMS of the eq. (12) residual as an error of ``d`` (metres).
    """

    t_s: FloatArray
    poses: FloatArray
    valid: BoolArray
    method: str
    rotation_rms: FloatArray | None = None
    translation_rms_m: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.t_s)


# --- quaternion helpers (x, y, z, w), batched over leading axes -------------------------------------------------


def _quat_from_matrix(rot: FloatArray) -> FloatArray:
    lead = rot.shape[:-2]
    return Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape(*lead, 4)


def _matrix_from_quat(quat: FloatArray) -> FloatArray:
    lead = quat.shape[:-1]
    return Rotation.from_quat(quat.reshape(-1, 4)).as_matrix().reshape(*lead, 3, 3)


def _quat_conj_mul(p: FloatArray, q: FloatArray) -> FloatArray:
    """``conj(p) (x) q`` (Hamilton product), the rotation from frame ``p`` to frame ``q``."""
    pv, pw = -p[..., :3], p[..., 3:]
    qv, qw = q[..., :3], q[..., 3:]
    vec = pw * qv + qw * pv + np.cross(pv, qv)
    w = pw * qw - np.sum(pv * qv, axis=-1, keepdims=True)
    return np.concatenate([vec, w], axis=-1)


def _solve3(mat: FloatArray, rhs: FloatArray) -> FloatArray:
    """Batched solve of symmetric positive definite 3x3 systems ``(Q, 3, 3) x = (Q, 3)`` by the adjugate.

    The systems here are regularised normal matrices (eigenvalues >= lambda > 0), so Cramer's rule is stable
    enough and several times faster than LAPACK on tiny batched matrices.
    """
    c0 = np.cross(mat[:, 1], mat[:, 2])
    c1 = np.cross(mat[:, 2], mat[:, 0])
    c2 = np.cross(mat[:, 0], mat[:, 1])
    det = np.sum(mat[:, 0] * c0, axis=-1)
    adj = np.stack([c0, c1, c2], axis=-1)  # inverse = adj / det (rows of mat crossed, as columns)
    return (adj @ rhs[..., None])[..., 0] / det[:, None]


def _bdot(x: FloatArray, y: FloatArray) -> FloatArray:
    """``x[q, k] . y[q]`` for ``x`` (Q, K, n) and ``y`` (Q, n) -> (Q, K)."""
    return (x @ y[..., None])[..., 0]


def _tangent_basis(q: FloatArray) -> FloatArray:
    """(..., 4, 3) orthonormal basis of the tangent space of S^3 at unit ``q``: columns ``q (x) (e_j, 0)``."""
    qv, qw = q[..., :3], q[..., 3]
    basis = np.empty((*q.shape[:-1], 4, 3))
    # q (x) (e_j, 0) = (w e_j + qv x e_j, -qv_j)
    basis[..., :3, :] = qw[..., None, None] * np.eye(3) + se3.hat(qv)
    basis[..., 3, :] = -qv
    return basis


# --- input checks ------------------------------------------------------------------------------------------------


def _check_times(t: FloatArray, name: str) -> None:
    if t.ndim != 1:
        raise PoseDataError(f"{name} must be 1-D, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise PoseDataError(f"{name} contains {int(np.count_nonzero(~np.isfinite(t)))} non-finite values")


def _check_poses(poses: FloatArray, n: int, name: str) -> None:
    if poses.shape != (n, 4, 4):
        raise PoseDataError(f"{name}: expected shape ({n}, 4, 4), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise PoseDataError(f"{name}: {int(np.count_nonzero(~np.isfinite(poses).all(axis=(1, 2))))} non-finite poses")


def _coverage(slow_t: FloatArray, query_t: FloatArray, gap_s: float | None) -> tuple[BoolArray, float]:
    steps = np.diff(slow_t)
    gap = float(2.5 * np.median(steps)) if gap_s is None else float(gap_s)
    # A query on a sample itself is valid even beside a gap.
    return gap_free(slow_t, query_t, gap) | np.isin(query_t, slow_t), gap


def _prepare_slow(slow_t_s: ArrayLike, slow_poses: ArrayLike, query_t_s: ArrayLike) -> tuple[FloatArray, ...]:
    slow_t = np.asarray(slow_t_s, dtype=np.float64)
    query_t = np.asarray(query_t_s, dtype=np.float64)
    slow = np.asarray(slow_poses, dtype=np.float64)
    _check_times(slow_t, "slow_t_s")
    _check_times(query_t, "query_t_s")
    if len(slow_t) < 2:
        raise PoseDataError(f"need at least 2 slow samples to interpolate, got {len(slow_t)}")
    steps = np.diff(slow_t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise PoseDataError(
            f"slow_t_s must increase strictly; sample {k + 1} at {slow_t[k + 1]:.6f} s follows {slow_t[k]:.6f} s"
        )
    _check_poses(slow, len(slow_t), "slow_poses")
    return slow_t, slow, query_t


# --- public API ----------------------------------------------------------------------------------------------------


def interpolate_linear(
    slow_t_s: ArrayLike, slow_poses: ArrayLike, query_t_s: ArrayLike, *, gap_s: float | None = None
) -> RecoveredPoses:
    """Baseline recovery: SLERP on rotations and lerp on translations between the bracketing slow samples.

    Parameters
    ----------
    slow_t_s : (M,) strictly increasing sample times of the slow stream, seconds.
    slow_poses : (M, 4, 4) its poses.
    query_t_s : (Q,) instants to recover, seconds on the same time base.
    gap_s : bracketing intervals longer than this are gaps (default 2.5 median slow intervals).
    """
    slow_t, slow, query_t = _prepare_slow(slow_t_s, slow_poses, query_t_s)
    valid, _ = _coverage(slow_t, query_t, gap_s)
    poses = se3.interpolate_poses(slow_t, slow, query_t)
    return RecoveredPoses(query_t, poses, valid, "linear")


def _solve_rotation(
    b: FloatArray, cos_half: FloatArray, weight: FloatArray, g_quat: FloatArray, lam: FloatArray, iterations: int
) -> tuple[FloatArray, FloatArray]:
    """Gauss-Newton on S^3 for ``min sum_i w_i (b_i . q - c_i)^2 + lam |E^T (q - g)|^2``, ``|q| = 1``, batched.

    Returns the unit quaternions ``(Q, 4)`` and the weighted residual sum of squares ``(Q,)``.
    """
    q = g_quat.copy()
    eye3 = np.eye(3)
    for _ in range(iterations):
        basis = _tangent_basis(q)  # (Q, 4, 3); a step x rotates q by 2|x| about the body axis x
        jac = b @ basis  # (Q, K, 3)
        res = _bdot(b, q) - cos_half
        wjac = weight[..., None] * jac
        normal = np.swapaxes(wjac, 1, 2) @ jac
        prior = -(g_quat[:, None, :] @ basis)[:, 0, :]  # E^T (q - g), as E^T q = 0
        rhs = -(res[:, None, :] @ wjac)[:, 0, :] - lam[:, None] * prior
        step = _solve3(normal + lam[:, None, None] * eye3, rhs)
        q = q + (basis @ step[..., None])[..., 0]
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
    res = _bdot(b, q) - cos_half
    return q, np.sum(weight * res**2, axis=1)


def _solve_translation(
    a: FloatArray, res0: FloatArray, weight: FloatArray, lam: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``min sum_i w_i (a_i . delta - r_i)^2 + lam |delta|^2`` batched; returns ``delta (Q, 3)`` and the RSS."""
    wa = weight[..., None] * a
    normal = np.swapaxes(wa, 1, 2) @ a
    rhs = (res0[:, None, :] @ wa)[:, 0, :]
    delta = _solve3(normal + lam[:, None, None] * np.eye(3), rhs)
    res = res0 - _bdot(a, delta)
    return delta, np.sum(weight * res**2, axis=1)


def _noise_variance(rss: FloatArray, dof: FloatArray, valid: BoolArray) -> float:
    """Robust per-equation noise variance from per-instant residual sums of squares with ``dof`` degrees."""
    use = valid & (dof >= 1)
    if not np.any(use):
        return 0.0
    ratio = rss[use] / dof[use]
    # median of chi2_k / k is below 1; correct with the Wilson-Hilferty approximation at the median dof
    k = float(np.median(dof[use]))
    return float(np.median(ratio) / (1.0 - 2.0 / (9.0 * k)) ** 3)


def recover_screw_consistent(
    slow_t_s: ArrayLike,
    slow_poses: ArrayLike,
    fast_at_slow: ArrayLike,
    query_t_s: ArrayLike,
    fast_at_query: ArrayLike,
    *,
    neighbours: int = 3,
    prior_weight: float | Literal["auto"] = "auto",
    min_prior_weight: float = 1e-6,
    iterations: int = 3,
    gap_s: float | None = None,
) -> RecoveredPoses:
    """Screw-constrained recovery of the slow stream at the query instants, eqs. (7)-(12), vectorised.

    Parameters
    ----------
    slow_t_s : (M,) strictly increasing times of the slow stream's samples, seconds (common time base).
    slow_poses : (M, 4, 4) slow stream poses ``fixed_T_moving`` (``base_T_hand`` or ``target_T_eye``).
    fast_at_slow : (M, 4, 4) the fast stream at ``slow_t_s`` (interpolated from the dense fast stream).
    query_t_s : (Q,) instants to recover, seconds.
    fast_at_query : (Q, 4, 4) the fast stream at ``query_t_s``.
    neighbours : slow samples used on each side of every query instant (``2 * neighbours`` equations per
        instant for the rotation and as many for the translation).
    prior_weight : Tikhonov weight ``lambda`` toward the SLERP (rotation) and lerp (translation) guess. Every
        equation is first divided by ``sin(theta_F,i / 2)``, so it reads "distance of the unknown from the
        neighbour, along one direction" with unit gradient; ``lambda`` is then the ratio of the variance of one
        equation to the variance of the guess per direction (a MAP estimate with a Gaussian prior at the guess).
        ``"auto"`` (default) estimates both per instant: the equation noise from the residuals of a first,
        weakly regularised pass (robust median over all instants), the guess variance as the interpolated noise
        of the two bracketing samples plus the squared interpolation bias, which is taken from the fast stream
        (SLERP is bi-invariant, so the SLERP error angle of the slow stream equals that of the fast stream
        interpolated between the same instants; for translation it is a proxy). On noise-free data this gives
        ``lambda -> min_prior_weight`` (follow the screw constraints); with noisy slow samples it grows toward 2
        (stay near the guess across the motion, average the neighbours along it).
    min_prior_weight : floor on ``lambda``; keeps the directions the neighbours barely constrain (across the
        direction of motion, seen only through the path's curvature) well-posed.
    iterations : Gauss-Newton steps on the unit sphere for the rotation (the constraint is quadratic in the
        tangent step; 2-3 steps reach machine precision on noise-free data).
    gap_s : bracketing slow intervals longer than this make the instant invalid (default 2.5 median intervals).

    Returns
    -------
    RecoveredPoses with ``method="screw"``.
    """
    slow_t, slow, query_t = _prepare_slow(slow_t_s, slow_poses, query_t_s)
    m, nq = len(slow_t), len(query_t)
    f_slow = np.asarray(fast_at_slow, dtype=np.float64)
    f_query = np.asarray(fast_at_query, dtype=np.float64)
    _check_poses(f_slow, m, "fast_at_slow")
    _check_poses(f_query, nq, "fast_at_query")
    if neighbours < 1:
        raise ValueError(f"neighbours must be >= 1, got {neighbours}")
    if prior_weight != "auto" and not (isinstance(prior_weight, int | float) and prior_weight >= 0):
        raise ValueError(f"prior_weight must be 'auto' or a number >= 0, got {prior_weight!r}")
    if min_prior_weight <= 0:
        raise ValueError(f"min_prior_weight must be > 0, got {min_prior_weight}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")

    valid, _ = _coverage(slow_t, query_t, gap_s)
    guess = se3.interpolate_poses(slow_t, slow, query_t)

    # Neighbour table (Q, K): slow samples left and right of each instant; out-of-range ones get weight 0.
    left = np.searchsorted(slow_t, query_t, side="right") - 1
    offsets = np.arange(-neighbours + 1, neighbours + 1)
    raw = left[:, None] + offsets[None, :]
    mask = ((raw >= 0) & (raw < m)).astype(np.float64)
    nbr = np.clip(raw, 0, m - 1)
    dof = mask.sum(axis=1) - 3.0

    s_quat = _quat_from_matrix(slow[:, :3, :3])  # (M, 4)
    f_quat_slow = _quat_from_matrix(f_slow[:, :3, :3])
    f_quat_query = _quat_from_matrix(f_query[:, :3, :3])  # (Q, 4)
    g_quat = _quat_from_matrix(guess[:, :3, :3])

    # Fast relative motions inv(F_i) F_b, canonical sign (scalar >= 0): eq. (8).
    f_rel = _quat_conj_mul(f_quat_slow[nbr], f_quat_query[:, None, :])  # (Q, K, 4)
    f_rel *= np.where(f_rel[..., 3] < 0, -1.0, 1.0)[..., None]
    cos_half = np.clip(f_rel[..., 3], -1.0, 1.0)  # cos(theta_F,i / 2)
    sin_half = np.maximum(np.linalg.norm(f_rel[..., :3], axis=-1), _MIN_SIN_HALF)
    weight = mask / sin_half**2  # unit-gradient equations (see prior_weight)

    # Eq. (10) made linear: b_i . q = c_i with b_i = +-s_i, sign such that b_i . guess >= 0.
    b = s_quat[nbr]  # (Q, K, 4)
    b = b * np.where(_bdot(b, g_quat) < 0, -1.0, 1.0)[..., None]

    # Translation, eqs. (11)-(12): (R_i vec(r_rel,i)) . (t_b - t_i) = t_F,rel . vec(f_rel,i) = sin(theta/2) d.
    ff = f_slow[nbr]  # (Q, K, 4, 4)
    t_f_rel = (np.swapaxes(ff[..., :3, :3], -1, -2) @ (f_query[:, None, :3, 3] - ff[..., :3, 3])[..., None])[..., 0]
    e = np.sum(t_f_rel * f_rel[..., :3], axis=-1)
    t_i = slow[nbr, :3, 3]
    t_guess = guess[:, :3, 3]
    rot_i = slow[nbr, :3, :3]  # (Q, K, 3, 3)

    def translation_rows(q: FloatArray) -> tuple[FloatArray, FloatArray]:
        r_rel = _quat_conj_mul(b, q[:, None, :])  # scalar part b_i . q >= 0: sign-consistent with eq. (10)
        r_rel *= np.where(r_rel[..., 3] < 0, -1.0, 1.0)[..., None]
        a = (rot_i @ r_rel[..., :3, None])[..., 0]  # sin(theta/2) * axis, slow fixed frame
        # equations for the correction to the lerp guess: a_i . delta = e_i - a_i . (t_guess - t_i)
        return a, e - np.sum(a * (t_guess[:, None, :] - t_i), axis=-1)

    floor = np.full(nq, min_prior_weight)
    if prior_weight == "auto":
        q0, rss_r = _solve_rotation(b, cos_half, weight, g_quat, floor, iterations)
        a0, res0 = translation_rows(q0)
        _, rss_t = _solve_translation(a0, res0, weight, floor)
        var_r = _noise_variance(rss_r, dof, valid)  # (half-angle rad)^2 per equation
        var_t = _noise_variance(rss_t, dof, valid)  # m^2 per equation
        # interpolation bias of the guess, measured on the fast stream between the same instants
        f_lin = se3.interpolate_poses(slow_t, f_slow, query_t)
        bias_r = 0.5 * se3.rotation_error_rad(f_lin, f_query)  # half-angle
        bias_t = se3.translation_error(f_lin, f_query)
        idx = np.clip(left, 0, m - 2)
        frac = np.clip((query_t - slow_t[idx]) / (slow_t[idx + 1] - slow_t[idx]), 0.0, 1.0)
        spread = (1.0 - frac) ** 2 + frac**2  # variance factor of a two-sample interpolation
        lam_r = np.maximum(floor, var_r / (spread * var_r + bias_r**2 / 3.0 + _TINY))
        lam_t = np.maximum(floor, var_t / (spread * var_t + bias_t**2 / 3.0 + _TINY))
        logger.debug(
            "screw recovery: equation noise %.3g rad / %.3g m; median prior weight %.3g / %.3g",
            2.0 * np.sqrt(var_r),
            np.sqrt(var_t),
            float(np.median(lam_r)),
            float(np.median(lam_t)),
        )
    else:
        lam_r = lam_t = np.maximum(floor, float(prior_weight))

    q, rss_r = _solve_rotation(b, cos_half, weight, g_quat, lam_r, iterations)
    a, res0 = translation_rows(q)
    delta, rss_t = _solve_translation(a, res0, weight, lam_t)
    norm = np.maximum(mask.sum(axis=1), 1.0)

    poses = se3.make_poses(_matrix_from_quat(q), t_guess + delta)
    n_invalid = int(np.count_nonzero(~valid))
    if n_invalid:
        logger.debug("screw recovery: %d of %d query instants outside the slow stream's coverage", n_invalid, nq)
    return RecoveredPoses(query_t, poses, valid, "screw", 2.0 * np.sqrt(rss_r / norm), np.sqrt(rss_t / norm))
