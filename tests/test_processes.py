"""The tests' process helpers read /proc while the processes they read come and go (tests/processes.py,
benchmarks/support.descendants): a process that exits between two reads is skipped or gone, never an error, and a
pid the kernel gave to another process is not taken for the old one."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from benchmarks.support import descendants
from tests.processes import ProcessRef, children_named, process_gone, process_ref, process_refs
from tests.waiting import wait_until


def test_a_child_is_found_by_name_then_gone_once_it_exits() -> None:
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    try:
        with open(f"/proc/{child.pid}/comm") as f:
            comm = f.read().strip()
        wait_until(lambda: child.pid in [r.pid for r in children_named(os.getpid(), comm)], 10.0, "the child")
        ref = process_ref(child.pid)
        assert ref is not None and not process_gone(ref) and child.pid in descendants(os.getpid())
    finally:
        assert child.stdin is not None
        child.stdin.close()
        child.wait(10.0)
    assert process_gone(ref) and process_gone(child.pid)
    assert child.pid not in [r.pid for r in children_named(os.getpid(), comm)]
    assert process_ref(child.pid) is None and process_refs([child.pid]) == []


def test_a_pid_that_names_another_process_now_is_gone() -> None:
    me = process_ref(os.getpid())
    assert me is not None and not process_gone(me)
    assert process_gone(ProcessRef(me.pid, me.start_ticks + 1))  # this pid, started at another time: not that one


def test_a_process_that_is_not_there_has_no_children() -> None:
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait(10.0)
    assert children_named(gone.pid, "python") == [] and descendants(gone.pid) == []


def test_a_thread_that_ended_since_the_listing_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    # the task list names a thread that is gone by the time its children are read (listed first, so a reader that
    # gave up on the process at the first missing thread would miss the child)
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    try:
        with open(f"/proc/{child.pid}/comm") as f:
            comm = f.read().strip()
        wait_until(lambda: child.pid in descendants(os.getpid()), 10.0, "the child")
        listdir = os.listdir
        me = f"/proc/{os.getpid()}/task"

        def with_a_gone_thread(path: str) -> list[str]:
            names = listdir(path)
            return ["999999999", *names] if path == me else names

        monkeypatch.setattr(os, "listdir", with_a_gone_thread)
        assert child.pid in descendants(os.getpid())
        assert child.pid in [r.pid for r in children_named(os.getpid(), comm)]
    finally:
        monkeypatch.undo()
        assert child.stdin is not None
        child.stdin.close()
        child.wait(10.0)
