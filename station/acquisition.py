"""Acquisition: each device's read loop in a process of its own, its samples to the consumer through a pipe.

A 500 Hz poller that shares an interpreter with a writer, a UI or a board detection loses packets whenever it
waits for the GIL. So every device of a station reads in a child process (``station-<name>``) that does
nothing else: it opens the driver, blocks in ``driver.read`` and appends each sample to a bounded outbox; a
sender thread of the same process pickles what accumulated every :data:`SEND_INTERVAL_S` as one batch and writes
it to a pipe. The outbox is the channel's bound: it holds :data:`CHANNEL_S` seconds of samples, and only when
the consumer has been away that long is a sample dropped (and counted, ``dropped_channel``). ``benchmarks/
bench_channel.py`` compares this with a ``multiprocessing.Queue`` per sample and a direct pipe write per sample.

In the consuming process (the recorder, or the UI) one receiver thread per device unpickles the batches and
hands every sample to

- the stream's :class:`LiveStream`: a short window of stamps for the live rate and latency, the newest image and
  (while asked) the hand poses thinned to 100 Hz, for the UI and the capture coach;
- a pre-roll buffer of the last :data:`PREROLL_S` seconds;
- each subscribed sink (a :class:`station.recorder.Recorder`): from the sink's ``start_ns`` on, taken from the
  pre-roll first, so a recording holds every sample received at or after the moment it was asked for, however
  long the recorder took to open its file.

Children are forked (the drivers are built, unopened, by :func:`station.simstation.open_station`; their options
may hold callables that do not pickle), die with the thread that started them (``PR_SET_PDEATHSIG``, and a
parent check in the sender), ignore Ctrl-C (the parent decides) and send their log records to the parent.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import pickle
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from calib import se3
from drivers.base import Driver, DriverStats, ImagePayload, PosePayload, Sample, host_time_ns
from drivers.errors import DriverError, DriverTimeoutError
from station.errors import StationError
from station.recorder import StreamSpec

log = logging.getLogger(__name__)

#: the child sends what accumulated this often (s): one pickle and one write per batch, not per sample
SEND_INTERVAL_S = 0.005
#: seconds of samples a child holds while the consumer does not read (the channel's bound)
CHANNEL_S = 10.0
#: seconds of samples kept by the consumer for a recording asked for "now" (the pre-roll)
PREROLL_S = 1.0
#: seconds of stamps kept per stream for the live rate and latency
LIVE_WINDOW_S = 2.0
#: the coach keeps hand poses at most this often (ns): 100 Hz is plenty for its guidance numbers
COACH_POSE_INTERVAL_NS = 10_000_000
#: how long a device process may take to open its device
OPEN_TIMEOUT_S = 30.0
#: the child's statistics ride along with a batch at most this often (s)
_STATS_INTERVAL_S = 0.25


# -- the consumer's view of a device ----------------------------------------------------------------------------
@dataclass
class ChannelStats(DriverStats):
    """The child driver's counters and ``dropped_channel``: samples the full channel could not take."""

    dropped_channel: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {**super().as_dict(), "dropped_channel": self.dropped_channel}


class RemoteDriver(Driver):
    """The device as seen from the consuming process: name, kind, statistics and ``describe()`` of the driver
    that runs in the child, as the child last reported them. Not readable: samples come through the channel."""

    def __init__(self, inner: Driver) -> None:
        super().__init__(**inner.options)
        self.name = inner.name
        self.kind = inner.kind
        self._description: dict[str, Any] = {"driver": inner.name, "kind": inner.kind}
        self.stats: ChannelStats = ChannelStats()

    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def _read(self, timeout_s: float) -> Sample | None:
        raise DriverError(f"{self.name}: read through the acquisition, not from its remote driver")

    def describe(self) -> dict[str, Any]:
        return {**self._description, "dropped_channel": self.stats.dropped_channel}

    def update(self, stats: dict[str, Any] | None, description: dict[str, Any] | None) -> None:
        """The child's newest :class:`DriverStats` (as a dict) and ``describe()``."""
        if stats is not None:
            self.stats = ChannelStats(**{k: v for k, v in stats.items() if k in ChannelStats.__dataclass_fields__})
        if description is not None:
            self._description = description


