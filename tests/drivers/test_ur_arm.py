"""The obeying UR twin's arm model and control script, without sockets (drivers.sim.ur_arm, drivers.sim.ur_obey)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.sim.pose_ring import PoseRing
from drivers.sim.ur_arm import ArmLimits, CommandedArm, exp_so3, log_so3
from drivers.sim.ur_obey import DONE_WITH_CMD, READY_FOR_CMD, RUNTIME_PLAYING, ControlScript, Dashboard, ObeyConfig

DT = 0.002


def pose(x: float = 0.4, rotvec: tuple[float, float, float] = (np.pi, 0.0, 0.0)) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    out[:3, 3] = [x, 0.1, 0.3]
    return out


@pytest.mark.parametrize("rotvec", [(0.0, 0.0, 0.0), (1e-8, 0.0, 0.0), (0.3, -1.2, 0.4), (0.0, 3.1, 0.0)])
def test_exp_and_log_match_scipy(rotvec: tuple[float, float, float]) -> None:
    R = Rotation.from_rotvec(rotvec).as_matrix()
    assert np.allclose(exp_so3(np.array(rotvec)), R, atol=1e-12)
    assert np.allclose(exp_so3(log_so3(R)), R, atol=1e-9)


def test_the_twins_own_lateness_is_not_a_servo_jump() -> None:
    # the controller's process was 0.3 s late: the arm was stepped on the last target it had read, and the
    # newest target is 100 mm on; the deviation that lateness makes at the speed limit is granted, for a while
    for allowed in (False, True):
        arm = CommandedArm(pose())
        for _ in range(150):  # 0.3 s of ticks on the stale target
            arm.servo(pose(0.4), 0.03)
            arm.step(DT)
        if allowed:
            arm.allow_following_lag(0.3)
        arm.servo(pose(0.5), 0.03)
        arm.step(DT)
        assert (arm.protective_stop is None) == allowed, arm.protective_stop
    for _ in range(200):  # it catches up at the speed limit
        arm.servo(pose(0.5), 0.03)
        arm.step(DT)
    assert arm.p[0] == pytest.approx(0.5, abs=1e-3)
    arm.servo(pose(0.7), 0.03)  # the allowance is spent: a jump is a jump again
    arm.step(DT)
    assert arm.protective_stop is not None and "servo target" in arm.protective_stop


def test_servo_follows_a_moving_target_and_a_jump_is_a_protective_stop() -> None:
    arm = CommandedArm(pose())
    for k in range(500):  # 1 s at 0.1 m/s, targets led by the time constant
        arm.servo(pose(0.4 + 0.1 * (k * DT + 0.03)), 0.03)
        arm.step(DT)
    assert arm.p[0] == pytest.approx(0.4 + 0.1 * 500 * DT, abs=2e-4)
    assert arm.protective_stop is None
    arm.servo(pose(0.6), 0.03)
    arm.step(DT)
    assert arm.protective_stop is not None and "servo target" in arm.protective_stop
    for _ in range(500):
        arm.step(DT)
    assert arm.at_rest
    arm.servo(pose(0.5), 0.03)  # ignored until unlocked
    assert arm.mode == "stop"
    assert arm.unlock_protective_stop()


def test_stop_decelerates_over_v_squared_over_two_a() -> None:
    arm = CommandedArm(pose(), ArmLimits(accel_m_s2=100.0))
    arm.speed(np.array([0.2, 0, 0, 0, 0, 0]), 100.0, 0.0)
    for _ in range(100):
        arm.step(DT)
    x0 = arm.p[0]
    arm.stop(1.0)
    steps = 0
    while not arm.at_rest:
        arm.step(DT)
        steps += 1
    assert arm.p[0] - x0 == pytest.approx(0.2**2 / 2.0, rel=0.02)
    assert steps * DT == pytest.approx(0.2, abs=2 * DT)


def test_a_speed_above_the_limit_and_a_pose_outside_the_box_are_protective_stops() -> None:
    arm = CommandedArm(pose())
    arm.speed(np.array([2.0, 0, 0, 0, 0, 0]), 1.0, 0.0)
    arm.step(DT)
    assert arm.protective_stop is not None and "exceeds the limit 1 m/s" in arm.protective_stop
    arm = CommandedArm(pose(0.99))
    arm.speed(np.array([0.5, 0, 0, 0, 0, 0]), 10.0, 0.0)
    for _ in range(200):
        arm.step(DT)
    assert arm.protective_stop is not None and "workspace box" in arm.protective_stop


def test_movel_through_waypoints_ends_at_the_last_at_rest() -> None:
    arm = CommandedArm(pose())
    arm.move([(pose(0.45), 0.1, 1.0, 0.01), (pose(0.45, (np.pi, 0.2, 0.0)), 0.1, 1.0, 0.0)])
    for _ in range(5000):
        arm.step(DT)
        if not arm.busy:
            break
    assert not arm.busy and arm.at_rest
    assert np.allclose(arm.pose(), pose(0.45, (np.pi, 0.2, 0.0)), atol=1e-9)


def test_the_control_script_handshake() -> None:
    """ur_rtde's protocol: a non-real-time command is answered 2 (done) until cleared, then 1 (ready)."""
    arm = CommandedArm(pose())
    script = ControlScript(arm)
    assert script.load("def rtde_control():\n    global reg_offset_int = # int register offset\n0\nend\n")
    assert script.runtime_state == RUNTIME_PLAYING and script.out_int[0] == READY_FOR_CMD
    names = ("input_int_register_0", *(f"input_double_register_{i}" for i in range(8)), "input_int_register_1")
    ur = [0.42, 0.1, 0.3, np.pi, 0.0, 0.0]
    script.set_inputs(names, (3, *ur, 0.25, 1.2, 0))  # moveL, synchronous
    script.step()
    while arm.busy:
        assert script.out_int[0] == READY_FOR_CMD  # the script is blocked in the move
        arm.step(DT)
        script.step()
    assert script.out_int[0] == DONE_WITH_CMD
    script.set_inputs(("input_int_register_0",), (0,))
    script.step()
    assert script.out_int[0] == READY_FOR_CMD
    assert arm.p[0] == pytest.approx(0.42)
    dashboard = Dashboard(ObeyConfig(remote_control=False), script)
    assert dashboard.answer("is in remote control") == ("false", False)
    assert dashboard.answer("running") == ("Program running: true", False)
    script.set_inputs(("input_int_register_0",), (255,))
    script.step()
    assert dashboard.answer("running") == ("Program running: false", False)


