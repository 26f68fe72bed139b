"""The driver interface: a context manager with open/close and a blocking read with a timeout.

A driver yields :class:`Sample` objects stamped with the host receive time. The public :meth:`Driver.read`
handles timeouts and statistics; a subclass overrides the small :meth:`Driver._read` (python-can's ``BusABC``
is the model).
"""

from __future__ import annotations

import abc
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from common.units import NS_PER_S
from drivers.errors import DriverError, DriverTimeoutError


def host_time_ns() -> int:
    """The host clock every sample is stamped with: ``time.time_ns()`` (Unix epoch, int64 ns)."""
    return time.time_ns()


@dataclass(frozen=True, slots=True)
class Sample:
    """One sample from a device.

    Attributes
    ----------
    host_ns : host receive time, int64 ns since the Unix epoch (:func:`host_time_ns`).
    stamp_ns : best estimate of when the sample was true, on the host clock (device time mapped onto the host
        clock when the device has a clock, else ``host_ns`` minus the known latency).
    device_ns : the device's own timestamp in ns on the device's clock, or None when it has none.
    seq : sequence number (the device's own counter when it has one, else the driver's).
    kind : payload kind: ``"pose"`` or ``"image"``.
    payload : kind-specific data, see :class:`PosePayload` and :class:`ImagePayload`.
    """

    host_ns: int
    stamp_ns: int
    device_ns: int | None
    seq: int
    kind: str
    payload: Any


@dataclass(frozen=True, slots=True)
class PosePayload:
    """A pose of the moving frame in the device's fixed frame: position (m) and quaternion (x, y, z, w)."""

    frame_id: str
    position_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class ImagePayload:
    """An encoded image (``format`` ``"jpeg"`` or ``"png"``) and its size in pixels."""

    frame_id: str
    format: str
    data: bytes
    width: int
    height: int


@dataclass
class DriverStats:
    """Counters every driver keeps; ``rate_hz`` is measured from the device (or host) timestamps."""

    samples: int = 0
    gaps: int = 0
    dropped: int = 0
    duplicates: int = 0
    reordered: int = 0
    timeouts: int = 0
    reconnects: int = 0
    malformed: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def rate_hz(self) -> float:
        if self.first_ns is None or self.last_ns is None or self.samples < 2 or self.last_ns == self.first_ns:
            return 0.0
        return (self.samples - 1) * NS_PER_S / (self.last_ns - self.first_ns)

    def as_dict(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "rate_hz": round(self.rate_hz, 4),
            "gaps": self.gaps,
            "dropped": self.dropped,
            "duplicates": self.duplicates,
            "reordered": self.reordered,
            "timeouts": self.timeouts,
            "reconnects": self.reconnects,
            "malformed": self.malformed,
        }


class Driver(abc.ABC):
    """Base class of every device adapter.

    Subclasses implement :meth:`_open`, :meth:`_close` and :meth:`_read`; users call :meth:`open`,
    :meth:`read` and :meth:`close`, or use the driver as a context manager. ``close`` twice is harmless.
    """

    #: registry name, e.g. ``"ur_rtde"``
    name: str = "driver"
    #: ``"pose"`` or ``"image"``
    kind: str = "pose"

    def __init__(self, **options: Any) -> None:
        self.options = options
        self.stats = DriverStats()
        self._lock = threading.Lock()
        self._is_open = False

    # -- lifecycle -------------------------------------------------------------------------------------
    def open(self) -> None:
        with self._lock:
            if self._is_open:
                return
            self._open()
            self._is_open = True

    def close(self) -> None:
        with self._lock:
            if not self._is_open:
                return
            self._is_open = False
            self._close()

    @property
    def is_open(self) -> bool:
        return self._is_open

    def __enter__(self) -> Driver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading ---------------------------------------------------------------------------------------
    def read(self, timeout_s: float = 1.0) -> Sample:
        """Block until the next sample arrives; raise :class:`DriverTimeoutError` after ``timeout_s``."""
        if not self._is_open:
            raise DriverError(f"{self.name}: read() on a driver that is not open")
        sample = self._read(timeout_s)
        if sample is None:
            self.stats.timeouts += 1
            raise DriverTimeoutError(f"{self.name}: no sample within {timeout_s:.3f} s")
        stats = self.stats
        stats.samples += 1
        stamp = sample.device_ns if sample.device_ns is not None else sample.host_ns
        if stats.first_ns is None:
            stats.first_ns = stamp
        stats.last_ns = stamp
        return sample

    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...

    @abc.abstractmethod
    def _read(self, timeout_s: float) -> Sample | None:
        """Return the next sample, or None when ``timeout_s`` passed without one."""

    def describe(self) -> dict[str, Any]:
        """Configuration and measured properties for the recording's metadata."""
        info: dict[str, Any] = {"driver": self.name, "kind": self.kind, **{k: str(v) for k, v in self.options.items()}}
        info["stats"] = self.stats.as_dict()
        info.update(self.link_stats())
        return info

    def link_stats(self) -> dict[str, Any]:
        """Counters of the link beyond :class:`DriverStats` (round-trip times, clock estimate, ...); none here."""
        return {}