class LiveStream:
    """Live numbers of one stream for the UI: a window of stamps, gaps, the newest image, thinned hand poses."""

    def __init__(self, nominal_rate_hz: float | None) -> None:
        self.nominal_rate_hz = nominal_rate_hz
        size = int(max(16, min(4096, LIVE_WINDOW_S * (nominal_rate_hz or 500.0))))
        self._lock = threading.Lock()
        self._host: deque[int] = deque(maxlen=size)
        self._stamp: deque[int] = deque(maxlen=size)
        self._gap_ns = int(1.5e9 / nominal_rate_hz) if nominal_rate_hz else None
        self._last_stamp: int | None = None
        self._last_mono: float | None = None
        self.samples = 0
        self.gaps = 0
        self.max_gap_ns = 0
        self._collect = False
        self._pose_t = array("q")
        self._pose_v = array("d")  # x y z qx qy qz qw per pose
        self._latest_image: tuple[int, ImagePayload] | None = None

    def observe(self, sample: Sample) -> None:
        payload = sample.payload
        with self._lock:
            self.samples += 1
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
        """Forget the window and the gap counters (a recording starts)."""
        with self._lock:
            self._host.clear()
            self._stamp.clear()
            self._last_stamp = self._last_mono = None
            self.gaps = self.max_gap_ns = 0

    def collect_poses(self, on: bool) -> None:
        """Start (clearing what was kept) or stop keeping poses for the coach; stopping keeps them."""
        with self._lock:
            if on:
                self._pose_t = array("q")
                self._pose_v = array("d")
            self._collect = on

    def live(self) -> dict[str, Any]:
        """Rate (Hz, from the stamps of the window), median latency (ms), gaps, max gap (ms), age of the last (s)."""
        from station.tui_widgets import window_stats

        with self._lock:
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
        with self._lock:
            t = np.frombuffer(self._pose_t, np.int64).copy() if self._pose_t else np.zeros(0, np.int64)
            v = np.frombuffer(self._pose_v, np.float64).copy() if self._pose_v else np.zeros(0)
        v = v[: 7 * len(t)].reshape(-1, 7)
        if len(t) == 0:
            return t, np.zeros((0, 4, 4))
        return t, se3.matrix_from_pos_quat(v[:, :3], v[:, 3:])

    def latest_image(self) -> tuple[int, ImagePayload] | None:
        """(sequence number, payload) of the newest image, or None before the first."""
        with self._lock:
            return self._latest_image


class Sink(Protocol):
    """Where a subscribed consumer gets samples (called from the receiver threads)."""

    def put_sample(self, topic: str, sample: Sample) -> None: ...

    def device_failed(self, topic: str, message: str) -> None: ...


@dataclass(frozen=True)
class DeviceEvent:
    """A device process opened (``opened``), failed (``failed``, with ``message``) or ended (``closed``)."""

    topic: str
    device: str
    kind: str
    message: str | None = None


# -- the child -------------------------------------------------------------------------------------------------
class _ChildLogHandler(logging.Handler):
    def __init__(self, events: deque[tuple[Any, ...]]) -> None:
        super().__init__(logging.INFO)
        self.events = events
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.events.append(("log", record.levelno, record.name, self.format(record)))
        except Exception:  # logging must never raise into the code that logs
            self.handleError(record)


