"""The recorder: subscribed to a source's streams, it queues their samples and writes them, with statistics and
crash safety.

The source is an open :class:`.acquisition.Acquisition` (each device read in a process of its own: ``station
record``, the TUI) or, for tests and a benchmark mode, an :class:`.inprocess.InProcessAcquisition` (each device
read by a thread of this process); both speak :class:`.acquisition.Source`. The recorder opens no device: it
subscribes to the source's streams from ``start_ns`` on, the source's threads hand it every sample
(:meth:`Recorder.put_sample`) and it puts each one into the stream's bounded queue without ever blocking: when
the writer falls behind, the sample is counted as dropped. The :class:`.writer_thread.WriterThread` empties the
queues into the file. A device error, a device silent for ``stall_timeout_s``, a full disk or a stop request end
the recording; what was written is always finalised as far as the disk allows.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.base import Sample, host_time_ns
from station.capture.acquisition import Source
from station.capture.live_detection import start_live_detection
from station.capture.writer_thread import StreamState, WriterThread
from station.config import RecorderConfig
from station.devices import StreamSpec
from station.errors import StationError
from station.recording.writer import RecordingWriter

log = logging.getLogger(__name__)

#: how often the recorder looks at the clock while recording (stalls, the duration, a stop request)
WATCH_S = 0.25

Progress = Callable[[float, dict[str, dict[str, Any]]], None]


@dataclass
class RecordingResult:
    """How a recording ended: ``stop_reason`` is ``duration``, ``stopped``, ``device``, ``disk`` or ``writer``."""

    path: str | None
    stop_reason: str
    error: str | None
    duration_s: float
    messages: int
    streams: dict[str, dict[str, Any]] = field(default_factory=dict)
    thread_cpu_s: dict[str, float] = field(default_factory=dict)
    #: what the detection while recording did (``board_detection_stats``), None when it did not run
    detection: dict[str, Any] | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


class Recorder:
    """Record the streams of ``source`` into ``writer``.

    Parameters
    ----------
    source : an open source of samples (:class:`.acquisition.Acquisition`); the recorder neither opens nor closes
        its devices.
    writer : where to write; the recorder finalises it.
    metadata : metadata records written first (name -> values); the recorder adds the devices' ``describe()``
        to the ``station`` record and writes ``recording_stats`` at the end.
    config : the station's ``[recorder]`` section: the per-device queue bound, the stall timeout, the flush and
        fsync intervals.
    streams : the source's streams to record (default: all of :attr:`Source.streams`).
    start_ns : record the samples received at or after this host time (default: when :meth:`run` is called; the
        acquisition's pre-roll holds what arrives while the file is being started).
    """

    def __init__(
        self,
        source: Source,
        writer: RecordingWriter,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        *,
        config: RecorderConfig | None = None,
        streams: Sequence[StreamSpec] | None = None,
        start_ns: int | None = None,
    ) -> None:
        streams = source.streams if streams is None else streams
        if not streams:
            raise StationError("nothing to record: no devices configured")
        names = [s.name for s in streams]
        topics = [s.topics.main for s in streams]
        if len(set(names)) != len(names) or len(set(topics)) != len(topics):
            raise StationError(f"device names and topics must be unique, got {names} on {topics}")
        self.config = RecorderConfig() if config is None else config
        self._streams = [StreamState(i, s, self.config.queue_size) for i, s in enumerate(streams)]
        self._by_topic = {s.spec.topics.main: s for s in self._streams}
        self._writer = writer
        self._metadata = dict(metadata or {})
        self._writer_thread = WriterThread(self._streams, writer, self._metadata, self.config, self._fail)
        self._source = source
        self._start_ns = start_ns
        self._stop = threading.Event()  # stop recording: take no more samples
        self._failure: tuple[str, str] | None = None
        self._failure_lock = threading.Lock()

    # -- control ----------------------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask a running :meth:`run` to stop and finalise (safe from a signal handler or another thread)."""
        self._stop.set()

    def add_end_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """A metadata record written when the recording ends (from any thread; a kill -9 loses it)."""
        self._writer_thread.add_end_metadata(name, values)

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """Live counters per main topic (cheap; for progress displays)."""
        return {s.spec.topics.main: s.snapshot() for s in self._streams}

    # -- the sink of the source (its threads call these) -------------------------------------------------------
    def put_sample(self, topic: str, sample: Sample) -> None:
        s = self._by_topic.get(topic)
        if s is None or self._stop.is_set():
            return
        s.received += 1
        s.last_mono = time.monotonic()
        try:
            s.queue.put_nowait(sample)
        except queue.Full:
            s.dropped += 1

    def device_failed(self, topic: str, message: str) -> None:
        if topic in self._by_topic and not self._stop.is_set():
            self._fail("device", message)

    def _fail(self, kind: str, message: str) -> None:
        with self._failure_lock:
            if self._failure is None:
                self._failure = (kind, message)
                log.error("%s", message)
        self._stop.set()
        self._writer_thread.wake()

    # -- the run ----------------------------------------------------------------------------------------------
    def run(
        self, duration_s: float | None = None, progress: Progress | None = None, progress_interval_s: float = 5.0
    ) -> RecordingResult:
        """Record until ``duration_s`` passed (None: until :meth:`request_stop`) or a failure, finalise.

        ``progress(elapsed_s, snapshot)`` is called from this thread every ``progress_interval_s``.
        """
        t_start = time.monotonic()
        if self._start_ns is None:
            self._start_ns = host_time_ns()  # from now on, whatever opening the file takes (the pre-roll has it)
        try:
            # the board detected while recording, in a worker started from this thread (which outlives it)
            live = start_live_detection([s.spec for s in self._streams], self._metadata, self.config)
            if live is not None:
                self._writer_thread.attach_detection(*live)
            self._writer_thread.start()
            t_start = time.monotonic()
            for s in self._streams:
                s.last_mono = t_start
            self._start_ns = self._source.subscribe(self, self._start_ns, list(self._by_topic))
            stopped_by_request = self._wait(duration_s, t_start, progress, progress_interval_s)
            self._stop.set()
            self._source.unsubscribe(self)
        except BaseException:  # a second Ctrl-C, or a failed start: stop, and still finalise if the writer runs
            self._stop.set()
            self._source.unsubscribe(self)
            self._writer_thread.abort()
            raise
        return self._finish(time.monotonic() - t_start, stopped_by_request)

    def _wait(self, duration_s: float | None, t_start: float, progress: Progress | None, interval_s: float) -> bool:
        """Until the duration is over or a stop is requested (then True); reports progress, watches for stalls."""
        deadline = None if duration_s is None else t_start + duration_s
        next_progress = t_start + interval_s
        while not self._stop.is_set():
            now = time.monotonic()
            remaining = None if deadline is None else deadline - now
            if remaining is not None and remaining <= 0:
                break
            if progress is not None and now >= next_progress:
                next_progress = now + interval_s
                progress(now - t_start, self.snapshot())
            self._check_stalls(now)
            self._stop.wait(WATCH_S if remaining is None else min(remaining, WATCH_S))
        return self._stop.is_set()

    def _check_stalls(self, now: float) -> None:
        for s in self._streams:
            silent = now - s.last_mono
            if silent > self.config.stall_timeout_s:
                self._fail("device", f"device '{s.spec.name}' sent nothing for {silent:.1f} s")

    def _finish(self, elapsed_s: float, stopped_by_request: bool) -> RecordingResult:
        """Let the writer drain its queues and finalise the file; the recording's result."""
        self._writer_thread.finish()
        if self._failure is not None:
            reason, error = self._failure
        else:
            reason, error = ("stopped" if stopped_by_request else "duration"), None
        streams = {s.spec.topics.main: s.summary() for s in self._streams}
        for topic, st in streams.items():
            log.info(
                "%s: %d samples, %.2f Hz (%s %% of nominal), %d gaps, max gap %.1f ms, %d dropped (queue full)",
                topic, st["samples"], st.get("rate_hz", 0.0), st.get("rate_pct_of_nominal"), st.get("gaps", 0),
                1e3 * st.get("max_gap_s", 0.0), st["dropped_queue_full"],
            )  # fmt: skip
        path = None if self._writer.path is None else str(self._writer.path)
        cpu_s = dict(self._writer_thread.cpu_s)
        return RecordingResult(path, reason, error, elapsed_s, self._writer.messages, streams, cpu_s,
                               self._writer_thread.detection_stats)  # fmt: skip


def open_writer(path: Path, config: RecorderConfig, *, force: bool = False) -> RecordingWriter:
    """The recording writer of a station's ``[recorder]`` section (chunk size, compression) at ``path``."""
    return RecordingWriter(path, chunk_size=config.chunk_size_kib * 1024, compression=config.compression, force=force)
