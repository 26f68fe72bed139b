"""The camera's exposure in the pose-level pipeline: frame stamps moved to mid-exposure, blurred frames left out.

* :func:`to_mid_exposure`: each detection's stamp (the buffer timestamp) moves by
  :meth:`~calib.camera_timing.CameraTiming.mid_exposure_offset_s` to the middle of the exposure of the frame's
  middle row, the instant a per-frame pose of a blurred, rolling-shutter frame stands for best.
* :func:`motion_blur_px`: how far the fastest board corner moves in the image during each frame's exposure,
  from the eye poses' own differences (central differences of the projected board corners over neighbouring
  frames, one-sided at the ends and across gaps).
* :func:`leave_out_blurred`: frames above :data:`~calib.camera_timing.BLUR_LIMIT_PX` are left out and counted
  (reason ``motion blur``): their corners are smeared along the motion, and the detector's corner sits somewhere
  along the smear.
* :func:`correct_rolling_shutter`: each rolling-shutter frame's pose re-solved at the middle row's instant; frames
  without a close neighbour are left out and counted (reason ``rolling shutter not corrected``).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import MutableMapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.camera_timing import BLUR_LIMIT_PX, CameraTiming
from calib.vision.detection import DetectionSet
from common.units import NS_PER_S

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: the detection set's rejection reason for frames left out by :func:`leave_out_blurred`
MOTION_BLUR = "motion blur"
#: the detection set's rejection reason for frames :func:`correct_rolling_shutter` could not correct
ROLLING_SHUTTER = "rolling shutter not corrected"
#: neighbours further apart than this many median frame periods are not used for a frame's velocity
_MAX_GAP_PERIODS = 3.0
#: the rolling-shutter correction's neighbours: at most this many median frame periods from the frame (a demo
#: recording with two thirds of its frames dropped: 187 of 203 frames corrected, X 0.003 deg / 0.03 mm off; the
#: 16 left out were skewed by 1.8 mm each, and kept they had put X 0.21 mm and the offset 0.5 ms off)
RS_NEIGHBOUR_PERIODS = 4.0


def to_mid_exposure(det: DetectionSet, timing: CameraTiming) -> DetectionSet:
    """The detections with every stamp moved from the buffer timestamp to mid-exposure of the middle row."""
    shift_ns = round(timing.mid_exposure_offset_s() * NS_PER_S)
    if shift_ns == 0:
        return det
    return dataclasses.replace(det, t_ns=det.t_ns + np.int64(shift_ns))


def correct_rolling_shutter(
    det: DetectionSet,
    timing: CameraTiming,
    K: NDArray[np.float64],
    D: NDArray[np.float64],
    iterations: int = 2,
    leave_out: bool = True,
    threads: int | None = None,
    solved_before: MutableMapping[bytes, FloatArray] | None = None,
) -> tuple[DetectionSet, int]:
    """The per-frame poses of a rolling-shutter camera re-solved at the instant of the middle row.

    Row ``r`` of a frame is exposed ``(r - (H - 1) / 2) * line_delay`` after the middle row, so a moving board's
    corners come from different instants and one PnP pose of all of them is skewed (on the demo station, 30 us
    per row: 0.07 deg / 0.9 mm in X and 2.3 ms in the offset). Each corner is moved back to where it was at the
    middle row's instant, along its image velocity (the corner projected through the neighbouring frames' poses:
    central differences, one-sided where only one neighbour is within :data:`RS_NEIGHBOUR_PERIODS` frame
    periods), and the pose solved again (Levenberg-Marquardt from the previous one); ``iterations`` times, the
    velocities from the corrected poses. A frame with no neighbour that close (dropped frames around it) cannot be
    corrected: with ``leave_out`` it is left out and counted under :data:`ROLLING_SHUTTER` (its skew would bias the
    calibration: on the demo station with two thirds of the frames dropped, 1.8 mm median against 0.12 mm for the
    corrected frames' poses), else it keeps its pose. Returns the detections with new ``target_T_eyes`` (the corners as
    detected) and how many frames were corrected. Needs the stamps at the middle row (:func:`to_mid_exposure`).
    The frames are re-solved on ``threads`` threads (default ``os.cpu_count()``; OpenCV's projection and
    Levenberg-Marquardt release the GIL), each frame on its own as on one thread: the result does not depend on it.
    ``solved_before``: the re-solved poses of earlier calls, by everything a frame's solve depends on (its corners,
    its and its neighbours' poses and stamps, the timing, K, D: :func:`_solve_key`); a frame found there is not
    solved again and every frame solved is added (a recording's frames solved while it is written, a few at a time,
    give at its end what solving them all gives: the same numbers)."""
    import cv2

    m = len(det)
    if timing.line_delay_s == 0 or m < 2 or det.target_T_eyes is None:
        return det, 0
    t = det.t_ns.astype(np.float64) / NS_PER_S
    limit = RS_NEIGHBOUR_PERIODS * float(np.median(np.diff(t)))
    before_ok = np.r_[False, np.diff(t) <= limit]  # frame k-1 is close enough
    after_ok = np.r_[np.diff(t) <= limit, False]  # frame k+1 is
    k_all = np.arange(m)
    prev = np.where(before_ok, k_all - 1, k_all)
    nxt = np.where(after_ok, k_all + 1, k_all)
    ok = (before_ok | after_ok) & (t[nxt] - t[prev] > 0)
    solved = se3.inv(det.target_T_eyes)  # eye_T_target per frame
    mid_row = (timing.height_px - 1) / 2.0
    dist = np.asarray(D, dtype=np.float64).ravel()
    frames = np.flatnonzero(ok)
    fixed = np.r_[mid_row, timing.line_delay_s, np.asarray(K, np.float64).ravel(), dist].tobytes()

    def resolve(part: NDArray[np.int64], solved: FloatArray, rvecs: list[Any], new: FloatArray) -> None:
        """Frames ``part`` re-solved from the previous iteration's poses ``solved``, each into its row of ``new``."""
        for k in part:
            obj = det.object_points[k].reshape(-1, 1, 3)
            img = det.image_points[k].reshape(-1, 2)
            key = b""
            if solved_before is not None:
                key = _solve_key(obj, img, solved[k], solved[prev[k]], solved[nxt[k]], t[prev[k]], t[nxt[k]], fixed)
                known = solved_before.get(key)
                if known is not None:
                    new[k] = known
                    continue
            a, _ = cv2.projectPoints(obj, rvecs[prev[k]], solved[prev[k], :3, 3], K, dist)
            b, _ = cv2.projectPoints(obj, rvecs[nxt[k]], solved[nxt[k], :3, 3], K, dist)
            velocity = (b.reshape(-1, 2) - a.reshape(-1, 2)) / (t[nxt[k]] - t[prev[k]])  # px/s per corner
            dt = (img[:, 1] - mid_row) * timing.line_delay_s  # each corner's row after the middle row
            at_mid = (img - velocity * dt[:, None]).reshape(-1, 1, 2)
            tvec0 = solved[k, :3, 3].reshape(3, 1).copy()  # (3, 1): a (3,) tvec makes the LM step diverge
            rvec, tvec = cv2.solvePnPRefineLM(obj, at_mid, K, dist, rvecs[k].copy(), tvec0)
            new[k, :3, :3] = cv2.Rodrigues(rvec)[0]
            new[k, :3, 3] = np.asarray(tvec).ravel()
            if solved_before is not None:
                solved_before[key] = new[k].copy()

    n_threads = max(1, min((os.cpu_count() or 1) if threads is None else int(threads), len(frames)))
    parts = np.array_split(frames, n_threads)
    with ThreadPoolExecutor(n_threads) as pool:
        for _ in range(iterations):
            rvecs = [cv2.Rodrigues(p[:3, :3])[0] for p in solved]
            new = solved.copy()
            list(pool.map(partial(resolve, solved=solved, rvecs=rvecs, new=new), parts))
            solved = new
    n = int(ok.sum())
    log.info("rolling shutter: %d of %d frame poses re-solved at the middle row's instant", n, m)
    out = dataclasses.replace(det, target_T_eyes=se3.inv(solved))
    if leave_out and n < m:
        log.info("rolling shutter: left out %d frames without a neighbour within %.0f ms", m - n, 1e3 * limit)
        out = _keep(out, np.flatnonzero(ok), ROLLING_SHUTTER)
    return out, n


