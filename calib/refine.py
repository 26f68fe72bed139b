"""Beyond the paper: joint refinement of hand_T_eye, base_T_target and the time offset (and optionally a linear
clock drift) by robust nonlinear least squares on the absolute poses.

Every sample of the slower stream gives a 6-D residual against the faster stream interpolated continuously at the
corresponding instant of its own clock. With the eye slower (a camera on a robot)::

    t_hand(s) = s + offset + drift * (s - s_ref)           # eye stamp s -> hand-stream time
    target_T_eye_pred(s) = inv(base_T_target) @ base_T_hand(t_hand(s)) @ hand_T_eye
    r(s) = [rotvec(R_eye(s)^T R_pred) / sigma_r,  (p_pred - p_eye(s)) / sigma_t]

and symmetrically with the hand slower. Unlike the relative-motion solvers this uses each measurement once
(no differencing, which doubles the noise and correlates residuals), interpolates only the dense stream, and
lets the offset move continuously, so it reaches sub-sample offsets. The noise levels sigma_r, sigma_t are
estimated robustly from the residuals (MAD) and the fit is repeated once with them; a Huber loss bounds the
influence of outliers (bad board detections). One-sigma uncertainties come from a robust sandwich covariance
with a HAC (Newey-West) middle over the samples in time order (:mod:`calib.uncertainty`, docs/uncertainty.md),
which holds for serially correlated and heavy-tailed residuals; the Gauss-Newton ``s^2 (J^T W J)^-1``, which
assumes white residuals, is kept as a diagnostic.

Where the eye's translation error lives. The camera's position in the target frame, ``p_eye``, carries a board
pose's tilt error times the camera-to-board distance: PnP determines the board's tilt (rotation about axes across
the optical axis) much worse than where the board is in the image, and a tilt about the board's centre moves the
camera's position in the board frame by ``distance x tilt`` (the ETH recordings: 0.35-0.9 deg of tilt at 0.8-0.9 m,
so 5-12 mm across the optical axis against 2-6 mm along it, growing with the distance, ``docs/real_data.md``).
Measured at a point of the board instead (its position in the camera frame, ``R_eye^T (q - p_eye)``) the tilt
drops out. The point ``q`` is found from the start's residuals by least squares (the point of the target frame
whose camera-frame position is best predicted), and the board-point residual replaces the camera-position one
only when it is clearly smaller (:data:`BOARD_POINT_GAIN`): eq. (17)'s noise, a perturbation about the camera
itself as a tracker or an odometry gives, keeps the camera-position residual. Opt-in (``board_point=True``): the
ETH measurements in ``docs/real_data.md`` show why it is not the default.
"""

from __future__ import annotations

import copy
import itertools
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import InsufficientMotionError, NotConvergedError
from calib.stats import mad_sigma, noise_blocks
from calib.streams import PoseStream, slow_stream_name
from calib.uncertainty import hand_frame_sigmas, sandwich_covariance
from common.timing import bridge_s
from common.units import NS_PER_S

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RefinementSpread:
    """The uncertainty of a refinement: the honest covariance and its sigmas, the white-noise diagnostic, and the
    per-sample terms a linearised refit needs.

    Attributes
    ----------
    covariance : (n, n) the honest (HAC sandwich, :mod:`calib.uncertainty`) covariance the sigmas come from, in
        the order of the result's ``parameters``.
    information : (n, n) inverse of the white-noise covariance of the parameters, Huber-weighted ``J^T J`` over
        the residual variance (all parameters, fixed ones included); input to :mod:`calib.observability`.
    sigma_offset_s, sigma_drift, sigma_rotation_rad (3,), sigma_translation_m (3,) : one-sigma uncertainties
        (rotation as a small rotation vector in the hand frame, translation in the hand frame); 0 for a parameter
        not estimated.
    white_sigma_offset_s, white_sigma_rotation_rad, white_sigma_translation_m : the Gauss-Newton sigmas that
        assume white residuals (a diagnostic: honest / white is the inflation by correlated residuals).
    hac_bandwidth_samples : HAC bandwidth in slow-stream samples; effective_samples : ``K / inflation^2``.
    scaled_jacobian, scaled_residuals : (K, 6, n) and (K, 6) per-sample Jacobian (for a right perturbation of X
        and base_T_target at the solution, then offset and drift) and residuals at the solution, both divided by
        the noise levels: what a linearised refit on a subset of the samples needs (:mod:`calib.crossval`).
    """

    covariance: FloatArray
    information: FloatArray
    sigma_offset_s: float
    sigma_drift: float
    sigma_rotation_rad: FloatArray
    sigma_translation_m: FloatArray
    white_sigma_offset_s: float
    white_sigma_rotation_rad: FloatArray
    white_sigma_translation_m: FloatArray
    hac_bandwidth_samples: int
    effective_samples: float
    scaled_jacobian: FloatArray = field(repr=False)
    scaled_residuals: FloatArray = field(repr=False)


