"""``station record --motion``: a plan file checked, confirmed and executed on the simulated station over ur_rtde's
RTDEControlInterface while recording; the camera renders the board from the robot's commanded pose.

The simulated station's controller obeys only in these recordings (:mod:`station.sim.commanded`).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib.motion.plan import MotionPlan
from calib.motion.planner import bootstrap_plan
from drivers.sim import UR_PORTS, free_loopback_address
from station import cli
from station.config import load_config
from station.motion.planfile import save_plan
from station.motion.setup import sim_start_pose
from station.recording.reader import open_recording
from tests.processes import PROJECT_ROOT
from tests.station.support.recorder_process import SIM, record_args
from tests.station.support.seen import flange_seen_and_recorded
from tests.waiting import wait_until

pytest.importorskip("rtde_control")

DURATION_S = 6.0


def _plan(duration_s: float = DURATION_S) -> MotionPlan:
    """The bootstrap wiggle about the simulated robot's start pose: small, smooth, rest to rest."""
    config = load_config(SIM)
    return bootstrap_plan(sim_start_pose(config), duration_s=duration_s, robot_model=config.motion.robot_model)


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_plan(tmp_path_factory.mktemp("plan") / "wiggle.json", _plan())


def _record(out: Path, *extra: str) -> list[str]:
    return record_args(SIM, out, *extra)


def test_dry_run_prints_the_program_and_opens_nothing(
    plan_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    assert cli.main(_record(out, "--motion", str(plan_file), "--dry-run")) == 0
    printed = capsys.readouterr().out
    plan_id = json.loads(plan_file.read_text())["plan_id"]
    assert f"plan {plan_id}" in printed and "predicted" not in printed  # a bootstrap file predicts nothing
    assert "def handeye_plan():" in printed and "servoj(" in printed
    assert not out.exists()


def test_without_a_confirmation_nothing_moves(
    plan_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    assert cli.main(_record(out, "--motion", str(plan_file))) == 1  # stdin is no terminal here: no one to ask
    assert "give --yes" in capsys.readouterr().err
    assert not out.exists()


def test_dry_run_and_yes_need_a_motion(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(_record(tmp_path / "run.mcap", "--yes")) == 1
    assert capsys.readouterr().err.strip() == "station record: error: --dry-run and --yes go with --motion"


def test_bad_plan_files_fail_in_one_line_before_anything_opens(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    malformed = tmp_path / "malformed.json"
    malformed.write_text('{"format": "handeye-motion-plan", "version": 1, "kind": "excitation"')
    fast = _plan()  # the same wiggle in a quarter of the time: past the configured acceleration limit
    fast_file = save_plan(tmp_path / "fast.json", MotionPlan(fast.t_s * 0.25, fast.base_T_flanges, rate_hz=2000.0))
    far = _plan()
    shifted = far.base_T_flanges.copy()
    shifted[:, 0, 3] += 0.3  # starts 30 cm from where the robot stands
    far_file = save_plan(tmp_path / "far.json", MotionPlan(far.t_s, shifted, rate_hz=far.rate_hz))
    for path, message in [
        (tmp_path / "missing.json", "cannot read plan file"),
        (malformed, "is not valid JSON"),
        (fast_file, r"exceeds the TCP (rotation )?(speed|acceleration) limit at t = "),
    ]:
        assert cli.main(_record(out, "--motion", str(path), "--yes")) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("station record: error: ") and len(err.splitlines()) == 1, err
        assert re.search(message, err), err
        assert not out.exists()
    # the start is checked against the robot's actual pose once connected: nothing moved, the recording is kept
    assert cli.main(_record(out, "--motion", str(far_file), "--yes")) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "from the plan's start" in err and "nothing moved" in err
    rec = open_recording(out)
    assert rec.hand_topic is not None
    hand = rec.read_pose_stream(rec.hand_topic)
    assert np.max(np.linalg.norm(hand.poses[:, :3, 3] - hand.poses[0, :3, 3], axis=1)) < 1e-6


def test_record_a_plan_file_the_camera_sees_the_commanded_motion(
    plan_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    assert cli.main(_record(out, "--motion", str(plan_file), "--yes")) == 0
    printed = capsys.readouterr().out
    assert "motion completed" in printed
    rec = open_recording(out)
    plan = _plan()
    motion = rec.metadata_json("station")["motion"]
    assert motion["plan_id"] == plan.plan_id and motion["source"] == f"plan file {plan_file}"
    assert motion["mode"] == "servoL" and motion["kind"] == plan.kind
    assert rec.hand_topic is not None
    hand = rec.read_pose_stream(rec.hand_topic)
    # the robot followed the plan: it left its start by the wiggle's size and came back to rest there
    excursion = np.linalg.norm(hand.poses[:, :3, 3] - plan.base_T_flanges[0, :3, 3], axis=1)
    planned = np.linalg.norm(plan.base_T_flanges[:, :3, 3] - plan.base_T_flanges[0, :3, 3], axis=1)
    assert np.max(excursion) == pytest.approx(np.max(planned), rel=0.1)
    assert np.linalg.norm(hand.poses[-1, :3, 3] - plan.base_T_flanges[-1, :3, 3]) < 1e-3
    # the camera rendered the commanded pose: the flange seen through the camera (the board's pose in each frame,
    # through the true X and target pose) is where the robot's recorded pose was at that frame's true instant
    seen, at = flange_seen_and_recorded(out)
    err = np.linalg.norm(seen - at, axis=1)
    assert len(err) >= 10 and np.median(err) < 2e-3, np.round(1e3 * err, 2)
    assert np.max(np.linalg.norm(seen - seen[0], axis=1)) > 0.8 * np.max(planned)  # the camera saw the wiggle


def test_a_controller_that_stops_the_program_mid_motion_ends_it_and_keeps_the_recording(
    plan_file: Path, tmp_path: Path
) -> None:
    """The recorder as a process (the operator's Ctrl-C handling needs the main thread); the fault: the
    controller's program stopped from its dashboard while the robot moves."""
    import rtde_receive

    from drivers.ur_dashboard import DashboardClient

    host = free_loopback_address(UR_PORTS)
    out = tmp_path / "run.mcap"
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    cmd = [sys.executable, "-m", "station.cli", *_record(out, "--motion", str(plan_file), "--yes")]
    cmd += ["--set", f"devices.robot.options.host={host}"]
    proc = subprocess.Popen(cmd, cwd=PROJECT_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:

        def moving() -> bool:
            try:
                client = rtde_receive.RTDEReceiveInterface(host)
            except RuntimeError:
                return False
            try:
                return bool(np.linalg.norm(client.getActualTCPSpeed()[:3]) > 1e-3)
            finally:
                client.disconnect()

        wait_until(moving, 120.0, "the robot moving")
        with DashboardClient(host) as dashboard:
            dashboard.request("stop")
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("station record: error: ") and "the motion ended" in last, err
    rec = open_recording(out)
    assert rec.hand_topic is not None
    hand = rec.read_pose_stream(rec.hand_topic)
    assert len(hand.t_ns) > 100
    assert rec.metadata_json("station")["motion"]["plan_id"] == _plan().plan_id
