"""The real ur_rtde RTDEControlInterface drives the obeying UR twin (no mock): execute, abort, stops, faults.

Each test's fake controller gets a loopback address of its own (:func:`drivers.sim.free_loopback_address`): the
ur_rtde client always uses the fixed ports 29999, 30003 and 30004.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.sim import UR_PORTS, free_loopback_address
from drivers.sim.ur_controller import FakeURController
from drivers.sim.ur_obey import ObeyConfig
from drivers.ur_dashboard import DashboardClient
from station.errors import MotionError
from station.motion.execute import (
    ABORT_BRAKE_SHARE,
    ABORT_MAX_DECEL_M_S2,
    MIN_ABORT_DECEL_M_S2,
    ExecuteOptions,
    MotionLimits,
    MotionProcess,
    abort_decel,
    check_plan,
    controller_failure,
    execute_plan,
    pose_from_ur,
    ur_from_pose,
    ur_from_poses,
)
from tests.waiting import wait_until

rtde_receive = pytest.importorskip("rtde_receive")
pytest.importorskip("rtde_control")

RATE_HZ = 500.0
START = np.eye(4)
START[:3, :3] = Rotation.from_rotvec([np.pi, 0.0, 0.0]).as_matrix()
START[:3, 3] = [0.4, 0.1, 0.3]  # drivers.sim.world.static_world, where the twin stands at start


def wiggle_plan(duration_s: float = 2.0, start: np.ndarray = START, amplitude: float = 1.0) -> Any:
    """A smooth rest-to-rest wiggle about ``start``: 4 cm, 2 cm, 0.1 rad."""
    t = np.arange(0.0, duration_s + 0.5 / RATE_HZ, 1.0 / RATE_HZ)
    s = amplitude * np.sin(np.pi * t / duration_s) ** 2
    poses = np.repeat(start[None], len(t), axis=0)
    poses[:, 0, 3] += 0.04 * s * np.sin(4 * np.pi * t / duration_s)
    poses[:, 2, 3] += 0.02 * s
    rot = Rotation.from_rotvec(np.stack([0.1 * s * np.sin(6 * np.pi * t / duration_s), 0.1 * s, 0 * t], axis=1))
    poses[:, :3, :3] = (rot * Rotation.from_matrix(start[:3, :3])).as_matrix()
    return SimpleNamespace(t_s=t, base_T_flanges=poses, plan_id="wiggle")


@contextmanager
def obeying_twin(obey: ObeyConfig | None = None, **kwargs: Any) -> Iterator[str]:
    address = free_loopback_address(UR_PORTS)
    with FakeURController(address, obey=obey or ObeyConfig(), rt_priority=10, **kwargs):
        yield address


@contextmanager
def receiver(address: str) -> Iterator[Any]:
    client = rtde_receive.RTDEReceiveInterface(address)
    try:
        yield client
    finally:
        client.disconnect()
        del client


class AbortAfter:
    """An abort flag that is set once the executor asked ``n`` times (``n`` servo cycles into the plan)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.calls = 0

    def is_set(self) -> bool:
        self.calls += 1
        return self.calls > self.n


def at_rest(client: Any) -> bool:
    return float(np.linalg.norm(client.getActualTCPSpeed())) < 1e-4


def test_executes_a_plan_and_ends_at_its_last_pose() -> None:
    plan = wiggle_plan()
    with obeying_twin() as address:
        report = execute_plan(plan, ExecuteOptions(address), MotionLimits())
        with receiver(address) as client:
            end = pose_from_ur(client.getActualTCPPose())
    assert report.outcome == "completed"
    assert len(report.t_s) == len(plan.t_s)
    executed = np.array(report.executed_ur)
    idx = np.rint(np.array(report.t_s) * RATE_HZ).astype(int)
    error_m = np.linalg.norm(executed[:, :3] - plan.base_T_flanges[idx, :3, 3], axis=1)
    assert np.max(error_m) > 0.0  # the robot moved along, not ahead of, the plan
    assert np.sqrt(np.mean(error_m**2)) < 0.01
    assert np.linalg.norm(end[:3, 3] - plan.base_T_flanges[-1, :3, 3]) < 1e-3
    angle = Rotation.from_matrix(end[:3, :3] @ plan.base_T_flanges[-1, :3, :3].T).magnitude()
    assert np.degrees(angle) < 0.1


