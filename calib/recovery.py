"""Step 4 of CHESS: recover the slower stream's poses at the faster stream's instants (section III-B, eqs. (7)-(12)).

Both streams are on one time base (the caller synchronised them). The *synchronised instants* ``tau_i`` are
the slow stream's samples at which the fast stream is measured too (:func:`synchronised_instants`). For a query
instant ``tau_b`` (a sample of the fast stream), the relative motion of the slow stream ``inv(S_i) @ S_b`` and
that of the fast stream ``inv(F_i) @ F_b`` are conjugate through the rigid hand-eye transform, so their screw
invariants are equal (eq. (3)). Every synchronised instant gives one equation for the rotation of the unknown
``S_b`` and, with the rotation known, one for its translation:

* eq. (10): ``(s_i . q_b)^2 = cos^2(theta_F,i / 2)``, the squared scalar part of the relative rotation
  quaternion (``s_i`` the slow stream's quaternion at ``tau_i``, ``q_b`` the unknown);
* eqs. (11)-(12): the squared scalar part of the dual (translation) quaternion,
  ``(1/2 (t_b - t_i) . R_i vec(conj(s_i) q_b))^2 = (1/2 d_F,i sin(theta_F,i / 2))^2``. eq. (11) as printed
  lacks the term ``-sin(theta_i/2) sin(theta_b/2) (l_i x l_b)`` of that vector part (and writes ``theta_2`` for
  ``theta_i``); the exact dual-quaternion scalar used here includes it (see :func:`_solve_translation`).

Both streams use the "body" form ``inv(T_i) @ T_b``: the paper's ``q(tau_i) q(tau_b)^-1`` for its poses
``cam_T_grid`` and ``robot_T_base``, which are the inverses of this project's ``target_T_eye`` and
``base_T_hand``. With ``base_T_hand = base_T_target @ target_T_eye @ inv(X)`` the hand's body motion is
``X @ (eye body motion) @ inv(X)``, a conjugation, whichever stream is the slow one.

As in the paper, every query instant is solved from the equations of all synchronised instants (or of those
within ``window_s`` of it), with no prior: the SLERP/lerp guess is only the starting point of the Gauss-Newton
iterations. Their relative motions reach seconds into the trajectory and rotate about many different axes, which
is what pins the pose down in every direction; equations from a few neighbouring samples only (nearly parallel
axes) would not. All query instants are solved at once, in chunks, with batched 3x3 normal equations. Without a
window every query sums over the same instants, and eqs. (10)-(12) are polynomials in the unknowns: the sums
become fourth moments of the slow dual quaternions, formed once, so a Gauss-Newton step costs the same for 30 or
3,000 instants (:class:`_Moments`); only the query-dependent right-hand sides and the residual RMS pass over them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import PoseDataError
from calib.streams import gap_free
from common.timing import BRIDGE_PERIODS

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

#: synchronised instants within this many seconds of a query instant constrain it (None: all of them)
DEFAULT_WINDOW_S: float | None = None
#: a fast sample within this fraction of the fast stream's median interval of a slow sample coincides with it
COINCIDENCE_FRACTION = 0.01
#: the recovery uses only the coincident instants when at least this fraction of the slow samples has one
MIN_COINCIDENT_FRACTION = 0.2
#: fewer synchronised instants than this around a query instant leave it undetermined
MIN_EQUATIONS = 6
#: at most this many synchronised instants per query instant: more are thinned evenly (the run time grows with
#: their number, though without a window only through the right-hand sides; the accuracy hardly: they already span
#: the whole window)
DEFAULT_MAX_EQUATIONS = 300
#: query instants solved per chunk x synchronised instants per query: bounds the memory (about 100 MB)
_CHUNK_ROWS = 400_000
#: largest Gauss-Newton step on the rotation (half-angle, rad) and a relative ridge for numerical safety
_MAX_STEP = 0.25
_RIDGE = 1e-12
#: Gauss-Newton stops when every step is below this (rad, m)
_STOP = 1e-10
#: a normal matrix whose smallest eigenvalue is below this fraction of its largest leaves a direction free
_MIN_CONDITION = 1e-10


@dataclass(frozen=True, eq=False)
class RecoveredPoses:
    """Poses of the slow stream at query instants.

    Attributes
    ----------
    t_s : (Q,) query instants, seconds on the common time base.
    poses : (Q, 4, 4) recovered ``fixed_T_moving`` of the slow stream (same frames as its samples).
    valid : (Q,) False where the instant lies outside the slow stream's coverage or inside a gap longer than
        ``gap_s``, or (screw recovery) where the synchronised instants do not determine the pose; the pose
        there is the SLERP/lerp guess and must not be used.
    method : ``"screw"`` or ``"linear"``.
    rotation_rms : (Q,) or None, RMS over the synchronised instants of ``|s_i . q_b| - |cos(theta_F,i / 2)|``,
        the eq. (10) residual before squaring (dimensionless, 0 when the constraints hold exactly).
    translation_rms_m : (Q,) or None, RMS of the eq. (12) residual before squaring, as an error of
        ``d sin(theta / 2)`` (metres).
    sync_instants : synchronised instants the screw recovery used (0 for linear interpolation).
    converged : (Q,) or None, False where the screw recovery's Gauss-Newton steps were still moving at the
        iteration cap (the pose is the last iterate, not a minimum; it depends on the cap and on rounding).
    residuals : computes ``(rotation_rms, translation_rms_m)`` (None for linear interpolation): the two RMS pass
        over every (query, synchronised instant) pair, which costs more than the moment-based solve itself, so
        they are computed when first read.
    """

    t_s: FloatArray
    poses: FloatArray
    valid: BoolArray
    method: str
    sync_instants: int = 0
    converged: BoolArray | None = None
    residuals: Callable[[], tuple[FloatArray, FloatArray]] | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.t_s)

    @cached_property
    def _residual_rms(self) -> tuple[FloatArray, FloatArray] | None:
        return None if self.residuals is None else self.residuals()

    @property
    def rotation_rms(self) -> FloatArray | None:
        rms = self._residual_rms
        return None if rms is None else rms[0]

    @property
    def translation_rms_m(self) -> FloatArray | None:
        rms = self._residual_rms
        return None if rms is None else rms[1]


@dataclass(frozen=True, eq=False)
class SynchronisedInstants:
    """The fast stream at the slow stream's sample instants.

    Attributes
    ----------
    fast_at_slow : (M, 4, 4) the fast stream's pose at each slow sample: its own sample where one coincides,
        else interpolated (SLERP + lerp) between the bracketing fast samples.
    coincident : (M,) a fast sample lies within ``tolerance_s`` of the slow sample.
    use : (M,) the instants the recovery should use: the coincident ones when there are enough of them
        (:data:`MIN_COINCIDENT_FRACTION`), else every slow sample inside the fast stream's gap-free coverage.
    tolerance_s : the coincidence tolerance.
    """

    fast_at_slow: FloatArray
    coincident: BoolArray
    use: BoolArray
    tolerance_s: float

    @property
    def measured(self) -> bool:
        """True when every instant in ``use`` has a measured (coincident) fast sample."""
        return bool(np.all(self.coincident[self.use]))


@dataclass(frozen=True, eq=False)
class _RotationFit:
    """eq. (10) solved for C query instants: unit quaternions ``quat`` (C, 4), whether the constraints determine
    them, the RMS residual before squaring, and whether the Gauss-Newton steps stopped within the iterations."""

    quat: FloatArray
    determined: BoolArray
    rms: Callable[[], FloatArray]
    converged: BoolArray


@dataclass(frozen=True, eq=False)
class _TranslationFit:
    """eq. (12) solved for C query instants with their rotations known: translations ``t`` (C, 3), as
    :class:`_RotationFit`, the residual RMS as an error of ``d sin(theta / 2)`` (metres)."""

    t: FloatArray
    determined: BoolArray
    rms_m: Callable[[], FloatArray]
    converged: BoolArray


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


def _tangent_basis(q: FloatArray) -> FloatArray:
    """(..., 4, 3) orthonormal basis of the tangent space of S^3 at unit ``q``: columns ``q (x) (e_j, 0)``."""
    qv, qw = q[..., :3], q[..., 3]
    basis = np.empty((*q.shape[:-1], 4, 3))
    # q (x) (e_j, 0) = (w e_j + qv x e_j, -qv_j)
    basis[..., :3, :] = qw[..., None, None] * np.eye(3) + se3.hat(qv)
    basis[..., 3, :] = -qv
    return basis


def _rotation_step(
    q: FloatArray, basis: FloatArray, step: FloatArray, active: BoolArray
) -> tuple[FloatArray, BoolArray]:
    """One Gauss-Newton step on S^3 for the ``active`` rows: ``step`` in the tangent ``basis``, clipped to
    ``_MAX_STEP``, then renormalised; a row whose step was below ``_STOP`` is done (no longer active)."""
    norm = np.linalg.norm(step, axis=-1, keepdims=True)
    step = step * np.minimum(1.0, _MAX_STEP / np.maximum(norm, 1e-300))
    moved = q + (basis @ step[..., None])[..., 0]
    q = np.where(active[:, None], moved / np.linalg.norm(moved, axis=-1, keepdims=True), q)
    return q, active & (norm[:, 0] >= _STOP)


def _translation_step(t: FloatArray, step: FloatArray, active: BoolArray) -> tuple[FloatArray, BoolArray]:
    """One Gauss-Newton step on the translations of the ``active`` rows; a row whose step was below ``_STOP`` in
    every component is done."""
    return np.where(active[:, None], t + step, t), active & (np.max(np.abs(step), axis=-1) >= _STOP)


def _gauss_newton_step(normal: FloatArray, grad: FloatArray) -> FloatArray:
    """The Gauss-Newton step ``-(N + ridge)^-1 g`` per row, (C, 3): ``normal`` (C, 3, 3), ``grad`` (C, 3)."""
    ridge = (_RIDGE * np.trace(normal, axis1=1, axis2=2) + 1e-300)[:, None, None] * np.eye(3)
    return np.asarray(-np.linalg.solve(normal + ridge, grad[..., None])[..., 0])


def _well_conditioned(normal: FloatArray) -> BoolArray:
    eig = np.linalg.eigvalsh(normal)
    return np.asarray(eig[:, 0] > _MIN_CONDITION * np.maximum(eig[:, -1], 1e-300))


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


def _check_increasing(t: FloatArray, name: str) -> None:
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise PoseDataError(f"{name} must increase strictly; sample {k + 1} at {t[k + 1]:.6f} s follows {t[k]:.6f} s")


def _coverage(slow_t: FloatArray, query_t: FloatArray, gap_s: float | None) -> tuple[BoolArray, float]:
    steps = np.diff(slow_t)
    gap = float(BRIDGE_PERIODS * np.median(steps)) if gap_s is None else float(gap_s)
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
    _check_increasing(slow_t, "slow_t_s")
    _check_poses(slow, len(slow_t), "slow_poses")
    return slow_t, slow, query_t


def _nearest(t: FloatArray, query: FloatArray) -> tuple[IntArray, FloatArray]:
    """Index of the sample of increasing ``t`` nearest to each ``query``, and the distance (s)."""
    right = np.clip(np.searchsorted(t, query), 1, len(t) - 1)
    left = right - 1
    pick = np.where(np.abs(t[left] - query) <= np.abs(t[right] - query), left, right)
    return pick.astype(np.intp), np.abs(t[pick] - query)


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
    gap_s : bracketing intervals longer than this are not bridged (default ``BRIDGE_PERIODS`` median slow
        intervals).
    """
    slow_t, slow, query_t = _prepare_slow(slow_t_s, slow_poses, query_t_s)
    valid, _ = _coverage(slow_t, query_t, gap_s)
    poses = se3.interpolate_poses(slow_t, slow, query_t)
    return RecoveredPoses(query_t, poses, valid, "linear")


