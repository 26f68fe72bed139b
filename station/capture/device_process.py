"""The body of a device process (:mod:`.acquisition`): open the device, read it into a bounded outbox, and
a sender thread that pickles what accumulated every :data:`SEND_INTERVAL_S` as one batch onto a pipe.

Messages on the pipe (each one ``send_bytes`` of a pickle): ``("samples", [Sample, ...], stats or None)``,
``("opened", describe)``, ``("describe", describe)``, ``("log", level, logger, text)``, ``("failed", message,
describe)`` and ``("closed", describe)``, the last one after the last samples.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import pickle
import threading
import time
from collections import deque
from typing import Any

from drivers.base import Driver, Sample
from drivers.errors import DriverTimeoutError

#: the child sends what accumulated this often (s): one pickle and one write per batch, not per sample
SEND_INTERVAL_S = 0.005
#: the child's statistics ride along with a batch at most this often (s)
_STATS_INTERVAL_S = 0.25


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


def device_main(
    driver: Driver,
    conn: multiprocessing.connection.Connection,
    stop: Any,
    parent_pid: int,
    capacity: int,
    read_timeout_s: float,
) -> None:
    """The device process: open, read into the outbox until ``stop``, close; a sender thread empties the outbox."""
    from drivers.process import die_with_parent

    die_with_parent(parent_pid)
    set_process_name(multiprocessing.current_process().name)
    child = _DeviceChild(driver, conn, stop, parent_pid, capacity)
    root = logging.getLogger()
    for h in list(root.handlers):  # the parent's handlers (a terminal, the UI) are not this process's to use
        root.removeHandler(h)
    root.addHandler(_ChildLogHandler(child.events))
    sender = threading.Thread(target=child.send_loop, name="station-dev-sender", daemon=True)
    sender.start()
    try:
        child.read_loop(read_timeout_s)
    finally:
        child.close_device()
        child.done.set()
        sender.join(5.0)
        conn.close()


class _DeviceChild:
    """What the device process's two threads share: the outbox of samples and the queue of events for the pipe."""

    def __init__(
        self, driver: Driver, conn: multiprocessing.connection.Connection, stop: Any, parent_pid: int, capacity: int
    ) -> None:
        self.driver = driver
        self.conn = conn
        self.stop = stop
        self.parent_pid = parent_pid
        self.capacity = capacity
        self.outbox: deque[Sample] = deque()
        self.events: deque[tuple[Any, ...]] = deque()
        self.done = threading.Event()
        self.dropped = 0

    def read_loop(self, read_timeout_s: float) -> None:
        """Open the device and read it into the outbox until ``stop``; a failure is an event for the parent."""
        driver, events = self.driver, self.events
        try:
            driver.open()
        except Exception as exc:  # driver errors and bugs alike: one message for the parent
            events.append(("failed", f"did not open: {exc}", _describe(driver)))
            return
        events.append(("opened", _describe(driver)))
        next_describe = time.monotonic() + 1.0
        n = 0
        while not self.stop.is_set():
            try:
                sample = driver.read(timeout_s=read_timeout_s)
            except DriverTimeoutError:
                continue
            except Exception as exc:  # a failed device ends this process; the message names it
                events.append(("failed", f"failed: {exc}", _describe(driver)))
                return
            if len(self.outbox) < self.capacity:
                self.outbox.append(sample)
            else:
                self.dropped += 1
            n += 1
            if n % 64 == 0 and time.monotonic() >= next_describe:
                next_describe = time.monotonic() + 1.0
                events.append(("describe", _describe(driver)))
        events.append(("closed", None))

    def close_device(self) -> None:
        try:
            self.driver.close()
        except Exception as exc:  # closing must not hide how the device ended; the parent logs it
            self.events.append(("log", logging.WARNING, __name__, f"closing {self.driver.name}: {exc}"))
        if self.events and self.events[-1][0] == "closed":
            self.events[-1] = ("closed", _describe(self.driver))

    def send_loop(self) -> None:
        """Every :data:`SEND_INTERVAL_S`: what accumulated as one pickled batch, then the events; until done."""
        from drivers.process import parent_alive

        next_stats = 0.0
        try:
            while True:
                finished = self.done.wait(SEND_INTERVAL_S)
                # the events counted before the batch is taken: the reader appends a sample before any event that
                # follows it, so these events' samples are all in the batch; an event appended meanwhile waits for
                # the next round with its samples (sent before them, a "failed" made the recorder stop taking
                # samples and the last one before it was lost: 149 of 150 in a loaded suite)
                n_events = len(self.events)
                batch = [self.outbox.popleft() for _ in range(len(self.outbox))]
                now = time.monotonic()
                stats = None
                if now >= next_stats or finished:
                    next_stats = now + _STATS_INTERVAL_S
                    stats = self._stats()
                if batch or stats is not None:
                    self.conn.send_bytes(pickle.dumps(("samples", batch, stats), pickle.HIGHEST_PROTOCOL))
                for _ in range(n_events):
                    self.conn.send_bytes(pickle.dumps(self.events.popleft(), pickle.HIGHEST_PROTOCOL))
                if finished and not self.outbox and not self.events:
                    return
                if not parent_alive(self.parent_pid):
                    self.stop.set()
        except (OSError, EOFError):  # the consumer went away: nobody to read for
            self.stop.set()

    def _stats(self) -> dict[str, Any]:
        st = self.driver.stats
        return {**st.as_dict(), "first_ns": st.first_ns, "last_ns": st.last_ns, "dropped_channel": self.dropped}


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
