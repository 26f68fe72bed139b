"""Time folds of a result refined on relative motions (a drifting eye frame, :mod:`calib.drift`).

Under a drifting eye frame the result is fitted on relative motions over bounded spans, not on absolute poses, and
the folds must judge held-out time the same way: the absolute poses of the other folds drift away from any one
base_T_target. As :mod:`calib.crossval` does for the joint refinement, the pairs are cut into ``k`` contiguous
folds of time (a pair belongs to a fold when both its ends lie in it; pairs across a cut are in no fold), and
each fold is fitted alone by one robust Gauss-Newton step from the full solution on its rows of the full
relative refinement's Jacobian; then

- the fold's X (and offset) against the full one in the fold's own sigma (``fold_z_rms``, about 1 when the
  reported sigma is honest), and the fold-implied sigma ``spread / sqrt(k)``;
- held out: the fold's X predicts the relative motions of the other folds (rms against the in-fold rms), and
  eq. (18) on the other folds' eye samples.

The fold's sigma is a sandwich over its own pairs, its meat the pairs' scores (at the full solution, as the time
folds of :mod:`calib.crossval`) weighted by a Bartlett kernel in the time between their midpoints, of
:data:`KERNEL_SPANS` times the longest span (the pairs of one span share samples, and a drift's or a correlated
noise's increments persist over neighbouring spans). The full result's blocks of :data:`calib.drift.BLOCK_S` are
as long as a fold of a short recording, too few for a fold's sandwich; and a flat window ("pairs within 0.5 s")
is not positive definite: its fold sigmas came out erratic, 4 % of good drifting runs refused.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.crossval import CrossValidation, FoldResult, heldout_prediction, summarise_folds
from calib.drift import RelativeRefinement
from calib.errors import CalibrationError
from calib.options import DEFAULT_FOLDS
from calib.streams import PoseStream, slow_stream_name
from calib.uncertainty import hand_frame_sigmas

FloatArray = NDArray[np.float64]

#: a fold needs at least this many relative motions
MIN_FOLD_PAIRS = 40
#: the fold sandwich's Bartlett kernel spans this many of the pairs' longest span (pairs sharing a sample weigh
#: at least half)
KERNEL_SPANS = 3.0
#: the relative refinement's Huber threshold (in noise sigmas)
HUBER_SIGMAS = 3.0


def cross_validate_relative(
    hand: PoseStream,
    eye: PoseStream,
    full: RelativeRefinement,
    *,
    folds: int = DEFAULT_FOLDS,
    origin_ns: int,
    fixed_translation_m: Mapping[int, float] | None = None,
) -> CrossValidation | None:
    """The ``folds`` contiguous time folds of the relative refinement ``full`` (module docstring).

    ``hand`` / ``eye`` on their own clocks, ``origin_ns`` the hand stream's first sample (the origin of the pairs'
    times); ``fixed_translation_m`` as in :func:`calib.drift.refine_relative`. Fewer folds when there are too
    few pairs; None when not even two fit.
    """
    started = time.perf_counter()
    t_a, t_b = full.residual_t_s, full.pair_end_t_s
    if len(t_b) != len(t_a) or len(full.scaled_residuals) != len(t_a):
        return None  # a result without its Jacobian
    folds = min(folds, len(t_a) // MIN_FOLD_PAIRS)
    if folds < 2:
        return None
    cuts = np.quantile(t_a, np.linspace(0.0, 1.0, folds + 1))
    cuts[-1] = np.nextafter(max(cuts[-1], float(t_b.max())), np.inf)
    results: list[FoldResult] = []
    failed: list[tuple[int, str]] = []
    for i in range(folds):
        a, b = float(cuts[i]), float(cuts[i + 1])
        try:
            results.append(_fold(hand, eye, full, i, a, b, origin_ns, dict(fixed_translation_m or {})))
        except CalibrationError as exc:
            failed.append((i, str(exc)))
    offset = (full.time_offset_s, full.sigma_offset_s) if full.estimate_offset else None
    return summarise_folds(
        results, failed, full.sigma_rotation_rad, full.sigma_translation_m, offset, time.perf_counter() - started,
        basis="relative-spans", against_reported=True, total_samples=len(t_a),
    )  # fmt: skip


def _fold(
    hand: PoseStream,
    eye: PoseStream,
    full: RelativeRefinement,
    i: int,
    a: float,
    b: float,
    origin_ns: int,
    fixed: dict[int, float],
) -> FoldResult:
    t_a, t_b = full.residual_t_s, full.pair_end_t_s
    inside = (t_a >= a) & (t_b < b)
    outside = (t_b < a) | (t_a >= b)
    if inside.sum() < MIN_FOLD_PAIRS:
        raise CalibrationError(f"fold has {int(inside.sum())} relative motions (need {MIN_FOLD_PAIRS})")
    jac, res = full.scaled_jacobian[inside], full.scaled_residuals[inside]
    n = jac.shape[2]
    w = np.minimum(1.0, HUBER_SIGMAS / np.maximum(np.abs(res), 1e-300))
    flat_j, flat_r, flat_w = jac.reshape(-1, n), res.ravel(), w.ravel()
    prior_j = np.zeros((6, n))
    prior_j[:, :6] = 1e-3 * np.eye(6)  # the refinement's weak prior on X (calib.drift._RelativeModel.scaled)
    bread = (flat_j * flat_w[:, None]).T @ flat_j + prior_j.T @ prior_j
    try:
        inv = np.linalg.inv(bread)
    except np.linalg.LinAlgError:
        raise CalibrationError("the fold does not determine X (singular information)") from None
    step = -inv @ (flat_j.T @ (flat_w * flat_r) + prior_j.T @ full.prior_residuals)
    # at the full solution, as calib.crossval's folds: at the fold's own the scores sum to zero over the fold,
    # which biases a sandwich over a short fold low (measured: fold z rms 6.7 on good drifting data)
    scores = np.einsum("kmn,km->kn", jac, w * res)
    mid = 0.5 * (t_a[inside] + t_b[inside])
    kernel = np.maximum(
        0.0, 1.0 - np.abs(mid[:, None] - mid[None, :]) / (KERNEL_SPANS * full.span_s)
    )  # Bartlett: positive definite
    cov = inv @ (scores.T @ kernel @ scores) @ inv
    x = full.hand_T_eye @ se3.exp(step[:6])
    for axis, value in fixed.items():
        x[axis, 3] = value
    offset = full.time_offset_s + (float(step[6]) if full.estimate_offset else 0.0)
    sig_rot, sig_trans = hand_frame_sigmas(cov, x[:3, :3])
    sig_off = float(np.sqrt(max(cov[6, 6], 0.0))) if full.estimate_offset else 0.0

    def rms(r: FloatArray) -> tuple[float, float]:
        rot = np.linalg.norm(r[:, 0:3], axis=1) * full.noise_rotation_rad
        trans = np.linalg.norm(r[:, 3:6], axis=1) * full.noise_translation_m
        return float(np.rad2deg(np.sqrt(np.mean(rot**2)))), float(np.sqrt(np.mean(trans**2))) * 1e3

    fit_r, fit_t = rms(res + np.einsum("kmn,n->km", jac, step))
    held = full.scaled_residuals[outside] + np.einsum("kmn,n->km", full.scaled_jacobian[outside], step)
    held_r, held_t = rms(held) if len(held) else (float("nan"), float("nan"))
    # the pairs' times are the slow stream's own stamps (calib.drift.refine_relative): the eye's unshifted when
    # it is the slow one
    shift = 0.0 if slow_stream_name(hand, eye) == "eye" else full.time_offset_s
    pred_r, pred_t = heldout_prediction(hand, eye, x, offset, origin_ns, shift, a, b)
    return FoldResult(
        index=i,
        t_start_s=a,
        t_stop_s=b,
        samples=int(inside.sum()),
        hand_T_eye=x,
        base_T_target=full.base_T_target,
        time_offset_s=offset,
        sigma_offset_s=sig_off,
        sigma_rotation_rad=sig_rot,
        sigma_translation_m=sig_trans,
        rotation_delta_rad=se3.rotvec_from_matrix(x[:3, :3] @ full.hand_T_eye[:3, :3].T),
        translation_delta_m=x[:3, 3] - full.hand_T_eye[:3, 3],
        fit_rotation_rms_deg=fit_r,
        fit_translation_rms_mm=fit_t,
        heldout_rotation_rms_deg=held_r,
        heldout_translation_rms_mm=held_t,
        heldout_prediction_rotation_deg=pred_r,
        heldout_prediction_translation_mm=pred_t,
    )
