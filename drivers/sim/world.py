"""The one contract by which the simulated world reaches every twin: ``pose_at``.

``pose_at(t_ns) -> poses``
    ``t_ns : (N,) int64``, instants on the host clock, ns since the Unix epoch (:func:`drivers.base.host_time_ns`,
    the clock every sample is stamped with). The world subtracts its own epoch in integers, so no absolute time
    is ever a float in seconds (float64 seconds since 1970 resolve only about 0.2 us).
    ``poses : (N, 4, 4)`` float64, the pose the twin reports at those instants, in the frames the twin serves:
    ``base_T_flange`` for a robot controller (UR, KUKA), ``tracker_T_tool`` for the tracker, ``eye_T_target``
    (the board in the camera frame) for the camera.

``joints_at(t_ns) -> (N, n_joints)``
    joint positions (rad) at the same instants; optional (a twin sends zeros without it).

Each twin converts the poses to its wire format itself (UR's rotation vectors, FRI's and NDI's quaternions) and
evaluates ``pose_at`` once per sample (the camera, the tracker, the KUKA controller) or once per chunk of ticks
(the UR controller). A twin that runs in a process of its own gets a ``world_factory`` instead
(``"module:function"``, called there with ``world_args``), which returns ``pose_at`` or ``(pose_at, joints_at)``:
:func:`load_world`. :func:`static_world` is the default world, a flange (or tool) standing still.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from drivers.errors import DriverError
from drivers.process import import_function

#: ``pose_at(t_ns (N,) int64, host clock) -> (N, 4, 4)``, see the module docstring
PoseAt = Callable[[NDArray[np.int64]], NDArray[np.float64]]
#: ``joints_at(t_ns (N,) int64, host clock) -> (N, n_joints)`` rad
JointsAt = Callable[[NDArray[np.int64]], NDArray[np.float64]]

STATIC_WORLD = "drivers.sim.world:static_world"


def static_world(
    position_m: Sequence[float] = (0.4, 0.1, 0.3), quat_xyzw: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
) -> PoseAt:
    """A ``world_factory``: the flange (or tool) standing still at ``position_m`` (m), ``quat_xyzw`` (unit)."""
    position, quat = np.asarray(position_m, dtype=np.float64), np.asarray(quat_xyzw, dtype=np.float64)
    if position.shape != (3,) or quat.shape != (4,) or not np.all(np.isfinite(position)):
        raise ValueError(f"need a position (3,) and a unit quaternion (4,), got {position_m!r}, {quat_xyzw!r}")
    if not abs(np.linalg.norm(quat) - 1.0) < 1e-6:
        raise ValueError(f"need a unit quaternion (x, y, z, w), got {quat_xyzw!r}")
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(quat).as_matrix()
    pose[:3, 3] = position

    def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return np.broadcast_to(pose, (len(t_ns), 4, 4)).copy()

    return pose_at


def load_world(world_factory: str, world_args: dict[str, Any] | None = None) -> tuple[PoseAt, JointsAt | None]:
    """Import ``"module:function"`` and call it with ``world_args``; return ``(pose_at, joints_at or None)``."""
    made = import_function(world_factory)(**dict(world_args or {}))
    if isinstance(made, tuple):
        pose_at, joints_at = made
        return pose_at, joints_at
    return made, None


def poses_at(pose_at: PoseAt, t_ns: NDArray[np.int64] | Sequence[int]) -> NDArray[np.float64]:
    """``pose_at`` at the host instants ``t_ns : (N,)`` (int64 ns), checked: ``(N, 4, 4)`` float64."""
    times = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    poses = np.asarray(pose_at(times), dtype=np.float64)
    if poses.shape != (len(times), 4, 4):
        raise DriverError(f"pose_at returned shape {poses.shape} for {len(times)} instants, need ({len(times)}, 4, 4)")
    return poses


def pose_at_ns(pose_at: PoseAt, t_ns: int) -> NDArray[np.float64]:
    """``pose_at`` at one host instant ``t_ns`` (int ns): ``(4, 4)``."""
    return poses_at(pose_at, (t_ns,))[0]


def joints_at_ns(joints_at: JointsAt | None, t_ns: int, n_joints: int) -> NDArray[np.float64]:
    """``joints_at`` at one host instant ``t_ns`` (int ns): ``(n_joints,)`` rad; zeros without ``joints_at``."""
    if joints_at is None:
        return np.zeros(n_joints)
    return np.asarray(joints_at(np.array([t_ns], dtype=np.int64)), dtype=np.float64).reshape(n_joints)


def position_quat_from_pose(pose: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position ``(3,)`` and unit quaternion ``(4,)`` (x, y, z, w; w >= 0) of one pose ``(4, 4)``."""
    quat = Rotation.from_matrix(pose[:3, :3]).as_quat(canonical=True)
    return pose[:3, 3].copy(), quat


def ur_pose_from_poses(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """UR's ``[x, y, z, rx, ry, rz]`` ``(N, 6)`` (m, rotation vector in rad) of poses ``(N, 4, 4)``."""
    rotvec = Rotation.from_matrix(poses[:, :3, :3]).as_rotvec()
    return np.concatenate([poses[:, :3, 3], rotvec], axis=1)