def synchronised_instants(
    fast_t_s: ArrayLike,
    fast_poses: ArrayLike,
    slow_t_s: ArrayLike,
    *,
    tolerance_s: float | None = None,
    gap_s: float | None = None,
) -> SynchronisedInstants:
    """The fast stream at the slow stream's instants, measured where both streams have a sample.

    A slow sample is *coincident* when a fast sample lies within ``tolerance_s`` of it (default
    :data:`COINCIDENCE_FRACTION` of the fast stream's median interval); the fast pose there is that sample, not
    an interpolation, so the interpolation bias of the fast stream stays out of the screw constraints. When fewer
    than :data:`MIN_COINCIDENT_FRACTION` of the slow samples coincide (free-running clocks, or an offset that is
    not a multiple of the common period), the fast stream is interpolated at every slow sample inside its
    coverage instead: the only choice left, with a bias of second order in the fast stream's interval.

    Parameters
    ----------
    fast_t_s : (F,) strictly increasing times of the fast stream, seconds (common time base).
    fast_poses : (F, 4, 4) its poses.
    slow_t_s : (M,) strictly increasing times of the slow stream.
    tolerance_s : coincidence tolerance (s).
    gap_s : the fast stream is not interpolated across holes longer than this (default ``BRIDGE_PERIODS`` median
        intervals).
    """
    fast_t = np.asarray(fast_t_s, dtype=np.float64)
    slow_t = np.asarray(slow_t_s, dtype=np.float64)
    fast = np.asarray(fast_poses, dtype=np.float64)
    _check_times(fast_t, "fast_t_s")
    _check_times(slow_t, "slow_t_s")
    if len(fast_t) < 2:
        raise PoseDataError(f"need at least 2 fast samples, got {len(fast_t)}")
    _check_increasing(fast_t, "fast_t_s")
    _check_poses(fast, len(fast_t), "fast_poses")
    step = float(np.median(np.diff(fast_t)))
    tol = COINCIDENCE_FRACTION * step if tolerance_s is None else float(tolerance_s)
    nearest, dist = _nearest(fast_t, slow_t)
    coincident = dist <= tol
    fast_at_slow = se3.interpolate_poses(fast_t, fast, slow_t)
    fast_at_slow[coincident] = fast[nearest[coincident]]
    if np.count_nonzero(coincident) >= MIN_COINCIDENT_FRACTION * len(slow_t):
        use = coincident
    else:
        gap = BRIDGE_PERIODS * step if gap_s is None else float(gap_s)
        use = gap_free(fast_t, slow_t, gap) | coincident
        logger.debug(
            "only %d of %d slow samples have a fast sample within %.3g ms: the fast stream is interpolated at the "
            "synchronised instants",
            int(np.count_nonzero(coincident)),
            len(slow_t),
            tol * 1e3,
        )
    return SynchronisedInstants(fast_at_slow, coincident, use, tol)


