"""Detecting the board while recording: a worker process at the lowest priority detects the recorded camera frames
and the recorder writes what it found as the ``{ns}/detections`` topic (:mod:`station.recording.detections`).

The writer thread offers each image it has written (:meth:`LiveDetection.offer`: never blocks; a frame that would
take the encoded frames waiting past ``recorder.detect_backlog_mib`` (:data:`BACKLOG_BYTES` by default) is skipped
and counted). A feeder thread hands the frames to the worker
(``station-detect``, spawned, ``SCHED_IDLE`` at niceness +:data:`DETECTION_NICE`, one OpenCV thread) through a pipe; the
worker detects them in order with :class:`calib.vision.tracking.SequenceDetector` (each frame predicted from the ones
before it) and sends back one :class:`~station.recording.detections.RecordedDetection` per frame, which a receiver
thread queues for the writer (:meth:`LiveDetection.take`). The scheduling puts the worker behind everything the
acquisition runs (the device processes, the simulated camera's renderer at +10): on a loaded machine it lags, then
skips frames, and ``station calibrate`` detects the frames that have no detection. At the end of the recording the
writer waits up to ``recorder.detect_catch_up_s`` for the frames still queued.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.vision.target import DetectionConfig
from station.calibration.recorded import detection_settings
from station.capture.detect_worker import run_worker
from station.config import RecorderConfig
from station.devices import StreamSpec
from station.recording.detections import RecordedDetection, detection_record
from station.recording.topics import META_TARGET

log = logging.getLogger(__name__)

#: niceness added to the detection worker: below the simulated camera's renderer (+10) and every device process
DETECTION_NICE = 19
#: bytes of encoded frames that may wait for the worker: bounded in bytes, not frames, as a frame's size depends on the
#: camera (~3 s of the simulated 1280x720 camera's ~85 kB JPEGs at 30 fps; 8 frames of a 4K camera's ~1 MB ones).
#: A backlog rides out a worker's short lag; a worker slower than the camera skips frames whatever the backlog, which
#: then only holds the recorder's memory (a 300 s recording at load 8 filled the former 32 MiB within 3 minutes), and
#: the end of a recording waits only ``detect_catch_up_s`` (2 s) for what is left in it
BACKLOG_BYTES = 8 * 1024 * 1024
#: seconds the worker may take to start (spawn, imports) before the recording goes on without it
START_TIMEOUT_S = 60.0

_Frame = tuple[int, int, int, bytes]  # host_ns, stamp_ns, seq, encoded image


class LiveDetection:
    """The board detected in a stream's recorded frames by a worker process (module docstring).

    Parameters
    ----------
    target : the ``calibration_target`` record of the board.
    K, D : the camera's intrinsics (3, 3) and distortion.
    backlog_bytes : encoded bytes of the frames that may wait for the worker; a frame that would take them past it
        is skipped (one frame may always wait, whatever its size).
    nice : niceness added to the worker.
    """

    def __init__(
        self,
        target: Mapping[str, Any],
        K: NDArray[np.float64],
        D: NDArray[np.float64],
        *,
        backlog_bytes: int = BACKLOG_BYTES,
        nice: int = DETECTION_NICE,
    ) -> None:
        self._target = dict(target)
        self._K = np.asarray(K, np.float64)
        self._D = np.asarray(D, np.float64)
        self._backlog_max = int(backlog_bytes)
        self._queued_bytes = 0  # of the frames in _queue
        self._nice = nice
        self._queue: deque[_Frame] = deque()
        self._results: deque[RecordedDetection] = deque()
        self._cond = threading.Condition()
        self._closed = False  # no more frames will be offered
        self._ended = threading.Event()  # the worker detected everything it was sent, or is gone
        self._finished = False  # the worker said it detected everything it was sent (it exits by itself)
        self._proc: Any = None
        self._threads: list[threading.Thread] = []
        self.offered = 0
        self.skipped = 0
        self.detected = 0
        self.peak_waiting_bytes = 0
        self.worker_cpu_s = 0.0
        self.worker_policy = ""
        self.failure: str | None = None

    # -- life --------------------------------------------------------------------------------------------------
    def start(self) -> LiveDetection:
        """Spawn the worker (from the calling thread, which must outlive it) and the feeding threads."""
        ctx = multiprocessing.get_context("spawn")
        frames_out, frames_in = ctx.Pipe(duplex=False)[::-1]
        results_in, results_out = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(
            target=run_worker,
            args=(frames_in, results_out, self._target, self._K.tolist(), self._D.tolist(), os.getpid(), self._nice),
            name="station-detect",
            daemon=True,
        )
        self._proc.start()
        frames_in.close()
        results_out.close()
        self._frames_conn, self._results_conn = frames_out, results_in
        for target, name in ((self._feed, "station-detect-feed"), (self._receive, "station-detect-receive")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def offer(self, host_ns: int, stamp_ns: int, seq: int, data: bytes) -> None:
        """A recorded frame to detect; never blocks (a frame that would take the backlog past its bytes is skipped
        and counted)."""
        with self._cond:
            if self._closed:
                return
            self.offered += 1
            full = bool(self._queue) and self._queued_bytes + len(data) > self._backlog_max
            if full or self.failure is not None:
                self.skipped += 1
                return
            self._queue.append((int(host_ns), int(stamp_ns), int(seq), bytes(data)))
            self._queued_bytes += len(data)
            self.peak_waiting_bytes = max(self.peak_waiting_bytes, self._queued_bytes)
            self._cond.notify()

    def take(self) -> list[RecordedDetection]:
        """The detections that arrived since the last call, in frame order."""
        out = []
        while self._results:
            out.append(self._results.popleft())
        return out

    def close_input(self) -> None:
        """No more frames: the worker ends after the ones queued."""
        with self._cond:
            self._closed = True
            self._cond.notify()

    def wait_done(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the worker to have detected every frame queued (after :meth:`close_input`)."""
        return self._ended.wait(timeout_s)

    @property
    def waiting(self) -> int:
        """Frames queued, not yet handed to the worker."""
        return len(self._queue)

    @property
    def waiting_bytes(self) -> int:
        """Encoded bytes of the frames queued, not yet handed to the worker."""
        return self._queued_bytes

    def stop(self) -> None:
        """End the worker now (what it did not detect is left to the calibration) and the threads."""
        with self._cond:
            self._closed = True
            left = len(self._queue)
            self._queue.clear()
            self._queued_bytes = 0
            self._cond.notify()
        self.skipped += left
        proc = self._proc
        if proc is not None:
            # a worker that finished exits by itself; any other (busy, or started too late to be read, whose
            # results would fill a pipe nobody reads) is killed
            proc.join(timeout=0.5 if self._finished else 0.0)
            if proc.is_alive():
                proc.kill()
            proc.join(timeout=5.0)
        # the worker is gone: the feeder's send fails (a broken pipe), the receiver reads the end of its pipe
        for t in self._threads:
            t.join(timeout=5.0)
        for conn in (getattr(self, "_frames_conn", None), getattr(self, "_results_conn", None)):
            if conn is not None:
                conn.close()

    def stats(self) -> dict[str, Any]:
        """The counters of the ``board_detection_stats`` record."""
        return {
            "frames_offered": self.offered,
            "frames_detected": self.detected,
            "frames_skipped": self.offered - self.detected,
            "backlog_bytes_limit": self._backlog_max,
            "backlog_bytes_peak": self.peak_waiting_bytes,
            "worker_cpu_s": round(self.worker_cpu_s, 3),
            "worker_nice": self._nice,
            "worker_policy": self.worker_policy,
            "failure": self.failure,
        }

    # -- threads -----------------------------------------------------------------------------------------------
    def _feed(self) -> None:
        try:
            while True:
                with self._cond:
                    while not self._queue and not self._closed:
                        self._cond.wait()
                    if not self._queue:
                        break
                    item = self._queue.popleft()
                    self._queued_bytes -= len(item[3])
                self._frames_conn.send(item)
            self._frames_conn.send(None)
        except (OSError, ValueError, TypeError) as exc:  # the worker is gone (stopped, or died; TypeError: the pipe
            # was closed under a send by a stop() that gave up waiting): the receiver says which
            log.debug("detection feed ended: %s", exc)

    def _receive(self) -> None:
        try:
            if not self._results_conn.poll(START_TIMEOUT_S):
                self._proc.kill()  # it would detect frames nobody reads, then block on its full pipe
                raise EOFError(f"did not start within {START_TIMEOUT_S:g} s")
            _, self.worker_policy = self._results_conn.recv()  # ("ready", its scheduling policy)
            while True:
                item = self._results_conn.recv()
                if item is None:
                    self._finished = True
                    break
                det, cpu_s = item
                self._results.append(det)
                self.detected += 1
                self.worker_cpu_s += cpu_s
        except (EOFError, OSError) as exc:
            with self._cond:
                closed = self._closed
            if not closed:
                self.failure = f"the detection worker ended early ({exc or 'its pipe closed'})"
                log.warning("%s; station calibrate detects the remaining frames", self.failure)
        finally:
            self._ended.set()


def start_live_detection(
    streams: Sequence[StreamSpec], metadata: Mapping[str, Mapping[str, Any]], config: RecorderConfig
) -> tuple[LiveDetection, int, str, dict[str, Any]] | None:
    """The detection of the first image stream with known intrinsics, started: ``(detection, stream index,
    detections topic, board_detection record)``; None when the recorder's ``detect`` is off, no image stream has
    intrinsics or the board is not known (the frames are then detected by ``station calibrate``)."""
    if not config.detect:
        return None
    target = metadata.get(META_TARGET)
    for index, spec in enumerate(streams):
        if spec.topics.kind != "image":
            continue
        if spec.intrinsics is None or target is None:
            log.info("%s: no %s: the board is detected by station calibrate, not while recording", spec.name,
                     "intrinsics" if target is not None else "calibration_target")  # fmt: skip
            return None
        K, D = spec.intrinsics.K, spec.intrinsics.D
        record = detection_record(spec.topics.main, spec.topics.detections, target, K, D,
                                  detection_settings(DetectionConfig()))  # fmt: skip
        backlog = round(config.detect_backlog_mib * 1024 * 1024)
        return LiveDetection(target, K, D, backlog_bytes=backlog).start(), index, spec.topics.detections, record
    return None
