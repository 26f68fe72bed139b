"""Reading a recording while it is written: the scan of :func:`station.recording.reader.open_recording` on a file
that grows, in a thread of its own, so that when the recording ends only its last records remain to scan.

While it waits for the writer, the thread also decodes what the scan kept of the channels a calibration decodes
(the poses, the raw samples' clocks, the board detections: :meth:`~station.recording.reader.Recording.decoded`),
so that at the end only the last messages remain to decode.

The recorder only appends (mcap's writer never seeks back), so a read that waits until the bytes it asks for are
written reads what the finished file holds at that place: the scan, its checks (every chunk's CRC, the data
section's) and the :class:`~station.recording.reader.Recording` it fills are those of :func:`open_recording` on the
finished file. :meth:`RecordingFollower.finish` ends the scan once the file is complete and hands the recording
over; any doubt (the thread failed, the scan did not end at the footer, the path now names another file or the
file goes on after it) gives None: the caller reads the file again, and says what is wrong with it as without this.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO

from station.recording.detections import detections_part
from station.recording.reader import Recording, RecordScan, pose_arrays_part, raw_clock_rows
from station.recording.topics import DETECTION_SCHEMA, POSE_SCHEMA, RAW_SCHEMA

log = logging.getLogger(__name__)

#: how often a read that waits for the writer looks at the file's size again (s)
POLL_S = 0.2
#: what is decoded of a channel as it is written, by its schema (the decodings a calibration asks for)
DECODED = {POSE_SCHEMA: pose_arrays_part, RAW_SCHEMA: raw_clock_rows, DETECTION_SCHEMA: detections_part}
#: reads up to this size are passed on as asked (the many small field reads); a longer one is cut to what the
#: finished file holds (as :func:`open_recording` does: a damaged length of petabytes fails as damage)
_CHECKED = 1 << 20


class _GrowingFile:
    """A file being written, read as the finished file: a read waits until the bytes it asks for are there, or until
    ``final`` is set (the writer closed the file); then it reads what the file holds."""

    def __init__(self, f: IO[bytes], final: threading.Event, idle: Callable[[], None]) -> None:
        self._f = f
        self._final = final
        self._idle = idle  # called before each wait
        self._size = 0

    def read(self, n: int = -1) -> bytes:
        pos = self._f.tell()
        while not self._final.is_set() and (n < 0 or self._size - pos < n):
            self._size = os.fstat(self._f.fileno()).st_size
            if n < 0 or self._size - pos < n:
                self._idle()
                self._final.wait(POLL_S)
        if self._final.is_set() and (n < 0 or n > _CHECKED):
            left = max(os.fstat(self._f.fileno()).st_size - pos, 0)
            n = left if n < 0 else min(n, left)
        return self._f.read(n)


class RecordingFollower:
    """Scans the recording at ``path`` as it is written, in a daemon thread that first calls ``in_thread`` (e.g.
    lowers its own priority: a thread's niceness is its own on Linux) and calls ``on_idle(recording)`` whenever it
    waits for the writer (what the recording holds so far may be used then: it must not raise, nor cache anything
    in the recording that its later records would change). :meth:`finish` once the file is complete
    returns it as :func:`~station.recording.reader.open_recording` reads it (``recover=False``); :meth:`close`
    stops without it."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        in_thread: Callable[[], None] | None = None,
        on_idle: Callable[[Recording], None] | None = None,
    ) -> None:
        self.path = Path(path)
        self._in_thread = in_thread
        self._on_idle = on_idle
        self._final = threading.Event()  # the file is complete: reads stop waiting
        self._stop = threading.Event()  # the thread hands the scan over at its next record
        self._file: IO[bytes] | None = None
        self._scan: RecordScan | None = None
        self._failed: BaseException | None = None
        #: how many times the scan waited for the writer, having read and decoded all the file held then
        self.waits = 0
        #: how many times the file was not there yet
        self.looked_for = 0
        #: why :meth:`finish` returned None ("" until then)
        self.why_not = ""
        self._thread = threading.Thread(target=self._follow, name="station-follow", daemon=True)
        self._thread.start()

    def _follow(self) -> None:
        try:
            if self._in_thread is not None:
                self._in_thread()
            while self._file is None:
                final = self._final.is_set()  # then the file is there or never comes
                try:
                    self._file = open(self.path, "rb")  # closed by finish() or close()
                except FileNotFoundError:  # the recorder has not created it yet
                    self.looked_for += 1
                    if final:
                        return
                    self._final.wait(POLL_S)
            rec = Recording(self.path, recover=False, scan=False)

            def idle() -> None:  # all there is was read: decode it while the writer writes more
                _decode_kept(rec)
                if self._on_idle is not None:
                    self._on_idle(rec)
                self.waits += 1

            growing = _GrowingFile(self._file, self._final, idle)
            self._scan = RecordScan(rec, growing)  # type: ignore[arg-type]
            self._scan.run(self._stop.is_set)
        except BaseException as exc:  # the caller reads the file itself
            self._failed = exc

    def _end_thread(self) -> None:
        self._stop.set()
        self._final.set()
        self._thread.join()

    def finish(self) -> Recording | None:
        """The recording, its last records scanned in the calling thread: call it once the writer has closed the
        file. None when it cannot stand for :func:`open_recording` of the file (module docstring)."""
        self._end_thread()
        f, scan = self._file, self._scan
        try:
            if self._failed is not None or f is None or scan is None:
                raise RuntimeError(f"following failed: {self._failed!r}")
            scan.run()
            size = os.fstat(f.fileno()).st_size
            report = scan.report(size)
            here, there = os.fstat(f.fileno()), os.stat(self.path)
            if not report.complete or f.tell() != size or (here.st_dev, here.st_ino) != (there.st_dev, there.st_ino):
                raise RuntimeError(f"not the whole file at the path ({report}, read to byte {f.tell()} of {size})")
            scan.rec.recovery = report
            return scan.rec
        except Exception as exc:  # read again by the caller, which says what is wrong
            self.why_not = f"{type(exc).__name__}: {exc}"
            log.debug("%s: the recording followed while written is not used (%s): reading it again", self.path, exc)
            return None
        finally:
            self._close_file()

    def close(self) -> None:
        """Stop following (the recording is not calibrated from here)."""
        self._end_thread()
        self._close_file()

    def _close_file(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _decode_kept(rec: Recording) -> None:
    """Decode what the scan kept since the last call of the channels :data:`DECODED` names (between records: the
    scan waits for the writer)."""
    for topic, info in rec.topics.items():
        decode = DECODED.get(info.schema)
        if decode is not None:
            rec.decoded(topic, decode)