def _device_main(
    driver: Driver,
    conn: multiprocessing.connection.Connection,
    stop: Any,
    parent_pid: int,
    capacity: int,
    read_timeout_s: float,
) -> None:
    """The device process: open, read into the outbox until ``stop``, close; a sender thread empties the outbox."""
    from drivers.sim.ur_controller import die_with_parent, parent_alive

    die_with_parent(parent_pid)
    set_process_name(multiprocessing.current_process().name)
    outbox: deque[Sample] = deque()
    events: deque[tuple[Any, ...]] = deque()
    root = logging.getLogger()
    for h in list(root.handlers):  # the parent's handlers (a terminal, the UI) are not this process's to use
        root.removeHandler(h)
    root.addHandler(_ChildLogHandler(events))
    done = threading.Event()
    dropped = [0]

    def send() -> None:
        next_stats = 0.0
        try:
            while True:
                finished = done.wait(SEND_INTERVAL_S)
                batch = [outbox.popleft() for _ in range(len(outbox))]
                now = time.monotonic()
                stats = None
                if now >= next_stats or finished:
                    next_stats = now + _STATS_INTERVAL_S
                    st = driver.stats
                    stats = {**st.as_dict(), "first_ns": st.first_ns, "last_ns": st.last_ns,
                             "dropped_channel": dropped[0]}  # fmt: skip
                if batch or stats is not None:
                    conn.send_bytes(pickle.dumps(("samples", batch, stats), pickle.HIGHEST_PROTOCOL))
                while events:
                    conn.send_bytes(pickle.dumps(events.popleft(), pickle.HIGHEST_PROTOCOL))
                if finished and not outbox and not events:
                    return
                if not parent_alive(parent_pid):
                    stop.set()
        except (OSError, EOFError):  # the consumer went away: nobody to read for
            stop.set()

    sender = threading.Thread(target=send, name="station-dev-sender", daemon=True)
    sender.start()
    try:
        try:
            driver.open()
        except Exception as exc:  # driver errors and bugs alike: one message for the parent
            events.append(("failed", f"did not open: {exc}", _describe(driver)))
            return
        events.append(("opened", _describe(driver)))
        next_describe = time.monotonic() + 1.0
        n = 0
        while not stop.is_set():
            try:
                sample = driver.read(timeout_s=read_timeout_s)
            except DriverTimeoutError:
                continue
            except Exception as exc:  # a failed device ends this process; the message names it
                events.append(("failed", f"failed: {exc}", _describe(driver)))
                return
            if len(outbox) < capacity:
                outbox.append(sample)
            else:
                dropped[0] += 1
            n += 1
            if n % 64 == 0 and time.monotonic() >= next_describe:
                next_describe = time.monotonic() + 1.0
                events.append(("describe", _describe(driver)))
        events.append(("closed", None))
    finally:
        try:
            driver.close()
        except Exception as exc:
            events.append(("log", logging.WARNING, __name__, f"closing {driver.name}: {exc}"))
        if events and events[-1][0] == "closed":
            events[-1] = ("closed", _describe(driver))
        done.set()
        sender.join(5.0)
        conn.close()


def set_process_name(name: str) -> None:
    """Name the calling process for ``ps`` and ``top`` (Linux ``PR_SET_NAME``, 15 characters); else nothing."""
    try:
        import ctypes
        import ctypes.util

        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def _describe(driver: Driver) -> dict[str, Any]:
    try:
        return driver.describe()
    except Exception as exc:  # describing must not hide why the device ended
        return {"driver": driver.name, "kind": driver.kind, "describe_error": str(exc)}


