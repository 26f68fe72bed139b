"""Hand-eye calibration from static stops: the robot moves to N poses and stops, the camera sees the target.

No time axis is needed: each stop is one synchronised pair ``(base_T_hand_i, target_T_eye_i)`` (from a file with
one row per stop, or the still segments of a recording found by :func:`find_still_segments`, each averaged). The
pipeline's outputs are produced the same way as for streams (a :class:`calib.result.Calibration`):

1. the start: the solver of [13] on every pair of stops (``refined``, ``chess``, ``chess-linear``), or an OpenCV
   solver (``tsai``, ``park``, ...) on the stops;
2. ``refined``: robust least squares of the absolute loop ``inv(Y) H_i X = E_i`` over X and Y (Huber, the noise
   levels re-estimated from the residuals with the degrees of freedom counted);
3. one-sigma uncertainties from the Gauss-Newton covariance ``s^2 (J^T W J)^-1``: the stops are independent
   measurements (no serial correlation to account for, unlike a stream), so the white-noise covariance is the
   honest one here; and the information matrix goes to :func:`calib.observability.analyse_observability`, which
   refuses directions the stops do not determine (all rotations about one axis, for instance);
4. cross-validation by leaving one stop out (a jackknife): each refit predicts the stop it did not see, and the
   spread of the refits gives the sigma the stops imply (``quality.cross_validation``);
5. the pose conventions: all four are fitted (cheap for N stops) and compared with each other; a single inversion
   that fits :data:`calib.convention.CLEARLY_BETTER` times better, or a hand_T_eye that comes out long where
   base_T_target is short (the roles swapped by two inverted files), is refused with the flags to use.

Bad stops are refused with one clear error: different numbers of hand and eye poses, fewer than
:data:`MIN_STOPS`, non-finite poses, and two stops that are the same pose (:data:`MIN_STOP_SEPARATION_DEG` and
:data:`MIN_STOP_SEPARATION_M`), which add nothing but weight.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calib import se3
from calib.classic import CLASSIC_METHODS, solve_classic
from calib.convention import (
    CLEARLY_BETTER,
    ConventionCheck,
    ConventionFit,
    flags_text,
    per_axis_from_norms,
    swapped_roles,
)
from calib.crossval import CrossValidation, FoldResult, check_fold_sigmas
from calib.errors import CalibrationError, ConventionError, InsufficientMotionError, PoseDataError
from calib.handeye import axis_spread_deg, estimate_base_T_target, solve_handeye_screw
from calib.observability import FixedComponent, analyse_observability, fixed_translation_map
from calib.options import CalibrationOptions
from calib.pairs import MotionPairs
from calib.pipeline import METHODS
from calib.problems import MIN_AXIS_SPREAD_DEG, SOLVABLE_AXIS_SPREAD_DEG
from calib.result import Calibration, Quality, Uncertainty, honour_observability, widen_to_folds
from calib.setups import Setup, parse_setup
from calib.streams import PoseStream
from calib.uncertainty import hand_frame_covariance, hand_frame_sigmas
from common.stopwatch import timed

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: fewer stops do not determine X and base_T_target (three give two independent motions)
MIN_STOPS = 3
#: two stops closer than both of these (hand pose) are the same stop
MIN_STOP_SEPARATION_DEG = 0.5
MIN_STOP_SEPARATION_M = 0.002
#: Huber threshold in noise sigmas, as the streaming refinement
HUBER_SIGMAS = 3.0
#: the jackknife needs at least this many stops (each refit keeps N - 1)
MIN_CROSSVAL_STOPS = 5
#: noise floors (rad, m): noise-free simulated stops must not divide by zero
_NOISE_FLOOR = (1e-7, 1e-8)


@dataclass(frozen=True)
class Stops:
    """Synchronised hand and eye poses at N stops, validated once.

    ``base_T_hands``, ``target_T_eyes`` : (N, 4, 4); ``t_s`` : (N,) a time per stop (seconds, any origin: the
    middle of a still segment, or the row number of a file); ``labels`` : a name per stop for messages;
    ``notes`` : what was done to build them (averaging, files read).
    """

    base_T_hands: FloatArray
    target_T_eyes: FloatArray
    t_s: FloatArray
    labels: tuple[str, ...]
    notes: tuple[str, ...] = ()
    samples: NDArray[np.int64] | None = field(default=None, repr=False)  # (N, 2) hand, eye samples averaged

    def __post_init__(self) -> None:
        h = np.asarray(self.base_T_hands, dtype=np.float64)
        e = np.asarray(self.target_T_eyes, dtype=np.float64)
        if h.ndim != 3 or h.shape[1:] != (4, 4) or e.ndim != 3 or e.shape[1:] != (4, 4):
            raise PoseDataError(f"stops need (N, 4, 4) hand and eye poses, got {h.shape} and {e.shape}")
        if len(h) != len(e):
            raise PoseDataError(
                f"the hand has {len(h)} stops and the eye {len(e)}: one pose of each per stop, in the same order"
            )
        if len(h) < MIN_STOPS:
            raise InsufficientMotionError(f"only {len(h)} stops (need at least {MIN_STOPS}, better 10 or more)")
        for name, p in (("hand", h), ("eye", e)):
            bad = np.flatnonzero(~np.all(np.isfinite(p), axis=(1, 2)))
            if len(bad):
                raise PoseDataError(f"{name} pose of stop {self.labels[bad[0]]} is not finite")
            rot_err = np.abs(np.einsum("nji,njk->nik", p[:, :3, :3], p[:, :3, :3]) - np.eye(3)).max(axis=(1, 2))
            bad = np.flatnonzero(rot_err > 1e-6)
            if len(bad):
                raise PoseDataError(f"{name} pose of stop {self.labels[bad[0]]} has no rotation matrix")
        if len(self.labels) != len(h) or np.shape(self.t_s) != (len(h),):
            raise PoseDataError(f"{len(h)} stops need as many labels and times")
        object.__setattr__(self, "base_T_hands", h)
        object.__setattr__(self, "target_T_eyes", e)
        object.__setattr__(self, "t_s", np.asarray(self.t_s, dtype=np.float64))

    def __len__(self) -> int:
        return len(self.base_T_hands)

    @classmethod
    def from_poses(cls, base_T_hands: FloatArray, target_T_eyes: FloatArray, notes: tuple[str, ...] = ()) -> Stops:
        """Stops numbered 1..N (their times are the numbers)."""
        n = len(base_T_hands)
        return cls(base_T_hands, target_T_eyes, np.arange(1.0, n + 1.0), tuple(str(k) for k in range(1, n + 1)), notes)

    def inverted(self, invert_hand: bool, invert_eye: bool) -> Stops:
        h = se3.inv(self.base_T_hands) if invert_hand else self.base_T_hands
        e = se3.inv(self.target_T_eyes) if invert_eye else self.target_T_eyes
        return dataclasses.replace(self, base_T_hands=h, target_T_eyes=e)

    def select(self, keep: NDArray[np.intp]) -> Stops:
        samples = None if self.samples is None else self.samples[keep]
        labels = tuple(self.labels[k] for k in keep)
        return dataclasses.replace(
            self, base_T_hands=self.base_T_hands[keep], target_T_eyes=self.target_T_eyes[keep],
            t_s=self.t_s[keep], labels=labels, samples=samples,
        )  # fmt: skip


def check_distinct(stops: Stops) -> None:
    """Refuse two stops at the same hand pose (both closer than the separation limits), naming them."""
    h = stops.base_T_hands
    i, j = np.triu_indices(len(h), 1)
    rel = se3.relative(h[i], h[j])
    angle = np.rad2deg(np.linalg.norm(se3.rotvec_from_matrix(rel[:, :3, :3]), axis=1))
    dist = np.linalg.norm(h[i, :3, 3] - h[j, :3, 3], axis=1)
    same = np.flatnonzero((angle < MIN_STOP_SEPARATION_DEG) & (dist < MIN_STOP_SEPARATION_M))
    if len(same):
        k = same[0]
        raise InsufficientMotionError(
            f"stops {stops.labels[i[k]]} and {stops.labels[j[k]]} are the same hand pose ({angle[k]:.3f} deg and "
            f"{dist[k] * 1e3:.2f} mm apart; {len(same)} such pair(s)): move the robot between stops or drop the repeat"
        )


def _all_pairs(stops: Stops) -> MotionPairs:
    i, j = (np.asarray(v) for v in zip(*combinations(range(len(stops)), 2), strict=True))
    h, e = stops.base_T_hands, stops.target_T_eyes
    return MotionPairs.from_motions(se3.relative(h[i], h[j]), se3.relative(e[i], e[j]))


def rotation_axis_spread_deg(stops: Stops) -> float:
    """The spread of the relative rotation axes over every pair of stops (as
    :func:`calib.pipeline.rotation_axis_spread_deg` for a stream): 0 for rotation about one axis."""
    a = _all_pairs(stops).A
    return axis_spread_deg(se3.rotvec_from_matrix(a[:, :3, :3]))


@dataclass(frozen=True)
class StopFit:
    """The absolute-loop least squares on stops: X, Y, residuals, noise levels, covariance, information."""

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    rotation_residual_rad: FloatArray  # (N,)
    translation_residual_m: FloatArray  # (N,)
    noise_rotation_rad: float
    noise_translation_m: float
    covariance: FloatArray  # (12, 12) X twist (v, w) in the eye frame, Y twist
    information: FloatArray  # (12, 12)
    sigma_rotation_rad: FloatArray  # (3,) hand frame
    sigma_translation_m: FloatArray
    converged: bool


def _residuals(stops: Stops, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotation (N, 3) and position (N, 3) residuals of ``inv(Y) H_i X`` against ``E_i``."""
    pred = se3.inv(y) @ stops.base_T_hands @ x
    e = stops.target_T_eyes
    rot = se3.rotvec_from_matrix(np.swapaxes(e[:, :3, :3], 1, 2) @ pred[:, :3, :3])
    return rot, pred[:, :3, 3] - e[:, :3, 3]


