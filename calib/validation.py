"""Validation of a calibration without ground truth: camera-pose prediction (eq. (18)) and reprojection.

Camera-pose prediction, the paper's eq. (18) (section IV-B, after [16]): the hand motion between two instants,
carried into the eye frame by the calibrated hand_T_eye, must move the camera from its measured pose at the
first instant onto its measured pose at the second.

Derivation in this project's conventions. ``X = hand_T_eye``, hand poses ``H(t) = base_T_hand(t)``, eye poses
``E(t) = target_T_eye(t)``, target ``Y = base_T_target``, all at one instant ``t`` of the hand clock. The rig
is rigid, so the two paths from the eye frame to the base frame agree::

    Y @ E(t) = H(t) @ X                  =>  E(t) = inv(Y) @ H(t) @ X.

At a later instant ``t'``, with the hand motion ``B = inv(H(t)) @ H(t')`` (hand frame at ``t``)::

    E(t') = inv(Y) @ H(t') @ X = inv(Y) @ H(t) @ B @ X = [inv(Y) @ H(t) @ X] @ inv(X) @ B @ X
          = E(t) @ inv(X) @ B @ X.                                                       # eq. (18)

``Y`` cancels, so the check needs neither the target pose nor the base_T_target estimate, only X, the time
offset that put both instants on the hand clock and the hand poses. Equivalently the eye motion
``inv(E(t)) @ E(t') = inv(X) @ B @ X``: the hand-eye equation ``hand_motion @ X = X @ eye_motion``, which
:mod:`calib.pairs` writes ``A X = X B`` with A the hand's and B the eye's motion. Here, as in the paper's
eq. (18), ``B`` is the hand (robot) motion. The paper's ``X = cam_T_robot`` is our ``inv(hand_T_eye)`` and it
writes eq. (18) for ``cam_T_grid = inv(target_T_eye)``, where the same relation reads
``inv(E(t')) = X_p @ inv(B) @ inv(X_p) @ inv(E(t))`` with ``X_p = inv(X)``.

The prediction error grows with the horizon ``t' - t`` (the error of X acts on a larger motion, a wrong time
offset on a larger displacement) while the measurement noise of ``E(t)`` and ``E(t')`` stays; several horizons
separate the two.

Reprojection through the chain: the board corners (target frame) mapped by ``inv(X) @ inv(H) @ Y`` into the
camera and projected with the intrinsics must land on the detected corners. This tests X, Y, the time offset
(hand poses at the image times) and the intrinsics together, in pixels.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib import se3
from calib.errors import CalibrationError, PoseDataError
from calib.stats import summary_stats
from calib.streams import PoseStream, gap_free
from common.timing import BRIDGE_PERIODS
from common.units import NS_PER_S

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Default prediction horizons (s): one to a few camera frames, a typical motion segment, a long motion.
DEFAULT_HORIZONS_S = (0.1, 0.5, 2.0)


@dataclass(frozen=True, eq=False)
class HorizonPrediction:
    """eq. (18) prediction errors for one horizon.

    Attributes
    ----------
    horizon_s : float
        Requested horizon ``t' - t`` (s).
    t_s : (K,) float64
        Start instants ``t`` on the hand clock (seconds, the caller's time base).
    dt_s : (K,) float64
        Actual spans ``t' - t`` of the eye sample pairs used (within the tolerance of ``horizon_s``).
    rotation_error_deg : (K,) float64
        Angle between predicted and measured camera orientation at ``t'`` (deg).
    translation_error_mm : (K,) float64
        Distance between predicted and measured camera position at ``t'``, target frame (mm).
    motion_rotation_deg, motion_translation_mm : (K,) float64
        Size of the measured camera motion between ``t`` and ``t'``: the error a "no motion" prediction makes.
    """

    horizon_s: float
    t_s: FloatArray
    dt_s: FloatArray
    rotation_error_deg: FloatArray
    translation_error_mm: FloatArray
    motion_rotation_deg: FloatArray
    motion_translation_mm: FloatArray

    def __len__(self) -> int:
        return len(self.t_s)

    def summary(self) -> dict[str, Any]:
        """Median, RMS, p95 and max of both errors, the number of pairs and the median motion size."""
        return {
            "horizon_s": self.horizon_s,
            "pairs": len(self),
            "rotation_deg": summary_stats(self.rotation_error_deg),
            "translation_mm": summary_stats(self.translation_error_mm),
            "motion_rotation_deg_median": float(np.median(self.motion_rotation_deg)) if len(self) else float("nan"),
            "motion_translation_mm_median": float(np.median(self.motion_translation_mm)) if len(self) else float("nan"),
        }


@dataclass(frozen=True, eq=False)
class PredictionValidation:
    """Result of :func:`predict_camera_poses`: one :class:`HorizonPrediction` per requested horizon."""

    horizons: tuple[HorizonPrediction, ...]

    @property
    def horizons_s(self) -> FloatArray:
        return np.array([h.horizon_s for h in self.horizons], dtype=np.float64)

    def summary(self) -> list[dict[str, Any]]:
        """JSON-ready per-horizon digest."""
        return [h.summary() for h in self.horizons]


@dataclass(frozen=True, eq=False)
class ReprojectionValidation:
    """Result of :func:`reprojection_through_chain`.

    Attributes
    ----------
    per_frame_rms_px : (M,) float64
        RMS reprojection error of each frame (px); NaN for frames without a usable corner.
    overall_rms_px : float
        RMS over every usable corner of every frame (px).
    n_points : (M,) int64
        Corners compared per frame (those in front of the predicted camera).
    behind_camera : (M,) int64
        Corners the chain puts behind the camera (not compared; any is a sign of a grossly wrong chain).
    point_errors_px : (P,) float64
        Error of every compared corner (px), frames concatenated in order.
    point_frame : (P,) int64
        Frame index of each entry of ``point_errors_px``.
    t_s : (M,) float64 or None
        Image times, when the caller gave them (for plots over time).
    """

    per_frame_rms_px: FloatArray
    overall_rms_px: float
    n_points: IntArray
    behind_camera: IntArray
    point_errors_px: FloatArray
    point_frame: IntArray
    t_s: FloatArray | None = None

    def summary(self) -> dict[str, Any]:
        finite = self.per_frame_rms_px[np.isfinite(self.per_frame_rms_px)]
        return {
            "frames": len(self.per_frame_rms_px),
            "points": int(self.n_points.sum()),
            "behind_camera": int(self.behind_camera.sum()),
            "overall_rms_px": self.overall_rms_px,
            "frame_rms_px": summary_stats(finite),
            "point_error_px": summary_stats(self.point_errors_px),
        }


def _check_rigid(pose: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(pose, dtype=np.float64)
    if arr.shape != (4, 4):
        raise PoseDataError(f"{name} must be a (4, 4) pose, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PoseDataError(f"{name} contains NaN or infinite values")
    err = float(np.abs(arr[:3, :3].T @ arr[:3, :3] - np.eye(3)).max())
    if err > 1e-6 or np.linalg.det(arr[:3, :3]) < 0:
        raise PoseDataError(f"{name} has no proper rotation (orthogonality error {err:.2e})")
    return arr


def _check_stream(t_s: ArrayLike, poses: ArrayLike, name: str) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise PoseDataError(f"{name}: need a 1-D array of at least 2 times, got shape {t.shape}")
    if p.shape != (len(t), 4, 4):
        raise PoseDataError(f"{name}: expected poses of shape ({len(t)}, 4, 4), got {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        raise PoseDataError(f"{name}: times or poses contain NaN or infinite values")
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise PoseDataError(
            f"{name}: times must increase strictly; sample {i + 1} at {t[i + 1]:.6f} s after {t[i]:.6f} s"
        )
    return t, p


def eye_times_on_hand_clock(
    eye_t_ns: ArrayLike,
    origin_ns: int,
    time_offset_s: float,
    clock_drift: float = 0.0,
    drift_ref_ns: int | None = None,
) -> FloatArray:
    """Hand-clock times (seconds since ``origin_ns``) of eye samples stamped ``eye_t_ns`` (int64 ns, eye clock).

    The calibration's convention: an eye sample stamped ``s`` was taken at hand-stream time
    ``s + time_offset_s + clock_drift * (s - drift_ref)``.
    """
    t = np.asarray(eye_t_ns, dtype=np.int64)
    rel = (t - np.int64(origin_ns)).astype(np.float64) / NS_PER_S
    out = rel + float(time_offset_s)
    if clock_drift:
        ref = origin_ns if drift_ref_ns is None else int(drift_ref_ns)
        out = out + float(clock_drift) * (t - np.int64(ref)).astype(np.float64) / NS_PER_S
    return out


def predict_camera_poses(
    hand_t_s: ArrayLike,
    base_T_hands: ArrayLike,
    eye_t_s: ArrayLike,
    target_T_eyes: ArrayLike,
    hand_T_eye: ArrayLike,
    *,
    horizons_s: Sequence[float] = DEFAULT_HORIZONS_S,
    tolerance_s: float | None = None,
    gap_s: float | None = None,
    max_pairs: int | None = None,
) -> PredictionValidation:
    """eq. (18): predict each camera pose from an earlier one and the hand motion in between.

    For every eye sample ``k`` and horizon ``h`` the eye sample ``k'`` nearest to ``t_k + h`` is paired with
    it (if within ``tolerance_s``); the hand is interpolated (SLERP + lerp) at both eye instants and
    ``E_pred(k') = E(k) @ inv(X) @ B @ X`` with ``B = inv(H(t_k)) @ H(t_k')`` (see the module docstring).

    Parameters
    ----------
    hand_t_s : (N,) strictly increasing hand sample times, seconds on the hand clock (any origin).
    base_T_hands : (N, 4, 4) hand poses.
    eye_t_s : (M,) strictly increasing eye sample times *on the hand clock*, same origin (the calibration's
        offset already applied, e.g. with :func:`eye_times_on_hand_clock`).
    target_T_eyes : (M, 4, 4) camera poses in the target frame.
    hand_T_eye : (4, 4) the calibration X to validate.
    horizons_s : horizons ``t' - t`` (s), each > 0.
    tolerance_s : largest ``|t_k' - t_k - h|`` accepted; default 0.6 median eye intervals.
    gap_s : hand intervals longer than this are not bridged (the hand is not interpolated there); default
        ``BRIDGE_PERIODS`` median hand intervals. Eye pairs are formed only where both instants are covered.
    max_pairs : at most this many pairs per horizon, evenly spread over those formed (None: all).

    Returns
    -------
    PredictionValidation
    """
    t_h, hands = _check_stream(hand_t_s, base_T_hands, "hand")
    t_e, eyes = _check_stream(eye_t_s, target_T_eyes, "eye")
    gap = BRIDGE_PERIODS * float(np.median(np.diff(t_h))) if gap_s is None else float(gap_s)
    return _predict(t_h, hands, t_e, eyes, hand_T_eye, horizons_s, tolerance_s, gap, max_pairs)


def _predict(
    t_h: FloatArray,
    hands: FloatArray,
    t_e: FloatArray,
    eyes: FloatArray,
    hand_T_eye: ArrayLike,
    horizons_s: Sequence[float],
    tolerance_s: float | None,
    gap: float,
    max_pairs: int | None,
) -> PredictionValidation:
    """:func:`predict_camera_poses` on checked streams (``gap``: the hand's longest bridged interval, s)."""
    x = _check_rigid(hand_T_eye, "hand_T_eye")
    hs = [float(h) for h in horizons_s]
    if not hs or any(not (np.isfinite(h) and h > 0) for h in hs):
        raise CalibrationError(f"prediction horizons must be positive seconds, got {list(horizons_s)}")
    tol = 0.6 * float(np.median(np.diff(t_e))) if tolerance_s is None else float(tolerance_s)

    ok_eye = gap_free(t_h, t_e, gap)
    pairs = []
    for h in hs:
        j = np.clip(np.searchsorted(t_e, t_e + h), 1, len(t_e) - 1)
        # nearest of the two neighbours of t_k + h
        j = np.where(np.abs(t_e[j - 1] - (t_e + h)) < np.abs(t_e[j] - (t_e + h)), j - 1, j)
        k = np.arange(len(t_e))
        use = (j > k) & (np.abs(t_e[j] - t_e - h) <= tol) & ok_eye & ok_eye[j]
        k, j = k[use], j[use]
        if max_pairs is not None and len(k) > max_pairs:  # evenly spread over the pairs
            keep = np.linspace(0, len(k) - 1, max_pairs).round().astype(np.int64)
            k, j = k[keep], j[keep]
        pairs.append((k, j))
    # the hand interpolated only at the eye instants some pair uses
    need = np.unique(np.concatenate([np.concatenate([k, j]) for k, j in pairs]))
    hand_at = se3.interpolate_poses(t_h, hands, t_e[need])
    x_inv = se3.inv(x)
    results = []
    for h, (k, j) in zip(hs, pairs, strict=True):
        b = se3.relative(hand_at[np.searchsorted(need, k)], hand_at[np.searchsorted(need, j)])  # hand frame at t_k
        pred = eyes[k] @ x_inv @ b @ x  # eq. (18)
        rot_err = np.rad2deg(se3.rotation_error_rad(eyes[j], pred))
        trans_err = se3.translation_error(eyes[j], pred) * 1e3
        motion_rot = np.rad2deg(se3.rotation_error_rad(eyes[k], eyes[j]))
        motion_trans = se3.translation_error(eyes[k], eyes[j]) * 1e3
        if len(k) == 0:
            log.warning("no eye sample pairs %.3f s apart (tolerance %.3f s) where the hand is covered", h, tol)
        results.append(HorizonPrediction(h, t_e[k], t_e[j] - t_e[k], rot_err, trans_err, motion_rot, motion_trans))
        log.debug(
            "eq. (18) horizon %.3f s: %d pairs, rotation median %.4f deg, translation median %.3f mm",
            h,
            len(k),
            float(np.median(rot_err)) if len(k) else float("nan"),
            float(np.median(trans_err)) if len(k) else float("nan"),
        )
    return PredictionValidation(tuple(results))


def predict_from_streams(
    hand: PoseStream,
    eye: PoseStream,
    hand_T_eye: ArrayLike,
    time_offset_s: float,
    *,
    clock_drift: float = 0.0,
    drift_ref_ns: int | None = None,
    horizons_s: Sequence[float] = DEFAULT_HORIZONS_S,
    tolerance_s: float | None = None,
    max_pairs: int | None = None,
) -> PredictionValidation:
    """:func:`predict_camera_poses` on two pose streams with a calibration's offset (and drift).

    Times of the result are seconds since the hand stream's first sample (like ``Quality.residual_t_s``). The
    streams are not checked again (a :class:`~calib.streams.PoseStream` was checked when it was built).
    """
    origin = int(hand.t_ns[0])
    eye_t = eye_times_on_hand_clock(eye.t_ns, origin, time_offset_s, clock_drift, drift_ref_ns)
    order = np.argsort(eye_t, kind="stable")
    keep = np.concatenate([[True], np.diff(eye_t[order]) > 0])
    return _predict(
        hand.t_s(origin),
        hand.poses,
        eye_t[order][keep],
        eye.poses[order][keep],
        hand_T_eye,
        horizons_s,
        tolerance_s,
        BRIDGE_PERIODS / hand.rate_hz,
        max_pairs,
    )


def _as_points(arr: ArrayLike, dim: int, name: str, i: int) -> FloatArray:
    a = np.asarray(arr, dtype=np.float64)
    if a.size % dim or (a.ndim >= 2 and a.shape[-1] != dim):
        raise PoseDataError(f"{name}[{i}] must hold points of {dim} coordinates, got shape {a.shape}")
    a = a.reshape(-1, dim)
    if not np.all(np.isfinite(a)):
        raise PoseDataError(f"{name}[{i}] contains NaN or infinite coordinates")
    return a


def _camera_model(camera_matrix: ArrayLike, dist_coeffs: ArrayLike | None) -> tuple[FloatArray, FloatArray]:
    """K (3, 3) and OpenCV's distortion coefficients (zeros when None), checked."""
    k_mat = np.asarray(camera_matrix, dtype=np.float64)
    if k_mat.shape != (3, 3) or not np.all(np.isfinite(k_mat)):
        raise CalibrationError(f"camera matrix must be a finite (3, 3) array, got shape {k_mat.shape}")
    dist = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=np.float64).ravel()
    if dist.size not in (0, 4, 5, 8, 12, 14):
        raise CalibrationError(f"distortion must have 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
    return k_mat, dist


def _corner_sets(
    object_points: Sequence[ArrayLike], image_points: Sequence[ArrayLike], m: int
) -> tuple[list[FloatArray], list[FloatArray]]:
    """The ``m`` frames' object points (N_i, 3) and image points (N_i, 2), checked to correspond."""
    if len(object_points) != m or len(image_points) != m:
        raise PoseDataError(
            f"{m} hand poses but {len(object_points)} object point sets and {len(image_points)} image point sets"
        )
    objs = [_as_points(o, 3, "object_points", i) for i, o in enumerate(object_points)]
    imgs = [_as_points(p, 2, "image_points", i) for i, p in enumerate(image_points)]
    for i, (o, p) in enumerate(zip(objs, imgs, strict=True)):
        if len(o) != len(p):
            raise PoseDataError(f"frame {i}: {len(o)} object points but {len(p)} image points")
    return objs, imgs


def reprojection_through_chain(
    base_T_hands: ArrayLike,
    hand_T_eye: ArrayLike,
    base_T_target: ArrayLike,
    camera_matrix: ArrayLike,
    dist_coeffs: ArrayLike | None,
    object_points: Sequence[ArrayLike],
    image_points: Sequence[ArrayLike],
    *,
    t_s: ArrayLike | None = None,
) -> ReprojectionValidation:
    """Project the board corners through base_T_target -> inv(base_T_hand) -> inv(hand_T_eye) -> K, D.

    Parameters
    ----------
    base_T_hands : (M, 4, 4) hand poses at the image instants (hand clock, i.e. after the time offset).
    hand_T_eye : (4, 4) X (camera optical frame in the hand frame).
    base_T_target : (4, 4) target (board) pose in the base frame.
    camera_matrix : (3, 3) intrinsics K (px).
    dist_coeffs : OpenCV distortion coefficients (4, 5, 8, 12 or 14 values) or None.
    object_points : M arrays (N_i, 3): corner coordinates in the target frame (metres).
    image_points : M arrays (N_i, 2): detected corners (px), in the same order.
    t_s : (M,) optional image times, kept in the result for plots.

    Returns
    -------
    ReprojectionValidation
        All frames' corners are mapped to the camera in one batch and projected by a single
        ``cv2.projectPoints`` call (identity extrinsics).
    """
    hands = se3.as_poses(base_T_hands).reshape(-1, 4, 4)
    m = len(hands)
    x = _check_rigid(hand_T_eye, "hand_T_eye")
    y = _check_rigid(base_T_target, "base_T_target")
    k_mat, dist = _camera_model(camera_matrix, dist_coeffs)
    objs, imgs = _corner_sets(object_points, image_points, m)
    counts = np.array([len(o) for o in objs], dtype=np.int64)
    frame = np.repeat(np.arange(m, dtype=np.int64), counts)
    times = None
    if t_s is not None:
        times = np.asarray(t_s, dtype=np.float64).ravel()
        if times.shape != (m,):
            raise PoseDataError(f"t_s must have {m} entries, got {times.shape}")

    eye_T_target = se3.inv(hands @ x) @ y  # (M, 4, 4): inv(X) @ inv(base_T_hand) @ base_T_target
    if counts.sum() == 0:
        nan = np.full(m, np.nan)
        zero = np.zeros(m, dtype=np.int64)
        return ReprojectionValidation(nan, float("nan"), zero, zero, np.zeros(0), np.zeros(0, np.int64), times)
    obj_all = np.concatenate(objs)
    img_all = np.concatenate(imgs)
    rot = eye_T_target[frame, :3, :3]
    cam = np.einsum("pij,pj->pi", rot, obj_all) + eye_T_target[frame, :3, 3]
    front = cam[:, 2] > 1e-9
    proj = np.full((len(cam), 2), np.nan)
    if np.any(front):
        pts, _ = cv2.projectPoints(cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k_mat, dist)
        proj[front] = pts.reshape(-1, 2)
    err = np.linalg.norm(proj - img_all, axis=1)
    n_front = np.bincount(frame[front], minlength=m).astype(np.int64)
    sq = np.bincount(frame[front], weights=err[front] ** 2, minlength=m)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_frame = np.where(n_front > 0, np.sqrt(sq / np.maximum(n_front, 1)), np.nan)
    overall = float(np.sqrt(np.mean(err[front] ** 2))) if np.any(front) else float("nan")
    behind = counts - n_front
    if behind.sum():
        log.warning("%d corners in %d frames fall behind the camera", int(behind.sum()), int(np.count_nonzero(behind)))
    return ReprojectionValidation(per_frame, overall, n_front, behind, err[front], frame[front], times)
