"""The recorder's writer thread: it merges the devices' bounded queues by receive time and writes the recording.

The writer thread (``station-writer``) merges the queues by host receive time (holding samples back
:data:`HOLD_S` so the file is in ``log_time`` order), encodes them through :mod:`station.recording`, closes a chunk
at least every ``flush_interval_s`` and ``fsync``s about every ``fsync_interval_s``, so after a ``kill -9`` at
most about a second of data is lost and the rest is recoverable. A full disk or a bug in encoding ends the
recording (through the recorder's ``fail``); what was written is always finalised as far as the disk allows.
"""

from __future__ import annotations

import errno
import heapq
import itertools
import logging
import queue
import tempfile
import threading
import time
from array import array
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from common.units import NS_PER_S
from drivers.base import ImagePayload, PosePayload, Sample, host_time_ns
from station.capture.live_detection import LiveDetection
from station.config import RecorderConfig
from station.devices import StreamSpec
from station.errors import RecordingFormatError, StationError
from station.recording.camera import camera_record
from station.recording.timing_stats import timing_summary_of_blocks
from station.recording.topics import META_CAMERA, META_DETECTION, META_DETECTION_STATS, META_STATION, META_STATS
from station.recording.writer import RecordingWriter

log = logging.getLogger(__name__)

#: seconds the writer holds samples back to write them in host-time order
HOLD_S = 0.1
#: seconds between two ``/station/stats`` records
STATS_INTERVAL_S = 1.0
#: the writer wakes about this often and takes what accumulated (waking per sample would hand the GIL back and
#: forth at 500 Hz)
BATCH_S = 0.02


#: samples whose times a stream keeps in memory before appending them to its temporary file
SPILL_SAMPLES = 16_384


class TimingLog:
    """The receive time, stamp and sequence number of every sample written, for the summary at the end.

    Up to :data:`SPILL_SAMPLES` are kept in memory, then appended to an unnamed temporary file: 24 bytes a sample
    (43 MB an hour of a 500 Hz robot) would otherwise make the recorder grow with the recording's length. A
    temporary file that cannot be written (its folder full) keeps them in memory, with one warning.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._memory = array("q")  # host, stamp, seq of each sample not yet spilled
        self._file: Any = None
        self._spilled = 0
        self._spill_failed = False

    def __len__(self) -> int:
        return self._spilled + len(self._memory) // 3

    @property
    def in_memory(self) -> int:
        """Samples held in memory (the rest is in the temporary file)."""
        return len(self._memory) // 3

    def append(self, host_ns: int, stamp_ns: int, seq: int) -> None:
        self._memory.extend((host_ns, stamp_ns, seq))
        if len(self._memory) >= 3 * SPILL_SAMPLES and not self._spill_failed:
            self._spill()

    def _spill(self) -> None:
        try:
            if self._file is None:
                self._file = tempfile.TemporaryFile(prefix="station-timing-")
            self._memory.tofile(self._file)
            self._file.flush()
        except OSError as exc:
            self._spill_failed = True
            log.warning("%s: cannot keep sample times in a temporary file (%s); keeping them in memory", self.name,
                        exc)  # fmt: skip
            return
        self._spilled += len(self._memory) // 3
        self._memory = array("q")

    def blocks(self) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(host_ns, stamp_ns, seq) of the samples in blocks of at most :data:`SPILL_SAMPLES`, in the order written:
        what the summary reads, in memory of one block whatever the recording's length."""
        if self._spilled:
            self._file.seek(0)
            left = self._spilled
            while left > 0:
                count = min(left, SPILL_SAMPLES)
                table = np.fromfile(self._file, dtype=np.int64, count=3 * count).reshape(-1, 3)
                if len(table) < count:  # the file shorter than what was spilled: cannot happen, but never loop
                    break
                left -= count
                yield table[:, 0], table[:, 1], table[:, 2]
            self._file.seek(0, 2)  # appends go on at the end
        if self._memory:
            table = np.frombuffer(self._memory, np.int64).reshape(-1, 3)
            yield table[:, 0], table[:, 1], table[:, 2]

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(host_ns, stamp_ns, seq) of every sample, in the order written."""
        parts = [np.frombuffer(self._memory, np.int64)] if self._memory else []
        if self._spilled:
            self._file.seek(0)
            parts.insert(0, np.fromfile(self._file, dtype=np.int64, count=3 * self._spilled))
            self._file.seek(0, 2)  # appends go on at the end
        table = np.concatenate(parts).reshape(-1, 3) if parts else np.zeros((0, 3), np.int64)
        return table[:, 0], table[:, 1], table[:, 2]


class StreamState:
    """Recorder-side state of one device: queue, counters and the recorded times."""

    def __init__(self, index: int, spec: StreamSpec, queue_size: int) -> None:
        self.index = index
        self.spec = spec
        self.queue: queue.Queue[Sample] = queue.Queue(maxsize=queue_size)
        self.received = 0
        self.dropped = 0
        self.malformed = 0
        self.written = 0
        self.calibration_written = False
        self.last_mono = 0.0
        self.times = TimingLog(spec.name)
        self._final: dict[str, Any] | None = None

    def summary(self) -> dict[str, Any]:
        """Timing (read from :attr:`times` in blocks) and counters; once :meth:`freeze_summary` ran, that one."""
        if self._final is not None:
            return self._final
        out = timing_summary_of_blocks(self.times.blocks, self.spec.nominal_rate_hz)
        out.update(self.snapshot())
        return out

    def freeze_summary(self) -> dict[str, Any]:
        """The summary at the end (nothing more is written), computed once for the file's records and the result."""
        self._final = None
        self._final = self.summary()
        return self._final

    def snapshot(self) -> dict[str, Any]:
        return {
            "device": self.spec.name,
            "role": self.spec.role,
            "samples": self.written,
            "received": self.received,
            "dropped_queue_full": self.dropped,
            "malformed": self.malformed,
            "driver": self.spec.driver.stats.as_dict(),
        }