def _solve_key(obj: FloatArray, img: FloatArray, pose: FloatArray, before: FloatArray, after: FloatArray,
               t_before: float, t_after: float, fixed: bytes) -> bytes:  # fmt: skip
    """Everything one frame's rolling-shutter solve depends on, as bytes: its board points and pixels, its pose
    and its neighbours' (eye_T_target; the rotation vectors follow from them), their stamps (s) and the ``fixed``
    bytes of the middle row, the line delay, K and D."""
    head = np.array([obj.shape[0], img.shape[0]], np.int64).tobytes()
    times = np.array([t_before, t_after], np.float64).tobytes()
    points = np.ascontiguousarray(obj, np.float64).tobytes() + np.ascontiguousarray(img, np.float64).tobytes()
    return b"".join((head, times, points, pose.tobytes(), before.tobytes(), after.tobytes(), fixed))


def _keep(det: DetectionSet, keep: NDArray[np.int64], reason: str) -> DetectionSet:
    """The detections of frames ``keep``; the others counted under ``reason``."""
    reasons = det.reasons.copy()
    reasons[reason] += len(det) - len(keep)
    return dataclasses.replace(
        det,
        t_ns=det.t_ns[keep],
        target_T_eyes=None if det.target_T_eyes is None else det.target_T_eyes[keep],
        rms_px=det.rms_px[keep],
        n_corners=det.n_corners[keep],
        reasons=reasons,
        image_points=[det.image_points[i] for i in keep],
        object_points=[det.object_points[i] for i in keep],
        corner_ids=[det.corner_ids[i] for i in keep],
    )


