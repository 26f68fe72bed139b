"""Waiting for the terminal UI's calibration: a budget of the calibration process's CPU time, not of wall time.

The app calibrates in a process of its own at niceness +10 (:mod:`station.tui.background`), below the simulated
station the test itself runs and below everything else on the machine. Its wall time is its CPU time over the
share the scheduler leaves it, so a wall-time deadline measures the machine's load, not the calibration: a 4 s
live recording takes 2-3 s of CPU to start the process and 0.2 s (refused) to 6 s (calibrated, the report's
figures most of it) to calibrate, which was 10 s of wall time at load 1 and up to 100 s at load 12-14 (nice 19
behind the test's own live station, on 2 cores). :func:`wait_for_calibration` fails as soon as the process used
more CPU than its budget; its wall-time limit only catches a process that hangs without using the CPU.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from tests.waiting import wait_until_async

#: the name the calibration process gives itself (station.tui.background, ``ps``)
PROCESS_NAME = "station-calib"
#: a hung calibration process is given up after this long (s), whatever the CPU it used
HANG_S = 600.0


def _children() -> list[int]:
    """This process's child processes (Linux ``/proc``; read only: nothing is waited for)."""
    pids: list[int] = []
    for task in Path("/proc/self/task").iterdir():
        try:
            pids += [int(p) for p in (task / "children").read_text().split()]
        except OSError:  # a thread that ended meanwhile
            continue
    return pids


def _calibration_cpu_s() -> float | None:
    """CPU time (s) of the calibration process and its waited-for children; None when none runs."""
    for pid in _children():
        try:
            if Path(f"/proc/{pid}/comm").read_text().strip() != PROCESS_NAME:
                continue
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        return sum(int(f) for f in fields[11:15]) / os.sysconf("SC_CLK_TCK")  # utime stime cutime cstime
    return None


async def wait_for_calibration(pilot: Any, worker: Any, cpu_budget_s: float) -> float:
    """Wait until the app's calibration ``worker`` finished; fail when its process used more than ``cpu_budget_s``
    of CPU first (or hung for :data:`HANG_S`). Returns the CPU time it used (s)."""
    used = [0.0]
    polls = [0]

    def done() -> bool:
        polls[0] += 1
        used[0] = max(used[0], _calibration_cpu_s() or 0.0)
        if used[0] > cpu_budget_s:
            raise AssertionError(f"the calibration used {used[0]:.1f} s of CPU, over its budget of {cpu_budget_s} s")
        return bool(worker.is_finished)

    await wait_until_async(pilot.pause, done, HANG_S, "the calibration worker (hung: it is not over its CPU budget)")
    # A process alive at any poll is seen with the CPU of its imports (seconds), so one not seen was gone by the
    # first poll: the app's process started with the recording (station.tui.background.WarmCalibration) can finish
    # a short recording's calibration (or refusal) before it. Any later, and its CPU must have been measured.
    assert used[0] > 0.0 or polls[0] == 1, f"no process {PROCESS_NAME!r} seen: its CPU time was not measured"
    return used[0]