def fit_stops(
    stops: Stops,
    x0: FloatArray,
    y0: FloatArray,
    fixed_translation_m: dict[int, float] | None = None,
    *,
    rounds: int = 3,
    max_nfev: int = 100,
) -> StopFit:
    """Robust least squares of ``inv(Y) H_i X = E_i`` from ``x0``, ``y0`` (module docstring, steps 2-3).

    ``fixed_translation_m`` keeps hand-frame translation components of X at known values (``--fix``);
    ``rounds`` fits, each with the noise levels re-estimated from the last, of at most ``max_nfev`` evaluations.
    """
    fixed = dict(fixed_translation_m or {})
    x0 = np.array(x0, dtype=np.float64)
    for axis, value in fixed.items():
        x0[axis, 3] = value
    n = len(stops)
    # free directions of X's eye-frame translation twist: orthogonal to R_X^T e_axis for each fixed axis
    free_v = np.eye(3)
    if fixed:
        u, _, _ = np.linalg.svd(x0[:3, :3].T[:, sorted(fixed)], full_matrices=True)
        free_v = u[:, len(fixed) :]
    n_v = free_v.shape[1]

    def unpack(q: FloatArray) -> tuple[FloatArray, FloatArray]:
        xi = np.concatenate([free_v @ q[:n_v], q[n_v : n_v + 3]])
        x = x0 @ se3.exp(xi)
        for axis, value in fixed.items():
            x[axis, 3] = value
        return x, y0 @ se3.exp(q[n_v + 3 :])

    def scaled(q: FloatArray, sig: tuple[float, float]) -> FloatArray:
        rot, pos = _residuals(stops, *unpack(q))
        return np.concatenate([(rot / sig[0]).ravel(), (pos / sig[1]).ravel()])

    q = np.zeros(n_v + 9)
    rot, pos = _residuals(stops, x0, y0)
    dof_block = max(3 * n - (n_v + 9) / 2.0, 1.0)

    def noise(rot: FloatArray, pos: FloatArray) -> tuple[float, float]:
        return (
            max(float(np.sqrt(np.sum(rot**2) / dof_block)), _NOISE_FLOOR[0]),
            max(float(np.sqrt(np.sum(pos**2) / dof_block)), _NOISE_FLOOR[1]),
        )

    sig = noise(rot, pos)
    converged = False
    for _ in range(rounds):  # fit, re-estimate the noise levels, fit again
        res = least_squares(
            scaled, q, args=(sig,), method="trf", loss="huber", f_scale=HUBER_SIGMAS, x_scale="jac",
            xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=max_nfev,
        )  # fmt: skip
        q, converged = res.x, bool(res.success)
        rot, pos = _residuals(stops, *unpack(q))
        sig = noise(rot, pos)
    x, y = unpack(q)
    # The covariance on the full 12 parameters at the solution (fixed directions: zero variance).
    jac = _numeric_jacobian(stops, x, y, sig)
    r = np.concatenate([(rot / sig[0]).ravel(), (pos / sig[1]).ravel()])
    w = np.minimum(1.0, HUBER_SIGMAS / np.maximum(np.abs(r), 1e-300))
    jw = jac * np.sqrt(w)[:, None]
    s2 = max(float(np.sum(w * r**2) / max(len(r) - (n_v + 9), 1)), 1e-300)
    information = jw.T @ jw / s2
    basis = np.zeros((12, n_v + 9))
    basis[0:3, 0:n_v] = free_v
    basis[3:, n_v:] = np.eye(9)
    cov = basis @ np.linalg.pinv(basis.T @ information @ basis) @ basis.T
    sig_rot, sig_trans = hand_frame_sigmas(cov, x[:3, :3])
    return StopFit(
        x, y, np.linalg.norm(rot, axis=1), np.linalg.norm(pos, axis=1), sig[0], sig[1], cov, information,
        sig_rot, sig_trans, converged,
    )  # fmt: skip


