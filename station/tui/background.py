"""The calibration of a recording in a process of its own, at a lower priority, so that its work disturbs neither
the live streams nor a recording that runs meanwhile (its 2-3 s start-up runs at the caller's priority, below: on
a 2-core machine a recording meanwhile may lose frames to it, which its summary counts).

:func:`calibrate_in_background` starts a ``spawn`` process (a clean interpreter: the caller may be a threaded UI)
that runs :func:`station.tui.outcome.calibrate_and_report` at niceness +:data:`CALIBRATION_NICE` (its board
detection pool inherits it) and reports progress and the outcome through a pipe. The process imports its modules
(:func:`~station.tui.outcome.load_modules`: one core for 2-3 s of CPU, most of the CPU a short recording's
calibration takes) before it lowers its priority: niced, this start-up waited behind every busier process and a
4 s recording took 45 s and more to calibrate on a loaded machine. The caller's thread blocks
until the outcome; cancelling asks the process to stop at its next progress step (its pool is shut down
cleanly) and kills it when it does not. The process dies with the thread that started it (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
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


def _child(path: Path, out_dir: Path, processes: int | None, conn: multiprocessing.connection.Connection,
           cancel: Any, parent_pid: int, nice: int) -> None:  # fmt: skip
    from common.errors import HandEyeError
    from drivers.process import die_with_parent
    from station.capture.device_process import set_process_name
    from station.tui.outcome import calibrate_and_report, load_modules

    die_with_parent(parent_pid)
    set_process_name("station-calib")
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(_PipeLogHandler(conn))
    load_modules()  # the start-up at the caller's priority: under load, niced, it took 45 s instead of 10
    try:
        os.nice(nice)
    except OSError as exc:
        log.warning("calibration: cannot lower its priority: %s", exc)
    last = [0.0]

    def progress(stage: str, done: int, total: int) -> None:
        if cancel.is_set():
            raise _Stop
        now = time.monotonic()
        if now - last[0] >= _PROGRESS_INTERVAL_S or done >= total > 0:
            last[0] = now
            conn.send(("progress", stage, done, total))

    try:
        outcome = calibrate_and_report(path, out_dir, processes=processes, progress=progress)
        conn.send(("done", outcome))
    except _Stop:
        conn.send(("cancelled",))
    except HandEyeError as exc:
        conn.send(("error", str(exc)))
    except Exception as exc:  # a bug: its traceback goes to the caller, which shows it
        conn.send(("bug", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        conn.close()


def calibrate_in_background(
    path: Path,
    out_dir: Path,
    *,
    processes: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    cancelled: Callable[[], bool] = lambda: False,
    nice: int = CALIBRATION_NICE,
) -> Any:
    """Calibrate ``path`` in a niced child process; returns its :class:`~station.tui.outcome.CalibrationOutcome`.

    Raises :class:`StationError` with the child's one-line message for a refused calibration or an unreadable
    file, :class:`CalibrationCancelled` when ``cancelled()`` turned true, and :class:`RuntimeError` for a bug.
    """
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    cancel = ctx.Event()
    proc = ctx.Process(target=_child, args=(path, out_dir, processes, send, cancel, os.getpid(), nice),
                       name="station-calibration", daemon=False)  # fmt: skip
    proc.start()
    send.close()
    try:
        while True:
            if cancelled():
                cancel.set()
                raise CalibrationCancelled
            msg = _next_message(receive, proc)
            if msg is None:
                continue
            if msg[0] == "done":
                return msg[1]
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
