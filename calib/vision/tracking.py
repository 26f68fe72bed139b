"""Detection that uses what it knows: the board in a frame of a stream, searched where the previous frames put it.

Between frames of a stream the board moves a few pixels. :class:`SequenceDetector` predicts its pose from the
last two usable frames (constant velocity of the camera relative to the board, scaled to the frame interval),
projects the corners the previous frame saw, and refines them at full resolution with ``cv2.cornerSubPix`` in a
window well inside a square. The prediction is accepted only when every corner converged near its prediction
(less than :data:`MAX_SHIFT_OF_SPACING` of the corner spacing, so a corner never slides to its neighbour, which
would give a consistent but shifted board), every corner still shows the checker pattern it showed when the board
was last detected from scratch (the sign and size of the contrast between its diagonal squares: a blank frame or
a covered corner does not), and the PnP pose passes the detector's checks; otherwise, and at
least every ``track_refresh`` frames (to pick up corners that came into view), the frame is detected from
scratch (:meth:`calib.vision.target.TargetDetector.detect`). Finding the markers from scratch costs 3-4 times what
the prediction does.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.vision.target import Detection, ImageInput, TargetDetector, decode_image, spread_ratio

FloatArray = NDArray[np.float64]

#: a tracked corner may converge at most this fraction of the corner spacing away from its prediction
MAX_SHIFT_OF_SPACING = 0.25
#: the search window's half size, as a fraction of the corner spacing (inside the square: no neighbour corner)
SEARCH_WINDOW_OF_SPACING = 0.3
#: the checker pattern is verified at points this fraction of a square from each corner, diagonally (inside the
#: gap between a corner and the ChArUco markers, so only the corner's own four squares are sampled)
QUADRANT_OFFSET_OF_SQUARE = 0.07
#: a tracked corner's checker contrast must keep the sign and at least this fraction of the size it had when the
#: board was last detected from scratch (a blank or foreign patch has none; an occluded corner loses it)
MIN_CONTRAST_KEPT = 0.3
#: grey levels: a corner of less contrast than this at the detection from scratch is never tracked
MIN_CONTRAST = 4.0
#: frame intervals that differ by more than this factor (two frames dropped): the velocity is not extrapolated
MAX_INTERVAL_RATIO = 3.5

_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def predict_pose(t_ns: int, history: list[tuple[int, FloatArray]]) -> FloatArray | None:
    """``eye_T_target`` at ``t_ns`` from the last one or two usable frames ``(t_ns, eye_T_target)``."""
    if not history:
        return None
    t1, p1 = history[-1]
    if len(history) < 2:
        return p1
    t0, p0 = history[-2]
    dt_prev, dt = t1 - t0, t_ns - t1
    if dt_prev <= 0 or dt <= 0 or not (1 / MAX_INTERVAL_RATIO <= dt / dt_prev <= MAX_INTERVAL_RATIO):
        return p1
    step = p1 @ se3.inv(p0)  # eye1_T_eye0: the camera's motion over the last interval, in its own frame
    ratio = dt / dt_prev
    if abs(ratio - 1.0) > 0.1:  # a frame was dropped (stamps jitter by a few per cent: no scaling needed there)
        step = se3.exp(se3.log(step) * ratio)
    return step @ p1


class SequenceDetector:
    """Detects the board frame after frame, predicting it from the previous frames (see the module docstring).

    Without intrinsics (corners only) or with ``config.track`` off every frame is detected from scratch.
    """

    def __init__(self, detector: TargetDetector) -> None:
        self.detector = detector
        self._history: list[tuple[int, FloatArray]] = []
        self._ids: NDArray[np.int64] | None = None
        self._since_full = 0
        self._contrast = np.full(len(detector._board_points), np.nan)  # per corner id, at the last full detection
        self.tracked = 0

    def reset(self) -> None:
        self._history, self._ids, self._since_full = [], None, 0

    def detect(self, t_ns: int, image: ImageInput) -> Detection:
        """The board in the frame taken at ``t_ns`` (after the frames given before it)."""
        det = self.detector
        gray = decode_image(image)
        if gray is None:
            self.reset()
            return det.detect(image)  # rejected as undecodable
        if det.config.track and self._ids is not None and self._since_full < det.config.track_refresh:
            predicted = predict_pose(t_ns, self._history)
            found = None if predicted is None else self._track(gray, predicted)
            if found is not None:
                self._since_full += 1
                self.tracked += 1
                self._keep(t_ns, found)
                return found
        out = det.detect(gray)
        self._since_full = 1
        self._keep(t_ns, out)
        if det.config.track and self._ids is not None and out.eye_T_target is not None:
            self._contrast[:] = np.nan
            self._contrast[out.corner_ids] = self._checker_contrast(
                gray, out.object_points, out.image_points, out.eye_T_target
            )
        return out

    def _keep(self, t_ns: int, found: Detection) -> None:
        if not found.ok or found.eye_T_target is None:
            self.reset()
            return
        self._history = [*self._history[-1:], (t_ns, found.eye_T_target)]
        self._ids = found.corner_ids

    def _track(self, gray: NDArray[np.uint8], eye_T_target: FloatArray) -> Detection | None:
        """The corners of ``self._ids`` refined around their projection with ``eye_T_target``, or None."""
        det = self.detector
        assert det.K is not None and det.D is not None and self._ids is not None
        ids = self._ids
        obj = det._board_points[ids]
        rvec, _ = cv2.Rodrigues(eye_T_target[:3, :3])
        tvec = eye_T_target[:3, 3]
        if tvec[2] <= 0:
            return None
        proj, _ = cv2.projectPoints(obj, rvec, tvec, det.K, det.D)
        proj = proj.reshape(-1, 2)
        if len(proj) < 2 or not np.all(np.isfinite(proj)):
            return None
        d = np.linalg.norm(proj[:, None, :] - proj[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        spacing = float(np.median(d.min(axis=1)))
        win = int(np.clip(SEARCH_WINDOW_OF_SPACING * spacing, 3, 15))
        h, w = gray.shape
        margin = win + 2
        inside = (proj[:, 0] >= margin) & (proj[:, 0] <= w - 1 - margin)
        inside &= (proj[:, 1] >= margin) & (proj[:, 1] <= h - 1 - margin)
        if np.count_nonzero(inside) < det.min_corners:
            return None
        ids, obj, start = ids[inside], obj[inside], proj[inside]
        pts = cv2.cornerSubPix(gray, start.reshape(-1, 1, 2).astype(np.float32), (win, win), (-1, -1), _CRITERIA)
        pts = det._refine_small_window(gray, pts, spacing).reshape(-1, 2).astype(np.float64)
        if not np.all(np.linalg.norm(pts - start, axis=1) < MAX_SHIFT_OF_SPACING * spacing):
            return None
        if spread_ratio(obj) < det.config.min_spread:
            return None
        ref = self._contrast[ids]
        contrast = self._checker_contrast(gray, obj, pts, eye_T_target)
        if not np.all((np.abs(ref) >= MIN_CONTRAST) & (contrast * np.sign(ref) >= MIN_CONTRAST_KEPT * np.abs(ref))):
            return None  # NaN (a corner not seen from scratch) fails too
        pose = det._pose(obj, pts, det.K, det.D)
        if pose is None or pose[1] > det.config.max_rms_px:
            return None
        size = (int(w), int(h))
        return Detection(True, None, pts, obj, ids, pose[0], se3.inv(pose[0]), pose[1], size, tracked=True)

    def _checker_contrast(
        self, gray: NDArray[np.uint8], obj: FloatArray, pts: FloatArray, eye_T_target: FloatArray
    ) -> FloatArray:
        """Per corner ``(N,)``: the mean grey of one diagonal pair of its squares minus the other's, sampled
        :data:`QUADRANT_OFFSET_OF_SQUARE` of a square from the corner at pixels ``pts`` (N, 2), the offsets
        foreshortened as ``eye_T_target`` sees the board."""
        det = self.detector
        assert det.K is not None and det.D is not None
        q = QUADRANT_OFFSET_OF_SQUARE * det.spec.square_length_m
        offsets = np.array([[q, q, 0.0], [-q, -q, 0.0], [q, -q, 0.0], [-q, q, 0.0]])
        n = len(obj)
        around = np.vstack([obj, (obj[:, None, :] + offsets[None]).reshape(-1, 3)])
        rvec, _ = cv2.Rodrigues(eye_T_target[:3, :3])
        uv, _ = cv2.projectPoints(around, rvec, eye_T_target[:3, 3], det.K, det.D)
        uv = uv.reshape(-1, 2)
        where = pts[:, None, :] + (uv[n:].reshape(n, 4, 2) - uv[:n, None, :])
        mx = where[..., 0].astype(np.float32).reshape(1, -1)
        my = where[..., 1].astype(np.float32).reshape(1, -1)
        grey = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        v = np.asarray(grey, np.float64).reshape(n, 4)
        return 0.5 * (v[:, 0] + v[:, 1] - v[:, 2] - v[:, 3])