def _numeric_jacobian(stops: Stops, x: FloatArray, y: FloatArray, sig: tuple[float, float]) -> FloatArray:
    """(6N, 12) Jacobian of the scaled residuals for right perturbations ``X exp(xi_X)``, ``Y exp(xi_Y)``."""

    def f(p: FloatArray) -> FloatArray:
        rot, pos = _residuals(stops, x @ se3.exp(p[:6]), y @ se3.exp(p[6:]))
        return np.concatenate([(rot / sig[0]).ravel(), (pos / sig[1]).ravel()])

    h = 1e-6
    cols = []
    for k in range(12):
        d = np.zeros(12)
        d[k] = h
        cols.append((f(d) - f(-d)) / (2 * h))
    return np.stack(cols, axis=1)


def solve_start(stops: Stops, method: str) -> tuple[FloatArray, FloatArray]:
    """X and Y to start from: an OpenCV solver for the classic methods, else [13] on every pair of stops."""
    if method in CLASSIC_METHODS:
        sol = solve_classic(stops.base_T_hands, stops.target_T_eyes, method, max_poses=max(80, len(stops)))
        return sol.hand_T_eye, sol.base_T_target
    # The information matrix judges degenerate motion for 'refined' (calib.observability): let it start there.
    spread = 0.0 if method == "refined" else SOLVABLE_AXIS_SPREAD_DEG
    sol13 = solve_handeye_screw(_all_pairs(stops), min_axis_spread_deg=spread)
    x = sol13.hand_T_eye
    return x, estimate_base_T_target(stops.base_T_hands, stops.target_T_eyes, x)


