"""Corner-level joint refinement: hand_T_eye, base_T_target, the time offset, optionally the rolling shutter's
line delay and the intrinsics, from the reprojection error of every detected board corner.

The pose-level refinement (:mod:`calib.refine`) fits one PnP pose per frame. A PnP pose hides what went into it:
all corners of a frame are taken at one instant, which a rolling shutter breaks (row r is exposed
``r * line_delay`` after row 0, 15-30 ms over a 720p frame), and its error depends on the pose (few corners, an
oblique view) in ways a 6-D residual with one noise level cannot weigh. Here each corner ``j`` of frame ``k``,
seen at pixel ``u_kj`` in image row ``v_kj``, was captured at hand-stream time::

    t_kj = s_k + offset + line_delay * (v_kj - row_ref)          # s_k: the frame's stamp (of row ``row_ref``)

and is predicted through the chain (eye-in-hand; eye-to-hand in the pipeline's solver form, :mod:`calib.setups`)::

    p_cam = inv(X) @ inv(base_T_hand(t_kj)) @ base_T_target @ p_board       # the hand stream interpolated
    u_pred = K distort(p_cam / z)                                           # plumb_bob (k1, k2, p1, p2, k3)

The residuals ``u_pred - u_kj`` (pixels) are divided by the detection noise (MAD of the residuals, re-estimated
once), and minimised with a Huber loss (:data:`HUBER_SIGMAS`) by ``scipy.optimize.least_squares`` with the
analytic first-order Jacobian. The parameters are global (a dozen or so), so the Jacobian is dense and thin
(2 x corners rows): no sparse structure is needed for the chain alone.

Uncertainty as in the pose-level refinement (docs/uncertainty.md): the frames are the samples (each frame's
corners share its detection and motion errors), the robust sandwich with a HAC middle over frames in time order,
floored by the block sandwich (:func:`calib.uncertainty.sandwich_covariance`). The result carries a
:class:`calib.refine.RefinementResult` whose parameters start with the same X, base_T_target and offset, so
:mod:`calib.crossval` and :mod:`calib.observability` take it unchanged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from calib import se3
from calib.detection_bias import DETECTION_BIAS_FLOOR_PX
from calib.errors import CalibrationError, InsufficientMotionError, NotConvergedError
from calib.refine import (  # the pose-level refinement's interpolation, prior and free basis, shared on purpose
    PRIOR_SIGMA,
    RefinementResult,
    RefinementSpread,
    _fast_interpolator,
    _free_basis,
    parameter_names,
)
from calib.stats import mad_sigma, weighted_gram
from calib.streams import PoseStream
from calib.uncertainty import hand_frame_sigmas, observed_residuals, sandwich_covariance
from common.units import NS_PER_S

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: Huber threshold on each scaled pixel residual (in noise sigmas), as the pose-level refinement's
HUBER_SIGMAS = 3.0
#: a frame needs this many corners to take part (fewer: its corners say little and a PnP pose would be refused)
MIN_CORNERS_PER_FRAME = 4
#: the refinement needs at least this many frames
MIN_FRAMES = 10
#: floor of the pixel noise estimate (a noise-free simulation would otherwise divide by zero)
MIN_NOISE_PX = 1e-4
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy")
#: Gauss-Newton iterations at most; a step whose squared length in the information metric is below
#: STEP_TOLERANCE (a thousandth of a sigma) ends them
MAX_ITERATIONS = 30
STEP_TOLERANCE = 1e-6
SOLVERS = ("gauss-newton", "least-squares")


#: a frame is still when the hand moves less than these from one end of its capture (every row, the exposure's
#: margin) to the other, and a still stretch is the consecutive still frames within these of its first (a corner
#: moves about 0.03 px at 0.5 m with a 1000 px focal length)
STILL_TRANSLATION_M = 2e-5
STILL_ROTATION_RAD = 4e-5
#: two object points closer than this are one corner of the board (OpenCV's float32 rounding is ~1e-8 m)
SAME_CORNER_M = 1e-6


def corner_keys(object_points: FloatArray) -> NDArray[np.int64]:
    """(P, 3) integer keys of board points (P, 3): equal for points within :data:`SAME_CORNER_M`, the same corner
    in float32 (OpenCV's ChArUco matching) or float64 (the board)."""
    return np.round(np.asarray(object_points, dtype=np.float64) / SAME_CORNER_M).astype(np.int64)


class CornerRefinementError(CalibrationError):
    """The corner observations cannot be refined (too few frames or corners, inconsistent shapes)."""


@dataclass(frozen=True, eq=False)
class CornerObservations:
    """Detected board corners of a recording, flattened.

    Attributes
    ----------
    t_ns : (M,) int64 frame stamps (the instant of row ``row_ref`` of each frame, on the eye clock).
    frame : (P,) index into ``t_ns`` of each corner, non-decreasing.
    image_points : (P, 2) detected pixels (u, v).
    object_points : (P, 3) the corners in the board frame, metres.
    image_size : (width, height) in pixels.
    """

    t_ns: NDArray[np.int64]
    frame: NDArray[np.int64]
    image_points: FloatArray
    object_points: FloatArray
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        p = len(self.frame)
        if self.image_points.shape != (p, 2) or self.object_points.shape != (p, 3):
            raise CornerRefinementError(
                f"corner arrays disagree: {p} frame indices, image points {self.image_points.shape}, "
                f"object points {self.object_points.shape}"
            )
        if p and (self.frame.min() < 0 or self.frame.max() >= len(self.t_ns) or np.any(np.diff(self.frame) < 0)):
            raise CornerRefinementError("corner frame indices must be sorted and within the frames")
        if len(self.t_ns) > 1 and np.any(np.diff(self.t_ns) <= 0):
            raise CornerRefinementError("frame stamps must be strictly increasing")
        if not (np.all(np.isfinite(self.image_points)) and np.all(np.isfinite(self.object_points))):
            raise CornerRefinementError("corner coordinates must be finite")

    @classmethod
    def from_views(
        cls,
        t_ns: ArrayLike,
        image_points: list[FloatArray],
        object_points: list[FloatArray],
        image_size: tuple[int, int],
    ) -> CornerObservations:
        """From per-frame ``(N_k, 2)`` pixels and ``(N_k, 3)`` board points (a
        :class:`calib.vision.detection.DetectionSet`'s ``t_ns``, ``image_points``, ``object_points``,
        ``image_size``); frames with fewer than :data:`MIN_CORNERS_PER_FRAME` corners are left out."""
        t = np.asarray(t_ns, dtype=np.int64)
        if not (len(t) == len(image_points) == len(object_points)):
            raise CornerRefinementError(
                f"{len(t)} stamps, {len(image_points)} image point sets, {len(object_points)} object point sets"
            )
        keep = [k for k in range(len(t)) if len(image_points[k]) >= MIN_CORNERS_PER_FRAME]
        counts = np.array([len(image_points[k]) for k in keep], dtype=np.int64)
        frame = np.repeat(np.arange(len(keep), dtype=np.int64), counts)
        img = (
            np.concatenate([np.asarray(image_points[k], np.float64).reshape(-1, 2) for k in keep])
            if keep
            else np.zeros((0, 2))
        )
        obj = (
            np.concatenate([np.asarray(object_points[k], np.float64).reshape(-1, 3) for k in keep])
            if keep
            else np.zeros((0, 3))
        )
        return cls(t[keep], frame, img, obj, (int(image_size[0]), int(image_size[1])))

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def n_corners(self) -> int:
        return len(self.frame)

    def select_frames(self, index: NDArray[np.int64]) -> CornerObservations:
        """The frames ``index`` (sorted) and their corners."""
        index = np.asarray(index, dtype=np.int64)
        remap = np.full(len(self.t_ns), -1, dtype=np.int64)
        remap[index] = np.arange(len(index))
        keep = remap[self.frame] >= 0
        return CornerObservations(self.t_ns[index], remap[self.frame[keep]], self.image_points[keep],
                                  self.object_points[keep], self.image_size)  # fmt: skip


@dataclass(frozen=True)
class CornerRefinementOptions:
    """What the corner-level refinement estimates.

    estimate_offset : False keeps the offset at its start value.
    line_delay_s : the rolling shutter's line delay (s per row; 0: global shutter), the start value when
        ``estimate_line_delay``.
    estimate_line_delay : estimate the line delay too (needs motion: it is seen through the image motion).
    row_ref_px : the image row the frame stamps refer to (default: the middle row, ``(height - 1) / 2``, where
        the pipeline puts a frame's stamp).
    estimate_intrinsics : also refine fx, fy, cx, cy (the distortion stays as given).
    huber_sigmas : Huber threshold in noise sigmas.
    fixed_translation_m : hand-frame translation components of X kept fixed (axis -> metres).
    solver : ``"gauss-newton"`` (default) or ``"least-squares"`` (:func:`_fit`).
    bias_floor_px : size of the view-dependent detection bias propagated into the covariance
        (:data:`DETECTION_BIAS_FLOOR_PX`, px per unit of board tilt; 0: none).
    still_once : count a still stretch of frames once (:func:`still_stretches`; its frames averaged into one):
        frames of a board at rest see one view, whose systematic error (the detection's bias, the lens model's
        residual; on the twin, which renders no sensor noise, the whole error) they share; counted per frame, a
        few seconds at rest before and after a motion outweigh the motion's views of it. False: every frame.
    """

    estimate_offset: bool = True
    line_delay_s: float = 0.0
    estimate_line_delay: bool = False
    row_ref_px: float | None = None
    estimate_intrinsics: bool = False
    huber_sigmas: float = HUBER_SIGMAS
    fixed_translation_m: dict[int, float] = field(default_factory=dict)
    solver: str = "gauss-newton"
    bias_floor_px: float = DETECTION_BIAS_FLOOR_PX
    still_once: bool = True

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise CornerRefinementError(f"unknown solver {self.solver!r}; choose one of {', '.join(SOLVERS)}")
        if not np.isfinite(self.line_delay_s) or self.line_delay_s < 0:
            raise CornerRefinementError(f"line delay must be finite and >= 0 s, got {self.line_delay_s}")
        if not self.huber_sigmas > 0:
            raise CornerRefinementError(f"huber_sigmas must be > 0, got {self.huber_sigmas}")
        if not (np.isfinite(self.bias_floor_px) and self.bias_floor_px >= 0):
            raise CornerRefinementError(f"bias_floor_px must be finite and >= 0, got {self.bias_floor_px}")


@dataclass(frozen=True)
class StillMerge:
    """How many frames took part (``frames``) and how many views they made once each still stretch counted once
    (``views``; equal when nothing was still)."""

    frames: int
    views: int

    @property
    def merged(self) -> int:
        """Frames that were averaged into another (``frames - views``)."""
        return self.frames - self.views


@dataclass(frozen=True)
class CornerRefinement:
    """Result of :func:`refine_corners`.

    refinement : the X, base_T_target, offset part in the pose-level refinement's form (sigmas, covariance in the
        order ``refinement.parameters``, per-frame scaled Jacobian for :mod:`calib.crossval`).
    line_delay_s, sigma_line_delay_s : the line delay used (estimated or given; sigma 0 when given).
    K, sigma_intrinsics_px : the camera matrix used (refined when asked) and the sigmas of fx, fy, cx, cy (zeros when
        not estimated).
    noise_px : robust per-axis pixel noise of the corners at the solution; rms_px : rms reprojection error
        (inliers and outliers); inlier_fraction : corners within the Huber threshold.
    frames, corners : how many took part (a still stretch as one frame, its corners averaged).
    still : the frames before a still stretch counted once and the views after (:class:`StillMerge`).
    bias_floor_px : the detection bias propagated into the covariance (:data:`DETECTION_BIAS_FLOOR_PX`);
    floor_sigma_rotation_rad, floor_sigma_translation_m, floor_sigma_offset_s : its part of the sigmas alone
        (hand axes; the reported sigmas hold it in quadrature with the sandwich's).
    """

    refinement: RefinementResult
    line_delay_s: float
    sigma_line_delay_s: float
    K: FloatArray
    sigma_intrinsics_px: FloatArray
    noise_px: float
    rms_px: float
    inlier_fraction: float
    frames: int
    corners: int
    row_ref_px: float
    bias_floor_px: float = 0.0
    floor_sigma_rotation_rad: FloatArray = field(default_factory=lambda: np.zeros(3))
    floor_sigma_translation_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    floor_sigma_offset_s: float = 0.0
    still: StillMerge | None = None

    def summary(self) -> dict[str, object]:
        """JSON-ready digest (``quality.corner_refinement``)."""
        still = self.still or StillMerge(self.frames, self.frames)
        return {
            "frames": self.frames,
            "still": {"frames": still.frames, "views": still.views},
            "corners": self.corners,
            "noise_px": round(self.noise_px, 5),
            "rms_px": round(self.rms_px, 5),
            "inlier_fraction": round(self.inlier_fraction, 5),
            "line_delay_us": self.line_delay_s * 1e6,
            "sigma_line_delay_us": self.sigma_line_delay_s * 1e6,
            "row_ref_px": self.row_ref_px,
            "bias_floor_px": self.bias_floor_px,
            "floor_sigma": {
                "rotation_deg": np.round(np.rad2deg(self.floor_sigma_rotation_rad), 8).tolist(),
                "translation_mm": np.round(self.floor_sigma_translation_m * 1e3, 6).tolist(),
                "time_offset_ms": round(self.floor_sigma_offset_s * 1e3, 6),
            },
            "K": np.round(self.K, 6).tolist(),
            "sigma_intrinsics_px": dict(
                zip(INTRINSIC_NAMES, np.round(self.sigma_intrinsics_px, 6).tolist(), strict=True)
            ),
        }


def corner_parameter_names(options: CornerRefinementOptions) -> tuple[str, ...]:
    """Parameter order: X twist, base_T_target twist (:func:`calib.refine.parameter_names`), the offset when
    estimated, then the line delay and fx, fy, cx, cy when estimated."""
    names = parameter_names(options.estimate_offset, False)
    names += ("line_delay_s",) if options.estimate_line_delay else ()
    return names + (INTRINSIC_NAMES if options.estimate_intrinsics else ())


def distort(xn: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
    """plumb_bob distortion of normalised points (P, 2) with ``d = (k1, k2, p1, p2, k3)``: distorted (P, 2) and
    its Jacobian (P, 2, 2) with respect to the undistorted point."""
    k1, k2, p1, p2, k3 = d
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    jac = np.empty((len(x), 2, 2))
    jac[:, 0, 0] = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
    jac[:, 0, 1] = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
    jac[:, 1, 0] = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
    jac[:, 1, 1] = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
    return np.stack([xd, yd], axis=1), jac


def _camera_model(K: FloatArray, D: FloatArray, obs: CornerObservations) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(K, the 5 plumb_bob coefficients, the image points the model compares with). Distortion beyond plumb_bob
    (rational, thin prism, tilt) is removed from the detections first (``cv2.undistortPoints`` back to pixels
    with ``K``) and the model then has none."""
    d = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64).ravel()
    if d.size <= 5:
        return K, np.pad(d, (0, 5 - d.size)), obs.image_points
    pts = cv2.undistortPoints(obs.image_points.reshape(-1, 1, 2), K, d, P=K).reshape(-1, 2)
    return K, np.zeros(5), np.asarray(pts, dtype=np.float64)


class _CornerModel:
    """The module docstring's residuals (P, 2) in pixels and their Jacobian (P, 2, n) around the start values."""

    def __init__(
        self,
        hand: PoseStream,
        obs: CornerObservations,
        uv: FloatArray,
        K: FloatArray,
        d5: FloatArray,
        x0: FloatArray,
        y0: FloatArray,
        offset0: float,
        options: CornerRefinementOptions,
        origin_ns: int,
    ) -> None:
        self.interp, self.smoothed = _fast_interpolator(hand, origin_ns, None)
        self.frame_t = (obs.t_ns - origin_ns) / NS_PER_S
        self.t_stamp = self.frame_t[obs.frame]
        self.uv, self.xyz, self.K0, self.d5 = uv, obs.object_points, K, d5
        self.x0, self.y0, self.offset0, self.o = x0, y0, offset0, options
        self.row_ref = options.row_ref_px if options.row_ref_px is not None else (obs.image_size[1] - 1) / 2.0
        self.row = uv[:, 1] - self.row_ref
        self.names = corner_parameter_names(options)
        self.n_par = len(self.names)
        i = 12
        self.i_off = i if options.estimate_offset else None
        i += int(options.estimate_offset)
        self.i_ld = i if options.estimate_line_delay else None
        i += int(options.estimate_line_delay)
        self.i_k = i if options.estimate_intrinsics else None

    def unpack(self, p: FloatArray) -> tuple[FloatArray, FloatArray, float, float, FloatArray]:
        x = self.x0 @ se3.exp(p[0:6])
        for axis, value in self.o.fixed_translation_m.items():
            x[axis, 3] = value
        y = self.y0 @ se3.exp(p[6:12])
        offset = self.offset0 + (p[self.i_off] if self.i_off is not None else 0.0)
        line_delay = self.o.line_delay_s + (p[self.i_ld] if self.i_ld is not None else 0.0)
        k = self.K0.copy()
        if self.i_k is not None:
            fx, fy, cx, cy = p[self.i_k : self.i_k + 4]
            k[0, 0] += fx
            k[1, 1] += fy
            k[0, 2] += cx
            k[1, 2] += cy
        return x, y, float(offset), float(line_delay), k

    def capture_times(self, offset: float, line_delay: float) -> FloatArray:
        return self.t_stamp + offset + line_delay * self.row

    def board_normals(self, p: FloatArray) -> FloatArray:
        """(P, 3) the board's normal (its z axis) in the camera frame at each corner's capture time."""
        x, y, offset, line_delay, _ = self.unpack(p)
        rot_h = self.interp(self.capture_times(offset, line_delay))[0]
        # camera_R_board = R_X^T R_H^T R_Y; its third column
        return np.asarray(np.einsum("ji,pkj,k->pi", x[:3, :3], rot_h, y[:3, 2]), dtype=np.float64)

    def __call__(self, p: FloatArray, with_jac: bool) -> tuple[FloatArray, FloatArray | None]:
        x, y, offset, line_delay, k = self.unpack(p)
        rot_h, pos_h, omega_h, vel_h = self.interp(self.capture_times(offset, line_delay))
        rx, px, ry, py = x[:3, :3], x[:3, 3], y[:3, :3], y[:3, 3]
        p_base = self.xyz @ ry.T + py
        p_hand = np.matmul((p_base - pos_h)[:, None, :], rot_h)[:, 0, :]  # R_H^T (p - t_H), as rows
        p_cam = (p_hand - px) @ rx  # R_X^T (p_h - t_X)
        z = p_cam[:, 2]
        if np.any(z <= 1e-6):
            raise NotConvergedError(f"{int(np.sum(z <= 1e-6))} corners fall behind the camera at this solution")
        xn = p_cam[:, :2] / z[:, None]
        xd, jd = distort(xn, self.d5)
        f = np.array([k[0, 0], k[1, 1]])
        res = xd * f + k[:2, 2] - self.uv
        if not with_jac:
            return res, None
        # d pixel / d p_cam = diag(f) Jd [[1/z, 0, -x/z], [0, 1/z, -y/z]], rows of (P, 2, 3)
        a = f[None, :, None] * jd / z[:, None, None]
        jpc = np.concatenate([a, -(a @ xn[:, :, None])], axis=2)
        jac = np.empty((len(z), 2, self.n_par))
        jac[:, :, 0:3] = -jpc  # X translation: p_cam ~ p_cam - v
        jac[:, :, 3:6] = np.cross(jpc, p_cam[:, None, :])  # X rotation: p_cam ~ p_cam + [p_cam]x omega
        jpm = np.matmul(jpc @ rx.T, np.swapaxes(rot_h, 1, 2)) @ ry  # times R_X^T R_H^T R_Y
        jac[:, :, 6:9] = jpm  # Y translation
        jac[:, :, 9:12] = np.cross(self.xyz[:, None, :], jpm)  # Y rotation: - J [p_board]x
        if self.i_off is not None or self.i_ld is not None:
            # d p_hand / dt = -omega_body x p_hand - R_H^T v_H; p_cam = R_X^T (...)
            dph = -np.cross(omega_h, p_hand) - np.matmul(vel_h[:, None, :], rot_h)[:, 0, :]
            dres_dt = np.sum(jpc * (dph @ rx)[:, None, :], axis=2)
            if self.i_off is not None:
                jac[:, :, self.i_off] = dres_dt
            if self.i_ld is not None:
                jac[:, :, self.i_ld] = dres_dt * self.row[:, None]
        if self.i_k is not None:
            jac[:, :, self.i_k : self.i_k + 4] = 0.0
            jac[:, 0, self.i_k] = xd[:, 0]
            jac[:, 1, self.i_k + 1] = xd[:, 1]
            jac[:, 0, self.i_k + 2] = 1.0
            jac[:, 1, self.i_k + 3] = 1.0
        return res, jac


@dataclass(frozen=True)
class _Fit:
    p: FloatArray
    residuals: FloatArray  # (P, 2) px
    noise_px: float
    nfev: int
    success: bool
    message: str


def _robust_cost(scaled: FloatArray, huber: float) -> float:
    a = np.abs(scaled)
    return float(np.sum(np.where(a <= huber, 0.5 * a * a, huber * a - 0.5 * huber * huber)))


def _fit(model: _CornerModel, free: FloatArray, huber: float, solver: str) -> _Fit:
    """Huber least squares on q (p = free @ q) with the weak prior rows of the pose-level refinement.

    ``"gauss-newton"`` (default): iteratively reweighted Gauss-Newton with Levenberg-Marquardt damping on the
    normal equations. The Jacobian is thin (2 x corners rows, a dozen columns), so ``J^T W J`` is all a step
    needs; the pixel noise is re-estimated (MAD) at every iteration. ``"least-squares"``: ``scipy.optimize.
    least_squares`` (trf, Huber loss, noise re-estimated once between two fits), which factorises the whole
    Jacobian at every iteration (an SVD of 126,000 x 14 for 60 s at 30 fps): the same optimum, a few times slower.
    """
    if solver == "least-squares":
        return _fit_least_squares(model, free, huber)
    if solver != "gauss-newton":
        raise CornerRefinementError(f"unknown solver {solver!r}; choose gauss-newton or least-squares")
    n_free = free.shape[1]
    q = np.zeros(n_free)
    res, _ = model(free @ q, False)
    sig = max(mad_sigma(res), MIN_NOISE_PX)
    damping, nfev, success = 1e-9, 1, False
    prior = np.eye(n_free) / PRIOR_SIGMA**2
    identity = free.shape[0] == free.shape[1] and bool(np.all(free == np.eye(n_free)))
    for _ in range(MAX_ITERATIONS):
        res, j = model(free @ q, True)
        assert j is not None  # with_jac=True always returns it
        nfev += 1
        r = res.ravel() / sig
        jf = j.reshape(-1, model.n_par) / sig
        if not identity:
            jf = jf @ free
        w = np.minimum(1.0, huber / np.maximum(np.abs(r), 1e-300))
        normal = weighted_gram(jf, w) + prior
        grad = jf.T @ (w * r) + q / PRIOR_SIGMA**2
        cost = _robust_cost(r, huber) + 0.5 * float(q @ q) / PRIOR_SIGMA**2
        for _ in range(20):  # Levenberg-Marquardt: damp until the robust cost goes down
            step = -np.linalg.solve(normal + damping * np.diag(np.diag(normal)), grad)
            trial_res = model(free @ (q + step), False)[0]
            trial = trial_res.ravel() / sig
            nfev += 1
            new_cost = _robust_cost(trial, huber) + 0.5 * float((q + step) @ (q + step)) / PRIOR_SIGMA**2
            if new_cost <= cost:
                damping = max(damping / 10.0, 1e-12)
                break
            damping *= 10.0
        else:
            return _Fit(free @ q, res, sig, nfev, False, "the damped step did not lower the cost")
        q = q + step
        res = trial_res  # the residuals at the new q (the model is not evaluated there again)
        # converged when the step is tiny against the parameters' own sigmas
        if float(step @ normal @ step) < STEP_TOLERANCE:
            success = True
            break
        sig = max(mad_sigma(res), MIN_NOISE_PX)
    message = "converged" if success else f"no convergence in {MAX_ITERATIONS} iterations"
    return _Fit(free @ q, res, max(mad_sigma(res), MIN_NOISE_PX), nfev, success, message)


def _fit_least_squares(model: _CornerModel, free: FloatArray, huber: float) -> _Fit:
    """``scipy.optimize.least_squares`` on the same problem (see :func:`_fit`)."""
    n_free = free.shape[1]
    res, _ = model(np.zeros(model.n_par), False)
    sig = max(mad_sigma(res), MIN_NOISE_PX)

    def fun(q: FloatArray, s: float) -> FloatArray:
        return np.concatenate([model(free @ q, False)[0].ravel() / s, q / PRIOR_SIGMA])

    def jac(q: FloatArray, s: float) -> FloatArray:
        j = model(free @ q, True)[1]
        assert j is not None  # with_jac=True always returns it
        return np.concatenate([j.reshape(-1, model.n_par) @ free / s, np.eye(n_free) / PRIOR_SIGMA])

    q = np.zeros(n_free)
    nfev, success, message = 0, False, ""
    for _ in range(2):
        out = least_squares(fun, q, jac=jac, args=(sig,), method="trf", loss="huber", f_scale=huber,
                            x_scale="jac", xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=100)  # fmt: skip
        q, nfev, success, message = out.x, nfev + int(out.nfev), bool(out.success), str(out.message)
        res, _ = model(free @ q, False)
        sig = max(mad_sigma(res), MIN_NOISE_PX)
    return _Fit(free @ q, res, sig, nfev, success, message)


def _per_frame(values: FloatArray, frame: NDArray[np.int64], n_frames: int) -> FloatArray:
    """(P, ...) per-corner rows into a zero-padded (M, 2 * N_max, ...) per-frame array (corner-major)."""
    counts = np.bincount(frame, minlength=n_frames)
    slot = np.arange(len(frame)) - np.repeat(np.cumsum(counts) - counts, counts)
    out = np.zeros((n_frames, int(counts.max()), *values.shape[1:]))
    out[frame, slot] = values
    return out.reshape(n_frames, -1, *values.shape[2:])


#: how far (s) beyond its rows' readout a frame's capture reaches (the exposure, the stamp's error)
CAPTURE_MARGIN_S = 0.01


def capture_spread_s(line_delay_s: float, height_px: int) -> float:
    """How far before and after its stamp a frame's corners may be captured: the readout of all its rows plus
    :data:`CAPTURE_MARGIN_S`."""
    return line_delay_s * height_px + CAPTURE_MARGIN_S


def still_stretches(
    hand_t_s: FloatArray, base_T_hands: FloatArray, frame_t_s: FloatArray, spread_s: float
) -> NDArray[np.int64]:
    """(K,) a stretch label per frame (non-decreasing from 0): frames sharing a label are one view of a still hand.

    ``hand_t_s`` (N,) and ``base_T_hands`` (N, 4, 4) are the hand stream, ``frame_t_s`` (K,) the frames' stamps on
    its clock (the offset applied) and ``spread_s`` how far before and after its stamp a frame is captured
    (:func:`capture_spread_s`). A frame is still when the hand at ``t - spread_s`` and at ``t + spread_s`` differs
    by less than :data:`STILL_TRANSLATION_M` and :data:`STILL_ROTATION_RAD`; consecutive still frames within those
    of the first of them share its label.
    """
    t = np.asarray(frame_t_s, dtype=np.float64)
    k = len(t)
    label = np.arange(k, dtype=np.int64)
    if k < 2:
        return label
    times = np.concatenate([t - spread_s, t, t + spread_s])
    poses = se3.interpolate_poses(hand_t_s, base_T_hands, times).reshape(3, k, 4, 4)

    def close(a: FloatArray, b: FloatArray) -> NDArray[np.bool_]:
        return np.asarray(
            (np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1) < STILL_TRANSLATION_M)
            & (se3.rotation_error_rad(a, b) < STILL_ROTATION_RAD)
        )

    still = close(poses[0], poses[2])
    first = -1
    for i in np.flatnonzero(still):
        # frame i - 1 in the stretch of ``first`` (so still too), and frame i within reach of that stretch's start
        if first >= 0 and label[i - 1] == label[first] and close(poses[1, i], poses[1, first]):
            label[i] = label[first]
        else:
            first = int(i)
    # relabel 0, 1, 2, ... in order
    _, out = np.unique(label, return_inverse=True)
    return np.asarray(out, dtype=np.int64)


def _merge_frames(
    corners: CornerObservations, uv: FloatArray, stretch: NDArray[np.int64]
) -> tuple[CornerObservations, FloatArray]:
    """Each stretch of frames (:func:`still_stretches`' labels) as one frame: its middle frame's stamp, each board
    corner seen in it once, at its mean pixel (``uv``, the model's pixels, averaged alike)."""
    n = int(stretch[-1]) + 1
    counts = np.bincount(stretch, minlength=n)
    starts = np.cumsum(counts) - counts
    t_ns = corners.t_ns[starts + (counts - 1) // 2]
    # a corner's group: (stretch, its board point) in a stretch of several frames, (frame, its place) in one of one
    label = stretch[corners.frame]
    shared = (counts > 1)[label]
    keys = corner_keys(corners.object_points)
    keys[~shared] = 0
    keys[~shared, 0] = np.flatnonzero(~shared)
    group = np.column_stack([label, keys])
    unique, first, inverse = np.unique(group, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    size = np.bincount(inverse, minlength=len(unique)).astype(np.float64)[:, None]

    def mean(values: FloatArray) -> FloatArray:
        out = np.zeros((len(unique), values.shape[1]))
        np.add.at(out, inverse, values)
        return out / size

    merged = CornerObservations(t_ns, unique[:, 0].astype(np.int64), mean(corners.image_points),
                                corners.object_points[first], corners.image_size)  # fmt: skip
    return merged, mean(uv)


def refine_corners(
    hand: PoseStream,
    corners: CornerObservations,
    K: ArrayLike,
    D: ArrayLike | None,
    hand_T_eye: ArrayLike,
    base_T_target: ArrayLike,
    time_offset_s: float,
    options: CornerRefinementOptions | None = None,
    *,
    eye: PoseStream | None = None,
) -> CornerRefinement:
    """Refine X, base_T_target and the offset (and, as asked, the line delay and fx, fy, cx, cy) on the corners.

    Parameters
    ----------
    hand : ``base_T_hand`` stream (eye-to-hand: the solver form ``flange_T_base``, :mod:`calib.setups`).
    corners : the detected corners; their frame stamps on the eye clock refer to row ``options.row_ref_px``.
    K, D : the camera matrix and OpenCV distortion coefficients the corners were detected with.
    hand_T_eye, base_T_target, time_offset_s : start values (the pose-level result).
    eye : the PnP pose stream of the same frames, only for the per-frame pose residuals reported beside the
        pixel ones (``refinement.rotation_residual_rad`` ...; zeros without it).
    """
    o = options or CornerRefinementOptions()
    if len(corners) < MIN_FRAMES:
        raise InsufficientMotionError(f"only {len(corners)} frames with corners (need {MIN_FRAMES})")
    origin_ns = int(hand.t_ns[0])
    k0 = np.asarray(K, dtype=np.float64)
    k_model, d5, uv = _camera_model(k0, np.asarray(D if D is not None else np.zeros(5), np.float64), corners)
    # frames whose corners' capture times lie within the hand stream (with the line delay's spread)
    hand_t = hand.t_s(origin_ns)
    frame_t = (corners.t_ns - origin_ns) / NS_PER_S + time_offset_s
    spread = capture_spread_s(o.line_delay_s, corners.image_size[1])
    inside = np.flatnonzero((frame_t - spread >= hand_t[0]) & (frame_t + spread <= hand_t[-1]))
    if len(inside) < MIN_FRAMES:
        raise InsufficientMotionError(
            f"only {len(inside)} frames with corners overlap the hand stream at offset {time_offset_s * 1e3:.1f} ms "
            f"(need {MIN_FRAMES})"
        )
    if len(inside) < len(corners):
        keep = np.isin(corners.frame, inside)
        uv = uv[keep]
        corners = corners.select_frames(inside)
    still = StillMerge(len(corners), len(corners))
    if o.still_once:
        stretch = still_stretches(hand_t, hand.poses, frame_t[inside], spread)
        if len(np.unique(stretch)) < len(stretch):
            corners, uv = _merge_frames(corners, uv, stretch)
            still = StillMerge(len(stretch), len(corners))
            if len(corners) < MIN_FRAMES:
                raise InsufficientMotionError(
                    f"only {len(corners)} distinct views among {len(stretch)} frames with corners (need {MIN_FRAMES}):"
                    " the hand is still in the rest"
                )
    x0 = se3.as_poses(np.asarray(hand_T_eye, dtype=np.float64)).copy()
    for axis, value in o.fixed_translation_m.items():
        x0[axis, 3] = value
    model = _CornerModel(hand, corners, uv, k_model, d5, x0, se3.as_poses(np.asarray(base_T_target, np.float64)),
                         float(time_offset_s), o, origin_ns)  # fmt: skip
    free = _free_basis(model.n_par, x0[:3, :3], sorted(o.fixed_translation_m))
    fit = _fit(model, free, o.huber_sigmas, o.solver)
    if not fit.success:
        raise NotConvergedError(f"corner-level refinement did not converge: {fit.message}")
    return _result(model, corners, free, fit, eye, origin_ns, still)


def _result(
    model: _CornerModel,
    corners: CornerObservations,
    free: FloatArray,
    fit: _Fit,
    eye: PoseStream | None,
    origin_ns: int,
    still: StillMerge,
) -> CornerRefinement:
    """Sigmas (HAC sandwich over frames) and the pose-level-shaped result."""
    o, n_frames = model.o, len(corners)
    x, y, offset, line_delay, k = model.unpack(fit.p)
    res, jac = model(fit.p, True)
    assert jac is not None  # with_jac=True always returns it
    scaled_r = _per_frame(res / fit.noise_px, corners.frame, n_frames)  # (M, 2 N_max)
    scaled_j = _per_frame(jac / fit.noise_px, corners.frame, n_frames)  # (M, 2 N_max, n)
    est = sandwich_covariance(scaled_j @ free, scaled_r, o.huber_sigmas)
    floor = free @ _bias_floor(model, fit, jac, res, free) @ free.T
    cov = free @ est.covariance @ free.T + floor
    white = free @ est.white_covariance @ free.T
    information = _information_matrix(scaled_j.reshape(-1, model.n_par), scaled_r.ravel(), o.huber_sigmas)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sd_white = np.sqrt(np.clip(np.diag(white), 0.0, None))
    sig_rot, sig_trans = hand_frame_sigmas(cov, x[:3, :3])
    white_rot, white_trans = hand_frame_sigmas(white, x[:3, :3])
    inlier = np.abs(res / fit.noise_px) <= o.huber_sigmas
    per_frame_ok = np.ones(n_frames, dtype=bool)
    np.logical_and.at(per_frame_ok, corners.frame, inlier.all(axis=1))
    rot_res, trans_res = _pose_residuals(eye, corners, x, y, offset, origin_ns, model)
    refinement = RefinementResult(
        hand_T_eye=x,
        base_T_target=y,
        time_offset_s=offset,
        clock_drift=0.0,
        drift_ref_ns=int(np.median(corners.t_ns)),
        spread=RefinementSpread(
            covariance=cov,
            information=information,
            sigma_offset_s=float(sd[model.i_off]) if model.i_off is not None else 0.0,
            sigma_drift=0.0,
            sigma_rotation_rad=sig_rot,
            sigma_translation_m=sig_trans,
            white_sigma_offset_s=float(sd_white[model.i_off]) if model.i_off is not None else 0.0,
            white_sigma_rotation_rad=white_rot,
            white_sigma_translation_m=white_trans,
            hac_bandwidth_samples=est.bandwidth_samples,
            effective_samples=est.effective_samples,
            scaled_jacobian=scaled_j,
            scaled_residuals=scaled_r,
        ),
        origin_ns=origin_ns,
        residual_t_s=model.frame_t,
        rotation_residual_rad=rot_res,
        translation_residual_m=trans_res,
        inliers=per_frame_ok,
        noise_rotation_rad=float(mad_sigma(rot_res)) if np.any(rot_res) else 0.0,
        noise_translation_m=float(mad_sigma(trans_res)) if np.any(trans_res) else 0.0,
        slow="eye",
        smoothed_fast=model.smoothed,
        iterations=fit.nfev,
        converged=fit.success,
        parameters=model.names,
        fixed_translation_m=dict(o.fixed_translation_m) or None,
    )
    sig_k = np.zeros(4) if model.i_k is None else sd[model.i_k : model.i_k + 4]
    floor_rot, floor_trans = hand_frame_sigmas(floor, x[:3, :3])
    floor_off = float(np.sqrt(max(floor[model.i_off, model.i_off], 0.0))) if model.i_off is not None else 0.0
    return CornerRefinement(
        refinement=refinement,
        line_delay_s=line_delay,
        sigma_line_delay_s=float(sd[model.i_ld]) if model.i_ld is not None else 0.0,
        K=k,
        sigma_intrinsics_px=np.asarray(sig_k, dtype=np.float64),
        noise_px=fit.noise_px,
        rms_px=float(np.sqrt(np.mean(np.sum(res**2, axis=1)))),
        inlier_fraction=float(np.mean(inlier.all(axis=1))),
        frames=n_frames,
        corners=corners.n_corners,
        row_ref_px=float(model.row_ref),
        bias_floor_px=o.bias_floor_px,
        floor_sigma_rotation_rad=floor_rot,
        floor_sigma_translation_m=floor_trans,
        floor_sigma_offset_s=floor_off,
        still=still,
    )


def _bias_floor(model: _CornerModel, fit: _Fit, jac: FloatArray, res: FloatArray, free: FloatArray) -> FloatArray:
    """Covariance (free coordinates) of the systematic error a view-dependent detection bias leaves.

    The bias is a pixel shift of every corner of size ``bias_floor_px`` times the image components of the board
    normal (n_x, n_y), along them (the mode the rendered twin shows) or across them (-n_y, n_x); each mode's
    response of the robust fit, ``A^-1 J^T psi'(r) b`` (A the curvature), is a systematic error that the
    residuals do not show. Both modes with unknown sign and the floor's size: ``sum_m sigma^2 d_m d_m^T``.
    """
    size = model.o.bias_floor_px
    n_q = free.shape[1]
    if size == 0:
        return np.zeros((n_q, n_q))
    normals = model.board_normals(fit.p)
    inlier = (np.abs(res / fit.noise_px) <= model.o.huber_sigmas).astype(np.float64).ravel()
    jq = jac.reshape(-1, model.n_par) @ free / fit.noise_px  # (2P, n_q) scaled
    curvature = weighted_gram(jq, inlier) + np.eye(n_q) / PRIOR_SIGMA**2
    out = np.zeros((n_q, n_q))
    for mode in (normals[:, :2], np.stack([-normals[:, 1], normals[:, 0]], axis=1)):
        g = jq.T @ (inlier * (size * mode).ravel() / fit.noise_px)
        d = np.linalg.solve(curvature, g)
        out += np.outer(d, d)
    return out


def _information_matrix(jac: FloatArray, residuals: FloatArray, huber: float) -> FloatArray:
    """:func:`calib.refine._information` (Huber-weighted ``J^T W J`` over the residual variance)."""
    weights = np.minimum(1.0, huber / np.maximum(np.abs(residuals), 1e-300))
    dof = max(observed_residuals(jac, residuals) - jac.shape[1], 1)  # the frames' zero padding is no residual
    s2 = max(float(np.sum(weights * residuals**2) / dof), 1e-300)
    return weighted_gram(jac, weights) / s2


def _pose_residuals(
    eye: PoseStream | None,
    corners: CornerObservations,
    x: FloatArray,
    y: FloatArray,
    offset: float,
    origin_ns: int,
    model: _CornerModel,
) -> tuple[FloatArray, FloatArray]:
    """Per frame: the PnP pose's rotation and translation residual against the chain at the solution."""
    n = len(corners)
    if eye is None:
        return np.zeros(n), np.zeros(n)
    pos = np.searchsorted(eye.t_ns, corners.t_ns)
    pos = np.clip(pos, 0, len(eye) - 1)
    found = eye.t_ns[pos] == corners.t_ns
    rot_res, trans_res = np.zeros(n), np.zeros(n)
    if not np.any(found):
        return rot_res, trans_res
    rot_h, pos_h, _, _ = model.interp(model.frame_t[found] + offset)
    hands = se3.make_poses(rot_h, pos_h)
    pred = se3.inv(y) @ hands @ x
    meas = eye.poses[pos[found]]
    rot_res[found] = se3.rotation_error_rad(meas, pred)
    trans_res[found] = se3.translation_error(meas, pred)
    return rot_res, trans_res
