"""The obeying UR twin late for its ticks (its process not scheduled): the deviation the lateness makes is granted
once, for the late ticks the arm is stepped through, and a servo jump after them is a protective stop again."""

from __future__ import annotations

import socket

import numpy as np

from drivers.sim import UR_PORTS, free_loopback_address
from drivers.sim.ur_controller import ControllerConfig, _Server
from drivers.sim.ur_obey import ObeyConfig

LATE_S = 0.3


class _OnePass:
    """A stop event that lets the controller's loop run once."""

    def __init__(self) -> None:
        self.asked = 0

    def is_set(self) -> bool:
        self.asked += 1
        return self.asked > 1


def test_a_late_controller_grants_its_lateness_once() -> None:
    address = free_loopback_address(UR_PORTS)
    config = ControllerConfig(address, frequency_hz=500.0, obey=ObeyConfig())
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind((address, 0))  # its loop polls the listener: nobody connects
    listener.listen(1)
    listener.setblocking(False)
    server = _Server(config, listener)
    try:
        assert server.obedience is not None
        arm = server.obedience.arm
        grants: list[float] = []
        grant = arm.allow_following_lag

        def counted(late_s: float) -> None:
            grants.append(late_s)
            grant(late_s)

        arm.allow_following_lag = counted  # type: ignore[method-assign]
        server.start_mono -= LATE_S  # the first tick is due LATE_S ago
        server.run(_OnePass())
        assert server.stats["ticks"] >= LATE_S * config.frequency_hz  # the late ticks were stepped (a burst)
        assert len(grants) == 1 and grants[0] >= LATE_S, grants
        # the late ticks spent the allowance: a target 100 mm away (twice the deviation allowed) is a jump again
        target = arm.pose()
        target[0, 3] += 0.1
        arm.servo(target, 0.03)
        arm.step(server.period_s)
        assert arm.protective_stop is not None and "servo target" in arm.protective_stop
    finally:
        server.close()
        listener.close()


def test_the_lateness_allowance_covers_the_late_ticks() -> None:
    # the control: granted before them, the same lateness lets the arm follow a target that far
    config = ControllerConfig(free_loopback_address(UR_PORTS), frequency_hz=500.0, obey=ObeyConfig())
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server = _Server(config, listener)
    try:
        assert server.obedience is not None
        arm = server.obedience.arm
        arm.allow_following_lag(LATE_S)
        target = arm.pose()
        target[0, 3] += 0.1
        arm.servo(target, 0.03)
        for k in range(int(LATE_S * config.frequency_hz)):
            server._obey(k)
        assert arm.protective_stop is None, arm.protective_stop
        assert np.linalg.norm(arm.pose()[:3, 3] - target[:3, 3]) < 0.05
    finally:
        server.close()
        listener.close()