class WriterThread:
    """Write the samples queued in ``streams`` into ``writer`` from a thread of its own until :meth:`finish`.

    ``metadata`` (name -> values) is written first, with the devices' ``describe()`` added to the ``station``
    record; ``recording_stats`` is written at the end. ``fail(kind, message)`` is called when the disk fails
    (``disk``) or encoding raises (``writer``).
    """

    def __init__(
        self,
        streams: Sequence[StreamState],
        writer: RecordingWriter,
        metadata: Mapping[str, Mapping[str, Any]],
        config: RecorderConfig,
        fail: Callable[[str, str], None],
    ) -> None:
        self._streams = list(streams)
        self._writer = writer
        self._metadata = {k: dict(v) for k, v in metadata.items()}
        self._config = config
        self._fail = fail
        self._hold_ns = int(HOLD_S * NS_PER_S)
        self._stop = threading.Event()  # no more samples come: drain and finish
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._stats_seq = 0
        self._last_log_ns = 0  # the newest log_time written (samples, detections, stats)
        self.cpu_s: dict[str, float] = {}
        self._live: LiveDetection | None = None
        self._live_index = -1
        self._live_topic = ""
        #: what the detection while recording did (``board_detection_stats``), once the file is finalised
        self.detection_stats: dict[str, Any] | None = None
        self._end_metadata: dict[str, dict[str, Any]] = {}

    def attach_detection(self, live: LiveDetection, stream_index: int, topic: str, record: Mapping[str, Any]) -> None:
        """Offer the frames of stream ``stream_index`` to ``live`` (started) and write its detections to ``topic``;
        ``record`` is the ``board_detection`` metadata record. Before :meth:`start`."""
        self._live, self._live_index, self._live_topic = live, stream_index, topic
        self._metadata[META_DETECTION] = dict(record)

    def add_end_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """A metadata record to write when the file is finalised (from any thread; lost with a kill -9)."""
        self._end_metadata[name] = dict(values)

    def start(self) -> None:
        """Write the metadata (a :class:`StationError` when the output cannot be written) and start the thread."""
        try:
            self._write_start_metadata()
        except OSError as exc:
            raise StationError(f"cannot write {self._writer.path or 'the output'}: {exc.strerror or exc}") from exc
        self._thread = threading.Thread(target=self._write_loop, name="station-writer", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        self._wake.set()

    def finish(self) -> None:
        """Write what is queued, finalise the file and end the thread."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join()

    def abort(self) -> None:
        """After a failed start or an interrupt: finalise what the thread has, or close the file."""
        self._stop.set()
        self._wake.set()
        if self._live is not None:  # no catch-up after an interrupt
            self._live.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._thread is None or self._thread.is_alive():
            self._writer.close()

    def _write_start_metadata(self) -> None:
        station = dict(self._metadata.get(META_STATION, {}))
        station["devices"] = [
            {
                "name": s.spec.name,
                "role": s.spec.role,
                "topic": s.spec.topics.main,
                "nominal_rate_hz": s.spec.nominal_rate_hz,
                **s.spec.driver.describe(),
            }
            for s in self._streams
        ]
        for role in ("hand", "eye"):
            main = [s.spec.topics.main for s in self._streams if s.spec.role == role]
            if main:
                station[f"{role}_topic"] = main[0]
        station["started_ns"] = host_time_ns()
        self._metadata[META_STATION] = station
        camera = camera_record(s.spec.driver.describe() for s in self._streams if s.spec.role == "eye")
        if camera is not None:
            self._metadata[META_CAMERA] = camera
        for name, values in self._metadata.items():
            self._writer.write_metadata(name, values)
        self._writer.flush(fsync=True)

    def _write_loop(self) -> None:
        try:
            self._write_samples()
        finally:
            self.cpu_s[threading.current_thread().name] = time.thread_time()
            if self._live is not None:
                self._live.stop()

    def _write_samples(self) -> None:
        heap: list[tuple[int, int, int, Sample]] = []
        order = itertools.count()
        flush_s, fsync_s = self._config.flush_interval_s, self._config.fsync_interval_s
        now = time.monotonic()
        next_flush, next_fsync, next_stats = (now + x for x in (flush_s, fsync_s, 1.0))
        try:
            while True:
                self._wake.wait(BATCH_S)
                self._wake.clear()
                draining = self._stop.is_set()
                for s in self._streams:
                    while True:
                        try:
                            sample = s.queue.get_nowait()
                        except queue.Empty:
                            break
                        heapq.heappush(heap, (sample.host_ns, next(order), s.index, sample))
                horizon = host_time_ns() - self._hold_ns
                while heap and (draining or heap[0][0] <= horizon):
                    _, _, index, sample = heapq.heappop(heap)
                    self._write_sample(self._streams[index], sample)
                self._write_detections()
                if draining and not heap and all(s.queue.empty() for s in self._streams):
                    self._catch_up_detection()
                    break
                now = time.monotonic()
                if now >= next_stats:
                    next_stats = now + STATS_INTERVAL_S
                    self._write_stats(final=False)
                if now >= next_flush:
                    next_flush = now + flush_s
                    fsync = now >= next_fsync
                    if fsync:
                        next_fsync = now + fsync_s
                    self._writer.flush(fsync=fsync)
            self._write_end()
        except OSError as exc:
            self._disk_failed(exc)
        except Exception as exc:  # a bug in encoding must not leave the file without its data
            self._fail("writer", f"writer failed: {type(exc).__name__}: {exc}")
            self._writer.close()
            raise

    def _write_end(self) -> None:
        """The summary (computed once: the last stats message, the ``recording_stats`` record, the result), the
        footer."""
        for s in self._streams:
            s.freeze_summary()
        self._write_stats(final=True)
        for name, values in list(self._end_metadata.items()):
            self._writer.write_metadata(name, values)
        self._writer.write_metadata(META_STATS, {s.spec.topics.main: s.summary() for s in self._streams})
        self._writer.finish()

    def _disk_failed(self, exc: OSError) -> None:
        what = "the disk is full" if exc.errno == errno.ENOSPC else f"write error ({exc.strerror or exc})"
        where = self._writer.path or "the output"
        self._fail(
            "disk",
            f"{what} writing {where}: recording stopped after {self._writer.messages} messages; read it with --recover",
        )
        try:  # finalise what can be: may fail again for lack of space
            self._writer.finish()
        except OSError:
            self._writer.close()
        # keep emptying the queues so whoever fills them never sees a full queue on the way out
        while not self._stop.is_set():
            for s in self._streams:
                while not s.queue.empty():
                    s.queue.get_nowait()
            self._stop.wait(0.05)

    def _write_sample(self, s: StreamState, sample: Sample) -> None:
        spec, w = s.spec, self._writer
        try:
            payload = sample.payload
            if spec.topics.kind == "pose":
                if not isinstance(payload, PosePayload):
                    raise RecordingFormatError(f"{spec.name}: expected a PosePayload, got {type(payload).__name__}")
                w.write_pose(
                    spec.topics.main,
                    sample.host_ns,
                    sample.stamp_ns,
                    sample.seq,
                    payload.frame_id,
                    payload.position_m,
                    payload.quat_xyzw,
                )
                extra: dict[str, Any] = payload.extra
            else:
                if not isinstance(payload, ImagePayload):
                    raise RecordingFormatError(f"{spec.name}: expected an ImagePayload, got {type(payload).__name__}")
                if not s.calibration_written and spec.intrinsics is not None:
                    k = spec.intrinsics
                    w.write_calibration(
                        spec.topics.calibration,
                        sample.host_ns,
                        sample.stamp_ns,
                        payload.frame_id,
                        k.K,
                        k.D.tolist(),
                        *k.image_size,
                    )
                    s.calibration_written = True
                w.write_image(
                    spec.topics.main,
                    sample.host_ns,
                    sample.stamp_ns,
                    sample.seq,
                    payload.frame_id,
                    payload.format,
                    payload.data,
                )
                extra = {"format": payload.format, "width": payload.width, "height": payload.height}
                extra["bytes"] = len(payload.data)
            w.write_raw(spec.topics.raw, sample.host_ns, sample.stamp_ns, sample.device_ns, sample.seq, extra)
        except RecordingFormatError as exc:
            s.malformed += 1
            if s.malformed == 1:
                log.warning("%s: sample %d not recorded: %s", spec.name, sample.seq, exc)
            return
        s.written += 1
        self._last_log_ns = max(self._last_log_ns, sample.host_ns)
        s.times.append(sample.host_ns, sample.stamp_ns, sample.seq)
        if s.index == self._live_index and self._live is not None and isinstance(sample.payload, ImagePayload):
            self._live.offer(sample.host_ns, sample.stamp_ns, sample.seq, sample.payload.data)

    def _write_detections(self) -> None:
        """The detections the worker sent since the last call; stamped just after the newest sample written (the
        file stays in log_time order), their publish_time and sequence are the frame's."""
        if self._live is None:
            return
        for det in self._live.take():
            self._writer.write_detection(self._live_topic, self._next_log_ns(), det)

    def _catch_up_detection(self) -> None:
        """At the end: wait up to ``detect_catch_up_s`` for the frames still queued, then end the worker."""
        live = self._live
        if live is None:
            return
        live.close_input()
        deadline = time.monotonic() + self._config.detect_catch_up_s
        next_fsync = time.monotonic() + self._config.fsync_interval_s
        while True:
            left = deadline - time.monotonic()
            done = live.wait_done(max(0.0, min(left, self._config.flush_interval_s)))
            self._write_detections()
            if done or left <= 0:
                break
            fsync = time.monotonic() >= next_fsync
            if fsync:
                next_fsync = time.monotonic() + self._config.fsync_interval_s
            self._writer.flush(fsync=fsync)
        live.stop()
        self._write_detections()
        self.detection_stats = live.stats()
        self._writer.write_metadata(META_DETECTION_STATS, self.detection_stats)
        st = self.detection_stats
        log.info("detection while recording: %d of %d frames (%d left to the calibration), worker %.1f s CPU",
                 st["frames_detected"], st["frames_offered"], st["frames_skipped"], st["worker_cpu_s"])  # fmt: skip

    def _next_log_ns(self, at_least_ns: int = 0) -> int:
        """The log_time of a message the writer stamps itself (a detection, the stats): just after the newest
        message written, whichever kind it was (a burst of detections stamped +1, +2, ... and the stats after them
        must not go back), and at least ``at_least_ns``."""
        self._last_log_ns = max(self._last_log_ns + 1, at_least_ns)
        return self._last_log_ns

    def _write_stats(self, *, final: bool) -> None:
        streams = {s.spec.topics.main: (s.summary() if final else s.snapshot()) for s in self._streams}
        # stamped just after the newest message written, so the stats never break the file's log_time order (the
        # last one at the time the recording ended, unless a message was stamped later)
        t_ns = self._next_log_ns(host_time_ns() if final else 0)
        self._writer.write_stats(t_ns, streams, final=final, seq=self._stats_seq)
        self._stats_seq += 1
