"""Step 6 of CHESS: choose the motion pairs (A, B) fed to the hand-eye solver.

Pairs are taken over several time spans, not only between consecutive samples: short spans give many pairs,
long spans give large rotations about varied axes (which is what constrains X). Pairs that barely rotate are
dropped (their rotation axis, hence eq. (15), is noise). Pairs whose screw invariants disagree are rejected: by
eq. (3) ``theta_A = theta_B`` and ``d_A = d_B`` for every correct pair *whatever X is*, so the test needs no model
and costs O(N). The residuals are compared with a robust scale (median absolute deviation, MAD) so that the
threshold follows the noise level of the recording; we prefer this to RANSAC on minimal two-motion solves
because it is deterministic, linear in the number of pairs, and the gross errors it targets (a wrong frame, a
mis-detected target pose, a timing glitch) break the invariants themselves. For the translation invariant we
compare ``2 sin(theta / 2) d`` (the dual scalar part of eq. (7), times -4) rather than ``d``: ``d`` divides by
the axis estimate and explodes for small rotations, while this product has a noise level that hardly depends
on the rotation angle.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib import se3
from calib.errors import InsufficientMotionError, PoseDataError
from calib.screw import relative_screw
from calib.stats import mad_sigma

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class PairSelectionStats:
    """How the motion pairs were chosen; :meth:`summary` gives the line for the report."""

    candidates: int
    below_min_rotation: int
    rejected_inconsistent: int
    dropped_for_cap: int
    kept: int
    min_rotation_rad: float
    theta_tolerance_rad: float  # largest per-span rejection tolerance
    pitch_tolerance_m: float
    per_span: tuple[tuple[float, int], ...] = ()

    def summary(self) -> str:
        return (
            f"{self.candidates} pairs: {self.below_min_rotation} below {np.rad2deg(self.min_rotation_rad):.3g} deg, "
            f"{self.rejected_inconsistent} rejected for inconsistent invariants "
            f"(|dtheta| > {np.rad2deg(self.theta_tolerance_rad):.3g} deg or |d(2 sin(theta/2) d)| > "
            f"{self.pitch_tolerance_m * 1e3:.3g} mm), {self.dropped_for_cap} over the cap, {self.kept} kept"
        )


@dataclass(frozen=True, eq=False)
class MotionPairs:
    """Relative motions of the hand and of the eye between the same two synchronised instants.

    Attributes
    ----------
    A : (N, 4, 4) hand motions ``inv(base_T_hand[i]) @ base_T_hand[j]``.
    B : (N, 4, 4) eye motions ``inv(target_T_eye[i]) @ target_T_eye[j]``; ``A @ X = X @ B``.
    i, j : (N,) sample indices of the two instants.
    span_s : (N,) ``t[j] - t[i]``, seconds.
    stats : how they were selected (None when built directly).
    weights : (N,) optional non-negative weights for the solver.
    """

    A: FloatArray
    B: FloatArray
    i: IntArray
    j: IntArray
    span_s: FloatArray
    stats: PairSelectionStats | None = None
    weights: FloatArray | None = None

    def __post_init__(self) -> None:
        n = len(self.A)
        if self.A.shape != (n, 4, 4) or self.B.shape != (n, 4, 4):
            raise PoseDataError(f"motion pairs: A {self.A.shape} and B {self.B.shape} must both be (N, 4, 4)")
        if self.weights is not None and (self.weights.shape != (n,) or np.any(self.weights < 0)):
            raise PoseDataError(f"motion pairs: weights must be ({n},) and non-negative")

    def __len__(self) -> int:
        return len(self.A)

    @classmethod
    def from_motions(cls, A: ArrayLike, B: ArrayLike, weights: ArrayLike | None = None) -> MotionPairs:
        """Wrap given relative motions ``A``, ``B`` (N, 4, 4) (indices are 0..N-1, spans unknown = NaN)."""
        a, b = se3.as_poses(A).reshape(-1, 4, 4), se3.as_poses(B).reshape(-1, 4, 4)
        n = len(a)
        idx = np.arange(n, dtype=np.int64)
        w = None if weights is None else np.asarray(weights, dtype=np.float64)
        return cls(a, b, idx, idx + 1, np.full(n, np.nan), None, w)

    def subset(self, keep: NDArray[np.bool_] | NDArray[np.intp]) -> MotionPairs:
        """The chosen pairs (stats are kept as they were)."""
        w = None if self.weights is None else self.weights[keep]
        return MotionPairs(self.A[keep], self.B[keep], self.i[keep], self.j[keep], self.span_s[keep], self.stats, w)


def _robust_outliers(residual: FloatArray, k: float, floor: float) -> tuple[NDArray[np.bool_], float]:
    """``|r - median| > max(k * 1.4826 * MAD, floor)``; returns the mask and the tolerance used."""
    med = float(np.median(residual))
    tol = max(k * mad_sigma(residual), floor)
    return np.abs(residual - med) > tol, tol


def select_motion_pairs(
    base_T_hands: ArrayLike,
    target_T_eyes: ArrayLike,
    t_s: ArrayLike,
    *,
    spans_s: Sequence[float] = (0.2, 0.5, 1.0, 2.0, 4.0),
    min_rotation_rad: float = float(np.deg2rad(2.0)),
    max_pairs: int = 10_000,
    min_pairs: int = 10,
    span_tolerance: float = 0.25,
    outlier_k: float = 5.0,
    theta_floor_rad: float = 1e-6,
    pitch_floor_m: float = 1e-7,
    rng: np.random.Generator | None = None,
) -> MotionPairs:
    """Motion pairs over several time spans, with small and screw-inconsistent motions removed.

    Parameters
    ----------
    base_T_hands : (M, 4, 4) hand poses at the synchronised instants.
    target_T_eyes : (M, 4, 4) eye poses at the same instants.
    t_s : (M,) the instants, strictly increasing, seconds.
    spans_s : time spans; for every sample ``i`` and span ``s`` the pair ``(i, j)`` with ``t[j]`` nearest to
        ``t[i] + s`` is a candidate when ``|t[j] - t[i] - s| <= span_tolerance * s``.
    min_rotation_rad : pairs whose hand or eye rotation is smaller are dropped.
    max_pairs : cap after filtering; a random subset (``rng``, default seeded 0, so deterministic) is kept,
        drawn evenly across spans as far as each span has pairs.
    min_pairs : fewer remaining pairs raise :class:`InsufficientMotionError`.
    outlier_k : rejection threshold in robust standard deviations (MAD * 1.4826) of the invariant residuals
        ``theta_A - theta_B`` and ``2 sin(theta/2) (d_A - d_B)``.
    theta_floor_rad, pitch_floor_m : lower bounds on the rejection tolerances (noise-free data has a MAD of
        ~1e-15 and must not lose pairs to round-off).

    Returns
    -------
    MotionPairs with ``A = inv(base_T_hands[i]) @ base_T_hands[j]``, ``B`` likewise for the eye, and stats.
    """
    hands, eyes, t, spans = _checked_inputs(base_T_hands, target_T_eyes, t_s, spans_s)
    m = len(t)
    rng = np.random.default_rng(0) if rng is None else rng

    i_all, j_all, span_all = _candidate_pairs(t, spans, span_tolerance)
    candidates = len(i_all)
    if candidates == 0:
        raise InsufficientMotionError(
            f"no motion pairs: the {m} samples cover {t[-1] - t[0]:.3g} s, shorter than every span {spans.tolist()} s"
        )

    # eq. (4) of every candidate from the instants' quaternions (:func:`calib.screw.relative_screw`); the relative
    # motions themselves only for the pairs kept
    q_hands, q_eyes = se3.quat_from_matrix(hands[:, :3, :3]), se3.quat_from_matrix(eyes[:, :3, :3])
    theta_a, d_a = relative_screw(hands[i_all], hands[j_all], q_hands[i_all], q_hands[j_all])
    theta_b, d_b = relative_screw(eyes[i_all], eyes[j_all], q_eyes[i_all], q_eyes[j_all])

    small = (theta_a < min_rotation_rad) | (theta_b < min_rotation_rad)
    n_small = int(small.sum())
    big = ~small
    if int(big.sum()) < min_pairs:
        raise InsufficientMotionError(
            f"only {int(big.sum())} of {candidates} motion pairs rotate more than "
            f"{np.rad2deg(min_rotation_rad):.3g} deg (need {min_pairs}); the largest rotation is "
            f"{np.rad2deg(float(np.max(np.minimum(theta_a, theta_b)))):.3g} deg"
        )

    # Screw-invariant consistency, eq. (3), on the pairs that rotate enough.
    res_theta = theta_a - theta_b
    res_pitch = 2.0 * np.sin(theta_a / 2.0) * d_a - 2.0 * np.sin(theta_b / 2.0) * d_b
    check = _screw_consistency(res_theta, res_pitch, big, span_all, spans, outlier_k, theta_floor_rad, pitch_floor_m)
    tol_theta, tol_pitch = check.theta_tolerance_rad, check.pitch_tolerance_m
    n_bad = int(check.inconsistent.sum())
    keep = big & ~check.inconsistent
    n_keep = int(keep.sum())
    if n_keep < min_pairs:
        raise InsufficientMotionError(
            f"only {n_keep} motion pairs have consistent screw invariants (need {min_pairs}): "
            f"{n_bad} of {int(big.sum())} rotating pairs disagree by more than "
            f"{np.rad2deg(tol_theta):.3g} deg or {tol_pitch * 1e3:.3g} mm"
        )

    kept_idx = np.flatnonzero(keep)
    dropped_cap = 0
    if n_keep > max_pairs:
        kept_idx = _cap_evenly(kept_idx, span_all[kept_idx], spans, max_pairs, rng)
        dropped_cap = n_keep - len(kept_idx)
    per_span = tuple((float(s), int(np.count_nonzero(span_all[kept_idx] == s))) for s in spans)
    stats = PairSelectionStats(
        candidates=candidates,
        below_min_rotation=n_small,
        rejected_inconsistent=n_bad,
        dropped_for_cap=dropped_cap,
        kept=len(kept_idx),
        min_rotation_rad=float(min_rotation_rad),
        theta_tolerance_rad=tol_theta,
        pitch_tolerance_m=tol_pitch,
        per_span=per_span,
    )
    logger.info("motion pairs: %s", stats.summary())
    i_kept, j_kept = i_all[kept_idx], j_all[kept_idx]
    a = se3.relative(hands[i_kept], hands[j_kept])
    b = se3.relative(eyes[i_kept], eyes[j_kept])
    return MotionPairs(a, b, i_kept, j_kept, span_all[kept_idx], stats)


def _checked_inputs(
    base_T_hands: ArrayLike, target_T_eyes: ArrayLike, t_s: ArrayLike, spans_s: Sequence[float]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The poses (M, 4, 4), instants (M,) and spans of :func:`select_motion_pairs` as float64 arrays, checked."""
    hands = np.asarray(base_T_hands, dtype=np.float64)
    eyes = np.asarray(target_T_eyes, dtype=np.float64)
    t = np.asarray(t_s, dtype=np.float64)
    m = len(t)
    if t.ndim != 1 or hands.shape != (m, 4, 4) or eyes.shape != (m, 4, 4):
        raise PoseDataError(
            f"need t_s (M,), base_T_hands and target_T_eyes (M, 4, 4); got {t.shape}, {hands.shape}, {eyes.shape}"
        )
    if m < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise PoseDataError(f"t_s must hold at least 2 finite, strictly increasing instants (got {m})")
    if not (np.all(np.isfinite(hands)) and np.all(np.isfinite(eyes))):
        raise PoseDataError("poses contain NaN or infinite values")
    spans = np.asarray(spans_s, dtype=np.float64)
    if spans.ndim != 1 or len(spans) == 0 or np.any(spans <= 0):
        raise ValueError(f"spans_s must be positive spans in seconds, got {spans_s!r}")
    return hands, eyes, t, spans