@dataclass(frozen=True)
class RefinementResult:
    """Result of :func:`refine_jointly`.

    Attributes
    ----------
    hand_T_eye, base_T_target : (4, 4)
    time_offset_s : eye stamp t was taken at hand-stream time ``t + time_offset_s`` (at ``t = drift_ref``).
    clock_drift : relative rate error of the eye clock (0 unless estimated); 1e-6 = 1 ppm.
    drift_ref_ns : eye-clock time at which ``time_offset_s`` holds exactly when drift is estimated.
    spread : the uncertainty of the result (:class:`RefinementSpread`): its sigmas, covariance, information.
    residual_t_s : (K,) times of the residuals (slow stream, seconds since ``origin_ns``)
    rotation_residual_rad, translation_residual_m : (K,) per-sample residual magnitudes at the solution.
    inliers : (K,) samples whose scaled residual is within the Huber threshold.
    noise_rotation_rad, noise_translation_m : robust per-axis noise estimates of the slow stream.
    slow : which stream the residuals are taken on (``"eye"`` or ``"hand"``).
    parameters : names of the parameters in the order of ``spread.covariance`` and ``spread.information``
        (:func:`parameter_names`).
    fixed_translation_m : hand-frame translation components of X kept fixed (axis index -> metres).
    board_point_m : (3,) target-frame point whose camera-frame position the translation residual compares, or None
        (the camera's position in the target frame; module docstring).
    """

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    time_offset_s: float
    clock_drift: float
    drift_ref_ns: int
    spread: RefinementSpread
    origin_ns: int
    residual_t_s: FloatArray
    rotation_residual_rad: FloatArray
    translation_residual_m: FloatArray
    inliers: NDArray[np.bool_]
    noise_rotation_rad: float
    noise_translation_m: float
    slow: str
    smoothed_fast: bool
    iterations: int
    converged: bool
    parameters: tuple[str, ...] = ()
    fixed_translation_m: Mapping[int, float] | None = None
    #: the target-frame point whose camera-frame position carries the translation residual (None: the camera's
    #: position in the target frame; module docstring)
    board_point_m: FloatArray | None = None


class _FastInterpolator:
    """Pose of a dense stream at arbitrary times: SLERP + lerp inside segments that are not gaps.

    ``quat_xyzw`` (N, 4): the poses' rotations as quaternions; each segment's rotation (:func:`rotation_steps`) is
    computed from them when a query first falls in it (a long stream's queries touch a few of its segments).
    """

    def __init__(self, t_s: FloatArray, poses: FloatArray, gap_s: float, quat_xyzw: FloatArray) -> None:
        self.t = t_s
        self.poses = np.ascontiguousarray(poses)  # whole rows are gathered (a strided 3x3 gather costs 5x more)
        self.quat = quat_xyzw
        self._delta = np.empty((max(len(t_s) - 1, 0), 3))
        self._known = np.zeros(len(self._delta), dtype=bool)
        self.seg_ok = np.diff(t_s) <= gap_s

    def delta(self, idx: NDArray[np.intp]) -> FloatArray:
        """(K, 3) rotation vectors of the segments ``idx`` (the body rotation from sample ``i`` to ``i + 1``)."""
        new = idx[~self._known[idx]]
        if len(new):
            new = np.unique(new)
            self._delta[new] = se3.rotvec_from_quat(se3.quat_conj_mul(self.quat[new], self.quat[new + 1]))
            self._known[new] = True
        return self._delta[idx]

    def covered(self, q: FloatArray, margin_s: float) -> NDArray[np.bool_]:
        """Queries whose whole ``+-margin_s`` neighbourhood lies in segments that are not gaps."""
        ok = (q - margin_s >= self.t[0]) & (q + margin_s <= self.t[-1])
        bad_starts = self.t[:-1][~self.seg_ok]
        bad_ends = self.t[1:][~self.seg_ok]
        if len(bad_starts):
            # A query is spoiled when a gap segment overlaps [q - margin, q + margin].
            k = np.searchsorted(bad_starts, q + margin_s, side="right") - 1
            hit = (k >= 0) & (bad_ends[np.clip(k, 0, None)] > q - margin_s)
            ok &= ~hit
        return ok

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """At times ``q`` (clamped to the stream's span): rotations (K, 3, 3), positions (K, 3), body angular
        velocities (K, 3) and linear velocities (K, 3) of the interpolating segments."""
        idx = np.clip(np.searchsorted(self.t, q, side="right") - 1, 0, len(self.t) - 2)
        dt = self.t[idx + 1] - self.t[idx]
        frac = np.clip((q - self.t[idx]) / dt, 0.0, 1.0)
        start, end = np.take(self.poses, idx, axis=0), np.take(self.poses, idx + 1, axis=0)
        rot0 = np.ascontiguousarray(start[:, :3, :3])
        delta = self.delta(idx)
        rot = rot0 @ Rotation.from_rotvec(delta * frac[:, None]).as_matrix()
        step = end[:, :3, 3] - start[:, :3, 3]
        pos = start[:, :3, 3] + frac[:, None] * step
        return rot, pos, delta / dt[:, None], step / dt[:, None]


def rotation_steps(poses: FloatArray, quat_xyzw: FloatArray | None = None) -> FloatArray:
    """(N-1, 3) rotation vectors of ``R_k^T R_k+1``, the body rotation from each sample to the next, from the
    rotations' quaternions ``quat_xyzw`` (N, 4) (computed here unless given; no stacked 3x3 products)."""
    quat = se3.quat_from_matrix(poses[:, :3, :3]) if quat_xyzw is None else quat_xyzw
    return se3.rotvec_from_quat(se3.quat_conj_mul(quat[:-1], quat[1:]))


