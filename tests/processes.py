"""Helpers for tests of child processes: is a process gone (by pid and start time), its children of a name, and does
a child die with its killed parent."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class ProcessRef:
    """A process as ``/proc`` knows it: its pid and its start time (clock ticks after boot), so that a pid the
    kernel has given to a new process meanwhile is not taken for the old one."""

    pid: int
    start_ticks: int


def _stat_fields(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command name (state first), None when the process is gone
    (it may exit between any two reads: every read here expects that)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return text.rsplit(")", 1)[1].split()


def process_ref(pid: int) -> ProcessRef | None:
    """``pid`` with its start time, None when it is gone already."""
    fields = _stat_fields(pid)
    return None if fields is None else ProcessRef(pid, int(fields[19]))  # field 22 of proc(5): starttime


def process_refs(pids: list[int]) -> list[ProcessRef]:
    """Those of ``pids`` still there, with their start times (one that exited meanwhile is left out)."""
    return [ref for ref in map(process_ref, pids) if ref is not None]


def process_gone(process: int | ProcessRef) -> bool:
    """True when the process no longer runs: exited, a zombie nobody reaped, or (for a :class:`ProcessRef`) its
    pid now names another process."""
    pid = process.pid if isinstance(process, ProcessRef) else process
    try:
        fields = _stat_fields(pid)
    except OSError:  # not ours to read: it runs
        return False
    if fields is None or fields[0] in ("Z", "X"):
        return True
    return isinstance(process, ProcessRef) and int(fields[19]) != process.start_ticks


def children_named(pid: int, name: str) -> list[ProcessRef]:
    """The children of ``pid`` whose ``comm`` is ``name`` (Linux ``/proc``); a thread or a child that exits while
    they are listed is skipped, never an error."""
    out = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return []
    for task in tasks:
        try:
            with open(f"/proc/{pid}/task/{task}/children") as f:
                children = [int(c) for c in f.read().split()]
        except OSError:
            continue
        for child in children:
            try:
                with open(f"/proc/{child}/comm") as f:
                    comm = f.read().strip()
            except OSError:
                continue
            ref = process_ref(child) if comm == name else None
            if ref is not None:
                out.append(ref)
    return out


def child_dies_with_killed_parent(script: str, timeout_s: float = 10.0) -> bool:
    """Run ``script`` (it starts a child process and prints the child's pid), ``kill -9`` it, and report whether
    the child is gone within ``timeout_s``."""
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=PROJECT_ROOT, env=env, stdout=subprocess.PIPE,
                              text=True)  # fmt: skip
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        if process_gone(child_pid):
            raise AssertionError(f"the child {child_pid} was gone before its parent was killed")
    finally:
        parent.kill()  # kill -9: no cleanup runs in the parent
        parent.wait(10.0)
        if parent.stdout is not None:
            parent.stdout.close()
    deadline = time.monotonic() + timeout_s
    while not process_gone(child_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    return process_gone(child_pid)