def test_abort_mid_way_stops_within_the_stopping_distance() -> None:
    plan = wiggle_plan()
    limits = MotionLimits(stopping_distance_m=0.02)
    with obeying_twin() as address:
        report = execute_plan(plan, ExecuteOptions(address), limits, AbortAfter(400))
        with receiver(address) as client:
            assert at_rest(client)
    assert report.outcome == "aborted"
    assert 0.5 < report.ended_at_plan_s < 1.5
    assert report.stop_distance_m is not None
    assert 0.0 < report.stop_distance_m <= limits.stopping_distance_m


@pytest.mark.parametrize("accel_m_s2", [1.0, 3.0, 6.0])
@pytest.mark.parametrize("speed_m_s", [0.0, 0.05, 0.2, 0.35, 0.5, 1.0])
def test_the_abort_brakes_within_its_share(speed_m_s: float, accel_m_s2: float) -> None:
    limits = MotionLimits(tcp_accel_m_s2=accel_m_s2)  # stopping within 50 mm
    most = max(ABORT_MAX_DECEL_M_S2, accel_m_s2)
    decel = abort_decel(speed_m_s, limits)
    assert MIN_ABORT_DECEL_M_S2 <= decel <= most
    braking_m = speed_m_s**2 / (2.0 * decel)
    if speed_m_s <= math.sqrt(2.0 * most * ABORT_BRAKE_SHARE * limits.stopping_distance_m):
        assert braking_m <= ABORT_BRAKE_SHARE * limits.stopping_distance_m * (1 + 1e-12)  # room for the reaction
    else:
        assert decel == most  # too fast to brake within the share: as hard as allowed


def jump_plan() -> Any:
    """A plan whose poses jump 10 cm at 0.5 s (it passes only with the checks switched off); the servo targets
    lead the plan by 30 ms, so the jump is commanded at 0.47 s."""
    plan = wiggle_plan(1.5, amplitude=0.0)
    plan.base_T_flanges[250:, 2, 3] += 0.10
    return plan


NO_LIMITS = MotionLimits(tcp_speed_m_s=1e3, tcp_accel_m_s2=1e6, tcp_rot_speed_rad_s=1e3, tcp_rot_accel_rad_s2=1e6)


class StallOnce:
    """An abort flag that is never set, whose ``n``-th query stalls ``stall_s`` (the motion process descheduled
    by a loaded machine ``n`` servo cycles into the plan)."""

    def __init__(self, n: int, stall_s: float) -> None:
        self.n, self.stall_s, self.calls = n, stall_s, 0

    def is_set(self) -> bool:
        self.calls += 1
        if self.calls == self.n:
            time.sleep(self.stall_s)  # the stall itself is what is simulated: nothing is waited for
        return False


def line_plan(length_m: float = 0.3, duration_s: float = 2.0) -> Any:
    """Rest to rest along x, ``length_m`` in ``duration_s`` (top speed 0.24 m/s for the defaults)."""
    t = np.arange(0.0, duration_s + 0.5 / RATE_HZ, 1.0 / RATE_HZ)
    poses = np.repeat(START[None], len(t), axis=0)
    poses[:, 0, 3] += length_m * 0.5 * (1.0 - np.cos(np.pi * t / duration_s))
    return SimpleNamespace(t_s=t, base_T_flanges=poses, plan_id="line")


def test_a_stalled_motion_process_goes_on_from_where_it_stopped_and_the_robot_follows() -> None:
    # 0.4 s away at the top speed: sending the missed targets back-to-back would command a 95 mm jump (a
    # protective stop); the schedule slides instead, and the robot ends at the plan's end
    plan = line_plan()
    with obeying_twin() as address:
        report = execute_plan(plan, ExecuteOptions(address), MotionLimits(), StallOnce(500, 0.4))
        with receiver(address) as client:
            end = pose_from_ur(client.getActualTCPPose())
    assert report.outcome == "completed", report.reason
    assert report.late_cycles >= 1 and report.late_slide_s >= 0.39, (report.late_cycles, report.late_slide_s)
    assert report.stream_wall_s is not None and report.stream_wall_s >= 2.39
    assert np.linalg.norm(end[:3, 3] - plan.base_T_flanges[-1, :3, 3]) < 1e-3


