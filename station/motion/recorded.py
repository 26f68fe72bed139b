"""A planned motion executed while the station records (``station record --motion``, ``station demo --motion``).

:class:`MotionRequest` says what to run; :class:`RecordedMotion` starts it in its own process
(:class:`~station.motion.execute.MotionProcess`) once the streams are recording, stops the recording
``tail_s`` after the robot came to rest, and aborts the motion when the recording stops first (Ctrl-C, a device
that failed). A motion that fails (a protective stop, the connection lost) stops the recording too; the file keeps
what was recorded and :meth:`RecordedMotion.finish` raises the error.

The TUI (or any caller with its own recorder) executes a plan while recording so::

    request = station.motion.request.auto_request(config)      # or file_request / planned_request
    motion = RecordedMotion.on(station, request)                 # before the recording starts: its metadata
    session.start_recording(path)
    motion.start(session.stop_recording)                         # the recording stops after the motion
    ...  motion.plan_t (progress), motion.abort() (a key)  ...
    report = motion.finish()                                     # after the recording: raises a failed motion's error

A simulated station's robot obeys the commands only when opened with ``open_station(config, commanded=True)``.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from station.errors import MotionError
from station.motion.execute import (
    ExecuteOptions,
    ExecutionReport,
    MotionLimits,
    MotionProcess,
    PlanLike,
    check_plan,
)
from station.recording.topics import META_STATION

log = logging.getLogger(__name__)

#: how long a motion waits for every stream of its recording to deliver before it gives up (nothing moves)
READY_TIMEOUT_S = 60.0


def wait_for_streams(ready: Callable[[], bool], cancel: threading.Event, what: str, timeout_s: float) -> str | None:
    """Wait until ``ready()`` (every stream of the recording delivers) to start ``what``: ``None`` then, else why
    not (``cancel`` set: the recording stopped first; or ``timeout_s`` passed)."""
    deadline = time.monotonic() + timeout_s
    while not ready():
        if cancel.wait(0.05):
            break
        if time.monotonic() > deadline:
            return f"the recording's streams did not all deliver within {timeout_s:g} s"
    return f"the recording stopped before {what} started" if cancel.is_set() else None


#: a recording with a motion ends at the latest this long after the plan's duration (spawn, connect, stop, tail)
MOTION_OVERHEAD_S = 60.0


@dataclass(frozen=True)
class MotionRequest:
    """A plan to execute while recording: ``source`` says where it came from (``"auto"``, a plan file)."""

    plan: PlanLike
    options: ExecuteOptions
    limits: MotionLimits
    source: str
    kind: str = "excitation"
    predicted: dict[str, Any] | None = None
    tail_s: float = 1.0

    def metadata(self) -> dict[str, Any]:
        """The recording's ``station.motion`` metadata."""
        plan = self.plan
        return {
            "plan_id": plan.plan_id,
            "kind": self.kind,
            "source": self.source,
            "duration_s": float(plan.t_s[-1]),
            "mode": self.options.mode,
            "host": self.options.host,
            "predicted": self.predicted or {},
        }


def recording_duration(request: MotionRequest, duration_s: float | None) -> float:
    """Check the plan against the limits (a :class:`MotionError` before anything opens); the recording's length:
    the plan's plus :data:`MOTION_OVERHEAD_S`, or ``duration_s`` when shorter."""
    check_plan(request.plan.t_s, request.plan.base_T_flanges, request.limits)
    bound = float(request.plan.t_s[-1]) + MOTION_OVERHEAD_S
    return bound if duration_s is None else min(duration_s, bound)


class RecordedMotion:
    """The motion of one recording (module docstring)."""

    @classmethod
    def on(cls, station: Any, request: MotionRequest) -> RecordedMotion:
        """The motion of ``station`` (:class:`~station.devices.Station`; a simulated one drew its controller's
        address), its ``station.motion`` metadata set for the next recording (call before the recorder starts;
        :meth:`finish` removes it)."""
        host = getattr(station, "hand_host", None)
        if host is not None:
            request = dataclasses.replace(request, options=dataclasses.replace(request.options, host=host))
        motion = cls(request)
        metadata = getattr(station, "metadata", None)
        if isinstance(metadata, dict):
            metadata.setdefault(META_STATION, {})["motion"] = motion.request.metadata()
            motion._metadata = metadata
        return motion

    def __init__(self, request: MotionRequest) -> None:
        self.request = request
        self._metadata: dict[str, Any] | None = None
        self.process = MotionProcess(request.plan, request.options, request.limits)  # checks the plan
        self.report: ExecutionReport | None = None
        self.error: MotionError | None = None
        self._done = threading.Event()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, request_stop: Callable[[], None], ready: Callable[[], bool] | None = None) -> None:
        """Start the motion; ``request_stop`` ends the recording ``tail_s`` after it ended. With ``ready``, the
        robot moves only once ``ready()`` is true (every stream of the recording delivers), at most
        :data:`READY_TIMEOUT_S` later (else nothing moves, the recording stops, :meth:`finish` raises why)."""

        def watch() -> None:
            try:
                if ready is not None and not self._wait_ready(ready):
                    return
                self.process.start()
                self.report = self.process.wait()
                log.info("motion %s: %s", self.report.outcome, self.report.reason or "")
            except MotionError as exc:
                self.error = exc
            finally:
                self._done.set()
            # the robot is at rest: a little of it in the file, then the recording ends
            threading.Event().wait(0.0 if self.error is not None else self.request.tail_s)
            request_stop()

        self._thread = threading.Thread(target=watch, name="motion-watch", daemon=True)
        self._thread.start()

    def _wait_ready(self, ready: Callable[[], bool]) -> bool:
        why = wait_for_streams(ready, self._cancel, "the motion", READY_TIMEOUT_S)
        if why is not None:
            self.error = MotionError(f"{why}; nothing moved")
        return why is None

    @contextmanager
    def running(
        self,
        request_stop: Callable[[], None],
        done: Callable[[RecordedMotion], None] | None = None,
        ready: Callable[[], bool] | None = None,
    ) -> Iterator[RecordedMotion]:
        """:meth:`start` on entry; on exit ``done(self)`` (who calls :meth:`finish`), else the process closed."""
        self.start(request_stop, ready)
        try:
            yield self
        finally:
            if not self._done.is_set():  # the recording stopped first (Ctrl-C, a device failed): stop the robot now
                log.warning("the recording stopped while the robot moves: aborting the motion")
                self.abort()
            if done is not None:
                done(self)
            else:
                self.process.close()

    @property
    def plan_t(self) -> float | None:
        return None if self._done.is_set() else self.process.plan_t

    def abort(self) -> None:
        self._cancel.set()
        self.process.abort()

    def finish_unstarted(self) -> None:
        """The recording did not start: nothing moved; release the process and the station's motion metadata."""
        self.process.close()
        self._forget_metadata()

    def _forget_metadata(self) -> None:
        if self._metadata is not None:  # the station's next recording moves nothing
            self._metadata.get(META_STATION, {}).pop("motion", None)
            self._metadata = None

    def finish(self) -> ExecutionReport:
        """After the recording: abort a motion still running, wait for it, raise its error if it failed."""
        if not self._done.is_set():
            self.abort()
            self._done.wait(60.0)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.process.close()
        self._forget_metadata()
        if self.error is not None:
            raise self.error
        if self.report is None:
            raise MotionError("the motion did not report how it ended")
        return self.report
