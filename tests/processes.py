"""Helpers for tests of child processes: is a pid gone, and does a child die with its killed parent."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def process_gone(pid: int) -> bool:
    """True when ``pid`` no longer runs (exited, or a zombie nobody reaped)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True
    except OSError:
        return False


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