def test_protective_stop_ends_the_motion_then_unlock_and_reconnect() -> None:
    with obeying_twin() as address:
        with pytest.raises(MotionError, match=r"protective stop at t = 0\.4\d s") as caught:
            execute_plan(jump_plan(), ExecuteOptions(address), NO_LIMITS)
        assert caught.value.report.outcome == "failed"  # type: ignore[attr-defined]
        with receiver(address) as client:
            wait_until(lambda: at_rest(client), 5.0, "the robot at rest after the protective stop")
            assert client.isProtectiveStopped()
        with DashboardClient(address) as dashboard:
            assert dashboard.safety_status() == "PROTECTIVE_STOP"
            assert dashboard.unlock_protective_stop()
            assert dashboard.safety_status() == "NORMAL"
        # a new connection takes control again and moves
        with receiver(address) as client:
            start = pose_from_ur(client.getActualTCPPose())
        report = execute_plan(wiggle_plan(start=start, amplitude=0.5), ExecuteOptions(address), MotionLimits())
    assert report.outcome == "completed"


def test_a_plan_outside_the_limits_is_refused_before_anything_connects() -> None:
    fast = wiggle_plan(0.5)
    with pytest.raises(MotionError, match=r"exceeds the TCP .*limit at t = "):
        check_plan(fast.t_s, fast.base_T_flanges, MotionLimits())
    outside = wiggle_plan()
    outside.base_T_flanges[:, 2, 3] += 1.0
    # no controller listens at this address: the refusal must come before any connection
    with pytest.raises(MotionError, match="leaves the workspace box"):
        execute_plan(outside, ExecuteOptions(free_loopback_address(UR_PORTS)), MotionLimits())


def test_a_controller_that_refuses_remote_control_moves_nothing() -> None:
    with obeying_twin(ObeyConfig(remote_control=False)) as address:
        with pytest.raises(MotionError, match="refuses remote control"):
            execute_plan(wiggle_plan(), ExecuteOptions(address), MotionLimits())
        with receiver(address) as client:
            assert np.allclose(client.getActualTCPPose()[:3], START[:3, 3])


def test_a_start_the_plan_cannot_reach_moves_nothing() -> None:
    far = START.copy()
    far[0, 3] += 0.2
    with obeying_twin() as address:
        with pytest.raises(MotionError, match=r"mm .* from the plan's start"):
            execute_plan(wiggle_plan(start=far), ExecuteOptions(address), MotionLimits())
        with receiver(address) as client:
            assert np.allclose(client.getActualTCPPose()[:3], START[:3, 3])


@pytest.mark.parametrize(
    ("fault", "message"),
    # ur_rtde raises, crashes, or hangs reconnecting (then ended after MOTION_STALL_S without a report)
    [(ObeyConfig(disconnect_after_commands=700),
      "connection to the UR controller .* was lost|motion process ended|motion process stopped reporting"),
     (ObeyConfig(emergency_stop_after_commands=700), "emergency stop")],
)  # fmt: skip
def test_a_controller_fault_mid_motion_ends_it_and_the_robot_stops(fault: ObeyConfig, message: str) -> None:
    """In the motion process, as the recorder runs it: ur_rtde may crash (SIGSEGV) when the connection drops."""
    with obeying_twin(fault) as address:
        motion = MotionProcess(wiggle_plan(4.0), ExecuteOptions(address), MotionLimits()).start()
        try:
            with pytest.raises(MotionError, match=message):
                motion.wait(60.0)
        finally:
            motion.close()
        assert motion.plan_t is not None and 0.0 < motion.plan_t < 4.0  # it moved, and it did not finish
        with receiver(address) as client:
            wait_until(lambda: at_rest(client), 5.0, "the robot at rest after the fault")


def test_the_motion_process_completes_and_aborts() -> None:
    with obeying_twin() as address:
        motion = MotionProcess(wiggle_plan(), ExecuteOptions(address), MotionLimits()).start()
        try:
            wait_until(lambda: (motion.plan_t or 0.0) > 0.5, 30.0, "the motion under way")
            motion.abort()
            report = motion.wait(30.0)
        finally:
            motion.close()
    assert report.outcome == "aborted"
    assert report.stop_distance_m is not None and report.stop_distance_m <= MotionLimits().stopping_distance_m