def jackknife(
    stops: Stops, full: StopFit, fixed_translation_m: dict[int, float] | None = None
) -> CrossValidation | None:
    """Leave each stop out, refit from the full solution, predict the stop left out (module docstring, step 4).

    The fold-implied sigma is the jackknife's ``sqrt((n - 1) / n * sum (theta_i - mean)^2)``; ``fold_z_rms`` is
    the fold-minus-full difference in ``sqrt(sigma_i^2 - sigma_full^2)`` (nested fits), as for time folds.
    """
    n = len(stops)
    if n < MIN_CROSSVAL_STOPS:
        return None
    started = time.perf_counter()
    folds: list[FoldResult] = []
    failed: list[tuple[int, str]] = []
    for k in range(n):
        keep = np.array([i for i in range(n) if i != k])
        try:
            fit = fit_stops(stops.select(keep), full.hand_T_eye, full.base_T_target, fixed_translation_m, rounds=2)
        except (CalibrationError, np.linalg.LinAlgError) as exc:
            failed.append((k, str(exc)))
            continue
        held_rot, held_pos = _residuals(stops, fit.hand_T_eye, fit.base_T_target)
        held_rot, held_pos = held_rot[k], held_pos[k]
        folds.append(
            FoldResult(
                index=k,
                t_start_s=float(stops.t_s[k]),
                t_stop_s=float(stops.t_s[k]),
                samples=n - 1,
                hand_T_eye=fit.hand_T_eye,
                base_T_target=fit.base_T_target,
                time_offset_s=0.0,
                sigma_offset_s=0.0,
                sigma_rotation_rad=fit.sigma_rotation_rad,
                sigma_translation_m=fit.sigma_translation_m,
                rotation_delta_rad=se3.rotvec_from_matrix(fit.hand_T_eye[:3, :3] @ full.hand_T_eye[:3, :3].T),
                translation_delta_m=fit.hand_T_eye[:3, 3] - full.hand_T_eye[:3, 3],
                fit_rotation_rms_deg=float(np.rad2deg(_rms(fit.rotation_residual_rad))),
                fit_translation_rms_mm=_rms(fit.translation_residual_m) * 1e3,
                heldout_rotation_rms_deg=float(np.rad2deg(np.linalg.norm(held_rot))),
                heldout_translation_rms_mm=float(np.linalg.norm(held_pos)) * 1e3,
                heldout_prediction_rotation_deg=float("nan"),
                heldout_prediction_translation_mm=float("nan"),
            )
        )
    nan3 = np.full(3, np.nan)
    if len(folds) < 2:
        return CrossValidation(tuple(folds), tuple(failed), 0.0, nan3, nan3, 0.0, nan3, nan3, {},
                               time.perf_counter() - started)  # fmt: skip
    m = len(folds)
    rot = np.array([f.rotation_delta_rad for f in folds])
    trans = np.array([f.translation_delta_m for f in folds])
    jack = np.sqrt((m - 1) / m)
    var_rot, var_trans = _left_out_variances(stops, full, [f.index for f in folds], fixed_translation_m)

    def z_rms(delta: FloatArray, var: FloatArray) -> float:
        ok = np.isfinite(var) & (var > 0)
        return float(np.sqrt(np.mean(delta[ok] ** 2 / var[ok]))) if np.any(ok) else float("nan")

    z = {"rotation": z_rms(rot, var_rot), "translation": z_rms(trans, var_trans)}
    spread_rot, spread_trans = rot.std(axis=0, ddof=1), trans.std(axis=0, ddof=1)
    return CrossValidation(
        folds=tuple(folds), failed=tuple(failed), spread_offset_s=0.0, spread_rotation_rad=spread_rot,
        spread_translation_m=spread_trans, fold_sigma_offset_s=0.0,
        fold_sigma_rotation_rad=jack * rot.std(axis=0, ddof=0) * np.sqrt(m),
        fold_sigma_translation_m=jack * trans.std(axis=0, ddof=0) * np.sqrt(m),
        fold_z_rms=z, elapsed_s=time.perf_counter() - started, basis="stops",
    )  # fmt: skip


