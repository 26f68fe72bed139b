"""Suite-wide fixtures: every test fails if it leaks a thread, a child process, an open socket or a changed
scheduling policy of a thread of the test process."""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests judge results, never speed: on a loaded 2-core CI machine an example may take seconds. They draw
# the same examples on every run (derandomize), like every other seeded test: a failure reproduces on any machine.
# Exploring further is a separate run, `make explore` (README): random draws, more examples where a test does not
# set its own number, and a failure printed with the blob that replays it (`@reproduce_failure`); hypothesis also
# keeps it in .hypothesis/ and tries it first on the next run.
settings.register_profile("station", deadline=None, derandomize=True)
settings.register_profile("explore", deadline=None, max_examples=1000, print_blob=True)
settings.load_profile("station")

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED = PROJECT_ROOT.parent / "shared"


def _socket_fds() -> set[str]:
    fds = set()
    try:
        for fd in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:"):
                fds.add(f"{fd}->{target}")
    except FileNotFoundError:  # not Linux: nothing to check
        pass
    return fds


def _threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.is_alive()}


def _scheduling() -> dict[int, tuple[int, int]]:
    """Policy and priority of every thread of this process, by thread id (empty where the OS has no such call)."""
    out = {}
    try:
        for tid in map(int, os.listdir("/proc/self/task")):
            try:
                out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            except OSError:  # ended meanwhile
                continue
    except (FileNotFoundError, AttributeError):
        pass
    return out


def _policy(policy_priority: tuple[int, int]) -> tuple[int, os.sched_param]:
    return policy_priority[0], os.sched_param(policy_priority[1])


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    threads_before = _threads()
    sockets_before = _socket_fds()
    children_before = {p.pid for p in multiprocessing.active_children()}
    scheduling_before = _scheduling()
    yield
    deadline = time.monotonic() + 2.0
    while True:
        leaked_threads = [t for t in _threads() - threads_before if t.is_alive()]
        leaked_children = [p for p in multiprocessing.active_children() if p.pid not in children_before]
        leaked_sockets = _socket_fds() - sockets_before
        if not (leaked_threads or leaked_children or leaked_sockets) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    # A thread of the test process left at a real-time policy (a driver that raised the thread calling read())
    # runs every later test, and every process they start, at that priority: on a shared machine it takes a core
    # from the twins at the same priority for as long as it computes (the kernel may not throttle it).
    # (a thread started since inherits the policy of the thread that started it: the main thread's)
    inherited = scheduling_before.get(os.getpid(), (os.SCHED_OTHER, 0))
    changed = {tid: now for tid, now in _scheduling().items() if now != scheduling_before.get(tid, inherited)}
    for tid in changed:
        try:
            os.sched_setscheduler(tid, *_policy(scheduling_before.get(tid, inherited)))
        except OSError:
            pass
    problems = []
    if leaked_threads:
        problems.append(f"threads {[t.name for t in leaked_threads]}")
    if leaked_children:
        problems.append(f"child processes {[p.pid for p in leaked_children]}")
    if leaked_sockets:
        problems.append(f"sockets {sorted(leaked_sockets)}")
    if changed:
        problems.append(f"the scheduling (policy, priority) of threads {changed} (restored)")
    if problems:
        pytest.fail("test leaked " + ", ".join(problems))


@pytest.fixture
def shared_dir() -> Path:
    """``../shared`` beside the project; skips the test when it is absent (a fresh clone elsewhere)."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED
