"""Eye streams whose fixed frame drifts (visual odometry, SLAM, VIO): detection, and a refinement that does not
assume a constant ``base_T_target``.

**Detection.** With the calibrated X and offset, every synchronised sample gives its own estimate of the target
in the hand's fixed frame, ``Y_k = base_T_hand(t_k) X inv(target_T_eye_k)``. For a fixed target these scatter
about one pose; a drifting eye frame makes them wander. The recording is cut into :data:`SEGMENTS` equal spans
of time; the per-span medians of Y's translation (base frame) and rotation (a rotation vector about the mean)
are compared: the fixed frame **drifts** when, in any component, the medians range over more than both
:data:`K_STANDARD_ERRORS` of their standard errors and :data:`K_NOISE` per-sample sigmas, *and* the translation
range is at least :data:`MIN_PERCENT` of the distance the eye travelled. The last two keep the pose-dependent
model errors of real rigs with a fixed target, which do not average out within a span, from counting as drift:
on the ETH recordings the per-span estimates wander by 5-9 mm, 0.07-0.13 % of the distance travelled, where
odometry and SLAM drift by 0.5-2 %. (A wander of p % biases X by roughly p % of the lever arm, well inside the
sigma below that level.) The size is reported in mm and deg, and as a percentage of the distance travelled.

**Refinement on relative motions.** When the frame drifts, X and the offset are refined on relative motions over
bounded spans, the paper's ``A X = X B`` form: for slow-stream samples ``i < j`` at most :data:`SPAN_S` apart,
``B_ij = inv(E_i) E_j`` against ``inv(X) inv(H(t_i)) H(t_j) X`` with the fast stream interpolated at
``t = s + offset``. A drift that accumulates slowly enters a span only as its own small increment, and its sign
follows the motion's back-and-forth, so it largely cancels where the absolute fit absorbs all of it. Pairs share
samples, so the covariance is a cluster-robust sandwich over blocks of time (:data:`BLOCK_S`), not the white one.
The drift's increments grow with the motion's speed, as the residual of an offset error does, so the offset stays
biased by up to a few sigmas in simulation; the pipeline reports its one-sigma as at least the change between the
absolute and the relative estimate.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from calib import se3
from calib.errors import InsufficientMotionError, NotConvergedError
from calib.stats import MAD_TO_SIGMA, mad_sigma
from calib.streams import PoseStream, gap_free, slow_stream_name

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: the recording is cut into this many spans of equal time for the drift test
SEGMENTS = 10
#: a component drifts when its span medians range beyond this many standard errors ...
K_STANDARD_ERRORS = 6.0
#: ... and beyond this many per-sample sigmas ...
K_NOISE = 2.0
#: ... and the translation range must be at least this percentage of the distance the eye travelled
MIN_PERCENT = 0.3
#: relative motions span at most this long (s); and at least a third of it
SPAN_S = 1.5
#: time blocks of the sandwich covariance (s): several spans, so pairs sharing samples fall in one block
BLOCK_S = 6.0
_MEDIAN_SE = 1.2533  # standard error of a median = 1.2533 sigma / sqrt(n) for Gaussian samples


@dataclass(frozen=True)
class FixedFrameDrift:
    """Result of :func:`detect_fixed_frame_drift` (``quality.fixed_frame_drift``).

    ``translation_range_m`` / ``rotation_range_rad``: how far the span medians of the per-sample base_T_target
    spread (largest distance between two spans); ``limit_*``: the detection limits of the largest component;
    ``percent_of_distance``: the translation range over the distance the eye travelled; ``method``: what the
    result was computed with (``"absolute"``: the joint refinement with a constant base_T_target;
    ``"relative-spans"``: relative motions over spans of ``span_s``).
    """

    detected: bool
    translation_range_m: float
    rotation_range_rad: float
    translation_limit_m: float
    rotation_limit_rad: float
    distance_m: float
    segments: int
    method: str = "absolute"
    span_s: float | None = None

    @property
    def percent_of_distance(self) -> float:
        return 100.0 * self.translation_range_m / self.distance_m if self.distance_m > 0 else float("nan")

    def items(self) -> list[str]:
        state = "DRIFTS" if self.detected else "steady"
        out = [
            f"{state}: per-sample base_T_target wanders {self.translation_range_m * 1e3:.2f} mm "
            f"(limit {self.translation_limit_m * 1e3:.2f}), {np.rad2deg(self.rotation_range_rad):.3f} deg "
            f"(limit {np.rad2deg(self.rotation_limit_rad):.3f}) over {self.segments} spans; "
            f"{self.percent_of_distance:.2f} % of the {self.distance_m:.2f} m the eye travelled (limit {MIN_PERCENT} %)"
        ]
        if self.method == "relative-spans":
            out.append(f"X and the offset refined on relative motions over spans up to {self.span_s:.1f} s")
        return out

    def describe(self) -> list[str]:
        return [f"{'fixed frame' if i == 0 else '':<13}  {item}" for i, item in enumerate(self.items())]

    def summary(self) -> dict[str, Any]:
        return {
            "detected": self.detected,
            "translation_range_mm": round(self.translation_range_m * 1e3, 4),
            "rotation_range_deg": round(float(np.rad2deg(self.rotation_range_rad)), 5),
            "translation_limit_mm": round(self.translation_limit_m * 1e3, 4),
            "rotation_limit_deg": round(float(np.rad2deg(self.rotation_limit_rad)), 5),
            "distance_travelled_m": round(self.distance_m, 4),
            "percent_of_distance": round(self.percent_of_distance, 4) if self.distance_m > 0 else None,
            "segments": self.segments,
            "method": self.method,
            "span_s": self.span_s,
            "thresholds": {
                "k_standard_errors": K_STANDARD_ERRORS,
                "k_noise": K_NOISE,
                "min_percent_of_distance": MIN_PERCENT,
                "segments": SEGMENTS,
            },
        }


def detect_fixed_frame_drift(
    base_T_hands: FloatArray, target_T_eyes: FloatArray, t_s: FloatArray, hand_T_eye: FloatArray
) -> FixedFrameDrift | None:
    """Test the per-sample base_T_target for a trend over time (see the module docstring).

    ``base_T_hands``, ``target_T_eyes`` (K, 4, 4) synchronised at times ``t_s`` (K,). None when the samples do not
    fill at least four spans.
    """
    x = np.asarray(hand_T_eye, dtype=np.float64)
    ys = base_T_hands @ x @ se3.inv(target_T_eyes)
    mean = se3.mean_pose(ys[:: max(1, len(ys) // 2000)])
    comp = np.concatenate([ys[:, :3, 3], se3.rotvec_from_matrix(mean[:3, :3].T @ ys[:, :3, :3])], axis=1)
    edges = np.linspace(t_s[0], t_s[-1], SEGMENTS + 1)
    which = np.clip(np.searchsorted(edges, t_s, side="right") - 1, 0, SEGMENTS - 1)
    medians, errors, sigmas = [], [], []
    for s in range(SEGMENTS):
        c = comp[which == s]
        if len(c) < 5:
            continue
        med = np.median(c, axis=0)
        sig = MAD_TO_SIGMA * np.median(np.abs(c - med), axis=0)  # mad_sigma of each column
        medians.append(med)
        sigmas.append(sig)
        errors.append(_MEDIAN_SE * sig / np.sqrt(len(c)))
    if len(medians) < 4:
        return None
    med_a, se, sig = np.array(medians), np.median(errors, axis=0), np.median(sigmas, axis=0)
    limit = np.maximum(K_STANDARD_ERRORS * se, K_NOISE * sig)
    spread = med_a.max(axis=0) - med_a.min(axis=0)
    eye_path = (base_T_hands @ x)[:, :3, 3]
    distance = float(np.sum(np.linalg.norm(np.diff(eye_path, axis=0), axis=1)))
    wander = _largest_distance(med_a[:, :3])
    detected = bool(np.any(spread > limit)) and wander >= MIN_PERCENT / 100.0 * distance
    return FixedFrameDrift(
        detected=detected,
        translation_range_m=wander,
        rotation_range_rad=_largest_distance(med_a[:, 3:]),
        translation_limit_m=float(limit[:3].max()),
        rotation_limit_rad=float(limit[3:].max()),
        distance_m=distance,
        segments=len(medians),
    )


def _largest_distance(points: FloatArray) -> float:
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    return float(d.max())


@dataclass(frozen=True)
class RelativeRefinement:
    """Result of :func:`refine_relative`: X and the offset with one-sigma uncertainties (hand frame)."""

    hand_T_eye: FloatArray
    base_T_target: FloatArray  # the mean of the per-sample estimates (it drifts)
    time_offset_s: float
    sigma_offset_s: float
    sigma_rotation_rad: FloatArray
    sigma_translation_m: FloatArray
    residual_t_s: FloatArray  # (P,) start of each motion pair, seconds since the hand stream's first sample
    rotation_residual_rad: FloatArray  # (P,) per motion pair
    translation_residual_m: FloatArray
    pairs: int
    span_s: float
    #: for the time folds (:mod:`calib.crossval_relative`): the pairs' ends (s, like ``residual_t_s``), the noise
    #: levels the residuals are scaled by, the scaled residuals (P, 6: rotation, translation) and their Jacobian
    #: (P, 6, n) at the solution, the prior rows' residuals (6,) and the parameters (X twist, offset)
    pair_end_t_s: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    noise_rotation_rad: float = float("nan")
    noise_translation_m: float = float("nan")
    scaled_residuals: FloatArray = field(default_factory=lambda: np.zeros((0, 6)), repr=False)
    scaled_jacobian: FloatArray = field(default_factory=lambda: np.zeros((0, 6, 6)), repr=False)
    prior_residuals: FloatArray = field(default_factory=lambda: np.zeros(6), repr=False)
    estimate_offset: bool = True


def refine_relative(
    hand: PoseStream,
    eye: PoseStream,
    hand_T_eye: FloatArray,
    time_offset_s: float,
    *,
    estimate_offset: bool = True,
    span_s: float = SPAN_S,
    fixed_translation_m: Mapping[int, float] | None = None,
    max_pairs: int = 2000,
    huber_sigmas: float = 3.0,
) -> RelativeRefinement:
    """Refine X (and the offset) on relative motions over spans up to ``span_s`` (see the module docstring).

    ``hand`` (``base_T_hand``) and ``eye`` (``target_T_eye``) on their own clocks; the slower stream's samples
    carry the pairs, the faster one is interpolated. ``fixed_translation_m`` as in
    :func:`calib.refine.refine_jointly`.
    """
    from calib.refine import interpolation_gap_s  # the refinement's rule for holes in the dense stream

    origin_ns = int(hand.t_ns[0])
    slow_is_eye = slow_stream_name(hand, eye) == "eye"
    fast, slow = (hand, eye) if slow_is_eye else (eye, hand)
    fast_t, slow_t = fast.t_s(origin_ns), slow.t_s(origin_ns)
    sign = 1.0 if slow_is_eye else -1.0  # eye stamp s <-> hand time s + offset
    gap = interpolation_gap_s(fast.rate_hz)
    ok = gap_free(fast_t, slow_t + sign * time_offset_s, gap)
    idx = np.flatnonzero(ok)
    i_a, i_b = _span_pairs(idx, slow_t, max(1, int(round(span_s * slow.rate_hz))), span_s, max_pairs)
    if len(i_a) < 20:
        raise InsufficientMotionError(f"only {len(i_a)} relative motions over {span_s:.1f} s spans (need 20)")
    fixed = dict(fixed_translation_m or {})
    x0 = np.array(hand_T_eye, dtype=np.float64)
    for axis, value in fixed.items():
        x0[axis, 3] = value
    model = _RelativeModel(fast_t, fast.poses, slow_t, slow.poses, i_a, i_b, slow_is_eye, x0, fixed,
                           time_offset_s, estimate_offset)  # fmt: skip
    scaled = model.scaled
    p = np.zeros(model.n_par)
    rot, trans = model.errors(p)
    sig_r, sig_t = max(mad_sigma(rot), 1e-6), max(mad_sigma(trans), 1e-7)
    success, message = False, ""
    for _ in range(2):
        res = least_squares(
            scaled, p, args=(sig_r, sig_t), loss="huber", f_scale=huber_sigmas, x_scale="jac", max_nfev=60,
            tr_solver="lsmr", xtol=1e-10, ftol=1e-12,
        )  # fmt: skip
        p, success, message = res.x, bool(res.success), str(res.message)
        log.debug("relative refinement: %d evaluations, %s", res.nfev, message)
        rot, trans = model.errors(p)
        sig_r, sig_t = max(mad_sigma(rot), 1e-6), max(mad_sigma(trans), 1e-7)
    if not success:
        raise NotConvergedError(f"refinement on relative motions did not converge: {message}")
    x, offset = model.unpack(p)
    cov, r_all, jac_all = _sandwich(scaled, p, sig_r, sig_t, slow_t[i_a], huber_sigmas, len(i_a))
    n_pairs, n_par = len(i_a), model.n_par
    # rows: rotation xyz per pair, then translation xyz per pair, then the prior's 6: per pair (P, 6[, n])
    per_pair_r = np.concatenate(
        [r_all[: 3 * n_pairs].reshape(n_pairs, 3), r_all[3 * n_pairs : 6 * n_pairs].reshape(n_pairs, 3)], axis=1
    )
    per_pair_j = np.concatenate(
        [
            jac_all[: 3 * n_pairs].reshape(n_pairs, 3, n_par),
            jac_all[3 * n_pairs : 6 * n_pairs].reshape(n_pairs, 3, n_par),
        ],
        axis=1,
    )
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    rx = x[:3, :3]
    cov_t = rx @ cov[0:3, 0:3] @ rx.T  # eye-frame twist -> hand frame
    cov_r = rx @ cov[3:6, 3:6] @ rx.T
    fast_at = se3.interpolate_poses(fast_t, fast.poses, slow_t[idx] + sign * offset)
    hands, eyes = (fast_at, slow.poses[idx]) if slow_is_eye else (slow.poses[idx], fast_at)
    y = se3.mean_pose((hands @ x @ se3.inv(eyes))[:: max(1, len(idx) // 2000)])
    return RelativeRefinement(
        hand_T_eye=x,
        base_T_target=y,
        time_offset_s=float(offset),
        sigma_offset_s=float(sd[6]) if estimate_offset else 0.0,
        sigma_rotation_rad=np.sqrt(np.clip(np.diag(cov_r), 0.0, None)),
        sigma_translation_m=np.sqrt(np.clip(np.diag(cov_t), 0.0, None)),
        residual_t_s=slow_t[i_a],
        rotation_residual_rad=np.linalg.norm(rot, axis=1),
        translation_residual_m=np.linalg.norm(trans, axis=1),
        pairs=len(i_a),
        span_s=span_s,
        pair_end_t_s=slow_t[i_b],
        noise_rotation_rad=sig_r,
        noise_translation_m=sig_t,
        scaled_residuals=per_pair_r,
        scaled_jacobian=per_pair_j,
        prior_residuals=r_all[6 * n_pairs :],
        estimate_offset=estimate_offset,
    )


def _span_pairs(
    idx: NDArray[np.intp], slow_t: FloatArray, k_max: int, span_s: float, max_pairs: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Pairs of usable slow samples ``idx`` with lags of a third, two thirds and all of ``k_max`` samples (no
    longer than 1.5 ``span_s``), evenly thinned to at most ``max_pairs``."""
    starts, ends = [], []
    for lag in sorted({max(1, k_max // 3), max(1, 2 * k_max // 3), k_max}):
        a, b = idx[:-lag], idx[lag:]
        dt = slow_t[b] - slow_t[a]
        keep = (b - a == lag) & (dt <= 1.5 * span_s)
        starts.append(a[keep])
        ends.append(b[keep])
    i_a, i_b = np.concatenate(starts), np.concatenate(ends)
    if len(i_a) > max_pairs:
        pick = np.linspace(0, len(i_a) - 1, max_pairs).round().astype(int)
        i_a, i_b = i_a[pick], i_b[pick]
    return i_a, i_b


class _RelativeModel:
    """Residuals of the measured slow relative motions against those predicted from the fast stream through X,
    as functions of ``p = (xi_X (6)[, offset])`` around ``x0`` and ``time_offset_s``."""

    def __init__(
        self,
        fast_t: FloatArray,
        fast_poses: FloatArray,
        slow_t: FloatArray,
        slow_poses: FloatArray,
        i_a: NDArray[np.intp],
        i_b: NDArray[np.intp],
        slow_is_eye: bool,
        x0: FloatArray,
        fixed: dict[int, float],
        time_offset_s: float,
        estimate_offset: bool,
    ) -> None:
        self.fast_t, self.fast_poses, self.slow_t = fast_t, fast_poses, slow_t
        self.i_a, self.i_b = i_a, i_b
        self.slow_rel = se3.inv(slow_poses[i_a]) @ slow_poses[i_b]  # measured, in the slow stream's moving frame
        self.slow_is_eye = slow_is_eye
        self.sign = 1.0 if slow_is_eye else -1.0  # eye stamp s <-> hand time s + offset
        self.x0, self.fixed = x0, fixed
        self.time_offset_s, self.estimate_offset = time_offset_s, estimate_offset
        self.n_par = 6 + int(estimate_offset)
        self._cache: dict[float, FloatArray] = {}

    def unpack(self, p: FloatArray) -> tuple[FloatArray, float]:
        x = self.x0 @ se3.exp(p[:6])
        for axis, value in self.fixed.items():
            x[axis, 3] = value
        return x, self.time_offset_s + (float(p[6]) if self.estimate_offset else 0.0)

    def fast_motions(self, offset: float) -> FloatArray:
        """The fast stream's relative motions at the pairs' instants (cached: the Jacobian's X columns share
        one offset)."""
        cache = self._cache
        if offset not in cache:
            if len(cache) > 4:
                cache.clear()
            fa = se3.interpolate_poses(self.fast_t, self.fast_poses, self.slow_t[self.i_a] + self.sign * offset)
            fb = se3.interpolate_poses(self.fast_t, self.fast_poses, self.slow_t[self.i_b] + self.sign * offset)
            cache[offset] = se3.inv(fa) @ fb
        return cache[offset]

    def errors(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        x, offset = self.unpack(p)
        fast_rel = self.fast_motions(offset)
        # Eye motion predicted from the hand's (or hand motion from the eye's): B = inv(X) A X.
        pred = se3.inv(x) @ fast_rel @ x if self.slow_is_eye else x @ fast_rel @ se3.inv(x)
        slow_rel = self.slow_rel
        rot = se3.rotvec_from_matrix(np.swapaxes(slow_rel[:, :3, :3], 1, 2) @ pred[:, :3, :3])
        return rot, pred[:, :3, 3] - slow_rel[:, :3, 3]

    def scaled(self, p: FloatArray, sig_r: float, sig_t: float) -> FloatArray:
        rot, trans = self.errors(p)
        # A weak prior on X (1000 rad / m per unit) holds a fixed component's null direction in place.
        return np.concatenate([(rot / sig_r).ravel(), (trans / sig_t).ravel(), p[:6] * 1e-3])


def _sandwich(
    fun: Any, p: FloatArray, sig_r: float, sig_t: float, t_pairs: FloatArray, huber: float, n_pairs: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Cluster-robust covariance ``B^-1 M B^-1`` with the scores summed over blocks of BLOCK_S seconds; and the
    scaled residuals and their (numeric) Jacobian, every row (the prior's last)."""
    r0 = fun(p, sig_r, sig_t)
    jac = np.empty((len(r0), len(p)))
    for k in range(len(p)):
        h = 1e-7 * max(1.0, abs(p[k]))
        dp = np.zeros_like(p)
        dp[k] = h
        jac[:, k] = (fun(p + dp, sig_r, sig_t) - r0) / h
    data = 6 * n_pairs
    r0_all, jac_all = r0, jac
    r, jac = r0[:data], jac[:data]
    w = np.minimum(1.0, huber / np.maximum(np.abs(r), 1e-300))
    bread = (jac * w[:, None]).T @ jac
    scores = jac * (w * r)[:, None]  # (6P, n): per residual row
    block = np.floor((t_pairs - t_pairs[0]) / BLOCK_S).astype(int)
    rows_block = np.concatenate([np.repeat(block, 3), np.repeat(block, 3)])  # rows: rotation xyz per pair, then
    # translation xyz per pair
    summed = np.zeros((rows_block.max() + 1, len(p)))
    np.add.at(summed, rows_block, scores)
    meat = summed.T @ summed
    try:
        inv = np.linalg.inv(bread)
    except np.linalg.LinAlgError:
        return np.full((len(p), len(p)), np.inf), r0_all, jac_all
    return np.asarray(inv @ meat @ inv, dtype=np.float64), r0_all, jac_all
