"""A V4L2 camera through OpenCV: MJPG passthrough and the kernel's buffer timestamps.

The capture instant comes from the V4L2 buffer timestamp (``CAP_PROP_POS_MSEC`` after ``grab()``), which UVC
and most V4L2 drivers take from ``CLOCK_MONOTONIC`` when the frame starts arriving. It is mapped onto the host
clock (``time.time_ns``) with the current ``time.time_ns() - time.monotonic_ns()`` offset, sampled around the
read: both clocks are the same machine's, so this is an exact relation, not a statistical fit. The time
``read()`` returned is the receive time (``host_ns``), never the stamp.

With ``fourcc="MJPG"`` and ``CAP_PROP_CONVERT_RGB = 0`` OpenCV hands over the compressed buffer (a 1-D uint8
array); the bytes go into the sample unchanged after a check of the JPEG start-of-image marker. Other formats
arrive as BGR images and are encoded (``encoding="png"`` or ``"jpeg"``).

Property negotiation (:func:`negotiate_format`) and the timestamp mapping (:func:`host_minus_monotonic_ns`,
:func:`monotonic_to_host_ns`) are plain functions over any object with OpenCV's ``VideoCapture`` interface.
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from common.timing import GAP_PERIODS
from common.units import NS_PER_MS, NS_PER_S, NS_PER_US
from drivers.base import Driver, ImagePayload, Sample, host_time_ns
from drivers.errors import DriverConnectionError, DriverError, DriverIOError, DriverUnavailableError

logger = logging.getLogger(__name__)

try:
    import cv2
except ImportError as exc:  # pragma: no cover - the registry checks this first
    raise DriverUnavailableError("v4l2_camera needs OpenCV: pip install opencv-contrib-python-headless") from exc

JPEG_SOI = b"\xff\xd8"
#: a buffer timestamp older than this (or in the future) is not on CLOCK_MONOTONIC
MAX_BUFFER_AGE_NS = 5_000_000_000


class CaptureLike(Protocol):
    """The part of ``cv2.VideoCapture`` the driver uses."""

    def isOpened(self) -> bool: ...
    def get(self, prop: int) -> float: ...
    def set(self, prop: int, value: float) -> bool: ...
    def grab(self) -> bool: ...
    def retrieve(self) -> tuple[bool, Any]: ...
    def release(self) -> None: ...


CaptureFactory = Callable[[int | str], CaptureLike]


def fourcc_code(fourcc: str) -> int:
    """The int OpenCV uses for a four-character code such as ``"MJPG"`` or ``"YUYV"``."""
    if len(fourcc) != 4:
        raise DriverError(f"fourcc must have 4 characters, got {fourcc!r}")
    return int(cv2.VideoWriter.fourcc(*fourcc))


def fourcc_string(code: float) -> str:
    """Inverse of :func:`fourcc_code` (``""`` for 0 or a negative 'unsupported' value)."""
    value = int(code)
    if value <= 0:
        return ""
    return "".join(chr((value >> (8 * i)) & 0xFF) for i in range(4))


@dataclass(frozen=True)
class FormatRequest:
    """What the user asked for; None leaves the device's current value."""

    fourcc: str = "MJPG"
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    buffer_size: int | None = None


@dataclass(frozen=True)
class NegotiatedFormat:
    """What the device accepted, read back after setting; ``mismatches`` names every deviation."""

    fourcc: str
    width: int
    height: int
    fps: float
    buffer_size: int
    passthrough: bool  # CAP_PROP_CONVERT_RGB is 0: read() gives the compressed buffer
    mismatches: tuple[str, ...] = field(default=())

    def as_dict(self) -> dict[str, Any]:
        info = asdict(self)
        info["mismatches"] = list(self.mismatches)
        return info


def negotiate_format(cap: CaptureLike, request: FormatRequest) -> NegotiatedFormat:
    """Set fourcc, size, rate and buffer count on ``cap`` in the order V4L2 needs, and read each back.

    The format goes first (it resets the stream), then width and height (applied as a pair), then the frame
    interval and the buffer count. Passthrough (``CONVERT_RGB = 0``) is requested for MJPG only. Deviations are
    logged as warnings and listed in the result.
    """
    _apply_request(cap, request)
    fourcc = fourcc_string(cap.get(cv2.CAP_PROP_FOURCC))
    passthrough, mismatches = _set_passthrough(cap, fourcc)
    width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    buffer_size = int(cap.get(cv2.CAP_PROP_BUFFERSIZE))
    got = NegotiatedFormat(fourcc, width, height, fps, buffer_size, passthrough)
    mismatches += _mismatches(request, got)
    for message in mismatches:
        logger.warning("v4l2_camera: %s", message)
    return replace(got, mismatches=tuple(mismatches))