def recover_screw_consistent(
    slow_t_s: ArrayLike,
    slow_poses: ArrayLike,
    fast_at_slow: ArrayLike,
    query_t_s: ArrayLike,
    fast_at_query: ArrayLike,
    *,
    synchronised: ArrayLike | None = None,
    window_s: float | None = DEFAULT_WINDOW_S,
    max_equations: int | None = DEFAULT_MAX_EQUATIONS,
    coincidence_s: float = 1e-6,
    iterations: int = 20,
    gap_s: float | None = None,
) -> RecoveredPoses:
    """Screw-constrained recovery of the slow stream at the query instants, as the paper's eqs. (8)-(12).

    Each query pose ``S_b`` minimises, from the SLERP/lerp guess, first eq. (10) over its rotation, then
    eq. (12) over its translation, summed over the synchronised instants (the paper's ``||.||`` read as least
    squares). Query instants on a slow sample (within ``coincidence_s``) return that sample.

    Parameters
    ----------
    slow_t_s : (M,) strictly increasing times of the slow stream's samples, seconds (common time base).
    slow_poses : (M, 4, 4) slow stream poses ``fixed_T_moving`` (``base_T_hand`` or ``target_T_eye``).
    fast_at_slow : (M, 4, 4) the fast stream at ``slow_t_s``; only the rows marked ``synchronised`` are used
        (from :func:`synchronised_instants`: measured where the streams' samples coincide).
    query_t_s : (Q,) instants to recover, seconds.
    fast_at_query : (Q, 4, 4) the fast stream at ``query_t_s`` (its own samples).
    synchronised : (M,) bool, the slow samples that are synchronised instants (default: all).
    window_s : only synchronised instants within this many seconds of a query instant constrain it; None
        (default) uses all of them, the paper's sum over i = 1..N. A short window loses accuracy: at the
        simulated world's speed the rotation axes need tens of seconds to spread (``benchmarks/bench_recovery.py``).
    max_equations : when more synchronised instants than this fall in a window, every k-th is used (evenly
        thinned, so they still span the window); None uses all.
    coincidence_s : a query this close to a slow sample takes the sample.
    iterations : at most this many Gauss-Newton steps for the rotation and as many for the translation (they
        converge quadratically from the guess; noise-free data reach machine precision in 4-6).
    gap_s : bracketing slow intervals longer than this make the instant invalid (default ``BRIDGE_PERIODS`` median
        intervals).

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
    sync = np.ones(m, dtype=bool) if synchronised is None else np.asarray(synchronised, dtype=bool)
    if sync.shape != (m,):
        raise PoseDataError(f"synchronised: expected shape ({m},), got {sync.shape}")
    if window_s is not None and not window_s > 0:
        raise ValueError(f"window_s must be > 0 or None, got {window_s}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")

    valid, _ = _coverage(slow_t, query_t, gap_s)
    guess = se3.interpolate_poses(slow_t, slow, query_t)
    poses = guess.copy()
    determined = np.zeros(nq, dtype=bool)
    converged = np.ones(nq, dtype=bool)  # instants not solved (on a sample, outside the coverage) count as converged

    if max_equations is not None and max_equations < MIN_EQUATIONS:
        raise ValueError(f"max_equations must be >= {MIN_EQUATIONS} or None, got {max_equations}")
    idx_sync = _thinned_instants(np.flatnonzero(sync), slow_t, window_s, max_equations)
    n_sync = len(idx_sync)
    t_sync = slow_t[idx_sync]
    constraints = _Constraints.of(slow[idx_sync], f_slow[idx_sync])

    # query instants on a slow sample keep it; the rest are solved
    nearest, dist = _nearest(slow_t, query_t)
    on_sample = dist <= coincidence_s
    poses[on_sample] = slow[nearest[on_sample]]
    determined[on_sample] = True
    if window_s is None:
        lo, hi = np.zeros(nq, dtype=np.intp), np.full(nq, n_sync, dtype=np.intp)
    else:
        lo = np.searchsorted(t_sync, query_t - window_s, side="left")
        hi = np.searchsorted(t_sync, query_t + window_s, side="right")
    todo = np.flatnonzero(valid & ~on_sample & (hi - lo >= MIN_EQUATIONS))
    todo = todo[np.argsort(query_t[todo], kind="stable")]  # chunks of neighbouring instants share their range
    fq_real, fq_dual = _dual_quat(f_query)
    g_quat = _quat_from_matrix(guess[:, :3, :3])
    fits = _solve_queries(constraints, window_s is None, todo, lo, hi, fq_real, fq_dual, g_quat, guess, iterations)
    for sel, rot, trans in fits:
        poses[sel] = se3.make_poses(_matrix_from_quat(rot.quat), trans.t)
        determined[sel] = rot.determined & trans.determined
        converged[sel] = rot.converged & trans.converged

    undetermined = int(np.count_nonzero(valid & ~determined))
    if undetermined:
        logger.debug("screw recovery: %d of %d query instants not determined by the constraints", undetermined, nq)
    n_invalid = int(np.count_nonzero(~valid))
    if n_invalid:
        logger.debug("screw recovery: %d of %d query instants outside the slow stream's coverage", n_invalid, nq)
    if not converged.all():
        logger.debug("screw recovery: %d of %d query instants not converged in %d iterations",
                     int(np.count_nonzero(~converged)), nq, iterations)  # fmt: skip

    residuals = _Residuals(nq, tuple((sel, rot.rms, trans.rms_m) for sel, rot, trans in fits))
    return RecoveredPoses(query_t, poses, valid & determined, "screw", n_sync, converged, residuals)


def _solve_queries(
    c: _Constraints,
    shared: bool,
    todo: IntArray,
    lo: IntArray,
    hi: IntArray,
    fq_real: FloatArray,
    fq_dual: FloatArray,
    g_quat: FloatArray,
    guess: FloatArray,
    iterations: int,
) -> list[tuple[IntArray, _RotationFit, _TranslationFit]]:
    """eqs. (10)-(12) for the query instants ``todo``, as fits of index sets of them.

    Without a window (``shared``) every query sees every synchronised instant: the sums over them become moments
    of the dual quaternions, computed once (:class:`_Moments`); a Gauss-Newton step no longer grows with their
    number, and every query is solved in one batch (only the residual RMS passes over the instants, when read).
    With a window, chunks of neighbouring queries sum over their instants one by one.
    """
    if shared and len(c.s_real):
        moments = _Moments.of(c)
        rot = _solve_rotation_shared(moments, fq_real[todo], g_quat[todo], iterations)
        trans = _solve_translation_shared(moments, fq_real[todo], fq_dual[todo], rot.quat, guess[todo, :3, 3],
                                          iterations)  # fmt: skip
        return [(todo, rot, trans)]
    fits = []
    for sel, k0, k1 in _chunks(todo, lo, hi):
        rot, trans = _recover_chunk(
            c, slice(k0, k1), lo[sel], hi[sel], fq_real[sel], fq_dual[sel], g_quat[sel], guess[sel, :3, 3],
            iterations,
        )  # fmt: skip
        fits.append((sel, rot, trans))
    return fits


def _recover_chunk(
    c: _Constraints,
    rng: slice,
    lo: IntArray,
    hi: IntArray,
    fq_real: FloatArray,
    fq_dual: FloatArray,
    q0: FloatArray,
    t0: FloatArray,
    iterations: int,
) -> tuple[_RotationFit, _TranslationFit]:
    """A chunk of query instants (their windows ``[lo, hi)`` within the synchronised instants ``rng``; the fast
    stream's dual quaternions there ``fq_real``, ``fq_dual``; the guess ``q0``, ``t0``): eq. (10) for the
    rotations, then eq. (12) for the translations with the rotations known, instant by instant."""
    # eqs. (8)-(9) on the fast side: scalar parts of inv(F_i) F_b, of the rotation and of the dual quaternion
    cos2 = (fq_real @ c.f_real[rng].T) ** 2
    dual2 = (fq_dual @ c.f_real[rng].T + fq_real @ c.f_dual[rng].T) ** 2
    w = _window(rng, lo, hi)
    rot = _solve_rotation(c.s_real[rng], c.s_outer[rng], w, cos2, q0, iterations)
    return rot, _solve_translation(c.s_real[rng], c.s_dual[rng], c.s_outer[rng], w, dual2, rot.quat, t0, iterations)


def _thinned_instants(
    idx_sync: NDArray[np.intp], slow_t: FloatArray, window_s: float | None, max_equations: int | None
) -> NDArray[np.intp]:
    """The synchronised instants used: every k-th, so that no window holds more than ``max_equations``."""
    if max_equations is None or len(idx_sync) <= max_equations:
        return idx_sync
    if window_s is None:
        most = len(idx_sync)
    else:
        t_all = slow_t[idx_sync]
        most = int(np.max(np.searchsorted(t_all, t_all + 2 * window_s, side="right") - np.arange(len(t_all))))
    return idx_sync[:: max(1, -(-most // max_equations))]


@dataclass(frozen=True)
class _Moments:
    """Sums over all K synchronised instants that eqs. (10)-(12) need, independent of the query instant.

    Both streams' fixed frames are moved to the mean of their synchronised translations first (``centre``,
    ``fast_centre``): the relative motions ``inv(S_i) S_b`` and ``inv(F_i) F_b`` do not change, and the dual parts
    stay small, which keeps the moment sums free of cancellation. ``rot4`` (16, 16): ``sum s s^T (x) s s^T`` of
    the slow real parts ``s_i``, so that ``sum (s_i . q)^2 s_i s_i^T`` is ``rot4 @ vec(q q^T)``; ``z4_s`` (64,
    32): ``sum z z^T (x) s z^T`` for ``z_i = (s_i, d_i)``, with ``d_i`` the centred dual parts (the rows of
    ``sum (z_i . v)^2 z_i z_i^T`` that eq. (12) needs). The query's side of the equations is a
    quadratic form too: ``cos^2_i = (f_i . p)^2`` for the fast real parts ``f_i`` and the query's ``p``, and the
    dual scalar ``g_i . u`` with ``g_i = (e_i, f_i)`` (the centred fast dual parts ``e_i``) and ``u = (p, e)``,
    so ``rhs_rot`` (16, 16) ``= sum vec(f f^T) vec(s s^T)^T`` and ``rhs_dual`` (64, 32) ``= sum vec(g g^T)
    vec(s z^T)^T`` give the right-hand sides ``sum cos^2_i s_i s_i^T`` and ``sum dual^2_i s_i z_i^T``. ``s_real``,
    ``s_dual``, ``f_real``, ``f_dual`` (K, 4) are kept for the residual RMS.
    """

    centre: FloatArray
    fast_centre: FloatArray
    s_real: FloatArray
    s_dual: FloatArray
    f_real: FloatArray
    f_dual: FloatArray
    rot4: FloatArray
    z4_s: FloatArray
    rhs_rot: FloatArray
    rhs_dual: FloatArray

    @classmethod
    def of(cls, c: _Constraints) -> _Moments:
        centre = c.translation.mean(axis=0)
        fast_centre = c.fast_translation.mean(axis=0)
        s_real, f_real = c.s_real, c.f_real
        s_dual = 0.5 * (_left_translation(s_real) @ (c.translation - centre)[..., None])[..., 0]
        f_dual = 0.5 * (_left_translation(f_real) @ (c.fast_translation - fast_centre)[..., None])[..., 0]
        z = np.concatenate([s_real, s_dual], axis=1)
        g = np.concatenate([f_dual, f_real], axis=1)
        z_outer = (z[:, :, None] * z[:, None, :]).reshape(-1, 64)
        s_z = (s_real[:, :, None] * z[:, None, :]).reshape(-1, 32)
        f_outer = (f_real[:, :, None] * f_real[:, None, :]).reshape(-1, 16)
        g_outer = (g[:, :, None] * g[:, None, :]).reshape(-1, 64)
        return cls(
            centre, fast_centre, s_real, s_dual, f_real, f_dual, c.s_outer.T @ c.s_outer, z_outer.T @ s_z,
            f_outer.T @ c.s_outer, g_outer.T @ s_z,
        )  # fmt: skip

    def fast_dual(self, fq_real: FloatArray, fq_dual: FloatArray) -> FloatArray:
        """Dual parts of the query instants' fast poses (C, 4) in the centred fast frame: ``d - 1/2 (c, 0) r``."""
        return fq_dual - 0.5 * (_left_translation(fq_real) @ self.fast_centre)


