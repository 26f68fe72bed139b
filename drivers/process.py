"""Child processes of the drivers and their twins: dying with the parent, real-time priority, and one handshake.

The handshake of a ``spawn`` child that serves until asked to stop (:class:`ChildProcess` is the parent's side):
a one-way pipe from the child carries ``("ready", detail)`` once the child serves, or ``("error", text)`` if it
cannot; the parent sets a ``multiprocessing.Event`` to ask it to stop, and the child's last message is
``("stats", dict)`` (:func:`send_last`). The child target is called as ``target(*args, stop, conn)``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
from collections.abc import Callable
from typing import Any, Self

from drivers.errors import DriverConnectionError, DriverError

logger = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
#: seconds between checks that the parent process still lives (when the death signal is unavailable)
PARENT_CHECK_S = 0.25


def die_with_parent(parent_pid: int) -> None:
    """Make the calling (child) process die with its parent ``parent_pid``, even after ``kill -9`` of the parent.

    Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills this process when the parent goes. The kernel
    counts the parent *thread* that started this process, so start children from a thread that outlives them
    (the main thread, or a thread owning the child). Also ignores ``SIGINT``: a Ctrl-C in the terminal reaches
    the whole process group, and the parent decides when its children stop. Elsewhere the signal part is
    unavailable; callers that loop should also call :func:`parent_alive` now and then.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            logger.debug("PR_SET_PDEATHSIG failed: errno %d", ctypes.get_errno())
    except (OSError, AttributeError) as exc:  # not Linux: the child outlives a killed parent until it notices
        logger.debug("PR_SET_PDEATHSIG unavailable: %s", exc)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def parent_alive(parent_pid: int | None) -> bool:
    """False once the process ``parent_pid`` that started this one has gone (this one was re-parented)."""
    return parent_pid is None or os.getppid() == parent_pid


def set_realtime_priority(priority: int, what: str) -> bool:
    """Give the calling thread ``SCHED_FIFO`` priority ``priority`` (1..99); False, with a warning, if not allowed.

    Linux applies it to the calling thread only (the process's main thread when called at its start); threads
    started afterwards inherit it.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:  # no privilege, or not Linux
        logger.warning("%s: cannot set real-time priority %d: %s", what, priority, exc)
        return False
    return True


def start_child(log_level: int, log_name: str, parent_pid: int | None, rt_priority: int, what: str) -> None:
    """The first steps of a child: log to stderr as ``log_name``, die with ``parent_pid`` (unless None), and take
    ``SCHED_FIFO`` priority ``rt_priority`` (0: normal scheduling) before any thread of the child starts."""
    logging.basicConfig(level=log_level, format=f"%(asctime)s {log_name} %(levelname)s %(message)s")
    if parent_pid is not None:
        die_with_parent(parent_pid)
    if rt_priority > 0:
        set_realtime_priority(rt_priority, what)


def send_error(conn: multiprocessing.connection.Connection, exc: BaseException) -> None:
    """Tell the parent the child cannot serve (it raises that as a project error) and close the pipe."""
    conn.send(("error", f"{type(exc).__name__}: {exc}"))
    conn.close()


def send_last(conn: multiprocessing.connection.Connection, stats: dict[str, Any]) -> None:
    """The child's last message, its statistics, and the pipe closed (harmless when the parent is gone)."""
    try:
        conn.send(("stats", stats))
    except OSError:  # the parent is gone
        pass
    conn.close()


def import_function(name: str) -> Callable[..., Any]:
    """The function named ``"module:function"`` (how a ``spawn`` child is told what to build)."""
    import importlib

    module_name, sep, func_name = name.partition(":")
    if not sep or not module_name or not func_name:
        raise DriverError(f"need a function named 'module:function', got {name!r}")
    func: Callable[..., Any] = getattr(importlib.import_module(module_name), func_name)
    return func


