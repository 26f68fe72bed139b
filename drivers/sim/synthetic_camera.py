"""The simulated twin of :mod:`drivers.v4l2_camera`: a camera that renders a ChArUco board from a pose callable.

Frames tick on the camera's own clock, ``device_ns = device_offset + k / fps``, which runs ``drift_ppm`` fast
relative to the host clock. Frame ``k`` is exposed at the host instant its device tick corresponds to (its
``stamp_ns``), rendered from ``pose_at([stamp_ns])`` (:mod:`drivers.sim.world`) and delivered ``latency_s`` later
(``host_ns``), or when rendering finished if that is later. It is rendered once the exposure of its last row has
ended (as a sensor reads a row out only once it is exposed): ``pose_at`` is asked only for instants past, which the
commanded twin's record of the robot's motion holds. A clock thread keeps to the frame clock; when it falls
behind it skips to the newest frame and counts the skipped ones as dropped. Delivered frames wait in a bounded
queue; when the consumer is slow the oldest are dropped and counted. Dropped frames leave gaps in ``seq``; nothing
is delayed silently.

A frame is exposed like a real sensor's (:mod:`drivers.sim.exposure`): over ``exposure_ms`` (motion blur, from
sub-frames rendered across the exposure), row by row with ``shutter = "rolling"`` (row ``r`` starts
``r * line_delay_us`` after row 0), and its stamp (``stamp_ns``, the buffer timestamp) marks the start of the
exposure, the start of the readout or the end of the frame (``timestamp``). The defaults are an ideal camera:
global shutter, instantaneous exposure, stamped at the exposure. ``describe()["camera_timing"]`` says which, as
a real driver does. ``stats.dropped`` counts the frames missing between two frames read, when the later one is
read (as the robot drivers count packets); frames lost before the first read (the camera runs from ``open``, the
queue keeps the newest) are ``dropped_before_first_read`` in :meth:`SyntheticCameraDriver.describe`, and its
``render_dropped`` / ``queue_dropped`` count every lost frame by cause, also before the first read and after the
last.

Rendering happens in the clock thread (``render_process=False``, the default) or in a worker process
(``render_process=True``, :mod:`drivers.sim.render_worker`; the station's choice): the thread evaluates the pose
at each capture instant and sends it to the worker, which renders and JPEG-encodes the frame off this process's
GIL and CPU share. At most ``max_in_flight`` frames wait for the worker; a frame due while that many are pending
is dropped and counted like a frame the thread was too late for.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.units import NS_PER_S
from drivers.base import Driver, ImagePayload, Sample, host_time_ns
from drivers.errors import DriverError, DriverIOError
from drivers.sim.exposure import ExposurePlan, SensorTiming, frame_span_s, plan_exposure
from drivers.sim.render import BoardRenderer, CharucoSpec, ExposureRamp, default_intrinsics, encode_jpeg
from drivers.sim.render_worker import RenderParams, RenderWorker
from drivers.sim.world import PoseAt

logger = logging.getLogger(__name__)


_BOARD_KEYS = ("squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary")
_RENDER_KEYS = (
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


def _gain_function(exposure: Any) -> Callable[[float], float] | None:
    """The ``exposure`` option as ``gain_at(t_s since open)``: None, a callable, or ``(low, high, period_s)``."""
    if exposure is None or callable(exposure):
        gain_at: Callable[[float], float] | None = exposure
        return gain_at
    return ExposureRamp(*(float(v) for v in exposure))


#: the image sizes the simulated camera renders (pixels per side)
_MIN_SIDE_PX, _MAX_SIDE_PX = 16, 8192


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
    pose_at : ``pose_at(t_ns) -> (N, 4, 4)``, ``eye_T_target`` (the board in the camera frame) at host-clock
        instants ``t_ns : (N,) int64`` (the frames' ``stamp_ns``), :mod:`drivers.sim.world`. Required; the station
        builds it from the simulated world.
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
    exposure_ms : exposure time of each row (0: instantaneous).
    shutter : ``"global"`` (default) or ``"rolling"``.
    line_delay_us : rolling shutter: delay between the exposure starts of consecutive rows (0 for global).
    timestamp : what the frame's stamp marks: ``"start_of_exposure"`` (default), ``"start_of_readout"`` or
        ``"end_of_frame"`` (:mod:`common.camera_timing`). ``latency_s`` counts from the stamp.
    exposure : None, a callable ``t_s -> gain`` (t since open) or ``(low, high, period_s)`` for an
        :class:`ExposureRamp`.
    queue_size : delivered frames kept for the consumer before the oldest are dropped (4).
    seed : seed of the noise generator (0).
    frame_id : ``"camera"``.
    render_process : render and encode in a worker process instead of a thread of this process (False).
    max_in_flight : frames the worker may have pending before a due frame is dropped (3, process mode).
    start_timeout_s : how long :meth:`open` waits for the worker process to be ready (20 s).
    reopen_timeout_s : a worker process that dies (the simulated camera unplugged) is started again, for up to
        this long (4 s, inside the recorder's 5 s stall limit; 0: never) before :meth:`read` raises; reads time out
        meanwhile, ``stats.reconnects`` counts it (process mode).
    render_nice : niceness of the worker process, 0..19 (10: it yields the CPU to the robot link at once).
    render_threads : OpenCV threads of the worker process (1).
    """

    name = "sim_camera"
    kind = "image"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        o = dict(options)
        self._take_image_options(o)
        self._take_delivery_options(o)
        render_nice, render_threads = self._take_worker_options(o)
        self._check_delivery_options()
        self._take_timing_options(o)
        self._gain_at = _gain_function(o.pop("exposure", None))
        renderer = self._build_renderer(o, render_nice, render_threads)
        self._renderer = None if self.render_process else renderer
        self._reset_state()

    # -- the options, step by step (each pops what it takes from ``o``) ----------------------------------------
    def _take_image_options(self, o: dict[str, Any]) -> None:
        """The pose callable, the image size, the frame rate and the intrinsics."""
        pose_at = o.pop("pose_at", None)
        if not callable(pose_at):
            raise DriverError("sim_camera: option pose_at (t_ns (N,) -> eye_T_target (N, 4, 4)) is required")
        self._pose_at: PoseAt = pose_at
        width, height = float(o.pop("width", 1280)), float(o.pop("height", 720))
        if not (_MIN_SIDE_PX <= width <= _MAX_SIDE_PX and _MIN_SIDE_PX <= height <= _MAX_SIDE_PX):
            raise DriverError(
                f"sim_camera: width and height must be in [{_MIN_SIDE_PX}, {_MAX_SIDE_PX}] pixels, "
                f"got {width:g} x {height:g}"
            )
        self.width, self.height = int(width), int(height)
        self.fps = float(o.pop("fps", 30.0))
        if not 0.1 <= self.fps <= 1000.0:
            raise DriverError(f"sim_camera: fps must be in [0.1, 1000], got {self.fps}")
        K = o.pop("K", None)
        self.K = default_intrinsics(self.width, self.height) if K is None else np.asarray(K, dtype=np.float64)
        D = o.pop("D", None)
        self.D = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64).ravel()

    def _take_timing_options(self, o: dict[str, Any]) -> None:
        """Exposure, shutter, line delay and the stamp's convention (after the image options: needs fps, height)."""
        try:
            self.timing = SensorTiming(
                exposure_s=float(o.pop("exposure_ms", 0.0)) * 1e-3,
                shutter=str(o.pop("shutter", "global")),
                line_delay_s=float(o.pop("line_delay_us", 0.0)) * 1e-6,
                timestamp_source=str(o.pop("timestamp", "start_of_exposure")),
                height_px=self.height,
            )
            self.timing.check_period(1.0 / self.fps)
        except ValueError as exc:
            raise DriverError(f"sim_camera: {exc}") from None
        self._subframes = 0  # sub-frame renders asked for, and frames planned (describe: the mean)
        self._planned = 0
        # a frame is rendered once the exposure of its last row has ended, this long after its stamp: its rows'
        # poses are then in the past (the commanded twin's come from the robot's record of its motion)
        self._ready_after_ns = max(0, round(frame_span_s(self.timing)[1] * NS_PER_S))

    def _take_delivery_options(self, o: dict[str, Any]) -> None:
        """The camera clock, the latency, the encoding and the queue (checked by :meth:`_check_delivery_options`)."""
        self.latency_s = float(o.pop("latency_s", 0.05))
        self.drift_ppm = float(o.pop("drift_ppm", 15.0))
        self.device_offset_s = float(o.pop("device_offset_s", 100.0))
        self.jpeg_quality = int(o.pop("jpeg_quality", 90))
        self.queue_size = int(o.pop("queue_size", 4))
        self.frame_id = str(o.pop("frame_id", "camera"))

    def _take_worker_options(self, o: dict[str, Any]) -> tuple[int, int]:
        """Rendering in a worker process or not, and the worker's limits; returns its niceness and threads."""
        self.render_process = bool(o.pop("render_process", False))
        self.max_in_flight = int(o.pop("max_in_flight", 3))
        self.start_timeout_s = float(o.pop("start_timeout_s", 20.0))
        self.reopen_timeout_s = float(o.pop("reopen_timeout_s", 4.0))
        if not self.reopen_timeout_s >= 0:
            raise DriverError(f"sim_camera: need reopen_timeout_s >= 0, got {self.reopen_timeout_s}")
        render_nice = int(o.pop("render_nice", 10))
        render_threads = int(o.pop("render_threads", 1))
        if self.max_in_flight < 1 or not self.start_timeout_s > 0 or not 0 <= render_nice <= 19 or render_threads < 1:
            raise DriverError(
                f"sim_camera: need max_in_flight >= 1, start_timeout_s > 0, 0 <= render_nice <= 19 and "
                f"render_threads >= 1, got {self.max_in_flight}, {self.start_timeout_s}, {render_nice}, "
                f"{render_threads}"
            )
        return render_nice, render_threads

    def _check_delivery_options(self) -> None:
        if self.latency_s < 0 or abs(self.drift_ppm) > 1e4 or self.queue_size < 1 or not 1 <= self.jpeg_quality <= 100:
            raise DriverError(
                f"sim_camera: need latency_s >= 0, |drift_ppm| <= 1e4, queue_size >= 1, 1 <= jpeg_quality <= 100; got"
                f" {self.latency_s}, {self.drift_ppm}, {self.queue_size}, {self.jpeg_quality}"
            )

    def _build_renderer(self, o: dict[str, Any], render_nice: int, render_threads: int) -> BoardRenderer:
        """The board and the rendering options (the rest of ``o``; anything left over is refused), built once here
        in both modes: creating the driver checks every option; a worker process rebuilds it."""
        seed = int(o.pop("seed", 0))
        try:
            self.spec = CharucoSpec(**{k: o.pop(k) for k in _BOARD_KEYS if k in o})
            render_opts = {k: o.pop(k) for k in _RENDER_KEYS if k in o}
            if o:
                raise DriverError(f"sim_camera: unknown options {sorted(o)}")
            self._params = RenderParams(
                self.spec, self.K, self.D, self.width, self.height, self.jpeg_quality, seed, render_opts,
                render_nice, render_threads,
            )  # fmt: skip
            return self._params.build()
        except ValueError as exc:
            raise DriverError(f"sim_camera: {exc}") from exc

    def _reset_state(self) -> None:
        """The frame queue, the counters and the worker's state, before the first open."""
        self._cond = threading.Condition()
        self._frames: deque[_Frame] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._next_k = 0  # the next frame index of the process mode's clock thread
        self._error: BaseException | None = None
        self._render_dropped = 0
        self._queue_dropped = 0
        self._last_read_seq: int | None = None  # seq of the last frame read (None: nothing read since open)
        self._dropped_before_read = 0
        self._host_open_ns = 0
        self._device_open_ns = 0
        self._ready = threading.Event()
        self._start_error: DriverError | None = None
        self._worker_pid: int | None = None
        self._worker_cpu_s: float | None = None
        self._worker_render_s = 0.0
        self._worker_frames = 0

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
            dropped_before_first_read=self._dropped_before_read,
            render_process=self.render_process,
            camera_timing=self.camera_timing(),
            subframes_per_frame_mean=self._subframes / max(self._planned, 1),
        )
        if self.render_process:
            info.update(
                max_in_flight=self.max_in_flight,
                worker_pid=self._worker_pid,
                worker_cpu_s=self._worker_cpu_s,
                worker_render_ms_mean=1e3 * self._worker_render_s / max(self._worker_frames, 1),
            )
        return info

    def camera_timing(self) -> dict[str, Any]:
        """What the camera tells of its frames' timing (the recording's ``camera`` metadata)."""
        t = self.timing
        return {
            "exposure_ms": round(1e3 * t.exposure_s, 9),
            "exposure_mode": "manual",
            "shutter": t.shutter,
            "line_delay_us": round(1e6 * t.line_delay_s, 9),
            "timestamp_source": t.timestamp_source,
            "frame_width": self.width,
            "frame_height": self.height,
        }

    @property
    def worker_pid(self) -> int | None:
        """Process id of the render worker while open in process mode, else None."""
        return self._worker_pid

    # -- the camera clock ------------------------------------------------------------------------------
    def _device_tick_ns(self, k: int) -> int:
        """Camera-clock time of frame ``k`` (the first frame is one period after open)."""
        return self._device_open_ns + round((k + 1) * NS_PER_S / self.fps)

    def _host_of_device(self, device_ns: int) -> int:
        return self._host_open_ns + round((device_ns - self._device_open_ns) / (1.0 + self.drift_ppm * 1e-6))

    def _latest_frame_at(self, host_ns: int) -> int:
        """Index of the newest frame exposed at or before ``host_ns`` (-1 before the first)."""
        device_ns = (host_ns - self._host_open_ns) * (1.0 + self.drift_ppm * 1e-6)
        return math.floor(device_ns * self.fps / NS_PER_S + 1e-9) - 1

    # -- lifecycle -------------------------------------------------------------------------------------
    def _open(self) -> None:
        self._stop.clear()
        self._frames.clear()
        self._error = None
        self._device_open_ns = round(self.device_offset_s * NS_PER_S)
        self._ready.clear()
        self._last_read_seq = None
        self._dropped_before_read = 0
        self._start_error = None
        self._worker_pid = self._worker_cpu_s = None
        if self.render_process:
            # The clock thread starts and owns the worker: on Linux the worker dies with the thread that
            # started it, and this one lives exactly as long as the worker is needed.
            self._thread = threading.Thread(target=self._run_process, name=f"{self.name}-clock", daemon=True)
            self._thread.start()
            if not self._ready.wait(self.start_timeout_s + 5.0) or self._start_error is not None:
                error = self._start_error or DriverError(
                    f"sim_camera: render worker not started within {self.start_timeout_s + 5.0:.1f} s"
                )
                self._close()
                raise error
        else:
            self._host_open_ns = host_time_ns()
            self._thread = threading.Thread(target=self._run, name=f"{self.name}-render", daemon=True)
            self._thread.start()
        logger.info(
            "sim_camera: %dx%d at %.3f fps (rendering in a %s), latency %.3f s, drift %.1f ppm, board %s",
            self.width,
            self.height,
            self.fps,
            "worker process" if self.render_process else "thread",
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

    # -- the clock thread ------------------------------------------------------------------------------
    def _skip_to_newest(self, k: int, now_ns: int) -> int:
        """Frame index to produce next at ``now_ns``: ``k``, or the newest exposed frame when ``k + 1`` is due
        already (the frames in between are counted as dropped)."""
        if now_ns <= self._host_of_device(self._device_tick_ns(k + 1)):
            return k
        newest = self._latest_frame_at(now_ns)
        if newest <= k:
            return k
        self._count_render_drops(newest - k)
        logger.debug("sim_camera: fell behind the frame clock, skipped frames %d..%d", k, newest - 1)
        return newest

    def _next_frame(self, k: int) -> tuple[int, int, int]:
        """The frame to produce next, from ``k`` on (:meth:`_skip_to_newest` over the frames exposed in full by
        now): ``(index, the instant it may be rendered, now)``, host-clock ns; its stamp is the first minus
        ``_ready_after_ns``."""
        now = host_time_ns()
        k = self._skip_to_newest(k, now - self._ready_after_ns)
        return k, self._host_of_device(self._device_tick_ns(k)) + self._ready_after_ns, now

    def _count_render_drops(self, n: int) -> None:
        with self._cond:
            self._render_dropped += n

    def _fail(self, exc: BaseException) -> None:
        with self._cond:
            self._error = exc
            self._cond.notify_all()

    def render_frame(self, renderer: BoardRenderer, stamp_ns: int) -> bytes:
        """The JPEG of the frame stamped ``stamp_ns`` (host clock), exposed as the options say, rendered here
        (thread mode, and offline generators that need the camera's frames without its clock)."""
        poses, plan, gain = self._exposure(stamp_ns)
        return encode_jpeg(renderer.render_exposure(poses, plan.band_rows, gain), self.jpeg_quality)

    def _exposure(self, capture_ns: int) -> tuple[NDArray[np.float64], ExposurePlan, float]:
        """The sub-frame poses ``(M, 4, 4)`` of the frame stamped ``capture_ns``, its plan and its gain."""
        gain = 1.0 if self._gain_at is None else float(self._gain_at((capture_ns - self._host_open_ns) / NS_PER_S))
        speed = 0.0
        if not self.timing.ideal:  # the board's fastest corner over the frame's span, from three poses
            start, stop = frame_span_s(self.timing)
            t_s = np.array([start, 0.5 * (start + stop), stop])
            speed = self._image_speed(self._poses_at(capture_ns, t_s), 0.5 * (stop - start))
        plan = plan_exposure(self.timing, speed)
        poses = self._poses_at(capture_ns, plan.offsets_s.ravel()).reshape(plan.n_sub, plan.n_bands, 4, 4)
        self._subframes += len(plan)
        self._planned += 1
        return poses, plan, gain

    def _poses_at(self, capture_ns: int, offsets_s: NDArray[np.float64]) -> NDArray[np.float64]:
        t_ns = capture_ns + np.rint(np.asarray(offsets_s) * NS_PER_S).astype(np.int64)
        given = self._pose_at(t_ns)
        poses = np.asarray(given, dtype=np.float64)
        if poses.size != 16 * len(t_ns) or not np.all(np.isfinite(poses)):
            raise ValueError(
                f"eye_T_target must be a finite (4, 4) pose at each of {len(t_ns)} instants, got shape "
                f"{np.shape(given)}"
            )
        return poses.reshape(-1, 4, 4)

    def _image_speed(self, poses: NDArray[np.float64], dt_s: float) -> float:
        """Fastest image motion (px/s, pinhole) of the board's outer corners between consecutive ``poses``."""
        if dt_s <= 0:
            return 0.0
        w, h = self.spec.size_m
        corners = np.array([[0.0, 0.0, 0.0], [w, 0.0, 0.0], [w, h, 0.0], [0.0, h, 0.0]])
        cam = np.einsum("nij,kj->nki", poses[:, :3, :3], corners) + poses[:, None, :3, 3]
        z = cam[..., 2]
        uv = cam[..., :2] / np.where(z > 1e-3, z, np.nan)[..., None] * [self.K[0, 0], self.K[1, 1]]
        step = np.linalg.norm(np.diff(uv, axis=0), axis=-1)
        step = step[np.isfinite(step)]
        return float(step.max()) / dt_s if step.size else 0.0

    def _run(self) -> None:
        """Thread mode: render each frame here at its capture instant."""
        k = 0
        renderer = self._renderer or self._params.build()
        try:
            while not self._stop.is_set():
                k, ready_ns, now = self._next_frame(k)
                if ready_ns > now and self._stop.wait((ready_ns - now) / NS_PER_S):
                    break
                capture_ns = ready_ns - self._ready_after_ns
                data = self.render_frame(renderer, capture_ns)
                self._deliver(k, capture_ns, data)
                k += 1
        except Exception as exc:  # shown to the reader by read(), never swallowed
            logger.exception("sim_camera: render thread failed")
            self._fail(exc)

    def _run_process(self) -> None:
        """Process mode: start the worker, then send it each frame's pose at its capture instant and collect; a
        worker that dies (the camera's device gone) is started again for up to ``reopen_timeout_s``."""
        worker = RenderWorker(self._params, name=f"{self.name}-render")
        try:
            worker.start(self.start_timeout_s)
        except Exception as exc:  # open() raises it; anything else would leave open() waiting
            self._start_error = exc if isinstance(exc, DriverError) else DriverError(f"sim_camera: {exc!r}")
            self._ready.set()
            return
        self._worker_pid = worker.pid
        self._host_open_ns = host_time_ns()  # the frame clock starts once the worker can render
        self._ready.set()
        pending: deque[tuple[int, int]] = deque()  # (index, capture_ns) sent to the worker, oldest first
        self._next_k = 0
        try:
            while not self._stop.is_set():
                try:
                    self._serve_frames(worker, pending)
                except Exception as exc:
                    if not (worker.exited and self.reopen_timeout_s > 0):
                        raise
                    restarted = self._restart_worker(worker, pending, exc)
                    if restarted is None:
                        break
                    worker = restarted
        except Exception as exc:  # worker errors and bugs alike: shown to the reader by read()
            logger.error("sim_camera: rendering in the worker process failed: %s", exc)
            self._fail(exc)
        finally:
            worker.stop()
            self._worker_cpu_s = worker.cpu_s
            self._worker_pid = None

    def _serve_frames(self, worker: RenderWorker, pending: deque[tuple[int, int]]) -> None:
        """Until closed: each frame's poses to ``worker`` at its capture instant, its finished frames delivered."""
        while not self._stop.is_set():
            k, ready_ns, now = self._next_frame(self._next_k)
            self._next_k = k
            if ready_ns > now:  # wait until the frame is exposed, collecting finished frames meanwhile
                if worker.poll(min((ready_ns - now) / NS_PER_S, 0.05)):
                    self._collect(worker, pending)
                continue
            capture_ns = ready_ns - self._ready_after_ns
            if len(pending) >= self.max_in_flight:  # the worker is behind: frame k is lost, and counted
                self._count_render_drops(1)
                logger.debug("sim_camera: %d frames pending in the render worker, dropped frame %d",
                             len(pending), k)  # fmt: skip
            else:
                poses, plan, gain = self._exposure(capture_ns)
                worker.submit(k, poses, gain, plan.band_rows)
                pending.append((k, capture_ns))
            self._next_k = k + 1

    def _restart_worker(
        self, dead: RenderWorker, pending: deque[tuple[int, int]], why: Exception
    ) -> RenderWorker | None:
        """A new worker for ``dead`` (its frames in flight are lost, and counted), tried until ``reopen_timeout_s``
        has passed (None if the camera is closed meanwhile); the frame clock goes on (the frames not rendered are
        dropped frames)."""
        lost = time.monotonic()
        logger.warning("sim_camera: %s; starting it again for up to %g s", why, self.reopen_timeout_s)
        dead.stop(0.5)
        self._count_render_drops(len(pending))
        pending.clear()
        while True:
            worker = RenderWorker(self._params, name=f"{self.name}-render")
            left = self.reopen_timeout_s - (time.monotonic() - lost)
            try:
                worker.start(max(min(self.start_timeout_s, left), 0.1))
            except DriverError as exc:
                if self._stop.wait(0.5):  # closed meanwhile: nothing to tell
                    return None
                if time.monotonic() - lost > self.reopen_timeout_s:
                    raise DriverIOError(
                        f"{why} and it did not start again within {self.reopen_timeout_s:g} s: {exc}"
                    ) from None
                continue
            self._worker_pid = worker.pid
            self.stats.reconnects += 1
            logger.warning("sim_camera: render worker back after %.1f s (pid %s)", time.monotonic() - lost,
                           worker.pid)  # fmt: skip
            return worker

    def _collect(self, worker: RenderWorker, pending: deque[tuple[int, int]]) -> None:
        """Take every frame the worker has finished (without waiting)."""
        while True:
            index, data, render_ns = worker.receive()
            if not pending or pending[0][0] != index:
                expected = pending[0][0] if pending else None
                raise DriverIOError(f"sim_camera: render worker returned frame {index}, expected {expected}")
            _, capture_ns = pending.popleft()
            self._worker_render_s += render_ns / NS_PER_S
            self._worker_frames += 1
            self._deliver(index, capture_ns, data)
            if not worker.poll(0.0):
                return

    def _deliver(self, k: int, capture_ns: int, data: bytes) -> None:
        deliver_ns = max(capture_ns + round(self.latency_s * NS_PER_S), host_time_ns())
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

    # -- reading ---------------------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> Sample | None:
        deadline_ns = host_time_ns() + round(max(timeout_s, 0.0) * NS_PER_S)
        with self._cond:
            while True:
                if self._error is not None:
                    if isinstance(self._error, DriverIOError):
                        raise DriverIOError(str(self._error)) from self._error
                    raise DriverIOError(f"sim_camera: rendering failed: {self._error!r}") from self._error
                if self._stop.is_set():
                    raise DriverError("sim_camera: closed while a read() was waiting")
                now = host_time_ns()
                self._drop_stale(now)
                if self._frames and self._frames[0].deliver_ns <= now:
                    frame = self._frames.popleft()
                    if self._last_read_seq is None:
                        self._dropped_before_read = frame.seq
                    else:
                        self.stats.dropped += frame.seq - self._last_read_seq - 1
                    self._last_read_seq = frame.seq
                    break
                wake_ns = deadline_ns if not self._frames else min(deadline_ns, self._frames[0].deliver_ns)
                if now >= deadline_ns:
                    return None
                self._cond.wait(max(wake_ns - now, 0) / NS_PER_S)
        payload = ImagePayload(self.frame_id, "jpeg", frame.data, self.width, self.height)
        return Sample(frame.deliver_ns, frame.capture_ns, frame.device_ns, frame.seq, "image", payload)
