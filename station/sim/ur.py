"""Station glue for the simulated UR robot: the one simulated world served by the fake RTDE controller.

:func:`ur_pose_function` is the ``world_factory`` the fake controller's process imports (``drivers`` never
imports ``calib``). Time base: the controller passes **host** times (``time.time_ns()``, int64 ns) to
``pose_at``; the world's time is seconds since ``world.epoch_ns`` on that same clock, so
``t_world_s = (host_ns - epoch_ns) / 1e9 - latency_s``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib import se3
from calib.simulation import World
from calib.streams import NS_PER_S
from drivers.sim.ur_controller import RTDE_PORT, FakeURController, Fault

FACTORY = "station.sim.ur:ur_pose_function"


def ur_pose_function(
    world_params: dict[str, Any], latency_s: float = 0.0
) -> Callable[[ArrayLike], NDArray[np.float64]]:
    """``pose_at(host_ns) -> (N, 6)``: ``base_T_hand`` of the world as UR's ``[x, y, z, rx, ry, rz]``.

    Parameters
    ----------
    world_params : :meth:`World.to_params` of the world to serve.
    latency_s : extra age of the pose (added to the controller's own ``latency_s``).

    The returned function takes host times ``host_ns : (N,) int64`` (ns since the Unix epoch) and returns
    positions (m) and rotation vectors (rad) of the flange in the robot base frame, ``(N, 6)``.
    """
    world = World.from_params(world_params)
    epoch_ns = int(world.epoch_ns)
    latency_ns = round(latency_s * NS_PER_S)

    def pose_at(host_ns: ArrayLike) -> NDArray[np.float64]:
        # Subtract in integers first: float seconds since 1970 would lose sub-microsecond resolution.
        rel_ns = np.atleast_1d(np.asarray(host_ns, dtype=np.int64)) - (epoch_ns + latency_ns)
        base_T_hands = world.base_T_flange(rel_ns / NS_PER_S)
        return np.concatenate([base_T_hands[:, :3, 3], se3.rotvec_from_matrix(base_T_hands[:, :3, :3])], axis=1)

    return pose_at


def start_fake_ur(
    world: World,
    address: str = "127.0.0.42",
    frequency_hz: float = 500.0,
    faults: Sequence[Fault] = (),
    *,
    port: int = RTDE_PORT,
    latency_s: float = 0.0,
    timestamp_origin_s: float = 0.0,
) -> FakeURController:
    """Start a fake UR controller serving ``world`` on ``address``; use it as a context manager to stop it.

    ``latency_s`` is the age of each pose when sent (the device latency the calibration must find);
    ``timestamp_origin_s`` is the controller clock's reading at start.
    """
    controller = FakeURController(
        address,
        port,
        frequency_hz,
        world_factory=FACTORY,
        world_args={"world_params": world.to_params()},
        faults=faults,
        timestamp_origin_s=timestamp_origin_s,
        latency_s=latency_s,
    )
    return controller.start()
