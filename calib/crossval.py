"""Cross-validation over contiguous time folds: does the result repeat, and does it predict unseen time?

The recording is cut into ``k`` contiguous folds of equal numbers of slow-stream samples. Each fold is calibrated
alone by the joint refinement (:func:`calib.refine.refine_jointly`, warm-started at the full solution, so a fold
costs about ``1/k`` of the full refinement), and its result is tested on the time it did not see:

- the fold estimates of the offset and of ``hand_T_eye`` with their own (HAC) sigmas, and their spread. For
  honest sigmas, ``(theta_i - theta_full) / sqrt(sigma_i^2 - sigma_full^2)`` has unit rms over folds (the full
  estimate is close to the precision-weighted mean of the folds, so the difference's variance is the
  difference of the variances): ``fold_z_rms``;
- held-out residuals: the fold's X, base_T_target and offset predict the slow stream's poses in the other folds
  (rms rotation and translation against the in-fold rms);
- held-out eq. (18): the fold's X and offset predict the camera motion over 0.5 s in the other folds
  (:func:`calib.validation.predict_from_streams`), which needs neither base_T_target nor the in-fold residuals.

Folds are contiguous in time, not random samples: correlated errors are then shared within a fold and not
between folds, which is what makes their spread an honest check of the sigma.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.errors import CalibrationError
from calib.options import DEFAULT_FOLDS
from calib.refine import RefinementResult, interpolation_gap_s, refine_jointly
from calib.streams import PoseStream, gap_free
from calib.uncertainty import hand_frame_sigmas, sandwich_covariance
from calib.validation import predict_from_streams

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: fewer slow-stream samples than this in a fold: no cross-validation
MIN_FOLD_SAMPLES = 30
HELDOUT_HORIZON_S = 0.5
#: a fold's held-out residuals and eq. (18) predictions are evaluated on at most this many slow-stream samples
#: (pairs), evenly spread over the held-out time: statistics of them (an rms, a median) to about 1 %
HELDOUT_MAX_SAMPLES = 5000
#: the refinement's Huber threshold (in noise sigmas), for the linearised fold fits
HUBER_SIGMAS = 3.0
#: fold differences over this rms in their sigmas (rotation or translation): the folds disagree with the reported
#: sigma beyond chance and the result is refused (:class:`FoldCheck`). Set with ``benchmarks/bench_fold_check.py``
#: (100 good seeds each of white, AR(1) and random-walk eye noise: largest 1.96; chi2 with 12 degrees of freedom
#: puts 2.5 at p = 1e-7 for honest sigmas, 1e-3 for sigmas 30 % low)
FOLD_Z_LIMIT = 2.5


@dataclass(frozen=True)
class FoldResult:
    """One contiguous fold calibrated alone.

    Attributes
    ----------
    index : fold number, 0 first in time.
    t_start_s, t_stop_s : span on the hand clock (seconds since the hand stream's first sample).
    samples : slow-stream samples in the fold's fit.
    hand_T_eye, base_T_target : (4, 4); time_offset_s; sigma_* : the fold's own one-sigma (hand frame, like the
        full result).
    rotation_delta_rad, translation_delta_m : (3,) fold minus full estimate, hand frame.
    fit_rotation_rms_deg, fit_translation_rms_mm : residual rms in the fold's own samples.
    heldout_rotation_rms_deg, heldout_translation_rms_mm : residual rms of the fold's result on the other folds.
    heldout_prediction_rotation_deg, heldout_prediction_translation_mm : median eq. (18) error at
        :data:`HELDOUT_HORIZON_S` on the other folds (NaN when no pairs).
    """

    index: int
    t_start_s: float
    t_stop_s: float
    samples: int
    hand_T_eye: FloatArray
    base_T_target: FloatArray
    time_offset_s: float
    sigma_offset_s: float
    sigma_rotation_rad: FloatArray
    sigma_translation_m: FloatArray
    rotation_delta_rad: FloatArray
    translation_delta_m: FloatArray
    fit_rotation_rms_deg: float
    fit_translation_rms_mm: float
    heldout_rotation_rms_deg: float
    heldout_translation_rms_mm: float
    heldout_prediction_rotation_deg: float
    heldout_prediction_translation_mm: float

    def summary(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "t_start_s": round(self.t_start_s, 4),
            "t_stop_s": round(self.t_stop_s, 4),
            "samples": self.samples,
            "time_offset_s": self.time_offset_s,
            "sigma_time_offset_s": self.sigma_offset_s,
            "translation_mm": (self.hand_T_eye[:3, 3] * 1e3).round(4).tolist(),
            "sigma_translation_mm": (self.sigma_translation_m * 1e3).round(4).tolist(),
            "rotation_delta_deg": np.rad2deg(self.rotation_delta_rad).round(5).tolist(),
            "sigma_rotation_deg": np.rad2deg(self.sigma_rotation_rad).round(5).tolist(),
            "fit_residual_rms": {
                "rotation_deg": round(self.fit_rotation_rms_deg, 5),
                "translation_mm": round(self.fit_translation_rms_mm, 4),
            },
            "heldout_residual_rms": {
                "rotation_deg": round(self.heldout_rotation_rms_deg, 5),
                "translation_mm": round(self.heldout_translation_rms_mm, 4),
            },
            "heldout_prediction_median": {
                "horizon_s": HELDOUT_HORIZON_S,
                "rotation_deg": round(self.heldout_prediction_rotation_deg, 5),
                "translation_mm": round(self.heldout_prediction_translation_mm, 4),
            },
        }


@dataclass(frozen=True)
class CrossValidation:
    """Fold results and what they say about the full result's sigma.

    Attributes
    ----------
    folds : the folds that could be calibrated, in time order; failed : (index, reason) of the others.
    spread_offset_s, spread_rotation_rad (3,), spread_translation_m (3,) : standard deviation over the folds.
    fold_sigma_offset_s, fold_sigma_rotation_rad, fold_sigma_translation_m : ``spread / sqrt(k)``, the sigma
        of the full estimate the folds imply (beside the reported one).
    fold_z_rms : rms over folds and components of the fold-minus-full differences in their sigmas (about 1 when
        the sigmas are honest; module docstring), for the offset, rotation and translation.
    elapsed_s : time the cross-validation took.
    """

    folds: tuple[FoldResult, ...]
    failed: tuple[tuple[int, str], ...]
    spread_offset_s: float
    spread_rotation_rad: FloatArray
    spread_translation_m: FloatArray
    fold_sigma_offset_s: float
    fold_sigma_rotation_rad: FloatArray
    fold_sigma_translation_m: FloatArray
    fold_z_rms: dict[str, float]
    elapsed_s: float
    #: what the folds are fits of: ``"absolute"`` (the joint refinement's samples), ``"relative-spans"`` (the
    #: relative motions of a drifting eye frame, :mod:`calib.crossval_relative`), ``"stops"`` (the jackknife)
    basis: str = "absolute"
    #: the fold differences in the sigma the full result's own sigma implies for a fold of that size (rotation,
    #: translation; relative-spans folds only: :func:`summarise_folds`)
    fold_z_rms_reported: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """JSON-ready digest (``quality.cross_validation``)."""
        return {
            "basis": self.basis,
            "folds": len(self.folds) + len(self.failed),
            "folds_calibrated": len(self.folds),
            "failed": [{"index": i, "reason": r} for i, r in self.failed],
            "spread": {
                "time_offset_s": self.spread_offset_s,
                "rotation_deg": np.rad2deg(self.spread_rotation_rad).round(5).tolist(),
                "translation_mm": (self.spread_translation_m * 1e3).round(4).tolist(),
            },
            "fold_implied_sigma": {
                "time_offset_s": self.fold_sigma_offset_s,
                "rotation_deg": np.rad2deg(self.fold_sigma_rotation_rad).round(5).tolist(),
                "translation_mm": (self.fold_sigma_translation_m * 1e3).round(4).tolist(),
            },
            "fold_z_rms": {k: round(v, 3) for k, v in self.fold_z_rms.items()},
            **(
                {"fold_z_rms_against_reported": {k: round(v, 3) for k, v in self.fold_z_rms_reported.items()}}
                if self.fold_z_rms_reported
                else {}
            ),
            "per_fold": [f.summary() for f in self.folds],
            "elapsed_s": round(self.elapsed_s, 4),
        }


@dataclass(frozen=True)
class _Fit:
    hand_T_eye: FloatArray
    base_T_target: FloatArray
    time_offset_s: float
    sigma_offset_s: float
    sigma_rotation_rad: FloatArray
    sigma_translation_m: FloatArray
    rotation_residual_rad: FloatArray
    translation_residual_m: FloatArray


@dataclass(frozen=True)
class FoldCheck:
    """Do the time folds agree with the reported sigma? (rule of :data:`FOLD_Z_LIMIT`)

    ``fold_z_rms`` is :attr:`CrossValidation.fold_z_rms`; the fold-implied and the reported one-sigma of
    hand_T_eye (hand frame) are shown side by side when it refuses.
    """

    fold_z_rms: dict[str, float]
    fold_sigma_rotation_rad: FloatArray
    fold_sigma_translation_m: FloatArray
    reported_sigma_rotation_rad: FloatArray
    reported_sigma_translation_m: FloatArray
    limit: float = FOLD_Z_LIMIT
    #: :attr:`CrossValidation.basis` of the folds
    basis: str = "absolute"
    #: :attr:`CrossValidation.fold_z_rms_reported` (relative-spans folds)
    fold_z_rms_reported: dict[str, float] = field(default_factory=dict)

    @property
    def failing(self) -> list[str]:
        """The components (``rotation``, ``translation``) whose fold z rms is over the limit."""
        return [k for k in ("rotation", "translation") if self.fold_z_rms.get(k, 0.0) > self.limit]

    @property
    def widened(self) -> list[str]:
        """The components whose sigma shown is the fold-implied one (:func:`calib.result.widen_to_folds`): the
        failing ones, and those whose folds differ by more than the limit in the reported sigma (relative-spans
        folds, whose own sigmas come from another estimator than the reported one: the result is not refused
        for that, its sigma is widened)."""
        return [
            k for k in ("rotation", "translation")
            if k in self.failing or self.fold_z_rms_reported.get(k, 0.0) > self.limit
        ]  # fmt: skip

    def notes(self) -> list[str]:
        """A warning when a sigma is widened without a refusal."""
        quiet = [k for k in self.widened if k not in self.failing]
        if not quiet:
            return []
        z = ", ".join(f"{k} {self.fold_z_rms_reported[k]:.1f}" for k in quiet)
        return [
            f"cross-validation: the time folds of relative motions differ by {z} times the reported sigma (rms; over "
            f"{self.limit:g}): the sigma shown for {' and '.join(quiet)} is the fold-implied one (the model's: "
            f"{_mm_deg(self.reported_sigma_translation_m, self.reported_sigma_rotation_rad)})"
        ]

    def problems(self) -> list[str]:
        if not self.failing:
            return []
        z = ", ".join(f"{k} {self.fold_z_rms[k]:.1f}" for k in self.failing)
        fold_mm = np.array2string(self.fold_sigma_translation_m * 1e3, precision=1, separator=", ")
        rep_mm = np.array2string(self.reported_sigma_translation_m * 1e3, precision=1, separator=", ")
        fold_deg = np.array2string(np.rad2deg(self.fold_sigma_rotation_rad), precision=2, separator=", ")
        rep_deg = np.array2string(np.rad2deg(self.reported_sigma_rotation_rad), precision=2, separator=", ")
        folds = {"stops": "the refits leaving one stop out", "relative-spans": "the time folds of relative motions"}
        return [
            f"cross-validation: {folds.get(self.basis, 'the time folds')} differ by {z} times their sigmas (rms; "
            f"over {self.limit:g} for honest "
            f"sigmas less than once in a thousand): fold-implied sigma {fold_mm} mm, {fold_deg} deg against a "
            f"reported {rep_mm} mm, {rep_deg} deg; the reported sigma does not hold (a pose-dependent error the "
            "noise model lacks)"
        ]

    def summary(self) -> dict[str, Any]:
        return {
            "basis": self.basis,
            "limit": self.limit,
            "fold_z_rms": {k: round(v, 3) for k, v in self.fold_z_rms.items()},
            "failing": self.failing,
            "widened": self.widened,
            **(
                {"fold_z_rms_against_reported": {k: round(v, 3) for k, v in self.fold_z_rms_reported.items()}}
                if self.fold_z_rms_reported
                else {}
            ),
            "fold_implied_sigma_mm": (self.fold_sigma_translation_m * 1e3).round(4).tolist(),
            "fold_implied_sigma_deg": np.rad2deg(self.fold_sigma_rotation_rad).round(5).tolist(),
            "reported_sigma_mm": (self.reported_sigma_translation_m * 1e3).round(4).tolist(),
            "reported_sigma_deg": np.rad2deg(self.reported_sigma_rotation_rad).round(5).tolist(),
        }


def _mm_deg(translation_m: FloatArray, rotation_rad: FloatArray) -> str:
    mm = np.array2string(translation_m * 1e3, precision=1, separator=", ")
    return f"{mm} mm, {np.array2string(np.rad2deg(rotation_rad), precision=2, separator=', ')} deg"


def check_fold_sigmas(
    cv: CrossValidation | None, sigma_rotation_rad: FloatArray, sigma_translation_m: FloatArray
) -> FoldCheck | None:
    """The :class:`FoldCheck` of ``cv`` against the reported sigmas (None without fold z rms)."""
    if cv is None or not cv.fold_z_rms:
        return None
    return FoldCheck(dict(cv.fold_z_rms), cv.fold_sigma_rotation_rad, cv.fold_sigma_translation_m,
                     np.asarray(sigma_rotation_rad, dtype=np.float64),
                     np.asarray(sigma_translation_m, dtype=np.float64), basis=cv.basis,
                     fold_z_rms_reported=dict(cv.fold_z_rms_reported))  # fmt: skip


def _linear_fit(full: RefinementResult, rows: NDArray[np.bool_], estimate_offset: bool) -> _Fit:
    """One robust Gauss-Newton step on the fold's rows of the full refinement's per-sample Jacobian."""
    jac, res = full.spread.scaled_jacobian[rows], full.spread.scaled_residuals[rows]
    if len(res) < MIN_FOLD_SAMPLES:
        raise CalibrationError(f"fold has {len(res)} samples (need {MIN_FOLD_SAMPLES})")
    n = jac.shape[2]
    w = np.minimum(1.0, HUBER_SIGMAS / np.maximum(np.abs(res), 1e-300))
    flat_j, flat_r, flat_w = jac.reshape(-1, n), res.ravel(), w.ravel()
    info = (flat_j * flat_w[:, None]).T @ flat_j
    try:
        step = -np.linalg.solve(info, flat_j.T @ (flat_w * flat_r))
    except np.linalg.LinAlgError:
        raise CalibrationError("the fold does not determine the parameters (singular information)") from None
    new_res = res + np.einsum("kmn,n->km", jac, step)
    # The fold's sigma from the residuals at the full solution, with the whole recording's bandwidth: at the
    # fold's own optimum its scores sum to zero, which biases a HAC estimate over a short fold low.
    bandwidth = max(1, min(full.spread.hac_bandwidth_samples, len(res) // 2))
    cov = sandwich_covariance(jac, res, HUBER_SIGMAS, bandwidth=bandwidth).covariance
    x = full.hand_T_eye @ se3.exp(step[0:6])
    y = full.base_T_target @ se3.exp(step[6:12])
    offset = full.time_offset_s + (float(step[12]) if estimate_offset else 0.0)
    sig_rot, sig_trans = hand_frame_sigmas(cov, x[:3, :3])
    sig_off = float(np.sqrt(max(cov[12, 12], 0.0))) if estimate_offset else 0.0
    rot = np.linalg.norm(new_res[:, 0:3], axis=1) * full.noise_rotation_rad
    trans = np.linalg.norm(new_res[:, 3:6], axis=1) * full.noise_translation_m
    return _Fit(x, y, offset, sig_off, sig_rot, sig_trans, rot, trans)


def _window(stream: PoseStream, origin_ns: int, shift_s: float, a: float, b: float) -> PoseStream:
    t = stream.t_s(origin_ns) + shift_s
    return stream.select(np.flatnonzero((t >= a) & (t < b)))


def slow_residuals(
    hand: PoseStream, eye: PoseStream, x: FloatArray, y: FloatArray, offset_s: float, slow: str, origin_ns: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Residuals of the slow stream's samples against the fast one interpolated (SLERP + lerp) at them.

    Returns times (hand clock, seconds since ``origin_ns``), rotation residuals (rad) and translation residuals
    (m), like the refinement's, for the samples the fast stream covers.
    """
    eye_t = eye.t_s(origin_ns) + offset_s
    hand_t = hand.t_s(origin_ns)
    if slow == "eye":
        ok = gap_free(hand_t, eye_t, interpolation_gap_s(hand.rate_hz))
        hand_at = se3.interpolate_poses(hand_t, hand.poses, eye_t[ok])
        pred, meas, t = se3.inv(y) @ hand_at @ x, eye.poses[ok], eye_t[ok]
    else:
        ok = gap_free(eye_t, hand_t, interpolation_gap_s(eye.rate_hz))
        eye_at = se3.interpolate_poses(eye_t, eye.poses, hand_t[ok])
        pred, meas, t = y @ eye_at @ se3.inv(x), hand.poses[ok], hand_t[ok]
    return t, se3.rotation_error_rad(meas, pred), se3.translation_error(meas, pred)