def _left_out_variances(
    stops: Stops, full: StopFit, left_out: list[int], fixed_translation_m: dict[int, float] | None
) -> tuple[FloatArray, FloatArray]:
    """(m, 3) hand-frame variances of ``theta_-k - theta_full`` for each stop ``k`` left out: the difference of
    the nested covariances ``(I - I_k)^-1 - I^-1`` with one noise level, the full fit's (``I_k`` the information
    of stop ``k`` alone). Each refit's own noise level, re-estimated from N - 1 stops, scatters by ~10 % at 8
    stops, and the difference of two such covariances is far noisier than either (fold z rms median 1.4-1.8 in
    simulation where 1 is honest)."""
    n = len(stops)
    sig = (full.noise_rotation_rad, full.noise_translation_m)
    jac = _numeric_jacobian(stops, full.hand_T_eye, full.base_T_target, sig)
    rot, pos = _residuals(stops, full.hand_T_eye, full.base_T_target)
    r = np.concatenate([(rot / sig[0]).ravel(), (pos / sig[1]).ravel()])
    w = np.minimum(1.0, HUBER_SIGMAS / np.maximum(np.abs(r), 1e-300))
    basis = _free_basis(full.hand_T_eye, dict(fixed_translation_m or {}))
    s2 = max(float(np.sum(w * r**2) / max(len(r) - basis.shape[1], 1)), 1e-300)
    jw = jac * np.sqrt(w)[:, None] @ basis
    info = jw.T @ jw / s2
    cov_full = basis @ np.linalg.pinv(info) @ basis.T
    rx = full.hand_T_eye[:3, :3]
    var_rot, var_trans = np.full((len(left_out), 3), np.nan), np.full((len(left_out), 3), np.nan)
    for row, k in enumerate(left_out):
        rows = np.r_[3 * k : 3 * k + 3, 3 * n + 3 * k : 3 * n + 3 * k + 3]
        info_k = info - jw[rows].T @ jw[rows] / s2
        diff = basis @ np.linalg.pinv(info_k) @ basis.T - cov_full
        sd_rot, sd_trans = hand_frame_sigmas(diff, rx)
        var_rot[row], var_trans[row] = sd_rot**2, sd_trans**2
    return var_rot, var_trans


def _free_basis(x: FloatArray, fixed: dict[int, float]) -> FloatArray:
    """(12, n_v + 9) columns spanning the free directions of (X twist, Y twist): X's eye-frame translation twist
    orthogonal to ``R_X^T e_axis`` for each fixed hand axis (as :func:`fit_stops` parametrises it)."""
    free_v = np.eye(3)
    if fixed:
        u, _, _ = np.linalg.svd(x[:3, :3].T[:, sorted(fixed)], full_matrices=True)
        free_v = u[:, len(fixed) :]
    n_v = free_v.shape[1]
    basis = np.zeros((12, n_v + 9))
    basis[0:3, 0:n_v] = free_v
    basis[3:, n_v:] = np.eye(9)
    return basis


def _rms(v: FloatArray) -> float:
    return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")