def _apply_request(cap: CaptureLike, request: FormatRequest) -> None:
    """Set what ``request`` asks for, in the order V4L2 needs (see :func:`negotiate_format`)."""
    cap.set(cv2.CAP_PROP_FOURCC, fourcc_code(request.fourcc))
    if request.width is not None:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(request.width))
    if request.height is not None:
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(request.height))
    if request.fps is not None:
        cap.set(cv2.CAP_PROP_FPS, float(request.fps))
    if request.buffer_size is not None:
        cap.set(cv2.CAP_PROP_BUFFERSIZE, int(request.buffer_size))


def _set_passthrough(cap: CaptureLike, fourcc: str) -> tuple[bool, list[str]]:
    """Ask for the compressed buffer when the device gives MJPG (else for conversion); whether it is, and the
    mismatch when the device refused."""
    if fourcc != "MJPG":
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 1)
        return False, []
    cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    if cap.get(cv2.CAP_PROP_CONVERT_RGB) == 0:
        return True, []
    return False, [_mismatch("MJPG passthrough (CAP_PROP_CONVERT_RGB)", 0, cap.get(cv2.CAP_PROP_CONVERT_RGB))]


def _mismatches(request: FormatRequest, got: NegotiatedFormat) -> list[str]:
    """Every value the device gave other than ``request`` asked for (the frame rate within 1 %)."""

    def differs(wanted: object, value: object) -> bool:
        return wanted is not None and value != wanted

    fps_off = request.fps is not None and not abs(got.fps - request.fps) <= 0.01 * request.fps
    checks = (
        ("fourcc", request.fourcc, got.fourcc or "unknown", got.fourcc != request.fourcc),
        ("width", request.width, got.width, differs(request.width, got.width)),
        ("height", request.height, got.height, differs(request.height, got.height)),
        ("fps", request.fps, got.fps, fps_off),
        ("buffer_size", request.buffer_size, got.buffer_size, differs(request.buffer_size, got.buffer_size)),
    )
    return [_mismatch(what, wanted, value) for what, wanted, value, off in checks if off]


def _mismatch(what: str, wanted: object, got: object) -> str:
    return f"{what}: requested {wanted}, device gave {got}"


def host_minus_monotonic_ns(
    time_ns: Callable[[], int] = time.time_ns, monotonic_ns: Callable[[], int] = time.monotonic_ns
) -> int:
    """The current ``host - CLOCK_MONOTONIC`` offset (ns): the host reading against the mean of two monotonic
    readings taken around it, so the error is at most half the (sub-microsecond) call time."""
    before = monotonic_ns()
    host = time_ns()
    after = monotonic_ns()
    return host - (before + after) // 2


def monotonic_to_host_ns(monotonic_ns: int, offset_ns: int) -> int:
    """A ``CLOCK_MONOTONIC`` time mapped onto the host clock with ``offset_ns = host - monotonic``."""
    return int(monotonic_ns) + int(offset_ns)


def buffer_timestamp_ns(pos_msec: float) -> int:
    """``CAP_PROP_POS_MSEC`` of the V4L2 backend (ms with microsecond resolution) as integer ns."""
    return round(pos_msec * 1000.0) * NS_PER_US


def parse_device(device: int | str) -> tuple[int | str, str]:
    """(what ``cv2.VideoCapture`` takes, the device path): ``0``, ``"0"`` and ``"/dev/video0"`` all work."""
    if isinstance(device, int) or (isinstance(device, str) and device.isdigit()):
        index = int(device)
        if index < 0:
            raise DriverError(f"v4l2_camera: device index must be >= 0, got {index}")
        return index, f"/dev/video{index}"
    if isinstance(device, str) and device:
        match = re.fullmatch(r"/dev/video(\d+)", device)
        return (int(match.group(1)) if match else device), device
    raise DriverError(f"v4l2_camera: device must be an index or a /dev/videoN path, got {device!r}")


