"""Capture sessions: the devices recorded one recorder after another, with live statistics for a UI.

:class:`CaptureSession` runs one recorder after another in a worker thread: a *preview* recorder that writes to a
discarding sink (so a UI shows live streams before anything is recorded) and, on request, a recorder into an MCAP
file. Every device is wrapped in a :class:`StreamTap` that keeps, under a lock, a short window of stamps for the
rates and latencies and (while recording) the hand poses thinned to 100 Hz for the capture coach. Events reach the
UI through a callback as small dataclasses; no driver thread touches a widget. Used by :mod:`station.tui`.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from drivers.base import Driver, ImagePayload, PosePayload, Sample
from station.errors import StationError
from station.recorder import Recorder, RecordingResult, StreamSpec
from station.recording import RecordingWriter
from station.simstation import Station

log = logging.getLogger(__name__)

#: the coach keeps hand poses at most this often (ns): 100 Hz is plenty for its guidance numbers
COACH_POSE_INTERVAL_NS = 10_000_000
#: seconds of stamps kept per stream for the live rate and latency
LIVE_WINDOW_S = 2.0
#: wait before the preview is tried again after it failed (a device that is off, unplugged, ...)
PREVIEW_RETRY_S = 3.0


# -- the tap on each device ---------------------------------------------------------------------------------------
class StreamTap(Driver):
    """A driver that reads through ``inner`` and keeps live numbers for the UI (the recorder sees no difference).

    Parameters
    ----------
    inner : the device's driver (opened and closed through the tap, its ``stats`` shared).
    nominal_rate_hz : the device's nominal rate; a gap is a stamp step above 1.5 nominal periods.
    """

    def __init__(self, inner: Driver, nominal_rate_hz: float | None) -> None:
        super().__init__(**inner.options)
        self.inner = inner
        self.name = inner.name
        self.kind = inner.kind
        self.stats = inner.stats
        self.nominal_rate_hz = nominal_rate_hz
        size = int(max(16, min(4096, LIVE_WINDOW_S * (nominal_rate_hz or 500.0))))
        self._tap_lock = threading.Lock()
        self._host: deque[int] = deque(maxlen=size)
        self._stamp: deque[int] = deque(maxlen=size)
        self._gap_ns = int(1.5e9 / nominal_rate_hz) if nominal_rate_hz else None
        self._last_stamp: int | None = None
        self._last_mono: float | None = None
        self.gaps = 0
        self.max_gap_ns = 0
        self._collect = False
        self._pose_t = array("q")
        self._pose_v = array("d")  # x y z qx qy qz qw per pose
        self._latest_image: tuple[int, ImagePayload] | None = None

    # the device itself
    def _open(self) -> None:
        self.inner.open()

    def _close(self) -> None:
        self.inner.close()

    def read(self, timeout_s: float = 1.0) -> Sample:
        sample = self.inner.read(timeout_s)
        self._observe(sample)
        return sample

    def _read(self, timeout_s: float) -> Sample | None:  # pragma: no cover - read() is overridden
        return self.inner.read(timeout_s)

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()

    def link_stats(self) -> dict[str, Any]:
        return self.inner.link_stats()

    # the live numbers
    def _observe(self, sample: Sample) -> None:
        payload = sample.payload
        with self._tap_lock:
            self._host.append(sample.host_ns)
            self._stamp.append(sample.stamp_ns)
            last = self._last_stamp
            if last is not None:
                step = sample.stamp_ns - last
                if self._gap_ns is not None and step > self._gap_ns:
                    self.gaps += 1
                self.max_gap_ns = max(self.max_gap_ns, step)
            self._last_stamp = sample.stamp_ns
            self._last_mono = time.monotonic()
            if isinstance(payload, ImagePayload):
                self._latest_image = (sample.seq, payload)
            elif self._collect and isinstance(payload, PosePayload):
                if not self._pose_t or sample.stamp_ns >= self._pose_t[-1] + COACH_POSE_INTERVAL_NS:
                    self._pose_t.append(sample.stamp_ns)
                    self._pose_v.extend(payload.position_m)
                    self._pose_v.extend(payload.quat_xyzw)

    def reset_window(self) -> None:
        """Forget the window and the gap counters (a new recorder run starts)."""
        with self._tap_lock:
            self._host.clear()
            self._stamp.clear()
            self._last_stamp = self._last_mono = None
            self.gaps = self.max_gap_ns = 0

    def collect_poses(self, on: bool) -> None:
        """Start (clearing what was kept) or stop keeping poses for the coach; stopping keeps them."""
        with self._tap_lock:
            if on:
                self._pose_t = array("q")
                self._pose_v = array("d")
            self._collect = on

    def live(self) -> dict[str, Any]:
        """Rate (Hz, from the stamps of the window), median latency (ms), gaps, max gap (ms), age of the last (s)."""
        from station.tui_widgets import window_stats

        with self._tap_lock:
            host = np.fromiter(self._host, np.int64, len(self._host))
            stamp = np.fromiter(self._stamp, np.int64, len(self._stamp))
            last, gaps, max_gap = self._last_mono, self.gaps, self.max_gap_ns
        rate, latency = window_stats(host, stamp)
        return {
            "rate_hz": rate,
            "latency_ms": latency,
            "gaps": gaps,
            "max_gap_ms": max_gap / 1e6,
            "age_s": None if last is None else time.monotonic() - last,
        }

    def hand_poses(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The kept poses: ``t_ns`` (N,) int64 and ``base_T_hands`` (N, 4, 4)."""
        with self._tap_lock:
            t = np.frombuffer(self._pose_t, np.int64).copy() if self._pose_t else np.zeros(0, np.int64)
            v = np.frombuffer(self._pose_v, np.float64).copy() if self._pose_v else np.zeros(0)
        v = v[: 7 * len(t)].reshape(-1, 7)
        if len(t) == 0:
            return t, np.zeros((0, 4, 4))
        return t, se3.matrix_from_pos_quat(v[:, :3], v[:, 3:])

    def latest_image(self) -> tuple[int, ImagePayload] | None:
        """(sequence number, payload) of the newest image, or None before the first."""
        with self._tap_lock:
            return self._latest_image