def check_stop_convention(stops: Stops, given: tuple[bool, bool], long_hand_eye: bool = False) -> ConventionCheck:
    """Fit all four conventions on the stops (module docstring, step 5) and say which to use.

    The stops carry no high-frequency noise to compare with, so each convention's residual is judged against the
    best convention's: ``noise`` in the fits is the smallest residual of the four.
    """
    raw: list[tuple[tuple[bool, bool], FloatArray, FloatArray, float, float]] = []
    for flags in ((False, False), (True, False), (False, True), (True, True)):
        s = stops.inverted(flags[0] != given[0], flags[1] != given[1])
        try:
            x, y = solve_start(s, "park")
            fit = fit_stops(s, x, y, rounds=1, max_nfev=20)
        except (CalibrationError, np.linalg.LinAlgError):
            continue
        rot = per_axis_from_norms(fit.rotation_residual_rad)
        raw.append((flags, fit.hand_T_eye, fit.base_T_target, rot, per_axis_from_norms(fit.translation_residual_m)))
    if not raw:
        return ConventionCheck(given, None, (), None, "no convention could be fitted")
    floor_r = max(min(r[3] for r in raw), _NOISE_FLOOR[0])
    floor_t = max(min(r[4] for r in raw), _NOISE_FLOOR[1])
    fits = tuple(
        ConventionFit(
            f[0], f[1], rr, rt, floor_r, floor_t, float(np.linalg.norm(x[:3, 3])), float(np.linalg.norm(y[:3, 3]))
        )
        for f, x, y, rr, rt in raw
    )
    as_given = next((f for f in fits if (f.invert_hand, f.invert_eye) == given), None)
    best = min(fits, key=lambda f: f.ratio)
    if as_given is None or best.ratio * CLEARLY_BETTER <= as_given.ratio:
        pair = [f for f in fits if (f.invert_hand == f.invert_eye) == (best.invert_hand == best.invert_eye)]
        pick = min(pair, key=lambda f: _shortness(f, long_hand_eye))
        ref = "no fit" if as_given is None else f"{as_given.ratio:.1f} x the best convention's residual"
        reason = f"the stops as given fit poorly ({ref}); with {pick.flags} they fit {pick.ratio:.1f} x"
        return ConventionCheck(given, as_given, fits, (pick.invert_hand, pick.invert_eye), reason)
    if swapped_roles(as_given, long_hand_eye):
        flip = (not given[0], not given[1])
        reason = (
            f"hand_T_eye comes out {as_given.hand_eye_m:.2f} m long and base_T_target {as_given.target_m:.2f} m: "
            "the stops fit as well with both inverted and the two transforms' roles swapped"
        )
        return ConventionCheck(given, as_given, fits, flip, reason)
    return ConventionCheck(given, as_given, fits, None, "the stops fit best as given")


def _shortness(f: ConventionFit, long_hand_eye: bool) -> float:
    return f.target_m / max(f.hand_eye_m, 1e-9) if long_hand_eye else f.hand_eye_m / max(f.target_m, 1e-9)


def calibrate_stops(
    stops: Stops,
    options: CalibrationOptions | None = None,
    *,
    setup: Setup = Setup.EYE_IN_HAND,
    hand: PoseStream | None = None,
    eye: PoseStream | None = None,
) -> Calibration:
    """Calibrate hand_T_eye and base_T_target from static stops (module docstring); the result is a
    :class:`calib.result.Calibration` like the streaming pipeline's, with ``time_offset_s`` 0 (not used).

    ``stops`` are in the pipeline's eye-in-hand form of ``setup`` (:meth:`calib.setups.Setup.solver_poses`).
    Of the ``options`` the method, ``fixed`` and the convention fields apply (stops have no clock).
    ``hand`` / ``eye``: the streams the stops were found in, kept in the result (None for stop files).
    """
    options = CalibrationOptions() if options is None else options
    setup = parse_setup(setup)
    method, fixed = options.method, options.fixed
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if fixed and method != "refined":
        raise CalibrationError("components of hand_T_eye are fixed (--fix) only by the 'refined' method")
    cal = _calibrate_conventions(stops, options, setup.long_hand_eye, hand, eye)
    return cal if setup is Setup.EYE_IN_HAND else dataclasses.replace(cal, setup=setup)


def _calibrate_conventions(
    stops: Stops, options: CalibrationOptions, long_hand_eye: bool, hand: PoseStream | None, eye: PoseStream | None
) -> Calibration:
    method, fixed = options.method, options.fixed
    given = (options.invert_hand, options.invert_eye)
    used = stops.inverted(*given)
    check_distinct(used)
    check = check_stop_convention(used, given, long_hand_eye) if options.check_convention else None
    if check is not None and check.suggested is not None and options.auto_convention:
        cal = _calibrate(stops.inverted(*check.suggested), method, fixed, hand, eye)
        note = f"pose convention: used {flags_text(*check.suggested)}, because {check.reason}"
        q = dataclasses.replace(
            cal.quality, convention=dataclasses.replace(check, adopted=True), warnings=(*cal.quality.warnings, note)
        )
        return dataclasses.replace(cal, quality=q)
    try:
        cal = _calibrate(used, method, fixed, hand, eye)
    except CalibrationError as exc:
        if check is not None and check.suggested is not None:
            raise ConventionError(check.problems()[0], check.suggested) from exc
        raise
    return dataclasses.replace(cal, quality=dataclasses.replace(cal.quality, convention=check))