class V4L2CameraDriver(Driver):
    """A V4L2 camera (kind ``"image"``).

    Options
    -------
    device : index or ``/dev/videoN`` (0).
    fourcc : pixel format to request ("MJPG").
    width, height, fps, buffer_size : requested mode; None keeps the device's.
    frame_id : ``"camera"``.
    encoding : for non-MJPG formats, ``"png"`` or ``"jpeg"`` ("jpeg").
    jpeg_quality : for ``encoding="jpeg"`` (90).
    capture_factory : callable ``device -> VideoCapture-like`` (default ``cv2.VideoCapture(dev, CAP_V4L2)``).
    """

    name = "v4l2_camera"
    kind = "image"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        o = dict(options)
        self._device, self.device_path = parse_device(o.pop("device", 0))
        self.request = FormatRequest(
            fourcc=str(o.pop("fourcc", "MJPG")),
            width=_opt_int(o.pop("width", None)),
            height=_opt_int(o.pop("height", None)),
            fps=None if (v := o.pop("fps", None)) is None else float(v),
            buffer_size=_opt_int(o.pop("buffer_size", None)),
        )
        fourcc_code(self.request.fourcc)
        self.frame_id = str(o.pop("frame_id", "camera"))
        self.encoding = str(o.pop("encoding", "jpeg"))
        self.jpeg_quality = int(o.pop("jpeg_quality", 90))
        if self.encoding not in ("jpeg", "png") or not 1 <= self.jpeg_quality <= 100:
            raise DriverError(f"v4l2_camera: encoding must be jpeg|png and 1 <= jpeg_quality <= 100, got {options}")
        self._factory: CaptureFactory = o.pop("capture_factory", None) or _open_v4l2
        if o:
            raise DriverError(f"v4l2_camera: unknown options {sorted(o)}")
        self._cap: CaptureLike | None = None
        self.format: NegotiatedFormat | None = None
        self._seq = 0
        self._last_buffer_ns: int | None = None
        self._read_timeout_ms: int | None = None
        self._fallbacks = 0
        self._reencoded = 0

    # -- lifecycle -------------------------------------------------------------------------------------
    def _open(self) -> None:
        if self._factory is _open_v4l2 and not os.path.exists(self.device_path):
            present = sorted(p for p in os.listdir("/dev") if p.startswith("video")) if os.path.isdir("/dev") else []
            raise DriverConnectionError(
                f"v4l2_camera: camera device {self.device_path} does not exist"
                f" (present: {', '.join('/dev/' + p for p in present) or 'no /dev/video* devices'})"
            )
        cap = self._factory(self._device)
        if not cap.isOpened():
            cap.release()
            raise DriverConnectionError(
                f"v4l2_camera: could not open camera device {self.device_path} (busy, no permission, or not a capture"
                " device; check `v4l2-ctl --list-devices` and membership of the video group)"
            )
        try:
            self.format = negotiate_format(cap, self.request)
        except Exception:  # OpenCV's errors and ours alike: the device is not left open; re-raised
            cap.release()
            raise
        self._cap = cap
        self._seq = 0
        self._last_buffer_ns = None
        logger.info("v4l2_camera: %s opened as %s", self.device_path, self.format.as_dict())

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def describe(self) -> dict[str, Any]:
        info = {k: v for k, v in super().describe().items() if k != "capture_factory"}
        info.update(device_path=self.device_path, requested=asdict(self.request))
        if self.format is not None:
            info["negotiated"] = self.format.as_dict()
            info["format"] = "jpeg" if self.format.fourcc == "MJPG" else self.encoding
        info.update(timestamp_source="v4l2 buffer (CLOCK_MONOTONIC)", timestamp_fallbacks=self._fallbacks)
        info["reencoded_frames"] = self._reencoded
        return info

    # -- reading ---------------------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> Sample | None:
        cap = self._cap
        fmt = self.format
        if cap is None or fmt is None:
            raise DriverError("v4l2_camera: not open")
        timeout_ms = max(1, round(timeout_s * 1000))
        if timeout_ms != self._read_timeout_ms:
            cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms)
            self._read_timeout_ms = timeout_ms
        deadline = time.monotonic() + timeout_s
        while True:
            if not cap.grab():
                if not cap.isOpened():
                    raise DriverConnectionError(f"v4l2_camera: lost camera device {self.device_path}")
                return None
            offset_ns = host_minus_monotonic_ns()
            received_ns = host_time_ns()
            buffer_ns = buffer_timestamp_ns(cap.get(cv2.CAP_PROP_POS_MSEC))
            ok, raw = cap.retrieve()
            if ok and raw is not None:
                try:
                    payload = self._payload(raw, fmt)
                except DriverIOError as exc:
                    self.stats.malformed += 1
                    logger.warning("%s", exc)
                else:
                    return self._sample(payload, buffer_ns, offset_ns, received_ns)
            else:
                self.stats.malformed += 1
            if time.monotonic() >= deadline:
                return None

    def _sample(self, payload: ImagePayload, buffer_ns: int, offset_ns: int, received_ns: int) -> Sample:
        now_mono = received_ns - offset_ns
        device_ns: int | None = buffer_ns
        if not 0 < buffer_ns <= now_mono + NS_PER_MS or now_mono - buffer_ns > MAX_BUFFER_AGE_NS:
            if self._fallbacks == 0:
                logger.warning(
                    "v4l2_camera: buffer timestamp %.3f ms is not on CLOCK_MONOTONIC (now %.3f ms); stamping frames"
                    " with the receive time",
                    buffer_ns / NS_PER_MS,
                    now_mono / NS_PER_MS,
                )
            self._fallbacks += 1
            stamp_ns = received_ns
            device_ns = None
        else:
            stamp_ns = monotonic_to_host_ns(buffer_ns, offset_ns)
            self._check_step(buffer_ns)
        seq = self._seq
        self._seq += 1
        return Sample(received_ns, stamp_ns, device_ns, seq, "image", payload)

    def _check_step(self, buffer_ns: int) -> None:
        """Count gaps (steps > ``GAP_PERIODS`` frame periods), duplicates and reordering from buffer timestamps."""
        last, self._last_buffer_ns = self._last_buffer_ns, buffer_ns
        if last is None:
            return
        step = buffer_ns - last
        if step == 0:
            self.stats.duplicates += 1
        elif step < 0:
            self.stats.reordered += 1
        elif self.format is not None and self.format.fps > 0:
            period_ns = NS_PER_S / self.format.fps
            if step > GAP_PERIODS * period_ns:
                missed = max(1, round(step / period_ns) - 1)
                self.stats.gaps += 1
                self.stats.dropped += missed
                logger.debug(
                    "v4l2_camera: %.1f ms between frames (period %.1f ms)", step / NS_PER_MS, period_ns / NS_PER_MS
                )

    def _payload(self, raw: Any, fmt: NegotiatedFormat) -> ImagePayload:
        array = np.asarray(raw)
        if fmt.fourcc == "MJPG" and array.dtype == np.uint8 and (array.ndim == 1 or 1 in array.shape[:2]):
            data = array.tobytes()
            if data[:2] != JPEG_SOI:
                raise DriverIOError(
                    f"v4l2_camera: MJPG buffer of {len(data)} bytes does not start with the JPEG SOI marker"
                    f" (got {data[:2].hex() or 'nothing'})"
                )
            return ImagePayload(self.frame_id, "jpeg", data, fmt.width, fmt.height)
        if array.ndim not in (2, 3) or array.dtype != np.uint8:
            raise DriverIOError(f"v4l2_camera: unexpected frame of shape {array.shape} and dtype {array.dtype}")
        if fmt.fourcc == "MJPG":
            if self._reencoded == 0:
                logger.warning("v4l2_camera: MJPG passthrough unavailable, re-encoding decoded frames")
            self._reencoded += 1
        height, width = array.shape[:2]
        if self.encoding == "png":
            ok, buf = cv2.imencode(".png", array)
        else:
            ok, buf = cv2.imencode(".jpg", array, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise DriverIOError(f"v4l2_camera: {self.encoding} encoding failed for a {width}x{height} frame")
        return ImagePayload(self.frame_id, self.encoding, buf.tobytes(), width, height)


def _open_v4l2(device: int | str) -> CaptureLike:
    cap: CaptureLike = cv2.VideoCapture(device, cv2.CAP_V4L2)
    return cap


def _opt_int(value: Any) -> int | None:
    return None if value is None else int(value)