@dataclass(frozen=True, eq=False)
class _Known:
    """A residual RMS computed already (the windowed solve has its table at hand)."""

    values: FloatArray

    def __call__(self) -> FloatArray:
        return self.values


@dataclass(frozen=True, eq=False)
class _RotationRms:
    """eq. (10)'s residual RMS of the moment-based solve, over every synchronised instant, when first read."""

    m: _Moments
    fq_real: FloatArray
    q: FloatArray

    def __call__(self) -> FloatArray:
        m, out = self.m, np.empty(len(self.q))
        for sel in _row_chunks(len(self.q), len(m.s_real)):
            dot = self.q[sel] @ m.s_real.T
            fdot = self.fq_real[sel] @ m.f_real.T
            out[sel] = np.sqrt(np.sum((np.abs(dot) - np.abs(fdot)) ** 2, axis=1) / float(len(m.s_real)))
        return out


@dataclass(frozen=True, eq=False)
class _TranslationRms:
    """eq. (12)'s residual RMS (metres of ``d sin(theta / 2)``) of the moment-based solve, when first read; ``t``
    relative to ``m.centre``."""

    m: _Moments
    fq_real: FloatArray
    fq_dual_c: FloatArray
    q: FloatArray
    lmat: FloatArray
    t: FloatArray

    def __call__(self) -> FloatArray:
        m, out = self.m, np.empty(len(self.q))
        for sel in _row_chunks(len(self.q), len(m.s_real)):
            y = ((self.lmat[sel] @ self.t[sel, :, None])[..., 0]) @ m.s_real.T + self.q[sel] @ m.s_dual.T
            dual = self.fq_dual_c[sel] @ m.f_real.T + self.fq_real[sel] @ m.f_dual.T
            out[sel] = 2.0 * np.sqrt(np.sum((np.abs(y) - np.abs(dual)) ** 2, axis=1) / float(len(m.s_real)))
        return out