def stream_noise(poses: FloatArray, quat_xyzw: FloatArray | None = None) -> tuple[float, float]:
    """Per-axis noise of a densely sampled trajectory from its second differences (rad, translation units).

    For white noise of std s on smooth motion, the second difference has std ``s * sqrt(6)``; the MAD keeps the
    estimate robust to the motion's own curvature and to outliers. A stream longer than
    :data:`calib.stats.NOISE_SAMPLES` is measured on blocks of consecutive samples spread over it
    (:func:`calib.stats.noise_blocks`). ``quat_xyzw``: the rotations' quaternions when the caller has them.
    """
    index = noise_blocks(len(poses))
    blocks = poses[None] if index is None else poses[index]
    quat = (
        se3.quat_from_matrix(blocks[..., :3, :3]) if quat_xyzw is None else quat_xyzw[None if index is None else index]
    )
    quat = quat.reshape(len(blocks), -1, 4)
    rv_all = se3.rotvec_from_quat(se3.quat_conj_mul(quat[:, :-1], quat[:, 1:]))  # rotation_steps, per block
    d2_rot = (rv_all[:, 1:] - rv_all[:, :-1]).reshape(-1, 3)
    pos = blocks[..., :3, 3]
    d2_pos = (pos[:, 2:] - 2 * pos[:, 1:-1] + pos[:, :-2]).reshape(-1, 3)
    return mad_sigma(d2_rot) / np.sqrt(6.0), mad_sigma(d2_pos) / np.sqrt(6.0)


