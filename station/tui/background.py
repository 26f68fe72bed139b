"""The calibration of a recording in a process of its own, at a lower priority, so that its work disturbs neither
the live streams nor a recording that runs meanwhile (its 2-3 s start-up runs at the caller's priority, below: on
a 2-core machine a recording meanwhile may lose frames to it, which its summary counts).

:func:`calibrate_in_background` starts a ``spawn`` process (a clean interpreter: the caller may be a threaded UI)
that runs :func:`station.tui.outcome.calibrate_and_report` at niceness +:data:`CALIBRATION_NICE` while a recording
runs (its board detection pool and threads inherit it; a calibration asked for between recordings runs at the
caller's priority, and is lowered when a recording starts: :func:`calibrate_in_background`'s ``recording``) and
reports progress and the outcome through a pipe. The process imports its modules
(:func:`~station.tui.outcome.load_modules`: one core for 2-3 s of CPU, most of the CPU a short recording's
calibration takes) before it lowers its priority: niced, this start-up waited behind every busier process and a
4 s recording took 45 s and more to calibrate on a loaded machine. The caller's thread blocks
until the outcome; cancelling asks the process to stop at its next progress step (its pool is shut down
cleanly) and kills it when it does not. The process dies with the thread that started it (``PR_SET_PDEATHSIG``).

:class:`WarmCalibration` starts such a process when a recording starts, so that at the recording's end only the
calibration itself remains: it also reads the recording as it is written (:meth:`WarmCalibration.follow`,
:mod:`station.recording.follow`), and at its end scans and decodes only its last second. Its imports and that
reading run beside the recording in threads niced *before* them (a thread's niceness is its own on Linux); the
process keeps the caller's priority for the calibration, which is lowered only if a recording runs when it is asked
for: an unprivileged process can raise its niceness, never lower it again.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from station.errors import StationError

log = logging.getLogger(__name__)

#: niceness added to the calibration process (and its detection workers)
CALIBRATION_NICE = 10
#: progress messages at most this often (s)
_PROGRESS_INTERVAL_S = 0.05


class CalibrationCancelled(Exception):
    """The calibration was cancelled (the app quits)."""


class _Stop(Exception):
    pass


class _PipeLogHandler(logging.Handler):
    """Warnings of the child go to the parent's logging (a terminal UI owns the terminal)."""

    def __init__(self, conn: multiprocessing.connection.Connection) -> None:
        super().__init__(logging.WARNING)
        self.conn = conn

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.conn.send(("log", record.levelno, record.name, record.getMessage()))
        except Exception:  # logging must never raise into the code that logs
            self.handleError(record)


def _setup_child(conn: multiprocessing.connection.Connection, parent_pid: int) -> None:
    from common.threads import limit_blas_threads
    from drivers.process import die_with_parent

    limit_blas_threads()  # before numpy loads here, whatever the caller set up (the station command sets it too)
    from station.capture.device_process import set_process_name

    die_with_parent(parent_pid)
    set_process_name("station-calib")
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(_PipeLogHandler(conn))


def _lower_priority(nice: int) -> None:
    """The calling thread (and the threads and processes it starts from now on) ``nice`` lower."""
    if nice <= 0:
        return
    try:
        os.nice(nice)
    except OSError as exc:
        log.warning("calibration: cannot lower its priority: %s", exc)


def _load_modules_niced(nice: int) -> None:
    """:func:`~station.tui.outcome.load_modules` in a thread of its own niced by ``nice`` first (beside a
    recording), this thread keeping its priority for the calibration; an import's error is raised here."""
    from station.tui.outcome import load_modules

    failed: list[BaseException] = []

    def load() -> None:
        _lower_priority(nice)
        try:
            load_modules()
        except BaseException as exc:  # raised again in the calling thread
            failed.append(exc)

    thread = threading.Thread(target=load, name="station-calib-imports")
    thread.start()
    thread.join()
    if failed:
        raise failed[0]


def renice_tree(pid: int, nice: int) -> None:
    """Every thread of process ``pid`` and of the processes below it (its detection pool) at niceness ``nice``
    or higher (raising a niceness needs no privilege). A process or thread that ends meanwhile is skipped."""
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return
    for task in tasks:
        try:
            tid = int(task.name)
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
            children = (task / "children").read_text().split()
        except (OSError, ValueError):
            continue
        for child in children:
            renice_tree(int(child), nice)


def _child(path: Path, out_dir: Path, processes: int | None, conn: multiprocessing.connection.Connection,
           cancel: Any, parent_pid: int, nice: int) -> None:  # fmt: skip
    from station.tui.outcome import load_modules

    _setup_child(conn, parent_pid)
    load_modules()  # the start-up at the caller's priority: under load, niced, it took 45 s instead of 10
    _lower_priority(nice)
    _run(path, out_dir, processes, conn, cancel)


