"""The simulated twin of :mod:`drivers.v4l2_camera`: a camera that renders a ChArUco board from a pose callable.

Frames tick on the camera's own clock, ``device_ns = device_offset + k / fps``, which runs ``drift_ppm`` fast
relative to the host clock. Frame ``k`` is exposed at the host instant its device tick corresponds to (its
``stamp_ns``), rendered from ``pose_at(stamp_ns / 1e9)`` and delivered ``latency_s`` later (``host_ns``), or when
rendering finished if that is later. A render thread keeps to the frame clock; when it falls behind it skips to
the newest frame and counts the skipped ones as dropped. Delivered frames wait in a bounded queue; when the
consumer is slow the oldest are dropped and counted. Dropped frames leave gaps in ``seq``; nothing is delayed
silently.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.base import Driver, ImagePayload, Sample, host_time_ns
from drivers.errors import DriverError, DriverIOError
from drivers.sim.render import BoardRenderer, CharucoSpec, ExposureRamp, default_intrinsics, encode_jpeg

logger = logging.getLogger(__name__)

PoseFunction = Callable[[float], ArrayLike]


@dataclass(frozen=True, slots=True)
class _Frame:
    seq: int
    capture_ns: int  # host clock
    device_ns: int  # camera clock
    deliver_ns: int  # host clock
    data: bytes


class SyntheticCameraDriver(Driver):
    """A simulated camera (kind ``"image"``) producing JPEG frames of a ChArUco board.

    Options
    -------
    pose_at : callable ``t_host_s -> eye_T_target`` (4, 4): the board pose in the camera frame at host time
        ``t_host_s`` (seconds since the Unix epoch, ``stamp_ns / 1e9``). Required; the station builds it from
        the simulated world.
    K : (3, 3) camera matrix in pixels (default: 70 deg horizontal field of view, centred principal point).
    D : OpenCV distortion coefficients, or None.
    width, height : image size in pixels (1280 x 720).
    fps : frame rate on the camera clock (30).
    squares_x, squares_y, square_length_m, marker_length_m, dictionary : the board (8 x 6, 30 mm, 22 mm,
        ``DICT_5X5_100``: fits on A4).
    latency_s : delay from exposure to delivery on the host (0.05 s).
    drift_ppm : how much faster the camera clock runs than the host clock (15 ppm).
    device_offset_s : camera clock reading when the driver opens (100 s, like an uptime clock).
    jpeg_quality : 90.
    supersample, blur_sigma_px, noise_sigma, background, black_level, white_level, color, margin_m,
        texture_px_per_square : rendering, see :class:`BoardRenderer`.
    exposure : None, a callable ``t_s -> gain`` (t since open) or ``(low, high, period_s)`` for an
        :class:`ExposureRamp`.
    queue_size : delivered frames kept for the consumer before the oldest are dropped (4).
    seed : seed of the noise generator (0).
    frame_id : ``"camera"``.
    """

    name = "sim_camera"
    kind = "image"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        o = dict(options)
        pose_at = o.pop("pose_at", None)
        if not callable(pose_at):
            raise DriverError("sim_camera: option pose_at (t_host_s -> eye_T_target 4x4) is required")
        self._pose_at: PoseFunction = pose_at
        self.width = int(o.pop("width", 1280))
        self.height = int(o.pop("height", 720))
        self.fps = float(o.pop("fps", 30.0))
        if not 0.1 <= self.fps <= 1000.0:
            raise DriverError(f"sim_camera: fps must be in [0.1, 1000], got {self.fps}")
        K = o.pop("K", None)
        self.K = default_intrinsics(self.width, self.height) if K is None else np.asarray(K, dtype=np.float64)
        D = o.pop("D", None)
        self.D = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64).ravel()
        self.latency_s = float(o.pop("latency_s", 0.05))
        self.drift_ppm = float(o.pop("drift_ppm", 15.0))
        self.device_offset_s = float(o.pop("device_offset_s", 100.0))
        self.jpeg_quality = int(o.pop("jpeg_quality", 90))
        self.queue_size = int(o.pop("queue_size", 4))
        self.frame_id = str(o.pop("frame_id", "camera"))
        if self.latency_s < 0 or abs(self.drift_ppm) > 1e4 or self.queue_size < 1 or not 1 <= self.jpeg_quality <= 100:
            raise DriverError(
                f"sim_camera: need latency_s >= 0, |drift_ppm| <= 1e4, queue_size >= 1, 1 <= jpeg_quality <= 100; got"
                f" {self.latency_s}, {self.drift_ppm}, {self.queue_size}, {self.jpeg_quality}"
            )
        exposure = o.pop("exposure", None)
        if exposure is None or callable(exposure):
            self._gain_at: Callable[[float], float] | None = exposure
        else:
            self._gain_at = ExposureRamp(*(float(v) for v in exposure))
        board_keys = ("squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary")
        render_keys = (
            "supersample",
            "blur_sigma_px",
            "noise_sigma",
            "background",
            "black_level",
            "white_level",
            "color",
            "margin_m",
            "texture_px_per_square",
        )
        seed = int(o.pop("seed", 0))
        try:
            self.spec = CharucoSpec(**{k: o.pop(k) for k in board_keys if k in o})
            render_opts = {k: o.pop(k) for k in render_keys if k in o}
            if o:
                raise DriverError(f"sim_camera: unknown options {sorted(o)}")
            self._renderer = BoardRenderer(
                self.spec, self.K, self.width, self.height, self.D, rng=np.random.default_rng(seed), **render_opts
            )
        except ValueError as exc:
            raise DriverError(f"sim_camera: {exc}") from exc
        self._cond = threading.Condition()
        self._frames: deque[_Frame] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._render_dropped = 0
        self._queue_dropped = 0
        self._host_open_ns = 0
        self._device_open_ns = 0

    # -- metadata --------------------------------------------------------------------------------------
    def intrinsics(self) -> tuple[NDArray[np.float64], NDArray[np.float64], int, int]:
        """(K (3, 3), D (n,), width, height) of the simulated camera, pixels."""
        return self.K.copy(), self.D.copy(), self.width, self.height

    def board_spec(self) -> dict[str, Any]:
        """The target as printed: ``type="charuco"``, squares, lengths in metres, the OpenCV dictionary name."""
        return self.spec.as_dict()

    def describe(self) -> dict[str, Any]:
        info = {k: v for k, v in super().describe().items() if k not in ("pose_at", "K", "D", "exposure")}
        info.update(
            width=self.width,
            height=self.height,
            fps=self.fps,
            K=self.K.tolist(),
            D=self.D.tolist(),
            latency_s=self.latency_s,
            drift_ppm=self.drift_ppm,
            device_offset_s=self.device_offset_s,
            format="jpeg",
            jpeg_quality=self.jpeg_quality,
            board=self.board_spec(),
            render_dropped=self._render_dropped,
            queue_dropped=self._queue_dropped,
        )
        return info

    # -- the camera clock ------------------------------------------------------------------------------
    def _device_tick_ns(self, k: int) -> int:
        """Camera-clock time of frame ``k`` (the first frame is one period after open)."""
        return self._device_open_ns + round((k + 1) * 1e9 / self.fps)

    def _host_of_device(self, device_ns: int) -> int:
        return self._host_open_ns + round((device_ns - self._device_open_ns) / (1.0 + self.drift_ppm * 1e-6))

    def _latest_frame_at(self, host_ns: int) -> int:
        """Index of the newest frame exposed at or before ``host_ns`` (-1 before the first)."""
        device_ns = (host_ns - self._host_open_ns) * (1.0 + self.drift_ppm * 1e-6)
        return math.floor(device_ns * self.fps / 1e9 + 1e-9) - 1

    # -- lifecycle -------------------------------------------------------------------------------------
    def _open(self) -> None:
        self._stop.clear()
        self._frames.clear()
        self._error = None
        self._host_open_ns = host_time_ns()
        self._device_open_ns = round(self.device_offset_s * 1e9)
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-render", daemon=True)
        self._thread.start()
        logger.info(
            "sim_camera: %dx%d at %.3f fps, latency %.3f s, drift %.1f ppm, board %s",
            self.width,
            self.height,
            self.fps,
            self.latency_s,
            self.drift_ppm,
            self.spec,
        )

    def _close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                logger.error("sim_camera: render thread did not stop within 5 s")
            self._thread = None
        with self._cond:
            self._frames.clear()

    # -- the render thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        k = 0
        try:
            while not self._stop.is_set():
                capture_ns = self._host_of_device(self._device_tick_ns(k))
                now = host_time_ns()
                if now > self._host_of_device(self._device_tick_ns(k + 1)):
                    newest = self._latest_frame_at(now)
                    if newest > k:  # too late for frame k and more: skip to the newest frame
                        with self._cond:
                            self._render_dropped += newest - k
                            self.stats.dropped += newest - k
                        logger.debug("sim_camera: rendering fell behind, skipped frames %d..%d", k, newest - 1)
                        k = newest
                        capture_ns = self._host_of_device(self._device_tick_ns(k))
                elif capture_ns > now and self._stop.wait((capture_ns - now) / 1e9):
                    break
                self._emit(k, capture_ns)
                k += 1
        except Exception as exc:  # shown to the reader by read(), never swallowed
            logger.exception("sim_camera: render thread failed")
            with self._cond:
                self._error = exc
                self._cond.notify_all()

    def _emit(self, k: int, capture_ns: int) -> None:
        pose = np.asarray(self._pose_at(capture_ns / 1e9), dtype=np.float64)
        gain = 1.0 if self._gain_at is None else float(self._gain_at((capture_ns - self._host_open_ns) / 1e9))
        image = self._renderer.render(pose, gain)
        data = encode_jpeg(image, self.jpeg_quality)
        deliver_ns = max(capture_ns + round(self.latency_s * 1e9), host_time_ns())
        frame = _Frame(k, capture_ns, self._device_tick_ns(k), deliver_ns, data)
        with self._cond:
            self._frames.append(frame)
            self._drop_stale(host_time_ns())
            self._cond.notify_all()

    def _drop_stale(self, now_ns: int) -> None:
        """Drop the oldest delivered frames beyond ``queue_size`` (call with the lock held)."""
        delivered = sum(1 for f in self._frames if f.deliver_ns <= now_ns)
        while delivered > self.queue_size:
            self._frames.popleft()
            delivered -= 1
            self._queue_dropped += 1
            self.stats.dropped += 1

    # -- reading ---------------------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> Sample | None:
        deadline_ns = host_time_ns() + round(max(timeout_s, 0.0) * 1e9)
        with self._cond:
            while True:
                if self._error is not None:
                    raise DriverIOError(f"sim_camera: render thread failed: {self._error!r}") from self._error
                if self._stop.is_set():
                    raise DriverError("sim_camera: closed while a read() was waiting")
                now = host_time_ns()
                self._drop_stale(now)
                if self._frames and self._frames[0].deliver_ns <= now:
                    frame = self._frames.popleft()
                    break
                wake_ns = deadline_ns if not self._frames else min(deadline_ns, self._frames[0].deliver_ns)
                if now >= deadline_ns:
                    return None
                self._cond.wait(max(wake_ns - now, 0) / 1e9)
        payload = ImagePayload(self.frame_id, "jpeg", frame.data, self.width, self.height)
        return Sample(frame.deliver_ns, frame.capture_ns, frame.device_ns, frame.seq, "image", payload)