def test_pose_ring_interpolates_between_processes_views() -> None:
    ring = PoseRing.create(64)
    reader = PoseRing.attach(ring.name, 64)
    try:
        for k in range(100):  # wraps: the reader sees the newest half
            ring.write(1_000_000 * k, pose(0.4 + 0.001 * k))
        got = reader.poses_at(np.array([80_500_000, 99_000_000, 10**12], dtype=np.int64))
        assert got[:, 0, 3] == pytest.approx([0.4805, 0.499, 0.499])
    finally:
        reader.close()
        ring.close()


def _poses_at_by_copy(ring: PoseRing, t_ns: np.ndarray) -> np.ndarray:
    """The ring read as before it searched in place: the newest half copied out, then interpolated."""
    count = ring.count
    n = min(count, ring.capacity // 2)
    idx = np.arange(count - n, count) % ring.capacity
    times, rows = ring._t_ns[idx], ring._poses[idx].reshape(-1, 3, 4)
    j = np.clip(np.searchsorted(times, t_ns, side="right") - 1, 0, n - 1)
    k = np.minimum(j + 1, n - 1)
    span = (times[k] - times[j]).astype(np.float64)
    frac = np.where(span > 0, np.clip((t_ns - times[j]) / np.where(span > 0, span, 1.0), 0.0, 1.0), 0.0)
    out = np.zeros((len(t_ns), 4, 4))
    out[:, 3, 3] = 1.0
    out[:, :3, 3] = rows[j, :, 3] + frac[:, None] * (rows[k, :, 3] - rows[j, :, 3])
    r_j = Rotation.from_matrix(rows[j, :, :3])
    step = (r_j.inv() * Rotation.from_matrix(rows[k, :, :3])).as_rotvec()
    out[:, :3, :3] = (r_j * Rotation.from_rotvec(step * frac[:, None])).as_matrix()
    return out


@pytest.mark.parametrize("records", [1, 20, 32, 33, 63, 64, 65, 96, 127, 128, 129, 1000])
def test_pose_ring_searched_in_place_reads_what_a_copy_of_its_window_reads(records: int) -> None:
    """Unwrapped, wrapped, and the window ending exactly at the ring's end: the same poses, bit for bit."""
    ring = PoseRing.create(64)
    rng = np.random.default_rng(records)
    try:
        t = np.cumsum(rng.integers(1, 3_000_000, records))
        for k in range(records):
            p = np.eye(4)
            p[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 1.0, 3)).as_matrix()
            p[:3, 3] = rng.normal(0.0, 0.5, 3)
            ring.write(int(t[k]), p)
        query = np.concatenate([t[-40:] - 1, t[-40:], t[-40:] + 1, rng.integers(t[0] - 10**7, t[-1] + 10**7, 200)])
        np.testing.assert_array_equal(ring.poses_at(query), _poses_at_by_copy(ring, query))
    finally:
        ring.close()


def test_rotation_vector_near_a_half_turn_is_scipys() -> None:
    """The arm's pose near a half turn (a flange looking down) takes scipy's conversion, checked or not: the same
    numbers as ``Rotation.from_matrix(R).as_rotvec()``, along an integrated rotation and for matrices off
    orthogonality by up to 1e-10 (which scipy orthogonalises first)."""
    from scipy.spatial.transform import Rotation

    from drivers.sim.ur_arm import exp_so3, log_so3

    rng = np.random.default_rng(3)
    R = Rotation.from_rotvec([np.pi, 0.0, 0.0]).as_matrix()
    checked = 0
    for k in range(3000):
        R = exp_so3(rng.normal(size=3) * 1e-5) @ R  # a slow turn: it stays within 1e-3 rad of the half turn
        off = R + rng.normal(size=(3, 3)) * [0.0, 1e-14, 1e-13, 3e-13, 1e-12, 1e-10][k % 6]
        for M in (R, off):
            if np.arccos(np.clip((np.trace(M) - 1) / 2, -1, 1)) > np.pi - 1e-3:
                checked += 1
                assert np.array_equal(log_so3(M), Rotation.from_matrix(M).as_rotvec())
    assert checked == 6000


def test_matrix_of_a_rotation_vector_is_scipys() -> None:
    from scipy.spatial.transform import Rotation

    from drivers.sim.ur_arm import matrix_of_rotvec

    rng = np.random.default_rng(5)
    for scale in (0.0, 1e-9, 1e-3, 1.0, 3.0):
        for v in rng.normal(size=(300, 3)) * scale:
            assert np.array_equal(matrix_of_rotvec(v), Rotation.from_rotvec(v).as_matrix())