def smooth_poses(t_s: FloatArray, poses: FloatArray, window_s: float = 0.15, gap_s: float | None = None) -> FloatArray:
    """Savitzky-Golay smoothing (cubic, ``window_s`` wide) of a pose trajectory, segment by segment between gaps.

    Rotations are smoothed as rotation vectors relative to the segment's middle pose, which is accurate for the
    moderate rotations of one calibration segment; translations directly. Used on a noisy *fast* stream before it
    is interpolated continuously, where raw SLERP between noisy samples would make the residual's dependence on
    the time offset rough.
    """
    rate = 1.0 / np.median(np.diff(t_s))
    window = max(5, round(window_s * rate) | 1)
    if gap_s is None:
        gap_s = bridge_s(rate)
    out = poses.copy()
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(t_s) > gap_s) + 1, [len(t_s)]])
    for a, b in itertools.pairwise(bounds):
        if b - a < window:
            continue
        ref = poses[(a + b) // 2, :3, :3]
        rv = se3.rotvec_from_matrix(ref.T @ poses[a:b, :3, :3])
        rv_s = savgol_filter(rv, window, 3, axis=0)
        out[a:b, :3, :3] = ref @ Rotation.from_rotvec(rv_s).as_matrix()
        out[a:b, :3, 3] = savgol_filter(poses[a:b, :3, 3], window, 3, axis=0)
    return out


def interpolation_gap_s(rate_hz: float) -> float:
    """Longest hole a dense stream is interpolated across: ``common.timing.BRIDGE_PERIODS`` sample periods, but
    at least 25 ms.

    Linear interpolation over a hole of h seconds errs by about ``alpha h^2 / 8`` for an angular acceleration
    alpha: below 1e-4 rad for h = 25 ms at 1 rad/s^2, far below camera noise, so a few lost 500 Hz packets need
    not cost the camera frames around them.
    """
    return max(bridge_s(rate_hz), 0.025)


#: a fast stream noisier than this (rad, m per axis) is smoothed before it is interpolated
SMOOTH_ABOVE_NOISE = (2e-4, 5e-5)
#: a weak prior (one sigma: 1 m, 1 rad, 1 s in parameter units) holds directions the motion does not determine
#: where they start instead of letting the solver wander along them; against the data's 1e8 or so it is nothing
PRIOR_SIGMA = 1.0
#: the size of a parameter change the solver's first trust region allows (m, rad, s): about the start's errors
PARAMETER_SCALE = 0.01
DRIFT_SCALE = 1e-4
#: the fits stop when an iteration lowers the robust cost by less than this fraction of it: the cost is about half
#: the number of residual values and k sigmas from the optimum add k^2 / 2 to it, so 1e-10 stops within 0.004 sigma
#: of the optimum at a million residual values (a Gauss-Newton step before that lands far closer); 1e-12 took one more
#: iteration that moved nothing
FIT_FTOL = 1e-10
#: the refinement's first fit (which finds the start and the noise levels of the second, on every sample) runs on at
#: most this many residual samples, evenly spread (:func:`_fit`)
START_FIT_SAMPLES = 4000
#: the board-point translation residual is used when its robust noise is below this fraction of the camera-position
#: residual's (module docstring); eq. (17) noise gives 1.35-1.6 (simulation, 500 Hz / 30 Hz), the ETH recordings
#: 0.35-0.55
BOARD_POINT_GAIN = 0.7


def refine_jointly(
    hand: PoseStream,
    eye: PoseStream,
    hand_T_eye: FloatArray,
    base_T_target: FloatArray,
    time_offset_s: float,
    *,
    estimate_offset: bool = True,
    estimate_drift: bool = False,
    slow: Literal["eye", "hand"] | None = None,
    huber_sigmas: float = 3.0,
    smooth_fast: bool | None = None,
    max_samples: int = 20000,
    max_offset_change_s: float = 0.05,
    coverage_margin_s: float = 0.01,
    jacobian: Literal["analytic", "numeric"] = "analytic",
    fixed_translation_m: Mapping[int, float] | None = None,
    board_point: bool = False,
) -> RefinementResult:
    """Refine X, base_T_target and the time offset jointly; see the module docstring.

    Parameters
    ----------
    hand, eye : the two streams on their own clocks (hand: ``base_T_hand``, eye: ``target_T_eye``).
    hand_T_eye, base_T_target, time_offset_s : initial values (from CHESS).
    estimate_offset : False keeps the offset fixed (the "solver fed the true offset" reference).
    estimate_drift : also estimate a linear clock drift of the eye clock relative to the hand clock.
    slow : stream whose samples carry the residuals; default :func:`calib.streams.slow_stream_name`.
    huber_sigmas : Huber threshold in units of the estimated noise.
    max_samples : evenly thin the slow stream to at most this many residual samples (speed on long recordings).
    max_offset_change_s : the refinement may move the offset at most this far from ``time_offset_s`` (else the
        start was outside its basin: :class:`NotConvergedError`).
    coverage_margin_s : the fast stream must cover each residual instant, gap-free, within this margin (kept
        fixed during the fit so the residual set does not change).
    jacobian : ``"numeric"`` uses finite differences instead of the analytic first-order Jacobian (for checks).
    smooth_fast : smooth the fast stream (:func:`smooth_poses`) before interpolating it; default: when its
        noise (:func:`stream_noise`) exceeds :data:`SMOOTH_ABOVE_NOISE`.
    fixed_translation_m : translation components of X in the hand frame to keep at known values (axis 0-2 ->
        metres), e.g. ``{2: 0.05}`` for a known mounting height that planar motion cannot determine.
    board_point : with the eye slower, test the translation residual at a board point (module docstring) and fit
        again with it when it is clearly smaller. Off by default: on the ETH recordings it halves the residuals and
        brings the parts of a recording closer in mm and deg, but its sigma shrinks more than the parts' differences
        (``docs/real_data.md``).
    """
    if slow is None:
        slow = slow_stream_name(hand, eye)
    fast_stream, slow_stream = (hand, eye) if slow == "eye" else (eye, hand)
    origin_ns = int(hand.t_ns[0])
    interp, smoothed = _fast_interpolator(fast_stream, origin_ns, smooth_fast)
    slow_t_all = slow_stream.t_s(origin_ns)
    drift_ref_ns = int(np.median(eye.t_ns))
    clock = _ClockMap(slow, (drift_ref_ns - origin_ns) / NS_PER_S)
    ok = interp.covered(clock.fast_times(slow_t_all, time_offset_s, 0.0), coverage_margin_s)
    index = np.flatnonzero(ok)
    if len(index) > max_samples:
        index = index[np.linspace(0, len(index) - 1, max_samples).round().astype(int)]
    if len(index) < 10:
        raise InsufficientMotionError(
            f"only {len(index)} {slow} samples overlap the {'hand' if slow == 'eye' else 'eye'} stream "
            f"at offset {time_offset_s * 1e3:.1f} ms (need 10)"
        )
    x0 = se3.as_poses(hand_T_eye).copy()
    fixed = dict(fixed_translation_m or {})
    for axis, value in fixed.items():
        x0[axis, 3] = value
    model = _JointModel(
        interp, clock, slow_t_all[index], slow_stream.poses[index], x0, se3.as_poses(base_T_target), fixed,
        time_offset_s, estimate_offset, estimate_drift,
    )  # fmt: skip
    free = _free_basis(model.n_par, x0[:3, :3], sorted(fixed))  # parameters = free @ q
    fit = _fit(model, free, huber_sigmas, jacobian)
    point = find_board_point(model, fit.p) if board_point and slow == "eye" and fit.success else None
    if point is not None:  # fit again with the translation residual at the board point (module docstring)
        model.use_board_point(point)
        q0 = np.asarray(np.linalg.lstsq(free, fit.p, rcond=None)[0], dtype=np.float64)
        fit = _fit(model, free, huber_sigmas, jacobian, q0)
    if not fit.success:
        raise NotConvergedError(f"joint refinement did not converge: {fit.message}")
    x, y, offset, drift = model.unpack(fit.p)
    if estimate_offset and abs(offset - time_offset_s) > max_offset_change_s:
        raise NotConvergedError(
            f"joint refinement moved the offset by {(offset - time_offset_s) * 1e3:.1f} ms "
            f"(more than {max_offset_change_s * 1e3:.0f} ms): the initial offset was not in its basin"
        )
    spread, per_sample = _spread(model, free, fit, huber_sigmas, x)
    return RefinementResult(
        hand_T_eye=x,
        base_T_target=y,
        time_offset_s=float(offset),
        clock_drift=float(drift),
        drift_ref_ns=drift_ref_ns,
        spread=spread,
        origin_ns=origin_ns,
        residual_t_s=model.slow_t,
        rotation_residual_rad=np.linalg.norm(fit.rot_err, axis=1),
        translation_residual_m=np.linalg.norm(fit.pos_err, axis=1),
        inliers=per_sample <= huber_sigmas * np.sqrt(3.0),
        noise_rotation_rad=fit.sig_r,
        noise_translation_m=fit.sig_t,
        slow=slow,
        smoothed_fast=smoothed,
        iterations=fit.nfev,
        converged=fit.success,
        parameters=parameter_names(estimate_offset, estimate_drift),
        fixed_translation_m=fixed or None,
        board_point_m=model.board_point,
    )


def find_board_point(model: _JointModel, p: FloatArray) -> FloatArray | None:
    """The target-frame point whose camera-frame position the fit ``p`` (of the camera-position residual)
    predicts best (least squares over the samples within 3 robust sigmas), when its residual's robust noise is under
    :data:`BOARD_POINT_GAIN` times the camera-position residual's; else None (module docstring)."""
    _, pos_err, _ = model(p, False)
    x, y, offset, drift = model.unpack(p)
    rot_f, pos_f, _, _ = model.interp(model.clock.fast_times(model.slow_t, offset, drift))
    rot_p = y[:3, :3].T @ rot_f @ x[:3, :3]
    pos_p = (np.einsum("kij,j->ki", rot_f, x[:3, 3]) + pos_f - y[:3, 3]) @ y[:3, :3]
    rp_t, rm_t = np.swapaxes(rot_p, 1, 2), model.slow_rot_t
    a = rp_t - rm_t  # c_p - c_m = (R_p^T - R_m^T) q - R_p^T p_p + R_m^T p_m
    b = np.einsum("kij,kj->ki", rm_t, model.slow_pos) - np.einsum("kij,kj->ki", rp_t, pos_p)
    old = mad_sigma(pos_err)
    norms = np.linalg.norm(pos_err, axis=1)
    keep = norms <= np.median(norms) + 3.0 * 1.4826 * np.median(np.abs(norms - np.median(norms)))
    if keep.sum() < 20 or not np.isfinite(old) or old <= 0:
        return None
    q = np.linalg.lstsq(a[keep].reshape(-1, 3), -b[keep].ravel(), rcond=None)[0]
    new = mad_sigma(np.einsum("kij,j->ki", a, q) + b)
    log.debug("board point %s: translation noise %.3g -> %.3g", np.round(q, 4), old, new)
    return q if new < BOARD_POINT_GAIN * old else None


def _fast_interpolator(
    fast_stream: PoseStream, origin_ns: int, smooth_fast: bool | None
) -> tuple[_FastInterpolator, bool]:
    """The dense stream's continuous interpolation, smoothed first when asked (or, by default, when noisy)."""
    fast_t = fast_stream.t_s(origin_ns)
    fast_poses = np.asarray(fast_stream.poses)
    quat = fast_stream.quat_xyzw
    if smooth_fast is None:
        noise_r, noise_t = stream_noise(fast_poses, quat)
        smooth_fast = noise_r > SMOOTH_ABOVE_NOISE[0] or noise_t > SMOOTH_ABOVE_NOISE[1]
        log.debug("fast stream noise %.2e rad, %.2e m: smoothing %s", noise_r, noise_t, smooth_fast)
    if smooth_fast:
        fast_poses = smooth_poses(fast_t, fast_poses)
        quat = se3.quat_from_matrix(fast_poses[:, :3, :3])
    gap_s = interpolation_gap_s(fast_stream.rate_hz)
    return _FastInterpolator(fast_t, fast_poses, gap_s, quat), bool(smooth_fast)


@dataclass(frozen=True)
class _ClockMap:
    """Slow-stream time -> fast-stream time for an offset and a linear drift of the eye clock (seconds since the
    hand stream's first sample; ``drift_ref_s`` is where the offset holds exactly)."""

    slow: str
    drift_ref_s: float

    def fast_times(self, slow_t: FloatArray, offset: float, drift: float) -> FloatArray:
        if self.slow == "eye":  # eye stamp s -> hand time
            return slow_t + offset + drift * (slow_t - self.drift_ref_s)
        # hand time t -> eye stamp s solving t = s + offset + drift (s - s_ref)
        return (slow_t - offset + drift * self.drift_ref_s) / (1.0 + drift)


class _JointModel:
    """The residuals of the module docstring and their first-order Jacobian, as functions of the parameters
    ``p = (xi_X (6), xi_Y (6)[, offset][, drift])`` around the start ``x0``, ``y0``, ``time_offset_s``."""

    def __init__(
        self,
        interp: _FastInterpolator,
        clock: _ClockMap,
        slow_t: FloatArray,
        slow_poses: FloatArray,
        x0: FloatArray,
        y0: FloatArray,
        fixed: dict[int, float],
        time_offset_s: float,
        estimate_offset: bool,
        estimate_drift: bool,
    ) -> None:
        self.interp, self.clock, self.slow = interp, clock, clock.slow
        self.slow_t = slow_t
        self.slow_rot_t = np.swapaxes(slow_poses[:, :3, :3], 1, 2)
        self.slow_pos = slow_poses[:, :3, 3]
        self.x0, self.y0, self.fixed = x0, y0, fixed
        self.time_offset_s = time_offset_s
        self.estimate_offset, self.estimate_drift = estimate_offset, estimate_drift
        self.n_par = 12 + int(estimate_offset) + int(estimate_drift)
        self.board_point: FloatArray | None = None
        self.slow_board: FloatArray | None = None

    def subset(self, index: NDArray[np.int64]) -> _JointModel:
        """The same model on the samples ``index`` only (the same interpolator, start and board point)."""
        sub = copy.copy(self)
        sub.slow_t, sub.slow_rot_t, sub.slow_pos = self.slow_t[index], self.slow_rot_t[index], self.slow_pos[index]
        sub.slow_board = None if self.slow_board is None else self.slow_board[index]
        return sub

    def use_board_point(self, q: FloatArray | None) -> None:
        """Compare the eye's translation at the target-frame point ``q`` (camera frame) from now on (None: the
        camera's position in the target frame)."""
        if q is None:
            self.board_point = self.slow_board = None
            return
        self.board_point = np.asarray(q, dtype=np.float64)
        self.slow_board = np.einsum("kij,kj->ki", self.slow_rot_t, self.board_point - self.slow_pos)

    def unpack(self, p: FloatArray) -> tuple[FloatArray, FloatArray, float, float]:
        steps = se3.exp(p[0:12].reshape(2, 6))  # both twists in one call (its overhead is most of its cost)
        x = self.x0 @ steps[0]
        for axis, value in self.fixed.items():  # exact, whatever the rotation does
            x[axis, 3] = value
        y = self.y0 @ steps[1]
        offset = self.time_offset_s + (p[12] if self.estimate_offset else 0.0)
        drift = p[self.n_par - 1] if self.estimate_drift else 0.0
        return x, y, offset, drift

    def __call__(self, p: FloatArray, with_jac: bool) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """Rotation residuals (K, 3), position residuals (K, 3) and, if asked, their Jacobian (K, 6, n)."""
        rot_err, pos_err, blocks = self._evaluate(p, with_jac)
        return rot_err, pos_err, None if blocks is None else np.concatenate([blocks[0], blocks[1]], axis=1)

    def _evaluate(self, p: FloatArray, with_jac: bool) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """:meth:`__call__` with the Jacobian as (2, K, 3, n) blocks: the rotation rows, then the position rows
        (the layout the solver's stacked rows take, so that :meth:`scaled_jac` copies nothing)."""
        x, y, offset, drift = self.unpack(p)
        rot_f, pos_f, omega_f, vel_f = self.interp(self.clock.fast_times(self.slow_t, offset, drift))
        rx, px, ry, py = x[:3, :3], x[:3, 3], y[:3, :3], y[:3, 3]
        if self.slow == "eye":  # predicted target_T_eye = inv(Y) @ H(t) @ X
            rot_p = ry.T @ rot_f @ rx
            pos_p = (np.einsum("kij,j->ki", rot_f, px) + pos_f - py) @ ry
        else:  # predicted base_T_hand = Y @ E(s) @ inv(X)
            p_xi = -rx.T @ px
            q_e = np.einsum("kij,j->ki", rot_f, p_xi) + pos_f
            rot_p = ry @ rot_f @ rx.T
            pos_p = q_e @ ry.T + py
        rot_err = se3.rotvec_from_matrix(self.slow_rot_t @ rot_p)
        q, c_m = self.board_point, self.slow_board
        board = q is not None and c_m is not None and self.slow == "eye"
        if q is not None and c_m is not None and self.slow == "eye":
            c_p = np.einsum("kji,kj->ki", rot_p, q - pos_p)  # R_p^T (q - p_p)
            pos_err = c_p - c_m
        else:
            pos_err = pos_p - self.slow_pos
        if not with_jac:
            return rot_err, pos_err, None
        # First-order Jacobian (the residual rotations are small, so d rotvec(E exp(phi)) ~ phi).
        k = len(self.slow_t)
        blocks = np.zeros((2, k, 3, self.n_par))
        jac_rot, jac_pos = blocks[0], blocks[1]  # rows 0:3 and 3:6 of each sample
        eye3 = np.broadcast_to(np.eye(3), (k, 3, 3))
        if self.slow == "eye":
            jac_rot[:, :, 3:6] = eye3  # X rotation
            jac_pos[:, :, 0:3] = rot_p  # X translation
            jac_rot[:, :, 9:12] = -np.swapaxes(rot_p, 1, 2)  # Y rotation
            jac_pos[:, :, 6:9] = -eye3  # Y translation
            jac_pos[:, :, 9:12] = se3.hat(pos_p)
            d_rot = omega_f @ rx  # = R_X^T omega, per row
            d_pos = (np.einsum("kij,kj->ki", rot_f, np.cross(omega_f, px)) + vel_f) @ ry
            dt_doffset = np.ones(k)
            dt_ddrift = self.slow_t - self.clock.drift_ref_s
        else:
            m = rot_f @ rx.T
            jac_rot[:, :, 9:12] = np.swapaxes(m, 1, 2)  # Y rotation
            jac_pos[:, :, 6:9] = ry  # Y translation
            jac_pos[:, :, 9:12] = -ry @ se3.hat(q_e)
            jac_rot[:, :, 3:6] = -rx  # X rotation
            jac_pos[:, :, 3:6] = ry @ rot_f @ se3.hat(p_xi)
            jac_pos[:, :, 0:3] = -ry @ rot_f  # X translation
            d_rot = omega_f @ rx.T  # = R_X omega
            d_pos = (np.einsum("kij,kj->ki", rot_f, np.cross(omega_f, p_xi)) + vel_f) @ ry.T
            s_now = self.clock.fast_times(self.slow_t, offset, drift)
            dt_doffset = np.full(k, -1.0 / (1.0 + drift))
            dt_ddrift = (self.clock.drift_ref_s - s_now) / (1.0 + drift)
        if self.estimate_offset:
            jac_rot[:, :, 12] = d_rot * dt_doffset[:, None]
            jac_pos[:, :, 12] = d_pos * dt_doffset[:, None]
        if self.estimate_drift:
            jac_rot[:, :, self.n_par - 1] = d_rot * dt_ddrift[:, None]
            jac_pos[:, :, self.n_par - 1] = d_pos * dt_ddrift[:, None]
        if board:  # c_p = R_p^T (q - p_p): d c_p = [c_p]x d(rot) - R_p^T d(p_p)
            blocks[1] = se3.hat(c_p) @ jac_rot - np.swapaxes(rot_p, 1, 2) @ jac_pos
        return rot_err, pos_err, blocks

    def spread_terms(self, p: FloatArray, sig_r: float, sig_t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`scaled`, the Jacobian of :meth:`__call__` (K, 6, n) and :meth:`scaled_jac` at ``p``, from one
        evaluation (the same values)."""
        rot_err, pos_err, blocks = self._evaluate(p, True)
        if blocks is None:  # pragma: no cover - the model always returns it when asked
            raise RuntimeError("model returned no Jacobian")
        jac = np.concatenate([blocks[0], blocks[1]], axis=1)
        rows = blocks.reshape(2, -1, self.n_par)
        rows[0] /= sig_r
        rows[1] /= sig_t
        final = np.concatenate([(rot_err / sig_r).ravel(), (pos_err / sig_t).ravel()])
        return final, jac, rows.reshape(-1, self.n_par)

    def scaled(self, p: FloatArray, sig_r: float, sig_t: float) -> FloatArray:
        rot_err, pos_err, _ = self._evaluate(p, False)
        return np.concatenate([(rot_err / sig_r).ravel(), (pos_err / sig_t).ravel()])

    def scaled_jac(self, p: FloatArray, sig_r: float, sig_t: float) -> FloatArray:
        blocks = self._evaluate(p, True)[2]
        if blocks is None:  # pragma: no cover - the model always returns it when asked
            raise RuntimeError("model returned no Jacobian")
        rows = blocks.reshape(2, -1, self.n_par)  # the rotation rows of every sample, then the position rows
        rows[0] /= sig_r
        rows[1] /= sig_t
        return rows.reshape(-1, self.n_par)


@dataclass(frozen=True)
class _Fit:
    """The robust fit: parameters, residuals there, the noise levels they give, and the solver's report."""

    p: FloatArray
    rot_err: FloatArray
    pos_err: FloatArray
    sig_r: float
    sig_t: float
    nfev: int
    success: bool
    message: str


def _fit(
    model: _JointModel, free: FloatArray, huber_sigmas: float, jacobian: str, q0: FloatArray | None = None
) -> _Fit:
    """Huber least squares on the free parameters q (p = free @ q, from ``q0`` or 0) with the weak prior rows
    appended: fit, re-estimate the noise levels from the residuals (MAD), fit again.

    With more than :data:`START_FIT_SAMPLES` samples the first fit runs on that many of them, evenly spread: it
    only finds the start and the noise levels of the second, which runs on every sample (and takes a few
    iterations from there, where the first takes ten or more from CHESS's start)."""
    n_free = free.shape[1]
    # nothing fixed: the parameters are the free ones (a product with the identity is exact, but costs a pass over
    # the (6K, n) Jacobian per evaluation)
    identity = free.shape[0] == n_free and bool(np.array_equal(free, np.eye(n_free)))

    def solver_fun(q: FloatArray, m: _JointModel, sig_r: float, sig_t: float) -> FloatArray:
        return np.concatenate([m.scaled(q if identity else free @ q, sig_r, sig_t), q / PRIOR_SIGMA])

    def solver_jac(q: FloatArray, m: _JointModel, sig_r: float, sig_t: float) -> FloatArray:
        jac = m.scaled_jac(q if identity else free @ q, sig_r, sig_t)
        return np.concatenate([jac if identity else jac @ free, np.eye(n_free) / PRIOR_SIGMA])

    k = len(model.slow_t)
    start = model
    if k > START_FIT_SAMPLES:
        start = model.subset(np.linspace(0, k - 1, START_FIT_SAMPLES).round().astype(np.int64))
    q = np.zeros(n_free) if q0 is None else np.asarray(q0, dtype=np.float64)
    p = free @ q
    rot_err, pos_err, _ = model(p, False)
    sig_r, sig_t = max(mad_sigma(rot_err), 1e-6), max(mad_sigma(pos_err), 1e-7)
    nfev = 0
    success = False
    message = ""
    jac: Any = solver_jac if jacobian == "analytic" else "2-point"
    x_scale = np.full(n_free, PARAMETER_SCALE)
    if model.estimate_drift:
        x_scale[-1] = DRIFT_SCALE
    for m in (start, model):  # fit, re-estimate the noise levels (on every sample), fit again
        result = least_squares(
            solver_fun, q, jac=jac, args=(m, sig_r, sig_t), method="trf", loss="huber", f_scale=huber_sigmas,
            x_scale=x_scale, xtol=1e-10, ftol=FIT_FTOL, gtol=1e-10, max_nfev=100,
        )  # fmt: skip
        q, nfev, success, message = result.x, nfev + int(result.nfev), bool(result.success), str(result.message)
        p = free @ q
        rot_err, pos_err, _ = model(p, False)
        sig_r, sig_t = max(mad_sigma(rot_err), 1e-6), max(mad_sigma(pos_err), 1e-7)
    return _Fit(p, rot_err, pos_err, sig_r, sig_t, nfev, success, message)


def _spread(
    model: _JointModel, free: FloatArray, fit: _Fit, huber_sigmas: float, x: FloatArray
) -> tuple[RefinementSpread, FloatArray]:
    """Covariance of the parameters at the fit (:mod:`calib.uncertainty`), sigmas of X along the hand axes; and
    per sample (K,) the larger of its scaled rotation and translation residual norms (the inlier test's)."""
    p, sig_r, sig_t = fit.p, fit.sig_r, fit.sig_t
    final, jac, rows = model.spread_terms(p, sig_r, sig_t)
    scaled_j, scaled_r = _scaled_per_sample(jac, final, sig_r, sig_t)
    # the honest covariance on the free parameters (p = free @ q), mapped back to all of them
    est = sandwich_covariance(scaled_j @ free, scaled_r, huber_sigmas)
    cov = free @ est.covariance @ free.T
    white_cov = free @ est.white_covariance @ free.T
    information = _information(rows, final, huber_sigmas)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sd_white = np.sqrt(np.clip(np.diag(white_cov), 0.0, None))
    k = 12
    # X = X0 exp(xi): the twist is in the hand_T_eye's eye frame; the spread is given in the hand frame.
    sigma_rot, sigma_trans = hand_frame_sigmas(cov, x[:3, :3])
    white_rot, white_trans = hand_frame_sigmas(white_cov, x[:3, :3])
    spread = RefinementSpread(
        covariance=cov,
        information=information,
        sigma_offset_s=float(sd[k]) if model.estimate_offset else 0.0,
        sigma_drift=float(sd[k + int(model.estimate_offset)]) if model.estimate_drift else 0.0,
        sigma_rotation_rad=sigma_rot,
        sigma_translation_m=sigma_trans,
        white_sigma_offset_s=float(sd_white[k]) if model.estimate_offset else 0.0,
        white_sigma_rotation_rad=white_rot,
        white_sigma_translation_m=white_trans,
        hac_bandwidth_samples=est.bandwidth_samples,
        effective_samples=est.effective_samples,
        scaled_jacobian=scaled_j,
        scaled_residuals=scaled_r,
    )
    return spread, np.sqrt((final.reshape(2, -1, 3) ** 2).sum(axis=2)).max(axis=0)


def parameter_names(estimate_offset: bool, estimate_drift: bool) -> tuple[str, ...]:
    """Order of the refinement's parameters (rows of ``covariance`` and ``information``).

    ``X = hand_T_eye0 @ exp(xi_X)`` and ``Y = base_T_target0 @ exp(xi_Y)``, twists ``(v, omega)`` in the eye and
    the target frame (m, rad); then the offset (s) and the drift (dimensionless) when estimated.
    """
    names = [f"hand_T_eye.{c}" for c in ("vx", "vy", "vz", "wx", "wy", "wz")]
    names += [f"base_T_target.{c}" for c in ("vx", "vy", "vz", "wx", "wy", "wz")]
    return (*names, *(["time_offset_s"] if estimate_offset else []), *(["clock_drift"] if estimate_drift else []))


def _scaled_per_sample(
    jac: FloatArray | None, final: FloatArray, sig_r: float, sig_t: float
) -> tuple[FloatArray, FloatArray]:
    """The (K, 6, n) Jacobian and (K, 6) residuals per sample, divided by the noise levels (rotation first)."""
    if jac is None:  # pragma: no cover - model always returns it when asked
        raise RuntimeError("model returned no Jacobian")
    scale = np.array([sig_r] * 3 + [sig_t] * 3)
    residuals = final.reshape(2, -1, 3).transpose(1, 0, 2).reshape(-1, 6)
    return jac / scale[None, :, None], residuals


def _free_basis(n_par: int, rot_x: FloatArray, fixed_axes: list[int]) -> FloatArray:
    """(n_par, n_free): the parameter directions left free when hand-frame translation axes of X are fixed.

    X's translation parameter v lives in X's eye frame (X = X0 exp(v, omega)) and moves the hand-frame translation
    by ``R_X v``; the free directions of v are those orthogonal to ``R_X^T e_axis`` for every fixed axis.
    """
    if not fixed_axes:
        return np.eye(n_par)
    blocked = rot_x.T[:, fixed_axes]  # (3, m) columns R_X^T e_axis
    u, _, _ = np.linalg.svd(blocked, full_matrices=True)
    keep = u[:, len(fixed_axes) :]  # orthonormal complement
    basis = np.zeros((n_par, n_par - len(fixed_axes)))
    basis[0:3, 0 : keep.shape[1]] = keep
    basis[3:, keep.shape[1] :] = np.eye(n_par - 3)
    return basis


def _information(jac: FloatArray, residuals: FloatArray, huber: float) -> FloatArray:
    """Huber-weighted ``J^T W J`` over the inliers' residual variance: the inverse white-noise covariance."""
    weights = np.minimum(1.0, huber / np.maximum(np.abs(residuals), 1e-300))
    jw = jac * np.sqrt(weights)[:, None]
    dof = max(len(residuals) - jac.shape[1], 1)
    s2 = max(float(np.sum(weights * residuals**2) / dof), 1e-300)
    return np.asarray(jw.T @ jw / s2, dtype=np.float64)


class _GivenMotion:
    """A hand motion known at the eye instants themselves (poses and velocities), in the interpolator's form."""

    def __init__(self, rot: FloatArray, pos: FloatArray, omega_body: FloatArray, vel: FloatArray) -> None:
        self.values = (rot, pos, omega_body, vel)

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return self.values


def motion_jacobian(
    base_T_hands: FloatArray,
    omega_body: FloatArray,
    velocity: FloatArray,
    hand_T_eye: FloatArray,
    base_T_target: FloatArray,
    *,
    estimate_offset: bool = True,
) -> FloatArray:
    """The joint refinement's Jacobian (K, 6, n) for a hand motion known at K eye instants, noise-free.

    The same rows :func:`refine_jointly` fits and takes its information from (eye samples carry the residuals;
    parameters as :func:`parameter_names`, without the drift), at the true X and Y. For predicting what a
    planned motion will determine: ``base_T_hands`` (K, 4, 4), ``omega_body`` (K, 3) the hand's body angular
    velocity (rad/s), ``velocity`` (K, 3) its origin's velocity in the base frame (m/s).
    """
    x, y = se3.as_poses(hand_T_eye), se3.as_poses(base_T_target)
    k = len(base_T_hands)
    eye_poses = se3.inv(y) @ base_T_hands @ x
    motion = _GivenMotion(base_T_hands[:, :3, :3], base_T_hands[:, :3, 3], omega_body, velocity)
    interp: Any = motion  # an interpolator in all but name: it is only called at the eye instants
    model = _JointModel(interp, _ClockMap("eye", 0.0), np.zeros(k), eye_poses, x, y, {}, 0.0, estimate_offset, False)
    jac = model(np.zeros(model.n_par), True)[2]
    if jac is None:  # pragma: no cover - the model always returns it when asked
        raise RuntimeError("model returned no Jacobian")
    return jac
