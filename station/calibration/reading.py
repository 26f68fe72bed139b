"""Reading a recording for its calibration: its inputs (:func:`station.sources.open_inputs`), the camera
intrinsics and the board in every frame (the detections made while recording, the others detected now): what
:func:`station.calibration.calibrate.calibrate_recording` does before the pipeline.

Light on purpose (no SciPy signal, optimisation or pipeline): :class:`ReadAhead` reads a recording in a forked
process while its caller imports the pipeline, so that on two cores a command's start-up and its reading overlap.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import pickle
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from calib.vision.intrinsics import Intrinsics
from common.stopwatch import timed
from drivers.process import die_with_parent
from station.calibration.options import RecordingOptions
from station.calibration.recorded import FrameDetections, detect_recording
from station.recording.reader import Recording
from station.sources import open_inputs
from station.sources.inputs import RecordingInputs
from station.sources.intrinsics import resolve_intrinsics

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class RecordingRead:
    """What a calibration reads from its recording. ``inputs.source`` is None when it was read in another process
    (:class:`ReadAhead`): the file is not read again after this."""

    inputs: RecordingInputs
    intrinsics: Intrinsics
    intrinsics_source: str
    framed: FrameDetections
    timings_s: dict[str, float] = field(default_factory=dict)


def read_recording(
    path: Path,
    o: RecordingOptions,
    processes: int | None = None,
    progress: Progress | None = None,
    scanned: Recording | None = None,
) -> RecordingRead:
    """The inputs, intrinsics and detections of the recording at ``path`` as the options ``o`` say (``processes``:
    detection's worker processes; ``progress(stage, done, total)``: stages ``"intrinsics"`` and ``"detect"``;
    ``scanned``: the MCAP file at ``path`` already scanned, :func:`station.sources.open_inputs`)."""
    timings: dict[str, float] = {}
    inputs = open_inputs(path, hand_topic=o.hand_topic, eye_topic=o.eye_topic, hand_frames=o.hand_frames,
                         stamps=o.stamps, target_path=o.target_path, recover=o.recover,
                         recorded_stamps=o.recorded_stamps, scanned=scanned)  # fmt: skip
    spec = inputs.board()

    def stage(name: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda done, total: progress(name, done, total))

    with timed(timings, "intrinsics"):
        intr, source, _ = resolve_intrinsics(
            inputs, Path(o.intrinsics_path) if o.intrinsics_path else None, spec, processes, stage("intrinsics")
        )
    with timed(timings, "detection"):
        framed = detect_recording(inputs, spec, intr, processes=processes, progress=stage("detect"),
                                  redetect=o.redetect)  # fmt: skip
    return RecordingRead(inputs, intr, source, framed, timings)


def _threads() -> int:
    """The threads of this process, native ones included (OpenCV's and BLAS's pools, which ``threading`` does not
    see): a child forked beside them deadlocks in OpenCV (0 when it cannot be told)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return 0


class ReadAhead:
    """:func:`read_recording` in a forked process, started now, while the caller imports what it needs next;
    :meth:`result` takes what it read. Only where forking is safe (Linux) and the caller runs no other thread yet,
    not even a library's native one (a command's start-up, before OpenCV's pool exists): otherwise, and whenever
    the process fails, :meth:`result` is None and the caller reads the recording itself (so an error is raised,
    and said, in the caller's process as without it)."""

    def __init__(
        self, path: Path, o: RecordingOptions, processes: int | None = None, progress: Progress | None = None
    ) -> None:
        self._pid = 0
        self._fd = -1
        if not sys.platform.startswith("linux") or _threads() != 1:
            return  # a thread holding a lock at the fork (OpenCV's or BLAS's pools too) would leave it held
        read_fd, write_fd = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # the child: read, send, end without the parent's exit handlers
            os.close(read_fd)
            code = 1
            try:
                die_with_parent(parent)  # and leaves a Ctrl-C to the parent
                got = read_recording(path, o, processes, progress)
                data = pickle.dumps(dataclasses.replace(got, inputs=dataclasses.replace(got.inputs, source=None)))
                with os.fdopen(write_fd, "wb") as out:
                    out.write(data)
                code = 0
            except BaseException:  # the caller reads the recording itself, and says what is wrong
                pass
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        os.close(write_fd)
        self._pid, self._fd = pid, read_fd

    def close(self) -> None:
        """End the process if its result was not taken (the caller failed before it): nothing is left behind."""
        if self._pid == 0:
            return
        try:
            os.kill(self._pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(self._pid, 0)
        os.close(self._fd)
        self._pid = 0

    def result(self) -> RecordingRead | None:
        """What the process read (waits for it), or None when it failed or did not run."""
        if self._pid == 0:
            return None
        with os.fdopen(self._fd, "rb") as f:
            data = f.read()
        _, status = os.waitpid(self._pid, 0)
        self._pid = 0
        if os.waitstatus_to_exitcode(status) != 0 or not data:
            log.debug("reading ahead failed (exit status %d): reading the recording here", status)
            return None
        got = pickle.loads(data)  # noqa: S301 - written by the forked child above, through its own pipe
        return got if isinstance(got, RecordingRead) else None
