"""The pose_at contract every twin takes (drivers.sim.world)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.units import NS_PER_S
from drivers.errors import DriverError
from drivers.sim.world import (
    STATIC_WORLD,
    JointsAt,
    PoseAt,
    joints_at_ns,
    load_world,
    pose_at_ns,
    poses_at,
    position_quat_from_pose,
    ur_pose_from_poses,
)

T0_NS = 1_797_429_300_538_766_336  # a host instant in 2026: too large for float seconds to resolve ns


def test_the_static_world_stands_still_at_its_pose_for_every_instant() -> None:
    pose_at, joints_at = load_world(STATIC_WORLD, {"position_m": (0.5, -0.1, 0.2), "quat_xyzw": (0, 0, 1, 0)})
    poses = poses_at(pose_at, [T0_NS, T0_NS + 1, T0_NS + 10**9])
    assert joints_at is None and poses.shape == (3, 4, 4)
    np.testing.assert_array_equal(poses[:, :3, 3], [[0.5, -0.1, 0.2]] * 3)
    np.testing.assert_allclose(poses[0, :3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-15)  # 180 deg about z


def test_a_world_factory_may_give_joints_too() -> None:
    pose_at, joints_at = load_world("tests.drivers.test_sim_world:_moving_world", {"speed_m_per_s": 2.0})
    assert joints_at is not None
    assert pose_at_ns(pose_at, T0_NS + 250_000_000)[0, 3] == pytest.approx(0.5)
    np.testing.assert_array_equal(joints_at_ns(joints_at, T0_NS, 6), np.arange(6.0))
    np.testing.assert_array_equal(joints_at_ns(None, T0_NS, 7), np.zeros(7))


def _moving_world(speed_m_per_s: float) -> tuple[PoseAt, JointsAt]:
    def pose_at(t_ns: np.ndarray) -> np.ndarray:
        poses = np.broadcast_to(np.eye(4), (len(t_ns), 4, 4)).copy()
        poses[:, 0, 3] = speed_m_per_s * (np.asarray(t_ns) - T0_NS) / NS_PER_S  # integers first, as the contract says
        return poses

    def joints_at(t_ns: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.arange(6.0), (len(t_ns), 6))

    return pose_at, joints_at


def test_a_pose_at_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(DriverError, match=r"shape \(4, 4\) for 1 instants, need \(1, 4, 4\)"):
        pose_at_ns(lambda t_ns: np.eye(4), T0_NS)
    with pytest.raises(DriverError, match="module:function"):
        load_world("no_colon_here")


def test_wire_formats_of_a_pose() -> None:
    rotation = Rotation.from_rotvec([0.3, -0.2, 0.1])
    pose = np.eye(4)
    pose[:3, :3] = rotation.as_matrix()
    pose[:3, 3] = (1.0, 2.0, 3.0)
    position, quat = position_quat_from_pose(pose)
    np.testing.assert_array_equal(position, (1.0, 2.0, 3.0))
    assert quat[3] >= 0 and np.allclose(np.abs(quat @ rotation.as_quat()), 1.0)
    np.testing.assert_allclose(ur_pose_from_poses(pose[None]), [[1.0, 2.0, 3.0, 0.3, -0.2, 0.1]], atol=1e-12)
