"""The target in one image: board corners and the board's pose by planar PnP (:class:`TargetDetector`).

One frame (:meth:`TargetDetector.detect`):

1. decode (encoded JPEG/PNG bytes with ``cv2.imdecode``, or a grey / BGR uint8 array);
2. corners: ChArUco with ``cv2.aruco.CharucoDetector.detectBoard`` (markers may be found on a half-resolution
   copy, the ChArUco corners are always interpolated and refined at full resolution), or a chessboard with
   ``cv2.findChessboardCornersSB``;
3. rejections, counted by reason: too few corners, corners (nearly) on one line (the smallest / largest singular
   value of the centred board points below ``min_spread``), no PnP solution, reprojection RMS above
   ``max_rms_px``;
4. with intrinsics: ``cv2.solvePnP(SOLVEPNP_IPPE)`` then Levenberg-Marquardt refinement (``solvePnPRefineLM``).

Along a stream, :mod:`calib.vision.tracking` searches each frame where the previous ones put the board, and
:mod:`calib.vision.detection` detects a whole stream in worker processes; both build on this module.

Frames: ``eye_T_target`` maps board points (metres, board frame of :mod:`calib.vision.board`) to camera coordinates
(x right, y down, z forward): what ``solvePnP`` returns. ``target_T_eye`` is its inverse, the eye stream's pose.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib import se3
from calib.errors import DetectionError
from calib.vision.board import BoardSpec

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
ImageInput = bytes | bytearray | memoryview | NDArray[Any]

DECODE_FAILED = "decode failed"
NO_BOARD = "no board"
TOO_FEW_CORNERS = "too few corners"
COLLINEAR = "collinear corners"
PNP_FAILED = "pnp failed"
REPROJECTION = "reprojection error"
#: every reason a frame can be rejected for, in the order the checks run
REASONS: tuple[str, ...] = (DECODE_FAILED, NO_BOARD, TOO_FEW_CORNERS, COLLINEAR, PNP_FAILED, REPROJECTION)

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
#: half size of the final sub-pixel window: at most this fraction of the corner spacing, and for ChArUco at most
#: 3/4 of the gap between a corner and the markers' edges. A window that reaches the markers' edges pulls the
#: corners: on the 8 x 6 board (22 mm markers in 30 mm squares, gap 13 % of the spacing; rendered 720p frames) the
#: rotation error's median was 0.016 deg with 0.1, 0.020 with 0.15 and 0.032 with 0.2.
MAX_FINAL_WINDOW_OF_SPACING = 0.15
#: images with a shorter side of at least this many pixels have their markers searched at half resolution. Not
#: 720p: there a board 0.35-0.9 m away tilted up to 45 deg loses markers at half resolution (benchmarks/
#: bench_detection.py, random poses: 98 % of the frames usable instead of 100 %, rotation error median 0.046
#: instead of 0.039 deg), and along a stream most frames are tracked (calib.vision.tracking), which needs no markers.
HALF_RESOLUTION_MARKERS_FROM_PX = 1000


@dataclass(frozen=True)
class DetectionConfig:
    """Acceptance thresholds and speed knobs of the detector.

    Attributes
    ----------
    min_corners : fewest corners a usable frame has (None: 6 for ChArUco, every corner for a chessboard).
    min_spread : smallest accepted ratio of the smallest to the largest singular value of the centred board
        points; 0 for corners on one line, about 0.5-1 for a full board.
    max_rms_px : largest accepted reprojection RMS of the PnP pose, pixels.
    marker_scale : ChArUco markers are searched at this fraction of the resolution (None: 0.5 when the shorter
        image side is at least :data:`HALF_RESOLUTION_MARKERS_FROM_PX`, else 1.0); corners are always refined at
        full resolution.
    chessboard_flags : flags of ``cv2.findChessboardCornersSB`` (OpenCV's default 0 gave the lowest
        reprojection error on real images; ``CALIB_CB_NORMALIZE_IMAGE`` helps under uneven light).
    track : in a stream with intrinsics, search each frame's corners where the previous frames predict them
        (:mod:`calib.vision.tracking`), detecting from scratch when the prediction fails.
    track_refresh : with ``track``, a frame is detected from scratch at least every this many frames (to pick
        up corners that came into view).
    """

    min_corners: int | None = None
    min_spread: float = 0.08
    max_rms_px: float = 1.5
    marker_scale: float | None = None
    chessboard_flags: int = 0
    track: bool = True
    track_refresh: int = 15

    def __post_init__(self) -> None:
        if self.min_corners is not None and self.min_corners < 4:
            raise DetectionError(f"min_corners must be at least 4 (planar PnP needs 4 points), got {self.min_corners}")
        if not 0.0 <= self.min_spread < 1.0:
            raise DetectionError(f"min_spread must be in [0, 1), got {self.min_spread}")
        if not self.max_rms_px > 0:
            raise DetectionError(f"max_rms_px must be positive, got {self.max_rms_px}")
        if self.marker_scale is not None and not 0.2 <= self.marker_scale <= 1.0:
            raise DetectionError(f"marker_scale must be in [0.2, 1], got {self.marker_scale}")
        if self.track_refresh < 1:
            raise DetectionError(f"track_refresh must be at least 1 frame, got {self.track_refresh}")


@dataclass(frozen=True, eq=False)
class Detection:
    """The target in one frame.

    Attributes
    ----------
    ok : whether the frame is usable.
    reason : one of :data:`REASONS` when rejected, else None.
    image_points : (N, 2) corner pixels (OpenCV convention: integer pixel centres), float64.
    object_points : (N, 3) the same corners in the board frame, metres.
    corner_ids : (N,) board corner ids (indices into :meth:`BoardSpec.object_points`).
    eye_T_target : (4, 4) board pose in the camera frame, None without intrinsics or when rejected.
    target_T_eye : (4, 4) camera pose in the board frame (the inverse), or None.
    reprojection_rms_px : RMS reprojection error of the pose (NaN without one).
    image_size : (width, height) of the decoded image, or None when it did not decode.
    tracked : found where the previous frames predicted it (:mod:`calib.vision.tracking`), not from scratch.
    """

    ok: bool
    reason: str | None
    image_points: FloatArray
    object_points: FloatArray
    corner_ids: NDArray[np.int64]
    eye_T_target: FloatArray | None = None
    target_T_eye: FloatArray | None = None
    reprojection_rms_px: float = float("nan")
    image_size: tuple[int, int] | None = None
    tracked: bool = False

    @property
    def n_corners(self) -> int:
        return len(self.corner_ids)


def _rejected(reason: str, size: tuple[int, int] | None = None, img: Any = None, obj: Any = None, ids: Any = None):
    empty2, empty3 = np.zeros((0, 2)), np.zeros((0, 3))
    return Detection(
        False,
        reason,
        empty2 if img is None else img,
        empty3 if obj is None else obj,
        np.zeros(0, np.int64) if ids is None else ids,
        image_size=size,
    )


def decode_image(image: ImageInput) -> NDArray[np.uint8] | None:
    """A grey (H, W) uint8 image from encoded bytes or a grey / BGR / BGRA uint8 array; None if impossible."""
    if isinstance(image, bytes | bytearray | memoryview):
        buf = np.frombuffer(image, dtype=np.uint8)
        if buf.size == 0:
            return None
        try:
            gray = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        except cv2.error:
            return None
        return np.asarray(gray, dtype=np.uint8) if gray is not None and gray.size else None
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.size == 0:
        return None
    if arr.ndim == 2:
        return arr.astype(np.uint8, copy=False)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if arr.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return np.asarray(cv2.cvtColor(arr, code), dtype=np.uint8)
    return None


def spread_ratio(object_points: ArrayLike) -> float:
    """Smallest / largest singular value of the centred in-plane board points ``(N, 2|3)`` (0 when collinear)."""
    pts = np.asarray(object_points, dtype=np.float64)[:, :2]
    if len(pts) < 3:
        return 0.0
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


class TargetDetector:
    """Detects one board in frames; builds the OpenCV detector once.

    Parameters
    ----------
    spec : the board.
    K : (3, 3) camera matrix in pixels, or None to return corners only (for intrinsic calibration).
    D : OpenCV distortion coefficients (4, 5, 8, 12 or 14), or None for none.
    config : thresholds (default :class:`DetectionConfig`).
    """

    def __init__(
        self,
        spec: BoardSpec,
        K: ArrayLike | None = None,
        D: ArrayLike | None = None,
        config: DetectionConfig | None = None,
    ) -> None:
        self.spec = spec
        self.config = config or DetectionConfig()
        self.K, self.D = checked_intrinsics(K, D)
        default_min = 6 if spec.type == "charuco" else spec.n_corners
        self.min_corners = default_min if self.config.min_corners is None else self.config.min_corners
        self._board_points = spec.object_points()
        self._final_window_of_spacing = MAX_FINAL_WINDOW_OF_SPACING
        if spec.type == "charuco":
            gap = (spec.square_length_m - spec.marker_length_m) / 2.0 / spec.square_length_m
            self._final_window_of_spacing = min(MAX_FINAL_WINDOW_OF_SPACING, 0.75 * gap)
        if spec.type == "charuco":
            self._board = spec.opencv_board()
            self._charuco = cv2.aruco.CharucoDetector(self._board)
            self._markers = cv2.aruco.ArucoDetector(spec.opencv_dictionary(), cv2.aruco.DetectorParameters())

    # -- corners -----------------------------------------------------------------------------------------
    def _marker_scale(self, gray: NDArray[np.uint8]) -> float:
        if self.config.marker_scale is not None:
            return self.config.marker_scale
        return 0.5 if min(gray.shape) >= HALF_RESOLUTION_MARKERS_FROM_PX else 1.0

    def _charuco_corners(self, gray: NDArray[np.uint8]) -> tuple[Any, Any, bool] | None:
        """(image points (N, 1, 2) float32, ids (N, 1)) or None when no marker is seen."""
        scale = self._marker_scale(gray)
        if scale >= 1.0:
            corners, ids, _, marker_ids = self._charuco.detectBoard(gray)
        else:
            small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            m_corners, marker_ids, _ = self._markers.detectMarkers(small)
            if marker_ids is None or len(marker_ids) == 0:
                return None
            # pixel centres: full = (small + 0.5) / scale - 0.5
            full = tuple(((c + 0.5) / scale - 0.5).astype(np.float32) for c in m_corners)
            corners, ids, _, marker_ids = self._charuco.detectBoard(gray, markerCorners=full, markerIds=marker_ids)
        if marker_ids is None or len(marker_ids) == 0:
            return None
        return corners, ids, scale < 1.0

    def _refine_small_window(self, gray: NDArray[np.uint8], img: Any, spacing_px: float | None = None) -> Any:
        # After markers found at low resolution (or corners predicted, calib.vision.tracking), one more sub-pixel pass
        # with a window that sees the corner's own two squares only brings the corners to full-resolution accuracy.
        if spacing_px is None:
            pts = img.reshape(-1, 2).astype(np.float64)
            dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
            np.fill_diagonal(dist, np.inf)
            spacing_px = float(np.median(dist.min(axis=1)))
        win = int(np.clip(self._final_window_of_spacing * spacing_px, 2, 12))
        return cv2.cornerSubPix(gray, img.reshape(-1, 1, 2).astype(np.float32), (win, win), (-1, -1), _SUBPIX_CRITERIA)

    def _chessboard_corners(self, gray: NDArray[np.uint8]) -> Any | None:
        nx, ny = self.spec.corners_xy
        found, corners = cv2.findChessboardCornersSB(gray, (nx, ny), flags=self.config.chessboard_flags)
        if not found or corners is None or len(corners) != nx * ny:
            return None
        return _orient_chessboard(gray, corners.reshape(-1, 2).astype(np.float64), nx, ny)

    # -- one frame ---------------------------------------------------------------------------------------
    def detect(self, image: ImageInput) -> Detection:
        """Detect the board in one frame and, with intrinsics, its pose."""
        gray = decode_image(image)
        if gray is None:
            return _rejected(DECODE_FAILED)
        size = (int(gray.shape[1]), int(gray.shape[0]))
        if self.spec.type == "charuco":
            found = self._charuco_corners(gray)
            if found is None:
                return _rejected(NO_BOARD, size)
            corners, ids, downscaled = found
            if ids is None or len(ids) < self.min_corners:
                n_ids = np.zeros(0, np.int64) if ids is None else ids.reshape(-1).astype(np.int64)
                pts = np.zeros((0, 2)) if corners is None else corners.reshape(-1, 2).astype(np.float64)
                return _rejected(TOO_FEW_CORNERS, size, pts, self._board_points[n_ids], n_ids)
            if downscaled:
                corners = self._refine_small_window(gray, corners)
            obj, img = self._board.matchImagePoints(corners, ids)
            obj, img = obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64)
            corner_ids = ids.reshape(-1).astype(np.int64)
        else:
            pts = self._chessboard_corners(gray)
            if pts is None:
                return _rejected(NO_BOARD, size)
            img, obj = pts, self._board_points
            corner_ids = np.arange(len(obj), dtype=np.int64)
        if spread_ratio(obj) < self.config.min_spread:
            return _rejected(COLLINEAR, size, img, obj, corner_ids)
        if self.K is None or self.D is None:
            return Detection(True, None, img, obj, corner_ids, image_size=size)
        pose = self._pose(obj, img, self.K, self.D)
        if pose is None:
            return _rejected(PNP_FAILED, size, img, obj, corner_ids)
        eye_T_target, rms = pose
        if rms > self.config.max_rms_px:
            return Detection(False, REPROJECTION, img, obj, corner_ids, reprojection_rms_px=rms, image_size=size)
        return Detection(True, None, img, obj, corner_ids, eye_T_target, se3.inv(eye_T_target), rms, size)

    @staticmethod
    def _pose(obj: FloatArray, img: FloatArray, K: FloatArray, D: FloatArray) -> tuple[FloatArray, float] | None:
        """Planar PnP (IPPE) refined by Levenberg-Marquardt; ``(eye_T_target, rms_px)`` or None."""
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, D, flags=cv2.SOLVEPNP_IPPE)
            if not ok:
                return None
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, D, rvec, tvec)
            proj, _ = cv2.projectPoints(obj, rvec, tvec, K, D)
        except cv2.error as exc:
            logger.debug("PnP failed on %d corners: %s", len(obj), exc)
            return None
        rvec, tvec = np.asarray(rvec, np.float64).reshape(3), np.asarray(tvec, np.float64).reshape(3)
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))) or tvec[2] <= 0:
            return None
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
        return se3.matrix_from_pos_rotvec(tvec, rvec), rms


def checked_intrinsics(K: ArrayLike | None, D: ArrayLike | None) -> tuple[FloatArray | None, FloatArray | None]:
    """``(K, D)`` as float64 arrays (``D`` zeros when only ``K`` is given), or ``(None, None)`` without ``K``.

    Raises
    ------
    DetectionError : ``D`` without ``K``, or a camera matrix or coefficients that are not usable.
    """
    if K is None:
        if D is not None:
            raise DetectionError("distortion coefficients were given without a camera matrix")
        return None, None
    k = np.asarray(K, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise DetectionError(f"K must be a finite (3, 3) camera matrix with positive focal lengths, got {k.tolist()}")
    if D is None:
        return k, np.zeros(5)
    d = np.asarray(D, dtype=np.float64).reshape(-1)
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise DetectionError(f"D must hold 4, 5, 8, 12 or 14 finite coefficients, got {d.tolist()}")
    return k, d


def _orient_chessboard(gray: NDArray[np.uint8], pts: FloatArray, nx: int, ny: int) -> FloatArray:
    """Corners ordered so that the outer square at corner 0 is the light one (a consistent board frame).

    This is the order ``findChessboardCornersSB`` returns in practice; the check makes it a guarantee. Only an
    asymmetric board (``nx + ny`` odd: its two diagonal outer squares differ in colour) can be told
    apart from its 180-degree rotation; a symmetric board keeps OpenCV's order.
    """
    if (nx + ny) % 2 == 0:
        return pts
    grid = np.stack(np.meshgrid(np.arange(nx, dtype=np.float64), np.arange(ny, dtype=np.float64)), -1).reshape(-1, 2)
    H, _ = cv2.findHomography(grid, pts)
    if H is None:
        return pts
    probe = np.array([[-0.5, -0.5], [nx - 0.5, ny - 0.5]]).reshape(-1, 1, 2)
    uv = cv2.perspectiveTransform(probe, H).reshape(-1, 2)
    h, w = gray.shape
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    first, last = gray[v, u].astype(int)
    return pts[::-1].copy() if first < last else pts
