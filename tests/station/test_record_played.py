"""``station record --motion PLAN.json`` on a KUKA station: the simulated controller plays the plan file while
recording, as a KUKA runs the plan's KRL export, and the camera renders the board from that motion
(:mod:`station.motion.played`)."""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from calib.motion.plan import MotionPlan
from calib.motion.planner import bootstrap_plan
from station import cli
from station.config import load_config
from station.errors import MotionError
from station.motion import played as played_module
from station.motion.planfile import save_plan
from station.motion.played import PLAY_LEAD_S, Player, PlayRequest
from station.motion.setup import sim_start_pose
from station.recording.reader import open_recording
from station.recording.topics import META_MOTION_PLAYED
from station.sim.twins import PlayedPlan, PlayStart
from tests.processes import PROJECT_ROOT
from tests.station.support.recorder_process import record_args
from tests.station.support.seen import flange_seen_and_recorded
from tests.waiting import wait_until

SIM_KUKA = PROJECT_ROOT / "station" / "configs" / "sim_kuka.toml"
REAL_KUKA = PROJECT_ROOT / "station" / "configs" / "kuka_fri_v4l2.toml"
DURATION_S = 6.0


def _plan() -> MotionPlan:
    """The bootstrap wiggle about the simulated KUKA's start pose: small, smooth, rest to rest."""
    return bootstrap_plan(sim_start_pose(load_config(SIM_KUKA)), duration_s=DURATION_S)


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_plan(tmp_path_factory.mktemp("plan") / "wiggle.json", _plan())


def _record(out: Path, *extra: str, config: Path = SIM_KUKA) -> list[str]:
    return record_args(config, out, *extra)