def _candidate_pairs(t: FloatArray, spans: FloatArray, span_tolerance: float) -> tuple[IntArray, IntArray, FloatArray]:
    """Candidate pairs ``(i, j, span)``: for every sample ``i`` and span, the ``j`` with ``t[j]`` nearest to
    ``t[i] + span`` when it is within ``span_tolerance * span`` of it; grouped by span."""
    m = len(t)
    ii, jj, ss = [], [], []
    for span in spans:
        j = np.clip(np.searchsorted(t, t + span), 1, m - 1)
        # nearest of j-1, j
        j = np.where(np.abs(t[j - 1] - t - span) < np.abs(t[j] - t - span), j - 1, j)
        i = np.arange(m)
        ok = (j > i) & (np.abs(t[j] - t[i] - span) <= span_tolerance * span)
        ii.append(i[ok])
        jj.append(j[ok])
        ss.append(np.full(int(ok.sum()), span))
    return np.concatenate(ii).astype(np.int64), np.concatenate(jj).astype(np.int64), np.concatenate(ss)


@dataclass(frozen=True)
class _Consistency:
    """Pairs whose screw invariants disagree (eq. (3)), and the largest per-span tolerances used."""

    inconsistent: NDArray[np.bool_]
    theta_tolerance_rad: float
    pitch_tolerance_m: float