@dataclass(frozen=True, eq=False)
class _Residuals:
    """Both residual RMS of every query instant (0 where nothing was solved), from the fits' parts."""

    n_query: int
    parts: tuple[tuple[IntArray, Callable[[], FloatArray], Callable[[], FloatArray]], ...]

    def __call__(self) -> tuple[FloatArray, FloatArray]:
        rot_rms, trans_rms = np.zeros(self.n_query), np.zeros(self.n_query)
        for sel, rot, trans in self.parts:
            rot_rms[sel], trans_rms[sel] = rot(), trans()
        return rot_rms, trans_rms


def _quadratic(moment4: FloatArray, v: FloatArray) -> FloatArray:
    """``sum_i (z_i . v)^2 z_i z_i^T`` for each row ``v`` (C, n), from the fourth moment ``moment4`` (n*n, n*n) of
    :class:`_Moments` (or a right-hand side's (n*n, m)): (C, n*n) or (C, m), flat."""
    return np.asarray((v[:, :, None] * v[:, None, :]).reshape(len(v), v.shape[1] ** 2) @ moment4)


def _row_chunks(n_rows: int, n_cols: int) -> Iterator[slice]:
    """Slices of ``n_rows`` rows whose (rows, ``n_cols``) arrays hold about :data:`_CHUNK_ROWS` numbers."""
    size = max(1, _CHUNK_ROWS // max(n_cols, 1))
    for a in range(0, n_rows, size):
        yield slice(a, min(a + size, n_rows))


def _solve_rotation_shared(m: _Moments, fq_real: FloatArray, q0: FloatArray, iterations: int) -> _RotationFit:
    """:func:`_solve_rotation` for queries that all see every synchronised instant, from moments (:class:`_Moments`).

    The same Gauss-Newton steps on the same sums: with ``p_i = s_i . q`` (eq. (10)) the normal matrix is
    ``B^T (4 sum p_i^2 s_i s_i^T) B`` and the gradient ``B^T 2 sum p_i (p_i^2 - cos^2_i) s_i``; the sums of
    ``p_i^2 s_i s_i^T`` come from ``rot4``, those of ``cos^2_i s_i s_i^T`` from ``rhs_rot``. Each step works on
    the queries still moving only. The residual RMS goes through every instant, when it is read (:class:`_RotationRms`).
    """
    n_q = len(q0)
    mc = _quadratic(m.rhs_rot, fq_real).reshape(-1, 4, 4)  # sum_i cos^2_i s_i s_i^T per query
    q = q0.copy()
    active = np.ones(n_q, dtype=bool)
    rows = np.arange(n_q)
    for _ in range(iterations):
        qa = q[rows]
        basis = _tangent_basis(qa)
        a2 = _quadratic(m.rot4, qa).reshape(-1, 4, 4)
        resid = ((a2 - mc[rows]) @ qa[..., None])[..., 0]  # sum_i p_i (p_i^2 - cos^2_i) s_i
        normal = np.swapaxes(basis, 1, 2) @ (4.0 * a2) @ basis
        step = _gauss_newton_step(normal, (np.swapaxes(basis, 1, 2) @ (2.0 * resid)[..., None])[..., 0])
        q[rows], moving = _rotation_step(qa, basis, step, np.ones(len(rows), dtype=bool))
        active[rows] = moving
        rows = rows[moving]
        if not len(rows):
            break
    basis = _tangent_basis(q)
    determined = _well_conditioned(np.swapaxes(basis, 1, 2) @ (4.0 * _quadratic(m.rot4, q).reshape(-1, 4, 4)) @ basis)
    return _RotationFit(q, determined, _RotationRms(m, fq_real, q), ~active)


def _solve_translation_shared(
    m: _Moments, fq_real: FloatArray, fq_dual: FloatArray, q: FloatArray, t0: FloatArray, iterations: int
) -> _TranslationFit:
    """:func:`_solve_translation` from moments (:class:`_Moments`): eq. (12) with ``y_i = z_i . (L t, q)``, linear
    in ``t`` (solved relative to ``m.centre``), its sums from ``z4_s`` and ``rhs_dual`` as the rotation's come from
    ``rot4`` and ``rhs_rot``; each step on the queries still moving only."""
    n_q = len(q)
    lmat = 0.5 * _left_translation(q)
    lmat_t = np.swapaxes(lmat, 1, 2)
    fq_dual_c = m.fast_dual(fq_real, fq_dual)
    u = np.concatenate([fq_real, fq_dual_c], axis=1)  # the dual scalar of inv(F_i) F_b is g_i . u
    e_sz = _quadratic(m.rhs_dual, u).reshape(-1, 4, 8)  # sum_i dual^2_i s_i z_i^T per query
    t = t0 - m.centre
    active = np.ones(n_q, dtype=bool)
    rows = np.arange(n_q)
    for _ in range(iterations):
        la, la_t, ta = lmat[rows], lmat_t[rows], t[rows]
        v = np.concatenate([(la @ ta[..., None])[..., 0], q[rows]], axis=1)  # y_i = z_i . v
        a2 = _quadratic(m.z4_s, v).reshape(-1, 4, 8)  # sum_i y_i^2 s_i z_i^T
        resid = ((a2 - e_sz[rows]) @ v[..., None])[..., 0]  # sum_i y_i (y_i^2 - dual^2_i) s_i
        normal = la_t @ (4.0 * a2[:, :, :4]) @ la
        step = _gauss_newton_step(normal, (la_t @ (2.0 * resid)[..., None])[..., 0])
        t[rows], moving = _translation_step(ta, step, np.ones(len(rows), dtype=bool))
        active[rows] = moving
        rows = rows[moving]
        if not len(rows):
            break
    v = np.concatenate([(lmat @ t[..., None])[..., 0], q], axis=1)
    determined = _well_conditioned(lmat_t @ (4.0 * _quadratic(m.z4_s, v).reshape(-1, 4, 8)[:, :, :4]) @ lmat)
    return _TranslationFit(t + m.centre, determined, _TranslationRms(m, fq_real, fq_dual_c, q, lmat, t), ~active)


@dataclass(frozen=True)
class _Constraints:
    """Unit dual quaternions (real part r, dual part 1/2 t r) of the synchronised slow and fast poses, eq. (7),
    and the slow real parts' outer products ``s_i s_i^T`` (K, 16) flattened."""

    s_real: FloatArray
    s_dual: FloatArray
    s_outer: FloatArray
    f_real: FloatArray
    f_dual: FloatArray
    translation: FloatArray  # (K, 3) the slow translations
    fast_translation: FloatArray  # (K, 3) the fast ones

    @classmethod
    def of(cls, slow_sync: FloatArray, fast_sync: FloatArray) -> _Constraints:
        s_real, s_dual = _dual_quat(slow_sync)
        f_real, f_dual = _dual_quat(fast_sync)
        s_outer = (s_real[:, :, None] * s_real[:, None, :]).reshape(-1, 16)
        return cls(s_real, s_dual, s_outer, f_real, f_dual, slow_sync[:, :3, 3], fast_sync[:, :3, 3])


def _chunks(
    todo: NDArray[np.intp], lo: NDArray[np.intp], hi: NDArray[np.intp]
) -> Iterator[tuple[NDArray[np.intp], int, int]]:
    """Chunks of the (time-sorted) query instants ``todo`` solved together, with the range ``[k0, k1)`` of
    synchronised instants their windows ``[lo, hi)`` cover, sized to about :data:`_CHUNK_ROWS` equations."""
    span = int(np.max(hi[todo] - lo[todo])) if len(todo) else 0
    chunk = max(1, _CHUNK_ROWS // max(2 * span, 1))
    start = 0
    while start < len(todo):
        size = chunk
        while size > 1 and size * (hi[todo[min(start + size, len(todo)) - 1]] - lo[todo[start]]) > 2 * _CHUNK_ROWS:
            size //= 2
        sel = todo[start : start + size]
        start += size
        yield sel, int(np.min(lo[sel])), int(np.max(hi[sel]))


def _window(rng: slice, lo: IntArray, hi: IntArray) -> FloatArray:
    """(C, K) 1.0 where synchronised instant ``rng.start + k`` lies in query c's window ``[lo_c, hi_c)``, else 0."""
    cols = np.arange(rng.start, rng.stop)[None, :]
    return ((cols >= lo[:, None]) & (cols < hi[:, None])).astype(np.float64)


def _dual_quat(poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit dual quaternions of poses (N, 4, 4): real part ``r`` (N, 4) and dual part ``1/2 (t, 0) r`` (N, 4)."""
    real = _quat_from_matrix(poses[:, :3, :3])
    return real, 0.5 * (_left_translation(real) @ poses[:, :3, 3, None])[..., 0]


def _left_translation(q: FloatArray) -> FloatArray:
    """(..., 4, 3) matrices ``L`` with ``(t, 0) (x) q = L t`` (Hamilton product, scalar last)."""
    qv, qw = q[..., :3], q[..., 3]
    mat = np.empty((*q.shape[:-1], 4, 3))
    mat[..., :3, :] = qw[..., None, None] * np.eye(3) - se3.hat(qv)  # qw t + t x qv
    mat[..., 3, :] = -qv
    return mat


def _normal(s_outer: FloatArray, mat: FloatArray, alpha: FloatArray) -> FloatArray:
    """``J^T J = mat^T (sum_k alpha_k s_k s_k^T) mat`` for the rows ``s_k^T mat``: (C, 3, 3)."""
    return np.swapaxes(mat, 1, 2) @ (alpha @ s_outer).reshape(-1, 4, 4) @ mat


def _gradient(s_real: FloatArray, mat: FloatArray, beta: FloatArray) -> FloatArray:
    """``J^T r = mat^T sum_k beta_k s_k`` for the rows ``s_k^T mat``: (C, 3)."""
    return (np.swapaxes(mat, 1, 2) @ (beta @ s_real)[..., None])[..., 0]


def _solve_rotation(
    s_real: FloatArray, s_outer: FloatArray, w: FloatArray, cos2: FloatArray, q0: FloatArray, iterations: int
) -> _RotationFit:
    """eq. (10) for C query instants against K synchronised instants: the rotation ``q_b`` that minimises
    ``sum_i ((s_i . q)^2 - cos^2(theta_F,i / 2))^2`` over the unit quaternion q, from the SLERP guess ``q0``.

    ``s_real`` (K, 4): the rotations of the slow stream at the synchronised instants, ``s_outer`` (K, 16) their
    ``s_i s_i^T``; ``w`` (C, K): 1 where instant i constrains query c; ``cos2`` (C, K): the squared scalar parts
    of the fast relative rotations. ``s_i . q`` is the scalar part of ``conj(s_i) q``, the rotation of
    ``inv(S_i) S_b``. Every sum over i is a matrix product. Each query stops on its own step size (a converged one
    is frozen), so a batch gives what each query alone does.
    """
    n_eq = np.maximum(w.sum(axis=1), 1.0)
    q = q0.copy()
    active = np.ones(len(q), dtype=bool)
    for _ in range(iterations):
        basis = _tangent_basis(q)  # (C, 4, 3); a step x turns q by 2|x| about the body axis x
        dot = q @ s_real.T  # (C, K)
        wdot = w * dot
        normal = _normal(s_outer, basis, 4.0 * wdot * dot)
        step = _gauss_newton_step(normal, _gradient(s_real, basis, 2.0 * wdot * (dot * dot - cos2)))
        q, active = _rotation_step(q, basis, step, active)
        if not np.any(active):
            break
    dot = q @ s_real.T
    determined = _well_conditioned(_normal(s_outer, _tangent_basis(q), 4.0 * w * dot**2))
    rms = np.sqrt(np.sum(w * (np.abs(dot) - np.sqrt(cos2)) ** 2, axis=1) / n_eq)
    return _RotationFit(q, determined, _Known(rms), ~active)


def _solve_translation(
    s_real: FloatArray,
    s_dual: FloatArray,
    s_outer: FloatArray,
    w: FloatArray,
    dual2: FloatArray,
    q: FloatArray,
    t0: FloatArray,
    iterations: int,
) -> _TranslationFit:
    """eqs. (11)-(12) for C query instants with their rotations ``q`` known (:func:`_solve_rotation`): the
    translation ``t_b`` that minimises ``sum_i (q_bi,t^2 - dual^2_i)^2``, from the lerp guess ``t0``.

    ``s_dual`` (K, 4): the dual parts of the slow stream's dual quaternions at the synchronised instants,
    ``dual2`` (C, K): the squared dual scalar parts of the fast relative motions; the rest as in
    :func:`_solve_rotation`. The dual scalar of ``inv(S_i) S_b`` is ``r_i . d_b + d_i . r_b`` for dual quaternions
    ``(r, d)``, linear in ``t_b`` through ``d_b = 1/2 (t_b, 0) q``. In the paper's terms it is eq. (11),
      q_bi,t = 1/2 (t_b - t_i)^T (cos(theta_b/2) sin(theta_i/2) l_i - sin(theta_b/2) cos(theta_i/2) l_b
                                  - sin(theta_i/2) sin(theta_b/2) (l_i x l_b)),
    with the last term restored, which the paper leaves out (and theta_i where it prints theta_2): it belongs to
    the vector part of the quaternion product ``r_i r_b^-1`` and is needed for the exact value.
    """
    n_eq = np.maximum(w.sum(axis=1), 1.0)
    lmat = 0.5 * _left_translation(q)  # d_b = lmat t_b
    offset = q @ s_dual.T  # d_i . r_b, (C, K)
    t = t0.copy()
    active = np.ones(len(t), dtype=bool)
    for _ in range(iterations):
        y = ((lmat @ t[..., None])[..., 0]) @ s_real.T + offset
        wy = w * y
        normal = _normal(s_outer, lmat, 4.0 * wy * y)
        step = _gauss_newton_step(normal, _gradient(s_real, lmat, 2.0 * wy * (y * y - dual2)))
        t, active = _translation_step(t, step, active)
        if not np.any(active):
            break
    y = ((lmat @ t[..., None])[..., 0]) @ s_real.T + offset
    determined = _well_conditioned(_normal(s_outer, lmat, 4.0 * w * y**2))
    rms_m = 2.0 * np.sqrt(np.sum(w * (np.abs(y) - np.sqrt(dual2)) ** 2, axis=1) / n_eq)
    return _TranslationFit(t, determined, _Known(rms_m), ~active)