def _board_outline(det: DetectionSet) -> NDArray[np.float64]:
    """The outer corners of the board points seen (4, 3), board metres: the extreme detected corners."""
    pts = np.concatenate(det.object_points)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return np.array([[lo[0], lo[1], 0.0], [hi[0], lo[1], 0.0], [hi[0], hi[1], 0.0], [lo[0], hi[1], 0.0]])


def motion_blur_px(det: DetectionSet, K: NDArray[np.float64], exposure_s: float) -> NDArray[np.float64]:
    """How far (pixels, pinhole) the fastest board corner moves during each frame's exposure, (M,).

    Zero for an instantaneous exposure; NaN where a frame has no neighbour close enough in time."""
    m = len(det)
    if m == 0 or det.target_T_eyes is None or exposure_s <= 0:
        return np.zeros(m)
    eye_T_target = se3.inv(det.target_T_eyes)
    outline = _board_outline(det)
    cam = np.einsum("nij,kj->nki", eye_T_target[:, :3, :3], outline) + eye_T_target[:, None, :3, 3]
    z = cam[..., 2]
    uv = cam[..., :2] / np.where(z > 1e-6, z, np.nan)[..., None] * np.array([K[0, 0], K[1, 1]])
    t = det.t_ns.astype(np.float64) / NS_PER_S
    if m < 2:
        return np.full(m, np.nan)
    dt = np.diff(t)
    limit = _MAX_GAP_PERIODS * float(np.median(dt))
    speed = np.linalg.norm(np.diff(uv, axis=0), axis=-1).max(axis=1) / np.where(dt > 0, dt, np.nan)  # (M-1,)
    speed[dt > limit] = np.nan
    before = np.concatenate([[np.nan], speed])  # the step into frame i
    after = np.concatenate([speed, [np.nan]])  # the step out of frame i
    both = np.where(np.isnan(before), after, np.where(np.isnan(after), before, 0.5 * (before + after)))
    return np.asarray(both * exposure_s, dtype=np.float64)


@dataclass(frozen=True)
class BlurScreen:
    """What :func:`leave_out_blurred` did: the limit, the frames left out, and the blur of those looked at."""

    limit_px: float
    exposure_s: float
    frames_left_out: int
    frames_unknown: int  # no close neighbour: blur not measured, kept
    median_px: float
    p95_px: float
    max_px: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "limit_px": self.limit_px,
            "exposure_ms": 1e3 * self.exposure_s,
            "frames_left_out": self.frames_left_out,
            "frames_not_measured": self.frames_unknown,
            "median_px": round(self.median_px, 4),
            "p95_px": round(self.p95_px, 4),
            "max_px": round(self.max_px, 4),
            "estimated_from": "the eye poses' own differences (neighbouring frames)",
        }


def leave_out_blurred(
    det: DetectionSet, K: NDArray[np.float64], exposure_s: float, limit_px: float = BLUR_LIMIT_PX
) -> tuple[DetectionSet, BlurScreen]:
    """The detections without the frames whose board corners move more than ``limit_px`` during the exposure;
    those are counted under :data:`MOTION_BLUR` in ``reasons``."""
    blur = motion_blur_px(det, K, exposure_s)
    measured = blur[np.isfinite(blur)]
    drop = np.isfinite(blur) & (blur > limit_px)
    stats = (
        (float(np.median(measured)), float(np.percentile(measured, 95)), float(measured.max()))
        if len(measured)
        else (0.0, 0.0, 0.0)
    )
    screen = BlurScreen(limit_px, exposure_s, int(drop.sum()), int(np.sum(~np.isfinite(blur))), *stats)
    if not drop.any():
        return det, screen
    log.info("left out %d frames blurred by more than %.1f px during the exposure", int(drop.sum()), limit_px)
    return _keep(det, np.flatnonzero(~drop), MOTION_BLUR), screen