def _screw_consistency(
    res_theta: FloatArray,
    res_pitch: FloatArray,
    rotating: NDArray[np.bool_],
    span_all: FloatArray,
    spans: FloatArray,
    outlier_k: float,
    theta_floor_rad: float,
    pitch_floor_m: float,
) -> _Consistency:
    """Robust outliers of the invariant residuals among the ``rotating`` pairs, eq. (3).

    The noise of the pitch residual grows with the translation, hence with the span: one robust scale per span.
    """
    inconsistent = np.zeros(len(res_theta), dtype=bool)
    tol_theta = tol_pitch = 0.0
    for span in spans:
        group = np.flatnonzero(rotating & (span_all == span))
        if len(group) == 0:
            continue
        out_theta, tol_th = _robust_outliers(res_theta[group], outlier_k, theta_floor_rad)
        out_pitch, tol_p = _robust_outliers(res_pitch[group], outlier_k, pitch_floor_m)
        inconsistent[group] = out_theta | out_pitch
        tol_theta, tol_pitch = max(tol_theta, tol_th), max(tol_pitch, tol_p)
    return _Consistency(inconsistent, tol_theta, tol_pitch)


def _cap_evenly(
    idx: NDArray[np.intp], span: FloatArray, spans: FloatArray, cap: int, rng: np.random.Generator
) -> NDArray[np.intp]:
    """At most ``cap`` of ``idx``, an equal share per span where possible (water-filling), sorted."""
    groups = [idx[span == s] for s in spans]
    sizes = np.array([len(g) for g in groups])
    quota = np.zeros_like(sizes)
    remaining = cap
    open_groups = list(np.flatnonzero(sizes > 0))
    while remaining > 0 and open_groups:
        share = max(remaining // len(open_groups), 1)
        for g in list(open_groups):
            take = min(share, sizes[g] - quota[g], remaining)
            quota[g] += take
            remaining -= take
            if quota[g] >= sizes[g]:
                open_groups.remove(g)
            if remaining == 0:
                break
    chosen = [rng.choice(g, size=int(q), replace=False) for g, q in zip(groups, quota, strict=True) if q > 0]
    return np.sort(np.concatenate(chosen))