class ChildProcess:
    """The parent's side of the handshake (module docstring) with one ``spawn`` child; ``stop`` twice is harmless.

    Parameters
    ----------
    target : the child's entry point, called as ``target(*args, stop, conn)`` (importable, for ``spawn``).
    args : its first arguments (picklable).
    name : the process name.
    what : what the messages call the child (``"fake UR controller on 127.0.0.42:30004"``).
    """

    def __init__(self, target: Callable[..., None], args: tuple[Any, ...], name: str, what: str) -> None:
        self.target, self.args, self.name, self.what = target, args, name, what
        self._process: Any = None
        self._conn: multiprocessing.connection.Connection | None = None
        self._stop: Any = None

    @property
    def pid(self) -> int | None:
        """Process id of the child while started, else None."""
        return None if self._process is None else self._process.pid

    @property
    def is_alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    def start(self, ready_timeout_s: float) -> Any:
        """Start the child and wait until it serves; return its ``ready`` detail.

        Raises :class:`DriverConnectionError` (the child stopped) when it reports an error, exits or does not
        answer within ``ready_timeout_s``.
        """
        ctx = multiprocessing.get_context("spawn")
        parent_conn, child_conn = ctx.Pipe(duplex=False)
        self._stop = ctx.Event()
        self._conn = parent_conn
        self._process = ctx.Process(
            target=self.target, args=(*self.args, self._stop, child_conn), name=self.name, daemon=True
        )
        self._process.start()
        child_conn.close()
        what, detail = self._wait_message(self._process, ready_timeout_s)
        if what != "ready":
            self.stop(ready_timeout_s)
            raise DriverConnectionError(f"{self.what} did not start: {detail}")
        return detail

    def _wait_message(self, process: Any, timeout_s: float) -> tuple[str, Any]:
        if self._conn is None:
            return "error", "not started"
        try:
            if self._conn.poll(timeout_s):
                message: tuple[str, Any] = self._conn.recv()
                return message
        except (EOFError, OSError):
            return "error", f"process exited (exit code {process.exitcode})"
        return "error", f"no answer within {timeout_s:.1f} s"

    def stop(self, timeout_s: float) -> dict[str, Any]:
        """Ask the child to stop and join it (terminate, then kill it if it does not exit within ``timeout_s``).

        Returns the child's statistics (empty when it sent none, or when it was not started).
        """
        stats: dict[str, Any] = {}
        if self._process is None:
            return stats
        process, self._process = self._process, None
        self._stop.set()
        if self._conn is not None and process.exitcode is None:
            what, detail = self._wait_message(process, timeout_s)
            if what == "stats":
                stats = dict(detail)
        process.join(timeout_s)
        if process.exitcode is None:
            logger.warning("%s pid %d did not exit within %.1f s; terminating it", self.what, process.pid, timeout_s)
            process.terminate()
            process.join(1.0)
        if process.exitcode is None:
            process.kill()
            process.join(1.0)
        process.close()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        return stats


class ChildHandle:
    """Base of the parent's handle on a device served from a child process: a context manager whose ``stop`` is
    harmless twice. A subclass's :meth:`start` builds the :class:`ChildProcess` and calls :meth:`_start_child`.

    After :meth:`stop`, ``stats`` holds the statistics the child sent last.
    """

    #: how long :meth:`stop` waits for the child by default (s)
    stop_timeout_s = 3.0

    def __init__(self) -> None:
        self.stats: dict[str, Any] = {}
        self._child: ChildProcess | None = None

    @property
    def pid(self) -> int | None:
        """Process id of the child while started, else None."""
        return None if self._child is None else self._child.pid

    @property
    def is_alive(self) -> bool:
        return self._child is not None and self._child.is_alive

    def start(self) -> Self:
        raise NotImplementedError

    def _start_child(self, child: ChildProcess, ready_timeout_s: float) -> Any:
        """Start ``child`` as this handle's process; its ``ready`` detail (see :meth:`ChildProcess.start`)."""
        self._child = child
        try:
            return child.start(ready_timeout_s)
        except DriverConnectionError:
            self._child = None
            raise

    def stop(self, timeout_s: float | None = None) -> None:
        """Ask the child to stop and join it (terminate, then kill it if it does not exit within ``timeout_s``)."""
        if self._child is None:
            return
        child, self._child = self._child, None
        stats = child.stop(self.stop_timeout_s if timeout_s is None else timeout_s)
        if stats:
            self.stats = stats

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