class _DiscardSink(io.BytesIO):
    """A binary stream that counts and forgets what is written (the preview recorder's file)."""

    def __init__(self) -> None:
        super().__init__()
        self._written = 0

    def write(self, data: Any) -> int:
        n = memoryview(data).nbytes
        self._written += n
        return n

    def tell(self) -> int:
        return self._written


# -- the session: one recorder after another ---------------------------------------------------------------------
@dataclass(frozen=True)
class RecorderStarted:
    """A recorder run began: ``mode`` is ``preview`` or ``recording`` (then ``path`` is the MCAP file)."""

    mode: str
    path: Path | None


@dataclass(frozen=True)
class RecordingFinished:
    """A recording ended; ``error`` says why when a device, the disk or the start failed (the file is kept)."""

    path: Path
    result: RecordingResult | None
    error: str | None
    kept: bool


@dataclass(frozen=True)
class SessionProblem:
    """The preview (or creating an output file) failed: one line for the error panel."""

    message: str


SessionEvent = RecorderStarted | RecordingFinished | SessionProblem


class CaptureSession:
    """Runs the station's recorders one after another (:meth:`run`, in one worker thread) until :meth:`shutdown`.

    Between recordings a preview recorder keeps the devices streaming into a discarding sink. Events are passed
    to ``emit`` from the session's thread; everything else here is safe to call from any thread.
    """

    def __init__(self, station: Station, emit: Callable[[SessionEvent], None], *, preview: bool = True) -> None:
        self.station = station
        self._emit = emit
        self._preview = preview
        self.taps: dict[str, StreamTap] = {}
        self._specs: list[StreamSpec] = []
        for spec in station.streams:
            tap = StreamTap(spec.driver, spec.nominal_rate_hz)
            self.taps[spec.topics.main] = tap
            self._specs.append(dataclasses.replace(spec, driver=tap))
        self.hand_topic = next((s.topics.main for s in station.streams if s.role == "hand"), None)
        self.eye_topic = next((s.topics.main for s in station.streams if s.role == "eye"), None)
        self._lock = threading.Lock()
        self._changed = threading.Event()
        self._quit = threading.Event()
        self._done = threading.Event()
        self._wanted: Path | None = None
        self._recorder: Recorder | None = None
        self._mode = "starting"
        self._started = time.monotonic()
        self._last_problem: str | None = None

    # -- control (any thread) -----------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        """``starting``, ``preview``, ``recording``, ``idle`` (preview off or failed) or ``closed``."""
        return self._mode

    @property
    def recording_path(self) -> Path | None:
        return self._wanted if self._mode == "recording" else None

    def elapsed_s(self) -> float:
        """Seconds since the current recorder run started."""
        return time.monotonic() - self._started

    def nominal_rate_hz(self, topic: str) -> float | None:
        return self.taps[topic].nominal_rate_hz

    def start_recording(self, path: Path) -> None:
        """Record into ``path`` (a new file) from now on; the preview stops first."""
        with self._lock:
            if self._quit.is_set():
                raise StationError("the session is shutting down")
            if self._wanted is not None:
                raise StationError(f"already recording to {self._wanted}")
            self._wanted = path
            if self._recorder is not None:
                self._recorder.request_stop()
        self._changed.set()

    def stop_recording(self) -> None:
        """Stop the recording (the file is finalised by the session's thread); no-op when not recording."""
        with self._lock:
            self._wanted = None
            if self._recorder is not None and self._mode == "recording":
                self._recorder.request_stop()
        self._changed.set()

    def set_preview(self, on: bool) -> None:
        """Stream between recordings (``on``) or leave the devices closed (e.g. while a calibration runs)."""
        with self._lock:
            self._preview = on
            if not on and self._recorder is not None and self._mode == "preview":
                self._recorder.request_stop()
        self._changed.set()

    def shutdown(self) -> None:
        """Stop whatever runs (a recording is finalised) and end :meth:`run`."""
        with self._lock:
            self._quit.set()
            self._wanted = None
            if self._recorder is not None:
                self._recorder.request_stop()
        self._changed.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for :meth:`run` to end; True when it did."""
        return self._done.wait(timeout_s)

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """The running recorder's :meth:`~station.recorder.Recorder.snapshot` (empty between runs)."""
        recorder = self._recorder
        return recorder.snapshot() if recorder is not None else {}

    # -- the session's thread -----------------------------------------------------------------------------------
    def run(self) -> None:
        """Run recorders until :meth:`shutdown` (blocking; call it from one worker thread)."""
        try:
            while not self._quit.is_set():
                self._changed.clear()
                started = self._start_next()
                if started is None:  # nothing to run: wait for a request
                    self._mode = "idle"
                    self._changed.wait(PREVIEW_RETRY_S)
                    continue
                recorder, writer, path = started
                ok = self._run_one(recorder, writer, path)
                if not ok and path is None and not self._quit.is_set():
                    self._mode = "idle"
                    self._changed.wait(PREVIEW_RETRY_S)
        finally:
            self._recorder = None
            self._mode = "closed"
            for tap in self.taps.values():
                tap.close()  # the recorder closed the devices already; harmless again
            self._done.set()

    def _start_next(self) -> tuple[Recorder, RecordingWriter, Path | None] | None:
        rc = self.station.config.recorder
        with self._lock:
            if self._quit.is_set():
                return None
            path = self._wanted
            if path is None and not self._preview:
                return None
            try:
                if path is None:
                    writer = RecordingWriter(_DiscardSink(), chunk_size=rc.chunk_size_kib * 1024, compression="none")
                else:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    writer = RecordingWriter(path, chunk_size=rc.chunk_size_kib * 1024, compression=rc.compression)
            except (StationError, OSError) as exc:
                self._wanted = None
                self._emit(SessionProblem(f"cannot record to {path}: {exc}"))
                return None
            recorder = Recorder(
                self._specs, writer, self.station.metadata,
                queue_size=rc.queue_size, read_timeout_s=rc.read_timeout_s, stall_timeout_s=rc.stall_timeout_s,
                flush_interval_s=rc.flush_interval_s, fsync_interval_s=rc.fsync_interval_s,
            )  # fmt: skip
            self._recorder = recorder
            self._mode = "preview" if path is None else "recording"
            self._started = time.monotonic()
        for tap in self.taps.values():
            tap.reset_window()
        if path is not None and self.hand_topic is not None:
            self.taps[self.hand_topic].collect_poses(True)
        self._emit(RecorderStarted(self._mode, path))
        return recorder, writer, path

    def _run_one(self, recorder: Recorder, writer: RecordingWriter, path: Path | None) -> bool:
        error: str | None = None
        result: RecordingResult | None = None
        try:
            result = recorder.run(None)
            error = result.error
        except StationError as exc:  # a device did not open, the output could not be written
            error = str(exc)
        finally:
            with self._lock:
                self._recorder = None
                if path is not None and self._wanted == path:
                    self._wanted = None  # the recording ended by itself (device failure): back to the preview
            if path is not None and self.hand_topic is not None:
                self.taps[self.hand_topic].collect_poses(False)
        if path is None:
            if error is not None and error != self._last_problem:  # a device that stays off is said once
                self._emit(SessionProblem(f"preview stopped: {error}"))
            self._last_problem = error
            return error is None
        kept = path.is_file()
        if kept and writer.messages == 0 and result is None:
            path.unlink(missing_ok=True)  # nothing was recorded: leave no empty file behind
            kept = False
        self._emit(RecordingFinished(path, result, error, kept))
        return error is None


def recording_path(out_dir: Path, name: str) -> Path:
    """A new file ``out_dir/<name>-<YYYYmmdd-HHMMSS>.mcap`` (``-2``, ``-3``... when taken)."""
    stem = f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    path = out_dir / f"{stem}.mcap"
    n = 2
    while path.exists():
        path = out_dir / f"{stem}-{n}.mcap"
        n += 1
    return path
