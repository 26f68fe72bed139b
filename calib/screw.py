"""Step 1 of CHESS: screw invariants of relative motions, normalised to rates (eqs. (3)-(5)).

The relative motion of a pose stream between samples ``i`` and ``j`` is ``inv(T_i) @ T_j`` (for the hand stream
``hand_i_T_hand_j``, for the eye stream ``eye_i_T_eye_j``). Its rotation angle ``theta`` and its translation
along the rotation axis ``d`` do not change under conjugation, so for a rigid hand-eye rig
(``eye_i_T_eye_j = inv(X) @ hand_i_T_hand_j @ X``) the hand's and the eye's invariants agree once the streams are
synchronised (eq. (3)).

The paper's rate normalisation (eq. (5)) scales ``theta`` and ``d`` by the ratio of the nominal capture rates.
Here each relative motion is divided by its *actual* time span instead, which turns both streams into the same
physical quantities regardless of rate: the angular speed ``|omega|`` (rad/s) and the speed along the screw
axis (m/s, or the stream's translation unit per second). Timestamp jitter and dropped frames are then handled
exactly, and holes the calibration does not bridge (intervals over ``common.timing.BRIDGE_PERIODS`` nominal
periods) are flagged invalid rather than read as slow motion.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.errors import InsufficientMotionError
from calib.streams import PoseStream
from common.timing import BRIDGE_PERIODS
from common.units import NS_PER_S

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: An interval longer than this many nominal periods is a gap (no motion is read across it).


@dataclass(frozen=True, eq=False)
class ScrewSignal:
    """Rate-normalised screw invariants of the relative motions of one pose stream.

    Attributes
    ----------
    t_s : (M,) float64
        Midpoint time of each relative motion, seconds since ``origin_ns`` on the stream's clock.
    theta_rate : (M,) float64
        Rotation angle of the relative motion divided by its span: angular speed ``|omega|`` (rad/s).
    d_rate : (M,) float64
        Translation along the rotation axis divided by the span (translation unit per second, m/s).
    span_s : (M,) float64
        Actual time span ``t_j - t_i`` of each relative motion (s).
    valid : (M,) bool
        False for relative motions across a hole (an interval over ``BRIDGE_PERIODS`` nominal periods).
    rate_hz : float
        Nominal sample rate of the stream (1 / median interval).
    step : int
        Samples between the two poses of each relative motion (``j = i + step``).
    origin_ns : int
        Time origin of ``t_s`` (int64 nanoseconds on the stream's clock).
    name : str
        Name of the source stream, for messages.
    """

    t_s: FloatArray
    theta_rate: FloatArray
    d_rate: FloatArray
    span_s: FloatArray
    valid: NDArray[np.bool_]
    rate_hz: float
    step: int
    origin_ns: int
    name: str = "stream"

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def klein_rate(self) -> FloatArray:
        """(M,) ``theta_rate * d_rate`` ~ ``v . omega`` of the twist (translation unit x rad / s^2).

        Also frame invariant (it is half the Klein form of the twist), and unlike ``d_rate`` smooth where the
        rotation slows down: ``d = t . l`` needs the rotation axis ``l``, which swings fast (and is ill defined
        under noise) whenever ``|omega|`` passes near zero, so ``d_rate`` has kinks that are not band-limited.
        """
        return self.theta_rate * self.d_rate

    def translation_rate(self, kind: str) -> FloatArray:
        """The translational invariant used with ``theta_rate``: ``"d"`` (eq. (4), the paper) or ``"klein"``."""
        if kind == "d":
            return self.d_rate
        if kind == "klein":
            return self.klein_rate
        raise ValueError(f"translation must be 'd' or 'klein', got {kind!r}")

    @property
    def nominal_span_s(self) -> float:
        """``step`` nominal periods (s)."""
        return self.step / self.rate_hz


def relative_screw(
    fixed_T_a: FloatArray,
    fixed_T_b: FloatArray,
    quat_a: FloatArray | None = None,
    quat_b: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Screw invariants ``(theta, d)`` of the relative motions ``inv(T_a) @ T_b``, eq. (4), vectorised.

    Same values as :func:`calib.se3.screw_parameters` of :func:`calib.se3.relative`, several times faster on
    large batches: from the relative rotation's quaternion ``conj(q_a) q_b = (sin(theta/2) l, cos(theta/2))``,
    ``theta = 2 atan2(|vec|, |w|)`` (well conditioned at any angle, unlike ``arccos``) and ``d = t . l`` with
    ``t = R_a^T (t_b - t_a)``. No 3x3 product is formed: on a million poses those stacked products cost more than
    the quaternions of both streams.

    Parameters
    ----------
    fixed_T_a, fixed_T_b : (N, 4, 4)
    quat_a, quat_b : (N, 4) their rotations' unit quaternions (x, y, z, w; either sign) when the caller has them
        (:attr:`calib.streams.PoseStream.quat_xyzw`); computed here otherwise.

    Returns
    -------
    theta : (N,) rotation angle in [0, pi] (rad)
    d : (N,) translation along the rotation axis (translation units; 0 without rotation)
    """
    qa = se3.quat_from_matrix(fixed_T_a[:, :3, :3]) if quat_a is None else quat_a
    qb = se3.quat_from_matrix(fixed_T_b[:, :3, :3]) if quat_b is None else quat_b
    rel = se3.quat_conj_mul(qa, qb)
    vec, w = rel[:, :3], rel[:, 3]
    sin_half = np.sqrt(np.einsum("ni,ni->n", vec, vec))
    theta = 2.0 * np.arctan2(sin_half, np.abs(w))
    trans = se3.rotate_inverse(qa, fixed_T_b[:, :3, 3] - fixed_T_a[:, :3, 3])
    with np.errstate(invalid="ignore", divide="ignore"):
        # the axis l = sign(w) vec / |vec| of the angle in [0, pi]
        d = np.where(sin_half > 1e-300, np.sign(w + (w == 0)) * np.einsum("ni,ni->n", trans, vec) / sin_half, 0.0)
    return theta, d


def step_for_span(rate_hz: float, span_s: float | None) -> int:
    """Samples ``k >= 1`` between the poses of a relative motion spanning about ``span_s`` at ``rate_hz``."""
    if span_s is None:
        return 1
    if not np.isfinite(span_s) or span_s <= 0:
        raise ValueError(f"span_s must be a positive number of seconds, got {span_s}")
    return max(1, round(span_s * rate_hz))


def screw_invariants(stream: PoseStream, origin_ns: int, span_s: float | None = None) -> ScrewSignal:
    """Rate-normalised screw invariants ``theta / span`` and ``d / span`` of a stream's relative motions.

    Parameters
    ----------
    stream : PoseStream
        ``fixed_T_moving`` poses (``base_T_hand`` or ``target_T_eye``) with int64 ns timestamps.
    origin_ns : int
        Time origin of the returned ``t_s`` (use the same origin for both streams).
    span_s : float, optional
        Approximate time span of each relative motion. ``None`` uses consecutive samples. For a fast, noisy
        stream the per-sample differences are dominated by noise; a span of ``k = round(span_s * rate)``
        samples divides the noise on the rate by ``k`` while the motion (band-limited to a few Hz) is
        unaffected. Give both streams the same span so that their signals are smoothed alike.

    Returns
    -------
    ScrewSignal
        ``len(stream) - k`` relative motions ``inv(T_i) @ T_{i+k}`` at their midpoint times.

    Raises
    ------
    InsufficientMotionError
        When the stream has no more than ``k`` samples.
    """
    rate_hz = stream.rate_hz
    k = step_for_span(rate_hz, span_s)
    n = len(stream)
    if n <= k:
        raise InsufficientMotionError(
            f"{stream.name}: {n} samples cannot give relative motions {k} samples apart "
            f"(span {k / rate_hz:.3f} s at {rate_hz:.1f} Hz)"
        )
    t_ns = stream.t_ns
    quat = stream.quat_xyzw
    theta, d = relative_screw(stream.poses[:-k], stream.poses[k:], quat[:-k], quat[k:])  # eq. (4), inv(T_i) T_{i+k}
    span_ns = t_ns[k:] - t_ns[:-k]
    span = span_ns.astype(np.float64) / NS_PER_S
    # Midpoint in integer ns first, so epoch-sized stamps keep their precision.
    mid_ns = t_ns[:-k] + span_ns // 2
    t_s = (mid_ns - np.int64(origin_ns)).astype(np.float64) / NS_PER_S + (span_ns % 2).astype(np.float64) * 0.5e-9

    steps = np.diff(t_ns)
    is_gap = steps > BRIDGE_PERIODS * np.median(steps)
    gaps_before = np.concatenate([[0], np.cumsum(is_gap)])
    valid = (gaps_before[k:] - gaps_before[:-k]) == 0  # no gap among the k intervals
    if not np.all(valid):
        log.debug("%s: %d of %d relative motions cross a gap", stream.name, int(np.count_nonzero(~valid)), len(valid))
    return ScrewSignal(
        t_s=t_s,
        theta_rate=theta / span,  # generalised eq. (5): per unit time, not per sample
        d_rate=d / span,
        span_s=span,
        valid=valid,
        rate_hz=rate_hz,
        step=k,
        origin_ns=int(origin_ns),
        name=stream.name,
    )