def test_the_simulated_kuka_plays_the_plan_and_the_camera_sees_it(
    plan_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    assert cli.main(_record(out, "--motion", str(plan_file), "--yes")) == 0
    assert "motion played: plan" in capsys.readouterr().out
    rec = open_recording(out)
    plan = _plan()
    motion = rec.metadata_json("station")["motion"]
    assert motion["plan_id"] == plan.plan_id and motion["source"] == f"plan file {plan_file}"
    assert motion["mode"] == "played" and motion["host"] == "the simulated KUKA controller"
    played = rec.metadata_json(META_MOTION_PLAYED)  # the instant it started, written at the end
    assert played["plan_id"] == plan.plan_id
    assert played["ends_ns"] - played["starts_ns"] == round(plan.duration_s * 1e9)
    assert rec.hand_topic is not None
    hand = rec.read_pose_stream(rec.hand_topic)
    start = plan.base_T_flanges[0, :3, 3]
    # at rest at the plan's start until the controller starts it, then the plan's poses (the hand stamps are each
    # pose's true time plus the twin's 4 ms latency, less what the driver subtracts), then at rest at its end
    t_plan = (hand.t_ns - played["starts_ns"]) / 1e9
    before = t_plan < -0.05  # PLAY_LEAD_S at rest once every stream delivered, however long they took to start
    assert t_plan[0] < -0.9 * PLAY_LEAD_S  # the hand recorded before every stream delivered
    assert before.sum() > 100 and np.max(np.linalg.norm(hand.poses[before, :3, 3] - start, axis=1)) < 1e-6
    err = np.linalg.norm(hand.poses[:, :3, 3] - plan.pose_at(t_plan)[:, :3, 3], axis=1)  # clamped to the plan
    assert np.max(err) < 1e-3, np.max(err)
    excursion = np.linalg.norm(hand.poses[:, :3, 3] - start, axis=1)
    planned = np.linalg.norm(plan.base_T_flanges[:, :3, 3] - start, axis=1)
    assert np.max(excursion) == pytest.approx(np.max(planned), rel=0.05)
    assert t_plan[-1] > plan.duration_s  # the recording saw the plan end
    # the camera rendered the same motion
    seen, at = flange_seen_and_recorded(out)
    assert len(seen) >= 10 and np.median(np.linalg.norm(seen - at, axis=1)) < 2e-3
    assert np.max(np.linalg.norm(seen - seen[0], axis=1)) > 0.8 * np.max(planned)


def _short_plan() -> MotionPlan:
    """Half a second along x from the identity, rest to rest."""
    t = np.linspace(0.0, 0.5, 26)
    poses = np.repeat(np.eye(4)[None], len(t), axis=0)
    poses[:, 0, 3] = 0.01 * (1.0 - np.cos(np.pi * t / 0.5)) / 2.0
    return MotionPlan(t, poses, rate_hz=50.0)


def test_the_plan_starts_once_every_stream_delivers_and_the_recording_stops_after_it() -> None:
    plan = _short_plan()
    played = PlayedPlan.create(plan)
    delivering = threading.Event()
    stopped = threading.Event()
    records: dict[str, dict[str, object]] = {}
    flange_at = played.flange_at()
    try:
        player = Player(PlayRequest(Path("short.json"), plan), played)
        with player.running(delivering.is_set, stopped.set, lambda name, values: records.update({name: dict(values)})):
            # the streams not all delivering yet: the flange rests at the plan's start, however late it is
            far = np.array([time.time_ns() + 10**12])
            assert played.start.start_ns == PlayStart.NOT_YET and np.allclose(flange_at(far)[0], plan.pose_at(0.0))
            ready_ns = time.time_ns()
            delivering.set()
            wait_until(lambda: played.start.start_ns != PlayStart.NOT_YET, 10.0, "the plan's start set")
            starts_ns = played.start.start_ns
            assert 0.0 <= (starts_ns - ready_ns) / 1e9 - PLAY_LEAD_S < 1.0
            # the twins follow the plan from that instant, then rest at its end
            np.testing.assert_allclose(flange_at(np.array([starts_ns + 250_000_000]))[0], plan.pose_at(0.25))
            np.testing.assert_allclose(flange_at(np.array([starts_ns + 10**10]))[0], plan.pose_at(plan.duration_s))
            wait_until(stopped.is_set, 30.0, "the recording stopped after the plan")
            assert (time.time_ns() - starts_ns) / 1e9 >= plan.duration_s + played_module.TAIL_S
        assert player.finish() == starts_ns
        assert records[META_MOTION_PLAYED] == {
            "plan_id": plan.plan_id, "host": played_module.PLAYER, "starts_ns": starts_ns,
            "ends_ns": starts_ns + 500_000_000,
        }  # fmt: skip
    finally:
        played.close()


def test_streams_that_never_all_deliver_play_nothing_and_stop_the_recording(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(played_module, "READY_TIMEOUT_S", 0.2)
    plan = _short_plan()
    played = PlayedPlan.create(plan)
    stopped = threading.Event()
    try:
        player = Player(PlayRequest(Path("short.json"), plan), played)
        with player.running(lambda: False, stopped.set, lambda name, values: None):
            wait_until(stopped.is_set, 10.0, "the recording stopped")
        assert played.start.start_ns == PlayStart.NOT_YET
        with pytest.raises(MotionError, match=r"did not all deliver within 0\.2 s; the plan did not play"):
            player.finish()
    finally:
        played.close()


def test_dry_run_prints_the_krl_program_and_opens_nothing(
    plan_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    assert cli.main(_record(out, "--motion", str(plan_file), "--dry-run")) == 0
    printed = capsys.readouterr().out
    assert "played by the simulated KUKA controller" in printed
    assert "DEF handeye_plan()" in printed and "SPL {" in printed
    assert not out.exists()
    assert cli.main(_record(out, "--motion", str(plan_file))) == 1  # stdin is no terminal here: no one to ask
    assert "give --yes" in capsys.readouterr().err
    assert not out.exists()


def test_what_a_kuka_cannot_play_fails_in_one_line_before_anything_opens(
    plan_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    wiggle = _plan()
    shifted = wiggle.base_T_flanges.copy()
    shifted[:, 0, 3] += 0.3  # starts 30 cm from where the robot stands
    far = save_plan(tmp_path / "far.json", MotionPlan(wiggle.t_s, shifted, rate_hz=wiggle.rate_hz))
    fast = save_plan(tmp_path / "fast.json", MotionPlan(wiggle.t_s * 0.25, wiggle.base_T_flanges, rate_hz=2000.0))
    for args, message in [
        (_record(out, "--motion", "auto", "--yes"), r"--motion auto plans and drives a UR; for a KUKA give a plan"),
        (_record(out, "--motion", str(far), "--yes"), r"the plan starts 300 mm / 0\.0 deg from where the simulated"),
        (_record(out, "--motion", str(fast), "--yes"), r"exceeds the TCP (rotation )?(speed|acceleration) limit"),
        (_record(out, "--motion", str(tmp_path / "missing.json"), "--yes"), "cannot read plan file"),
        (["record", "--config", str(REAL_KUKA), "--out", str(out), "--motion", str(plan_file), "--yes"],
         r"no live link here: run the plan's KRL program \(station plan writes plan-exports/plan\.src\)"),
    ]:  # fmt: skip
        assert cli.main(args) in (1, 2)
        err = capsys.readouterr().err.strip()
        assert err.startswith("station record: error: ") and len(err.splitlines()) == 1, err
        assert re.search(message, err), err
        assert not out.exists()


def test_station_plan_plans_for_the_simulated_kuka_without_ur_kinematics(tmp_path: Path) -> None:
    from station.motion.planfile import load_plan

    out = tmp_path / "plan.json"
    assert cli.main(["plan", "--config", str(SIM_KUKA), "--duration", "8", "--out", str(out)]) == 0
    plan = load_plan(out)
    assert plan.q_rad is None and plan.robot_model is None  # sim_kuka.toml: robot_model = ""
    np.testing.assert_allclose(plan.base_T_flanges[0], sim_start_pose(load_config(SIM_KUKA)), atol=1e-9)
    assert (tmp_path / "plan-exports" / "plan.src").exists()