def _stalling_child(plan: Any, options: Any, limits: Any, abort: Any, conn: Any, parent_pid: int) -> None:
    """A motion child that reports once, then hangs (as ur_rtde reconnecting to a controller that went away)."""
    conn.send(("progress", 0.5))
    threading.Event().wait(600.0)  # the hang itself: the parent must end it


def test_a_motion_process_that_stops_reporting_is_ended(monkeypatch: pytest.MonkeyPatch) -> None:
    import station.motion.execute as execute

    monkeypatch.setattr(execute, "_motion_child", _stalling_child)
    monkeypatch.setattr(execute, "MOTION_STALL_S", 1.0)
    address = free_loopback_address(UR_PORTS)  # no controller there: stopping its program fails, with a warning
    motion = MotionProcess(wiggle_plan(), ExecuteOptions(address), MotionLimits()).start()
    try:
        with pytest.raises(MotionError, match=r"stopped reporting for 1 s at t = 0.50 s of the plan and was ended"):
            motion.wait(20.0)
        assert not motion._process.is_alive()
    finally:
        motion.close()


def test_the_report_survives_progress_polls_from_another_thread() -> None:
    """The TUI polls plan_t from its UI thread while the recorder's thread waits for the report: one reader of the
    pipe at a time (interleaved reads of the large final report lost it: 'ended with exit code 0')."""
    import threading

    stop = threading.Event()
    with obeying_twin() as address:
        motion = MotionProcess(wiggle_plan(), ExecuteOptions(address), MotionLimits()).start()
        seen: list[float] = []

        def poll() -> None:
            while not stop.is_set():
                t = motion.plan_t
                if t is not None:
                    seen.append(t)

        poller = threading.Thread(target=poll, name="plan-t-poller")
        poller.start()
        try:
            report = motion.wait(60.0)
        finally:
            stop.set()
            poller.join(5.0)
            motion.close()
    assert report.outcome == "completed"
    assert len(report.t_s) == len(wiggle_plan().t_s)
    assert seen and max(seen) > 1.0  # the poller did read progress meanwhile


@pytest.mark.parametrize(
    ("message", "lost"),
    [
        ("write: Broken pipe", True),
        ("read: End of file", True),
        ("receive: Connection reset by peer", True),
        ("set_option: Bad file descriptor", True),  # ur_rtde reconnecting on the closed socket (a suite's failure)
        ("open: Already open", True),  # its reconnection opening the socket the drop left open (a CI failure)
        ("connect: Connection refused", True),
        ("Could not recover from losing connection to robot!", True),
        ("PolyScopeVersion::parse failed", True),  # its reconnection's dashboard, closed under it (a CI failure)
        ("RTDE control script is not running", False),
        ("servoL: target out of the workspace", False),
    ],
)
def test_a_socket_that_went_under_a_call_is_a_lost_connection(message: str, lost: bool) -> None:
    # Which of ur_rtde's calls notices a dropped controller first is a race: a write that meets the closed socket must
    # be told as the lost connection it is, like the check of the connections does.
    text = controller_failure("127.0.0.9", RuntimeError(message))
    assert ("connection to the UR controller at 127.0.0.9 was lost" in text) is lost
    assert message in text


def test_servo_targets_of_a_whole_plan_are_each_poses() -> None:
    """The targets computed in one call are :func:`ur_from_pose` of each pose, the same numbers (near a half turn,
    as a flange looking down, and off orthogonality by 1e-11, which scipy orthogonalises first)."""
    rng = np.random.default_rng(2)
    poses = np.repeat(START[None], 700, axis=0)
    poses[:, :3, :3] = (
        Rotation.from_rotvec(rng.normal(size=(700, 3)) * 0.3) * Rotation.from_matrix(START[:3, :3])
    ).as_matrix()
    poses[:, :3, 3] += rng.normal(size=(700, 3)) * 0.1
    poses[::7, :3, :3] += 1e-11
    assert ur_from_poses(poses) == [ur_from_pose(p) for p in poses]
    assert ur_from_poses(np.zeros((0, 4, 4))) == []