def _calibrate(
    stops: Stops,
    method: str,
    fixed: tuple[FixedComponent, ...],
    hand: PoseStream | None,
    eye: PoseStream | None,
) -> Calibration:
    timings: dict[str, float] = {}
    warnings: list[str] = []
    with timed(timings, "solve"):
        x, y = solve_start(stops, method)
    pairs = len(stops) * (len(stops) - 1) // 2
    uncertainty = None
    cross_validation = None
    observability = None
    if method == "refined":
        with timed(timings, "refinement"):
            fixed_map = fixed_translation_map(fixed)
            fit = fit_stops(stops, x, y, fixed_map)
            if not fit.converged:
                warnings.append("the least squares on the stops stopped before converging")
            x, y = fit.hand_T_eye, fit.base_T_target
            rot_res, trans_res = fit.rotation_residual_rad, fit.translation_residual_m
        observability = analyse_observability(fit.information, x, estimate_offset=False, fixed=fixed)
        uncertainty = Uncertainty(
            0.0, fit.sigma_rotation_rad, fit.sigma_translation_m, method="gauss-newton (independent stops)",
            white_rotation_rad=fit.sigma_rotation_rad, white_translation_m=fit.sigma_translation_m,
            effective_samples=float(len(stops)), covariance=hand_frame_covariance(fit.covariance, x[:3, :3], None),
        )  # fmt: skip
        uncertainty = honour_observability(uncertainty, observability)
        with timed(timings, "cross_validation"):
            cross_validation = jackknife(stops, fit, fixed_map)
    else:
        rot, pos = _residuals(stops, x, y)
        rot_res, trans_res = np.linalg.norm(rot, axis=1), np.linalg.norm(pos, axis=1)
    spread = rotation_axis_spread_deg(stops)
    if spread < MIN_AXIS_SPREAD_DEG:
        warnings.append(
            f"the stops' rotation axes span only {spread:.1f} deg: turn the hand about more different axes "
            "between stops for a well-conditioned calibration"
        )
    quality = Quality(
        rotation_residual_rad=rot_res, translation_residual_m=trans_res, residual_t_s=stops.t_s,
        motions_used=pairs, motion_stats={"stops": len(stops), "pairs": pairs, "notes": list(stops.notes)},
        offset_peak=None, offset_ambiguity=None, rotation_axis_spread_deg=spread, warnings=tuple(warnings),
        elapsed_s=timings, cross_validation=cross_validation, observability=observability,
        fold_check=None if uncertainty is None else check_fold_sigmas(
            cross_validation, uncertainty.rotation_rad, uncertainty.translation_m),
    )  # fmt: skip
    return Calibration(
        hand_T_eye=x, base_T_target=y, time_offset_s=0.0, method=method, quality=quality,
        uncertainty=widen_to_folds(uncertainty, quality.fold_check), hand=hand, eye=eye, setup=Setup.EYE_IN_HAND,
        stops=len(stops),
    )  # fmt: skip


# -- still segments of streams -------------------------------------------------------------------------------

#: a stream is still where its pose moves less than these over STILL_WINDOW_S (per second: 0.5 deg/s, 2 mm/s)
STILL_ROTATION_DEG_S = 0.5
STILL_TRANSLATION_M_S = 0.002
STILL_WINDOW_S = 0.2
#: a still segment shorter than this is a turn-around, not a stop
MIN_STOP_S = 0.4
#: trimmed from each end of a hand stop before the eye samples in it are taken (absorbs a time offset this big)
STOP_MARGIN_S = 0.15


@dataclass(frozen=True)
class StillSegment:
    """One stop found in a pair of streams: its span on the hand clock (s since ``origin_ns``) and the samples."""

    t_start_s: float
    t_stop_s: float
    hand_index: NDArray[np.intp]
    eye_index: NDArray[np.intp]


def _still_mask(t_s: FloatArray, poses: FloatArray, window_s: float) -> NDArray[np.bool_]:
    """Samples around which the pose moves less than the stillness limits over ``window_s`` (both directions)."""
    j = np.searchsorted(t_s, t_s + window_s)
    j = np.clip(j, 0, len(t_s) - 1)
    span = np.maximum(t_s[j] - t_s, 1e-9)
    rel = se3.relative(poses, poses[j])
    rate_r = np.rad2deg(np.linalg.norm(se3.rotvec_from_matrix(rel[:, :3, :3]), axis=1)) / np.maximum(span, window_s)
    rate_t = np.linalg.norm(poses[j, :3, 3] - poses[:, :3, 3], axis=1) / np.maximum(span, window_s)
    ahead = (rate_r < STILL_ROTATION_DEG_S) & (rate_t < STILL_TRANSLATION_M_S) & (t_s[j] - t_s >= 0.5 * window_s)
    # a sample is still when some still window [k, j[k]] covers it
    cover = np.zeros(len(t_s) + 1, dtype=np.int64)
    k = np.flatnonzero(ahead)
    np.add.at(cover, k, 1)
    np.add.at(cover, j[k] + 1, -1)
    return np.asarray(np.cumsum(cover)[:-1] > 0)