def _warm_child(requests: multiprocessing.connection.Connection, conn: multiprocessing.connection.Connection,
                cancel: Any, parent_pid: int, nice: int) -> None:  # fmt: skip
    """A calibration process started ahead of its recording's end: its imports in a thread niced by ``nice``
    (it runs while a recording is made: :class:`WarmCalibration`), then it reads the recordings it is told of
    as they are written (``("follow", path)``: a :class:`~station.recording.follow.RecordingFollower` in a thread
    niced the same) until it is asked to calibrate one (``("calibrate", path, out_dir, processes, run_nice)``),
    which it does at its own priority, lowered by the request's niceness (a recording runs then)."""
    _setup_child(conn, parent_pid)
    _load_modules_niced(nice)
    from station.calibration.ahead import Ahead  # loaded by the imports above
    from station.recording.follow import RecordingFollower

    conn.send(("ready",))
    follower: RecordingFollower | None = None
    ahead = Ahead()
    try:
        while True:
            try:
                request = requests.recv()
            except EOFError:  # the parent let it go unused
                return
            if request is None:
                return
            if request[0] == "follow":
                if follower is not None:
                    follower.close()
                ahead = Ahead()  # the rolling-shutter poses solved as the recording is written
                follower = RecordingFollower(request[1], in_thread=lambda: _lower_priority(nice), on_idle=ahead.step)
                continue
            _, path, out_dir, processes, run_nice = request
            _lower_priority(run_nice)
            scanned = None
            if follower is not None and follower.path == Path(path):
                scanned = follower.finish()  # the file is complete: its last records are scanned here
                said = "read while it was written" if scanned is not None else f"read again ({follower.why_not})"
                solved = f"{len(ahead.rolling_shutter)} rolling-shutter solves ahead{ahead.failed and ', then '}"
                conn.send(("log", logging.DEBUG, __name__, f"{Path(path).name} {said}; {solved}{ahead.failed}"))
            elif follower is not None:  # another recording than the one followed
                follower.close()
            follower = None
            _run(path, out_dir, processes, conn, cancel, scanned, ahead if scanned is not None else None)
            return
    finally:
        requests.close()
        if follower is not None:
            follower.close()