def _rms(v: FloatArray) -> float:
    return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")


def cross_validate(
    hand: PoseStream,
    eye: PoseStream,
    full: RefinementResult,
    *,
    folds: int = DEFAULT_FOLDS,
    estimate_offset: bool = True,
    refit: bool = False,
) -> CrossValidation | None:
    """Calibrate ``folds`` contiguous time folds alone and test each on the others (module docstring).

    ``full`` is the refinement on all the data (start of every fold's fit and the reference of the spread).
    ``refit=False`` (default) fits each fold by one robust Gauss-Newton step from the full solution on the
    fold's rows of the full refinement's Jacobian (nearly free: the full solution is within a few fold sigmas of
    the fold's optimum, where the problem is close to linear); ``refit=True`` runs the whole refinement on each
    fold (about as costly as the full refinement).
    Fewer folds when the recording is too short for ``folds`` folds of :data:`MIN_FOLD_SAMPLES` samples; None
    when not even two fit.
    """
    started = time.perf_counter()
    t_res = full.residual_t_s
    folds = min(folds, len(t_res) // MIN_FOLD_SAMPLES)  # a short recording gets fewer folds
    if folds < 2:
        log.info("cross-validation skipped: %d samples are too few for 2 folds", len(t_res))
        return None
    cuts = np.quantile(t_res, np.linspace(0.0, 1.0, folds + 1))
    cuts[-1] = np.nextafter(cuts[-1], np.inf)
    margin = 0.25 + 2.0 / min(hand.rate_hz, eye.rate_hz)  # fast-stream context beyond the fold's ends
    results: list[FoldResult] = []
    failed: list[tuple[int, str]] = []
    for i in range(folds):
        a, b = float(cuts[i]), float(cuts[i + 1])
        try:
            fit = _fold_fit(hand, eye, full, a, b, margin, estimate_offset, refit)
        except CalibrationError as exc:
            failed.append((i, str(exc)))
            log.info("cross-validation fold %d (%.1f-%.1f s) failed: %s", i, a, b, exc)
            continue
        results.append(_fold_result(hand, eye, full, i, a, b, fit))
    return _summarise(results, failed, full, estimate_offset, time.perf_counter() - started)


def _fold_fit(
    hand: PoseStream,
    eye: PoseStream,
    full: RefinementResult,
    a: float,
    b: float,
    margin: float,
    estimate_offset: bool,
    refit: bool,
) -> _Fit:
    """The fit on the fold ``[a, b)`` (seconds since ``full.origin_ns`` on the hand clock) alone: the linear step
    on its rows of the full Jacobian, or (``refit``) the whole refinement on the fold's samples."""
    if not refit:
        return _linear_fit(full, (full.residual_t_s >= a) & (full.residual_t_s < b), estimate_offset)
    origin_ns, eye_shift = full.origin_ns, full.time_offset_s
    slow_shift = eye_shift if full.slow == "eye" else 0.0
    fast_shift = 0.0 if full.slow == "eye" else eye_shift
    slow_stream, fast_stream = (eye, hand) if full.slow == "eye" else (hand, eye)
    slow_f = _window(slow_stream, origin_ns, slow_shift, a, b)
    fast_f = _window(fast_stream, origin_ns, fast_shift, a - margin, b + margin)
    hand_f, eye_f = (fast_f, slow_f) if full.slow == "eye" else (slow_f, fast_f)
    if len(hand_f) < 10 or len(eye_f) < 10:
        raise CalibrationError(f"fold has {len(hand_f)} hand and {len(eye_f)} eye samples")
    r = refine_jointly(
        hand_f, eye_f, full.hand_T_eye, full.base_T_target, full.time_offset_s,
        estimate_offset=estimate_offset, slow=full.slow,  # type: ignore[arg-type]
        smooth_fast=full.smoothed_fast, max_offset_change_s=0.05,
    )  # fmt: skip
    return _Fit(r.hand_T_eye, r.base_T_target, r.time_offset_s, r.spread.sigma_offset_s, r.spread.sigma_rotation_rad,
                r.spread.sigma_translation_m, r.rotation_residual_rad, r.translation_residual_m)  # fmt: skip


def _fold_result(
    hand: PoseStream, eye: PoseStream, full: RefinementResult, i: int, a: float, b: float, fit: _Fit
) -> FoldResult:
    """Fold ``i``'s fit against the full one and judged on the held-out time (the other folds)."""
    origin_ns, eye_shift = full.origin_ns, full.time_offset_s
    held_hand = hand if full.slow == "eye" else _thinned(_outside(hand, origin_ns, 0.0, a, b))
    held_eye = _thinned(_outside(eye, origin_ns, eye_shift, a, b)) if full.slow == "eye" else eye
    _, h_rot, h_trans = slow_residuals(
        held_hand, held_eye, fit.hand_T_eye, fit.base_T_target, fit.time_offset_s, full.slow, origin_ns
    )
    pred_rot, pred_trans = heldout_prediction(hand, eye, fit.hand_T_eye, fit.time_offset_s, origin_ns, eye_shift, a, b)
    rot_delta = se3.rotvec_from_matrix(fit.hand_T_eye[:3, :3] @ full.hand_T_eye[:3, :3].T)
    return FoldResult(
        index=i,
        t_start_s=a,
        t_stop_s=b,
        samples=len(fit.rotation_residual_rad),
        hand_T_eye=fit.hand_T_eye,
        base_T_target=fit.base_T_target,
        time_offset_s=fit.time_offset_s,
        sigma_offset_s=fit.sigma_offset_s,
        sigma_rotation_rad=fit.sigma_rotation_rad,
        sigma_translation_m=fit.sigma_translation_m,
        rotation_delta_rad=rot_delta,
        translation_delta_m=fit.hand_T_eye[:3, 3] - full.hand_T_eye[:3, 3],
        fit_rotation_rms_deg=float(np.rad2deg(_rms(fit.rotation_residual_rad))),
        fit_translation_rms_mm=_rms(fit.translation_residual_m) * 1e3,
        heldout_rotation_rms_deg=float(np.rad2deg(_rms(h_rot))),
        heldout_translation_rms_mm=_rms(h_trans) * 1e3,
        heldout_prediction_rotation_deg=pred_rot,
        heldout_prediction_translation_mm=pred_trans,
    )


def _outside(stream: PoseStream, origin_ns: int, shift_s: float, a: float, b: float) -> PoseStream:
    t = stream.t_s(origin_ns) + shift_s
    return stream.select(np.flatnonzero((t < a) | (t >= b)))


def _thinned(stream: PoseStream) -> PoseStream:
    """``stream`` evenly thinned to at most :data:`HELDOUT_MAX_SAMPLES` samples (the held-out statistics)."""
    if len(stream) <= HELDOUT_MAX_SAMPLES:
        return stream
    return stream.select(np.linspace(0, len(stream) - 1, HELDOUT_MAX_SAMPLES).round().astype(np.intp))


def heldout_prediction(
    hand: PoseStream,
    eye: PoseStream,
    x: FloatArray,
    offset_s: float,
    origin_ns: int,
    shift_s: float,
    a: float,
    b: float,
) -> tuple[float, float]:
    """Median eq. (18) error (deg, mm) at :data:`HELDOUT_HORIZON_S` of ``x`` and ``offset_s`` on the eye samples
    outside ``[a, b)`` (seconds since ``origin_ns``, the eye shifted by ``shift_s``); NaN when none."""
    held_eye = _outside(eye, origin_ns, shift_s, a, b)
    if len(held_eye) < 3:
        return float("nan"), float("nan")
    try:
        pred = predict_from_streams(
            hand, held_eye, x, offset_s, horizons_s=(HELDOUT_HORIZON_S,), max_pairs=HELDOUT_MAX_SAMPLES
        )
    except CalibrationError:
        return float("nan"), float("nan")
    h = pred.horizons[0]
    if len(h) == 0:
        return float("nan"), float("nan")
    return float(np.median(h.rotation_error_deg)), float(np.median(h.translation_error_mm))


def _summarise(
    folds: list[FoldResult],
    failed: list[tuple[int, str]],
    full: RefinementResult,
    estimate_offset: bool,
    elapsed_s: float,
) -> CrossValidation:
    s = full.spread
    return summarise_folds(
        folds, failed, s.sigma_rotation_rad, s.sigma_translation_m,
        (full.time_offset_s, s.sigma_offset_s) if estimate_offset else None, elapsed_s,
    )  # fmt: skip


def summarise_folds(
    folds: list[FoldResult],
    failed: list[tuple[int, str]],
    sigma_rotation_rad: FloatArray,
    sigma_translation_m: FloatArray,
    offset: tuple[float, float] | None,
    elapsed_s: float,
    basis: str = "absolute",
    against_reported: bool = False,
    total_samples: int | None = None,
) -> CrossValidation:
    """Spread, fold-implied sigma and fold z rms of ``folds`` about the full fit whose sigmas are given
    (``offset``: the full offset and its sigma, None when it is not estimated). The differences are in
    ``sqrt(sigma_fold^2 - sigma_full^2)``; ``against_reported`` adds ``fold_z_rms_reported``, the differences in
    ``sqrt(1/s - 1) sigma_full`` for a fold holding the share ``s`` of the samples: the full sigma alone is tested,
    for folds whose sigmas come from another estimator than the full one's; ``s`` is a fold's samples over the
    full fit's ``total_samples`` (default: over the folds' sum), so samples no fold holds (pairs across a cut, a
    fold that failed) do not inflate the shares."""
    nan3 = np.full(3, np.nan)
    if len(folds) < 2:
        return CrossValidation(tuple(folds), tuple(failed), float("nan"), nan3, nan3, float("nan"), nan3, nan3,
                               {}, elapsed_s, basis)  # fmt: skip
    k = len(folds)
    off = np.array([f.time_offset_s for f in folds])
    rot = np.array([f.rotation_delta_rad for f in folds])
    trans = np.array([f.translation_delta_m for f in folds])
    spread_off = float(off.std(ddof=1))
    spread_rot = rot.std(axis=0, ddof=1)
    spread_trans = trans.std(axis=0, ddof=1)

    share = np.array([f.samples for f in folds], dtype=np.float64)
    share /= share.sum() if total_samples is None else max(total_samples, share.sum())

    def z_rms(delta: FloatArray, sig: FloatArray, sig_full: FloatArray | float, reported: bool = False) -> float:
        if reported:  # a fold holding a share s of the data: var(fold - full) = (1/s - 1) sigma_full^2
            s = share.reshape(-1, *([1] * (sig.ndim - 1)))
            var = (1.0 / s - 1.0) * np.asarray(sig_full) ** 2 * np.ones_like(sig)
        else:
            var = np.maximum(sig**2 - np.asarray(sig_full) ** 2, 0.25 * sig**2)
        # a component kept fixed (sigma 0) or not determined at all (inf) says nothing about consistency
        ok = np.isfinite(var) & (var > 0) & np.isfinite(delta)
        if not np.any(ok):
            return float("nan")
        return float(np.sqrt(np.mean(delta[ok] ** 2 / var[ok])))

    sig_rot = np.array([f.sigma_rotation_rad for f in folds])
    sig_trans = np.array([f.sigma_translation_m for f in folds])
    z = {
        "rotation": z_rms(rot, sig_rot, sigma_rotation_rad),
        "translation": z_rms(trans, sig_trans, sigma_translation_m),
    }
    if offset is not None:
        z["time_offset"] = z_rms(off - offset[0], np.array([f.sigma_offset_s for f in folds]), offset[1])
    z_reported: dict[str, float] = {}
    if against_reported:
        z_reported = {
            "rotation": z_rms(rot, sig_rot, sigma_rotation_rad, reported=True),
            "translation": z_rms(trans, sig_trans, sigma_translation_m, reported=True),
        }
    return CrossValidation(
        folds=tuple(folds),
        failed=tuple(failed),
        spread_offset_s=spread_off,
        spread_rotation_rad=spread_rot,
        spread_translation_m=spread_trans,
        fold_sigma_offset_s=spread_off / np.sqrt(k),
        fold_sigma_rotation_rad=spread_rot / np.sqrt(k),
        fold_sigma_translation_m=spread_trans / np.sqrt(k),
        fold_z_rms=z,
        elapsed_s=elapsed_s,
        basis=basis,
        fold_z_rms_reported=z_reported,
    )