def find_still_segments(
    hand: PoseStream,
    eye: PoseStream,
    *,
    min_stop_s: float = MIN_STOP_S,
    margin_s: float = STOP_MARGIN_S,
    origin_ns: int | None = None,
) -> tuple[StillSegment, ...]:
    """Stops of a stop-and-go recording: spans where the hand is still for ``min_stop_s``, trimmed by
    ``margin_s`` at each end, in which the eye is still too (its samples there move less than the stillness
    limits between the first and the second half, beyond their own scatter)."""
    origin = int(hand.t_ns[0]) if origin_ns is None else origin_ns
    th, te = hand.t_s(origin), eye.t_s(origin)
    still = _still_mask(th, hand.poses, STILL_WINDOW_S)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    out: list[StillSegment] = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        t0, t1 = th[a] + margin_s, th[b - 1] - margin_s
        if t1 - t0 < min_stop_s - 2 * margin_s or t1 <= t0:
            continue
        hi = np.flatnonzero((th >= t0) & (th <= t1))
        ei = np.flatnonzero((te >= t0) & (te <= t1))
        if len(hi) < 2 or len(ei) < 3 or not _eye_still(eye.poses[ei], t1 - t0):
            continue
        out.append(StillSegment(float(t0), float(t1), hi, ei))
    return tuple(out)


def _eye_still(poses: FloatArray, duration_s: float) -> bool:
    """The eye's first and second half agree within the stillness limits over the segment, plus 4 standard
    errors of their own scatter (a camera seeing a still board jitters; a moving one moves)."""
    half = len(poses) // 2
    a, b = poses[:half], poses[half:]
    ma, mb = mean_pose(a), mean_pose(b)
    rel = se3.relative(ma, mb)
    d_rot = float(np.rad2deg(np.linalg.norm(se3.rotvec_from_matrix(rel[:3, :3]))))
    d_pos = float(np.linalg.norm(mb[:3, 3] - ma[:3, 3]))
    scatter_rot = float(np.rad2deg(np.sqrt(np.mean(se3.rotation_error_rad(poses, mean_pose(poses)) ** 2))))
    scatter_pos = float(np.sqrt(np.mean(np.sum((poses[:, :3, 3] - poses[:, :3, 3].mean(0)) ** 2, axis=1))))
    se = 2.0 / np.sqrt(max(half, 1))
    return bool(
        d_rot < STILL_ROTATION_DEG_S * duration_s + 4 * se * scatter_rot
        and d_pos < STILL_TRANSLATION_M_S * duration_s + 4 * se * scatter_pos
    )


def mean_pose(poses: FloatArray) -> FloatArray:
    """The chordal mean rotation (scipy's ``Rotation.mean``) and the mean position of (K, 4, 4) poses."""
    p = np.asarray(poses, dtype=np.float64)
    rot = Rotation.from_matrix(p[:, :3, :3]).mean().as_matrix()
    return se3.make_poses(rot, p[:, :3, 3].mean(axis=0))


def stops_from_streams(hand: PoseStream, eye: PoseStream, **options: float) -> Stops:
    """The still segments of two streams (:func:`find_still_segments`), each averaged into one stop."""
    origin = int(hand.t_ns[0])
    segments = find_still_segments(hand, eye, origin_ns=origin, **options)
    if len(segments) < MIN_STOPS:
        raise InsufficientMotionError(
            f"found {len(segments)} stops where both streams are still for {options.get('min_stop_s', MIN_STOP_S)} s "
            f"(need {MIN_STOPS}): is this a stop-and-go recording?"
        )
    h = np.array([mean_pose(hand.poses[s.hand_index]) for s in segments])
    e = np.array([mean_pose(eye.poses[s.eye_index]) for s in segments])
    t = np.array([0.5 * (s.t_start_s + s.t_stop_s) for s in segments])
    labels = tuple(f"{k + 1} ({s.t_start_s:.1f}-{s.t_stop_s:.1f} s)" for k, s in enumerate(segments))
    samples = np.array([[len(s.hand_index), len(s.eye_index)] for s in segments], dtype=np.int64)
    note = (
        f"{len(segments)} still segments averaged ({int(samples[:, 0].sum())} hand and {int(samples[:, 1].sum())} "
        "eye samples)"
    )
    return Stops(h, e, t, labels, (note,), samples)
