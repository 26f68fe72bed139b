"""The one simulated world as the twins take it: ``pose_at(t_ns) -> (N, 4, 4)`` (:mod:`drivers.sim.world`).

Time origin: the twins ask at host-clock instants ``t_ns`` (int64 ns since the Unix epoch, the clock every sample is
stamped with); the world's time is seconds since ``world.epoch_ns`` on that same clock,
``t_world_s = (t_ns - epoch_ns) / NS_PER_S``, the integers subtracted first (float seconds since 1970 would lose
sub-microsecond resolution).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.simulation import World
from common.units import NS_PER_S
from drivers.sim.world import PoseAt

#: the ``world_factory`` of a hand twin in its own process (:func:`hand_pose_at`)
HAND_WORLD_FACTORY = "station.sim.twins:hand_pose_at"


def _world_time_s(t_ns: NDArray[np.int64], origin_ns: int) -> NDArray[np.float64]:
    """Seconds since ``origin_ns`` of the host instants ``t_ns``, subtracted in integers."""
    rel_ns: NDArray[np.int64] = np.atleast_1d(np.asarray(t_ns, dtype=np.int64)) - np.int64(origin_ns)
    return rel_ns / NS_PER_S


def base_T_flange_at(world: World) -> PoseAt:
    """``pose_at`` of the hand twins (robot controllers, tracker): ``world.base_T_flange`` ``(N, 4, 4)``."""
    epoch_ns = int(world.epoch_ns)

    def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return world.base_T_flange(_world_time_s(t_ns, epoch_ns))

    return pose_at


def hand_pose_at(world_params: dict[str, Any]) -> PoseAt:
    """The ``world_factory`` of a hand twin in its own process: :func:`base_T_flange_at` of the world given as
    :meth:`World.to_params`."""
    return base_T_flange_at(World.from_params(world_params))


def eye_T_target_at(world: World, stamp_error_s: float = 0.0) -> PoseAt:
    """``pose_at`` of the camera twin: ``world.camera_T_target`` ``(N, 4, 4)``; the frame stamped ``t_ns`` was
    truly exposed ``stamp_error_s`` earlier (the error the calibration finds)."""
    origin_ns = int(world.epoch_ns) + round(stamp_error_s * NS_PER_S)

    def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return world.camera_T_target(_world_time_s(t_ns, origin_ns))

    return pose_at
