"""Waiting for a state in tests: a condition with a deadline, never a fixed sleep before an assertion."""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02) -> None:
    """Return as soon as ``cond()`` holds; fail naming ``what`` when ``timeout_s`` passed first."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


async def wait_until_async(
    pause: Callable[[float], Awaitable[object]], cond: Callable[[], bool], timeout_s: float, what: str,
    poll_s: float = 0.1,
) -> None:  # fmt: skip
    """:func:`wait_until` in an event loop: ``await pause(poll_s)`` between checks (a Textual pilot's ``pause``
    lets the app process its messages meanwhile)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await pause(poll_s)