def _run(path: Path, out_dir: Path, processes: int | None, conn: multiprocessing.connection.Connection,
         cancel: Any, scanned: Any = None, ahead: Any = None) -> None:  # fmt: skip
    """Calibrate ``path`` and send its result; ``scanned``: the recording, already read as it was written,
    ``ahead``: what was solved of it meanwhile (:class:`station.calibration.ahead.Ahead`)."""
    from common.errors import HandEyeError
    from station.tui.outcome import calibrate_and_report

    last = [0.0]

    def progress(stage: str, done: int, total: int) -> None:
        if cancel.is_set():
            raise _Stop
        now = time.monotonic()
        if now - last[0] >= _PROGRESS_INTERVAL_S or done >= total > 0:
            last[0] = now
            conn.send(("progress", stage, done, total))

    try:
        outcome = calibrate_and_report(path, out_dir, processes=processes, progress=progress, scanned=scanned,
                                       ahead=ahead, on_result=lambda early: conn.send(("result", early)))  # fmt: skip
        conn.send(("done", outcome))
    except _Stop:
        conn.send(("cancelled",))
    except HandEyeError as exc:
        conn.send(("error", str(exc)))
    except Exception as exc:  # a bug: its traceback goes to the caller, which shows it
        conn.send(("bug", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        conn.close()


class WarmCalibration:
    """A calibration process started while a recording is made, so that its 2-3 s start-up (spawn, numpy, SciPy,
    OpenCV, matplotlib) is over when the recording ends: :func:`calibrate_in_background` takes it (``warm=``).

    Its imports run in a thread niced *before* them (unlike a process started for a calibration at once): it runs
    beside a recording, whose acquisition must not lose samples to it. The calibration itself runs at the
    caller's priority unless a recording runs when it is asked for. If it is not ready when the calibration is
    asked for (a loaded machine: niced imports can take tens of seconds), it is killed and a process is started
    as without it. Start it from a thread that outlives it (:func:`drivers.process.die_with_parent`): the app's
    own. :meth:`close` ends an unused one.
    """

    def __init__(self, nice: int = CALIBRATION_NICE) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.receive, send = ctx.Pipe(duplex=False)
        take, self.requests = ctx.Pipe(duplex=False)
        self.cancel = ctx.Event()
        self.proc = ctx.Process(target=_warm_child, args=(take, send, self.cancel, os.getpid(), nice),
                                name="station-calibration", daemon=False)  # fmt: skip
        self.proc.start()
        send.close()
        take.close()
        self.ready = False
        self.taken = False

    def follow(self, path: Path) -> None:
        """Read the recording being written to ``path`` as it grows (niced, beside the recording), so that when it is
        calibrated here only its last records remain to read; a recording followed before is let go."""
        if self.taken:
            return
        try:
            self.requests.send(("follow", path))
        except OSError:
            pass  # it died: seen when a calibration asks for it

    def poll_ready(self) -> bool:
        """True once the process has imported its modules (reads its "ready" message, nothing else)."""
        if not self.ready and self.proc.is_alive():
            try:
                while self.receive.poll(0):
                    msg = tuple(self.receive.recv())
                    if msg[0] == "ready":
                        self.ready = True
                        break
                    _handle(msg, None)  # a warning logged during its imports
            except (EOFError, OSError):
                return False
        return self.ready

    def close(self) -> None:
        """End the process unless a calibration took it (then :func:`calibrate_in_background` ends it)."""
        if self.taken:
            return
        self.taken = True
        try:
            self.requests.send(None)
        except OSError:
            pass
        self.requests.close()
        if self.poll_ready():  # waiting for a request: it ends at once
            self.proc.join(2.0)
        if self.proc.is_alive():  # still importing (or stuck): nothing of it is worth waiting for
            self.proc.kill()
        self.proc.join(5.0)
        self.receive.close()


def calibrate_in_background(
    path: Path,
    out_dir: Path,
    *,
    processes: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    cancelled: Callable[[], bool] = lambda: False,
    nice: int = CALIBRATION_NICE,
    warm: WarmCalibration | None = None,
    on_result: Callable[[Any], None] | None = None,
    recording: Callable[[], bool] = lambda: True,
) -> Any:
    """Calibrate ``path`` in a child process; returns its :class:`~station.tui.outcome.CalibrationOutcome`.

    The process runs ``nice`` lower than the caller while ``recording()`` is true (a recording runs: its
    acquisition comes first): from the start if it is true then, else from when it turns true (the process, its
    threads and its detection workers are lowered then, :func:`renice_tree`); between recordings at the caller's
    priority (the live preview matters less than the result). The default: always lowered.
    ``warm``: a process started ahead (:class:`WarmCalibration`), used when it is ready, else ended.
    ``on_result``: called with the outcome before its report is written (``report_pending``), in this thread.
    Raises :class:`StationError` with the child's one-line message for a refused calibration or an unreadable
    file, :class:`CalibrationCancelled` when ``cancelled()`` turned true, and :class:`RuntimeError` for a bug.
    """
    lowered = recording()
    run_nice = nice if lowered else 0
    if warm is not None and not warm.taken and warm.poll_ready():
        warm.taken = True
        proc, receive, cancel = warm.proc, warm.receive, warm.cancel
        try:
            warm.requests.send(("calibrate", path, out_dir, processes, run_nice))
        except OSError:
            pass  # it died: reported below as a process that ended without a result
        warm.requests.close()
    else:
        if warm is not None:
            warm.close()
        ctx = multiprocessing.get_context("spawn")
        receive, send = ctx.Pipe(duplex=False)
        cancel = ctx.Event()
        proc = ctx.Process(target=_child, args=(path, out_dir, processes, send, cancel, os.getpid(), run_nice),
                           name="station-calibration", daemon=False)  # fmt: skip
        proc.start()
        send.close()
    try:
        while True:
            if cancelled():
                cancel.set()
                raise CalibrationCancelled
            if not lowered and nice > 0 and recording() and proc.pid is not None:
                lowered = True  # a recording started: it comes first
                renice_tree(proc.pid, min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice))
            msg = _next_message(receive, proc)
            if msg is None:
                continue
            if msg[0] == "done":
                return msg[1]
            if msg[0] == "result":
                if on_result is not None:
                    on_result(msg[1])
                continue
            _handle(msg, progress)
    finally:
        proc.join(10.0 if cancel.is_set() else 5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
        receive.close()


def _next_message(receive: Any, proc: Any) -> tuple[Any, ...] | None:
    """The child's next message, ``None`` when none arrived within 0.2 s; :class:`StationError` once it is gone."""
    try:
        if not receive.poll(0.2):
            if not proc.is_alive() and not receive.poll(0):
                raise StationError(f"the calibration process ended without a result (exit code {proc.exitcode})")
            return None
        return tuple(receive.recv())
    except EOFError:
        raise StationError(f"the calibration process ended without a result (exit code {proc.exitcode})") from None


def _handle(msg: tuple[Any, ...], progress: Callable[[str, int, int], None] | None) -> None:
    """A message other than the result: log or progress; raise for an error, a cancellation or a bug."""
    kind = msg[0]
    if kind == "log":
        logging.getLogger(msg[2]).log(msg[1], "calibration: %s", msg[3])
    elif kind == "progress":
        if progress is not None:
            progress(msg[1], msg[2], msg[3])
    elif kind == "error":
        raise StationError(msg[1])
    elif kind == "cancelled":
        raise CalibrationCancelled
    else:
        raise RuntimeError(f"the calibration failed: {msg[1]}")
