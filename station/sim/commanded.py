"""The simulated world driven by the robot's commands (``station record --motion``): one world for every twin.

The obeying fake UR controller (:mod:`drivers.sim.ur_obey`) starts where the simulated world's flange is at time
0 (where the motion planner expects it) and moves only as ``RTDEControlInterface`` commands it; each controller
tick it publishes its integrated flange pose in a shared-memory :class:`~drivers.sim.pose_ring.PoseRing`. The
camera twin renders the board from that pose: the board in the camera frame at host instant ``t`` is
``inv(base_T_flange(t - stamp_error) @ X) @ base_T_target`` (eye-in-hand; eye-to-hand:
``inv(base_T_camera) @ base_T_flange @ flange_T_target``). X, the target pose, the noise and the clocks are the
world's, so the recording's ground truth holds as for the scripted orbit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.setups import EYE_IN_HAND
from calib.simulation import World
from common.units import NS_PER_S
from drivers.sim.pose_ring import PoseRing
from drivers.sim.world import PoseAt

#: the ``world_factory`` of the obeying controller: the flange at rest where the world has it at time 0
START_WORLD_FACTORY = f"{__name__}:start_pose_at"


def start_pose(world: World) -> NDArray[np.float64]:
    """``base_T_flange`` (4, 4) of the world at time 0."""
    return np.asarray(world.base_T_flange(np.array([0.0]))[0], dtype=np.float64)


def start_pose_at(world_params: dict[str, Any]) -> PoseAt:
    """A ``world_factory`` (:data:`START_WORLD_FACTORY`): the world's flange pose at time 0, standing still."""
    pose = start_pose(World.from_params(world_params))

    def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return np.broadcast_to(pose, (len(t_ns), 4, 4)).copy()

    return pose_at


def open_ring(world: World, epoch_ns: int) -> PoseRing:
    """A pose ring holding the start pose (so the camera has a pose before the controller's first tick)."""
    ring = PoseRing.create()
    ring.write(int(epoch_ns), start_pose(world))
    return ring


def eye_T_target_commanded(world: World, ring: PoseRing, stamp_error_s: float = 0.0) -> PoseAt:
    """``pose_at`` of the camera twin over the commanded flange poses in ``ring`` (module docstring)."""
    return eye_T_target_of_flange(world, ring.poses_at, stamp_error_s)


def eye_T_target_of_flange(world: World, flange_at: PoseAt, stamp_error_s: float = 0.0) -> PoseAt:
    """``pose_at`` of the camera twin when the flange moves as ``flange_at`` (host instants to ``base_T_flange``)
    says, not as the world's scripted motion: the robot's commands, or a plan the controller plays."""
    x, target = world.X, world.target_pose
    error_ns = round(stamp_error_s * NS_PER_S)
    eye_in_hand = world.setup == EYE_IN_HAND

    def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        flange = flange_at(np.asarray(t_ns, dtype=np.int64) - error_ns)
        if eye_in_hand:
            return np.asarray(se3.inv(flange @ x) @ target, dtype=np.float64)
        return np.asarray(se3.inv(x) @ flange @ target, dtype=np.float64)

    return pose_at