# -- one device process, parent side ---------------------------------------------------------------------------
class DeviceChannel:
    """One device's process and the consumer's end of its channel."""

    def __init__(self, spec: StreamSpec, owner: Acquisition) -> None:
        self.spec = spec
        self.topic = spec.topics.main
        self.driver = spec.driver
        self.remote = RemoteDriver(spec.driver)
        self.live = LiveStream(spec.nominal_rate_hz)
        rate = spec.nominal_rate_hz or 500.0
        self.capacity = int(max(64, CHANNEL_S * rate))
        self._preroll: deque[Sample] = deque(maxlen=int(max(8, PREROLL_S * rate * 1.5)))
        self._owner = owner
        self._lock = threading.Lock()
        self._sinks: tuple[tuple[Sink, int], ...] = ()
        self._process: Any = None
        self._receiver: threading.Thread | None = None
        self._stop: Any = None
        self.state = "stopped"  # starting, open, failed, closed, stopped
        self.error: str | None = None
        self._opened = threading.Event()
        self.received = 0

    @property
    def dropped_channel(self) -> int:
        """Samples the device process could not hand over because the channel was full."""
        return self.remote.stats.dropped_channel

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def start(self) -> None:
        """Fork the device process (call from a thread that outlives it: the death signal follows that thread)."""
        ctx = multiprocessing.get_context("fork")
        receive, send = ctx.Pipe(duplex=False)
        self._stop = ctx.Event()
        self._opened.clear()
        self._preroll.clear()
        self.state, self.error = "starting", None
        rc = self._owner.read_timeout_s
        self._process = ctx.Process(
            target=_device_main,
            args=(self.driver, send, self._stop, os.getpid(), self.capacity, rc),
            name=f"station-{self.spec.name}",
            daemon=False,  # a device may start processes of its own (the simulated camera's render worker)
        )
        self._process.start()
        send.close()
        self._receiver = threading.Thread(target=self._receive, args=(receive,), name=f"station-rx-{self.spec.name}",
                                          daemon=True)  # fmt: skip
        self._receiver.start()

    def wait_open(self, timeout_s: float) -> bool:
        return self._opened.wait(timeout_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the process to close its device and end; kill it when it does not."""
        if self._process is None:
            return
        self._stop.set()
        self._process.join(timeout_s)
        if self._process.is_alive():
            log.warning("device process %s did not stop within %.1f s: killed", self._process.name, timeout_s)
            self._process.kill()
            self._process.join(2.0)
        if self._receiver is not None:
            self._receiver.join(timeout_s)
        self._process = None
        if self.state in ("starting", "open"):
            self.state = "stopped"

    # -- subscriptions ------------------------------------------------------------------------------------------
    def subscribe(self, sink: Sink, start_ns: int) -> None:
        """Hand ``sink`` every sample received at or after ``start_ns`` (host clock), the pre-roll's first."""
        with self._lock:
            for s in self._preroll:
                if s.host_ns >= start_ns:
                    sink.put_sample(self.topic, s)
            self._sinks = (*self._sinks, (sink, start_ns))
            failed = self.state == "failed"
        if failed:
            sink.device_failed(self.topic, self.error or "failed")

    def unsubscribe(self, sink: Sink) -> None:
        with self._lock:
            self._sinks = tuple(x for x in self._sinks if x[0] is not sink)

    # -- the receiver thread ------------------------------------------------------------------------------------
    def _receive(self, conn: multiprocessing.connection.Connection) -> None:
        ended_cleanly = False
        try:
            while True:
                try:
                    data = conn.recv_bytes()
                except (EOFError, OSError):
                    break
                msg = pickle.loads(data)
                kind = msg[0]
                if kind == "samples":
                    self._deliver(msg[1])
                    self.remote.update(msg[2], None)
                elif kind == "log":
                    _, level, name, text = msg
                    logging.getLogger(name).log(level, "%s: %s", self.spec.name, text)
                elif kind == "describe":
                    self.remote.update(None, msg[1])
                elif kind == "opened":
                    self.remote.update(None, msg[1])
                    self.state = "open"
                    self._opened.set()
                    self._owner._event(DeviceEvent(self.topic, self.spec.name, "opened"))
                elif kind == "closed":
                    self.remote.update(None, msg[1])
                    ended_cleanly = True
                elif kind == "failed":
                    self.remote.update(None, msg[2])
                    self._failed(f"device '{self.spec.name}' ({self.driver.name}) {msg[1]}")
                    ended_cleanly = True
        finally:
            conn.close()
            if not ended_cleanly and self._stop is not None and not self._stop.is_set():
                code = self._process.exitcode if self._process is not None else None
                self._failed(f"device '{self.spec.name}' ({self.driver.name}): its process ended (exit code {code})")
            elif self.state == "open":
                self.state = "closed"
            self._opened.set()

    def _deliver(self, batch: Sequence[Sample]) -> None:
        live, preroll = self.live, self._preroll
        with self._lock:
            sinks = self._sinks
            for s in batch:
                live.observe(s)
                preroll.append(s)
                for sink, start_ns in sinks:
                    if s.host_ns >= start_ns:
                        sink.put_sample(self.topic, s)
            self.received += len(batch)

    def _failed(self, message: str) -> None:
        with self._lock:
            self.state, self.error = "failed", message
            sinks = self._sinks
        self._opened.set()
        for sink, _ in sinks:
            sink.device_failed(self.topic, message)
        self._owner._event(DeviceEvent(self.topic, self.spec.name, "failed", message))


# -- all devices -------------------------------------------------------------------------------------------------
class Acquisition:
    """The devices of ``streams``, each read in its own process, streaming until :meth:`close`.

    ``streams`` has the (unopened) drivers; :attr:`streams` is the same list with :class:`RemoteDriver` drivers,
    for a :class:`station.recorder.Recorder` fed through :meth:`subscribe`. ``on_event`` gets a
    :class:`DeviceEvent` (from a receiver thread) when a device opens or fails.
    """

    def __init__(
        self,
        streams: Sequence[StreamSpec],
        *,
        read_timeout_s: float = 0.25,
        on_event: Callable[[DeviceEvent], None] | None = None,
    ) -> None:
        self.read_timeout_s = read_timeout_s
        self._on_event = on_event
        self.channels: dict[str, DeviceChannel] = {}
        for spec in streams:
            self.channels[spec.topics.main] = DeviceChannel(spec, self)
        self.streams = [replace(c.spec, driver=c.remote) for c in self.channels.values()]

    def _event(self, event: DeviceEvent) -> None:
        if self._on_event is not None:
            self._on_event(event)

    def start(self, timeout_s: float = OPEN_TIMEOUT_S) -> Acquisition:
        """Start every device process and wait until each opened its device; raise :class:`StationError` (the
        others stopped) when one does not."""
        for c in self.channels.values():
            c.start()
        deadline = time.monotonic() + timeout_s
        for c in self.channels.values():
            if not c.wait_open(max(0.0, deadline - time.monotonic())) or c.state != "open":
                error = c.error or f"device '{c.spec.name}' ({c.driver.name}) did not open within {timeout_s:.0f} s"
                self.close()
                raise StationError(error)
        return self

    def restart_failed(self) -> list[str]:
        """Start again the devices whose process failed; their topics."""
        again = []
        for topic, c in self.channels.items():
            if c.state == "failed":
                c.stop()
                c.start()
                again.append(topic)
        return again

    def live(self, topic: str) -> LiveStream:
        return self.channels[topic].live

    def subscribe(self, sink: Sink, start_ns: int | None = None, topics: Sequence[str] | None = None) -> int:
        """Feed ``sink`` from ``start_ns`` (default: now) on; returns ``start_ns``."""
        start = host_time_ns() if start_ns is None else start_ns
        for topic in topics if topics is not None else self.channels:
            self.channels[topic].subscribe(sink, start)
        return start

    def unsubscribe(self, sink: Sink) -> None:
        for c in self.channels.values():
            c.unsubscribe(sink)

    def pids(self) -> dict[str, int]:
        return {t: c.pid for t, c in self.channels.items() if c.pid is not None}

    def close(self) -> None:
        """Stop every device process (each closes its device); harmless twice."""
        for c in self.channels.values():
            c.stop()

    def __enter__(self) -> Acquisition:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
