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
    from drivers.sim.ur_controller import die_with_parent, parent_alive

    die_with_parent(parent_pid)
    set_process_name(multiprocessing.current_process().name)
    outbox: deque[Sample] = deque()
    events: deque[tuple[Any, ...]] = deque()
    root = logging.getLogger()
    for h in list(root.handlers):  # the parent's handlers (a terminal, the UI) are not this process's to use
        root.removeHandler(h)
    root.addHandler(_ChildLogHandler(events))
    done = threading.Event()
    dropped = [0]

    def send() -> None:
        next_stats = 0.0
        try:
            while True:
                finished = done.wait(SEND_INTERVAL_S)
                batch = [outbox.popleft() for _ in range(len(outbox))]
                now = time.monotonic()
                stats = None
                if now >= next_stats or finished:
                    next_stats = now + _STATS_INTERVAL_S
                    st = driver.stats
                    stats = {**st.as_dict(), "first_ns": st.first_ns, "last_ns": st.last_ns,
                             "dropped_channel": dropped[0]}  # fmt: skip
                if batch or stats is not None:
                    conn.send_bytes(pickle.dumps(("samples", batch, stats), pickle.HIGHEST_PROTOCOL))
                while events:
                    conn.send_bytes(pickle.dumps(events.popleft(), pickle.HIGHEST_PROTOCOL))
                if finished and not outbox and not events:
                    return
                if not parent_alive(parent_pid):
                    stop.set()
        except (OSError, EOFError):  # the consumer went away: nobody to read for
            stop.set()

    sender = threading.Thread(target=send, name="station-dev-sender", daemon=True)
    sender.start()
    try:
        try:
            driver.open()
        except Exception as exc:  # driver errors and bugs alike: one message for the parent
            events.append(("failed", f"did not open: {exc}", _describe(driver)))
            return
        events.append(("opened", _describe(driver)))
        next_describe = time.monotonic() + 1.0
        n = 0
        while not stop.is_set():
            try:
                sample = driver.read(timeout_s=read_timeout_s)
            except DriverTimeoutError:
                continue
            except Exception as exc:  # a failed device ends this process; the message names it
                events.append(("failed", f"failed: {exc}", _describe(driver)))
                return
            if len(outbox) < capacity:
                outbox.append(sample)
            else:
                dropped[0] += 1
            n += 1
            if n % 64 == 0 and time.monotonic() >= next_describe:
                next_describe = time.monotonic() + 1.0
                events.append(("describe", _describe(driver)))
        events.append(("closed", None))
    finally:
        try:
            driver.close()
        except Exception as exc:
            events.append(("log", logging.WARNING, __name__, f"closing {driver.name}: {exc}"))
        if events and events[-1][0] == "closed":
            events[-1] = ("closed", _describe(driver))
        done.set()
        sender.join(5.0)
        conn.close()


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
