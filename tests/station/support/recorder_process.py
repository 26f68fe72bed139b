"""``station record`` as a child process on the simulated station (small camera; the fake controller draws a loopback
address of its own, as every simulated station does unless its configuration names one)."""

from __future__ import annotations

import os
import select
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest

from tests.processes import PROJECT_ROOT

SIM = PROJECT_ROOT / "station" / "configs" / "sim.toml"
# a small camera, so these tests stay fast
SMALL = ["devices.camera.options.width=640", "devices.camera.options.height=480"]
# The ideal camera (global shutter, instantaneous exposure, stamped at it): one frame is one pose at one instant,
# which a check of the stamp convention by a per-frame PnP pose needs (a rolling-shutter frame is skewed).
IDEAL_CAMERA = [
    "devices.camera.options.exposure_ms=0",
    "devices.camera.options.shutter=global",
    "devices.camera.options.line_delay_us=0",
    "devices.camera.options.timestamp=start_of_exposure",
]


def sim_args(host: str | None = None, extra: Sequence[str] = ()) -> list[str]:
    """``--set`` options for the small camera and the ``extra`` items (and a fake controller on ``host``, else on a
    drawn address)."""
    args = []
    for item in [*SMALL, *extra, *([f"devices.robot.options.host={host}"] if host else [])]:
        args += ["--set", item]
    return args


def record_args(config: Path, out: Path, *extra: str) -> list[str]:
    """``station record`` of the simulated ``config`` into ``out`` with :func:`sim_args`, patient with stalls (a busy
    machine starves the simulated devices for seconds: the tests that use it are about the motion, not stalls),
    then ``extra``."""
    return ["record", "--config", str(config), "--out", str(out), *sim_args(extra=["recorder.stall_timeout_s=30"]),
            *extra]  # fmt: skip


def start_recorder(out: Path, host: str | None = None) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    cmd = [sys.executable, "-m", "station.cli", "record", "--config", str(SIM), "--duration", "60", "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, *sim_args(host)], cwd=PROJECT_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60.0)
    line = proc.stdout.readline() if ready else ""
    if "recording" not in line:
        proc.kill()
        _, err = proc.communicate(timeout=10)
        pytest.fail(f"recorder did not start: {line!r} {err}")
    return proc
