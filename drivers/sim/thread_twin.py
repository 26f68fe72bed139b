"""The lifecycle every twin serving from a thread of its own shares (the KUKA controller, the tracker).

:meth:`ThreadTwin.start` opens the twin's endpoint (:meth:`~ThreadTwin._open`: a socket, a pseudo-terminal) and
starts its thread (:meth:`~ThreadTwin._run`, which returns once ``_stop`` is set); :meth:`~ThreadTwin.stop` sets
``_stop``, joins the thread and closes the endpoint (:meth:`~ThreadTwin._close`), harmless twice.
"""

from __future__ import annotations

import abc
import logging
import threading
from typing import Self

log = logging.getLogger(__name__)

#: how long :meth:`ThreadTwin.stop` waits for the thread (s)
JOIN_TIMEOUT_S = 5.0


class ThreadTwin(abc.ABC):
    """Base of a twin served from one daemon thread; a context manager."""

    #: the thread's name, also what the messages call the twin
    thread_name = "twin"

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> Self:
        """Open the endpoint and start serving; returns self."""
        if self._thread is not None:
            raise RuntimeError(f"{type(self).__name__} already started")
        self._open()
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving, join the thread and close the endpoint (twice is harmless)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=JOIN_TIMEOUT_S)
            if self._thread.is_alive():
                log.error("%s thread did not stop within %.0f s", self.thread_name, JOIN_TIMEOUT_S)
        self._close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @abc.abstractmethod
    def _open(self) -> None:
        """Create the endpoint the thread serves (called by :meth:`start`, before the thread starts)."""

    @abc.abstractmethod
    def _close(self) -> None:
        """Close the endpoint (after the thread ended; also when it never started)."""

    @abc.abstractmethod
    def _run(self) -> None:
        """The thread: serve until ``_stop`` is set."""
