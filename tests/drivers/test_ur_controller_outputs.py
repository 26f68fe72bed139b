"""The fake UR controller's data packages, assembled per recipe, are the bytes ``Recipe.pack`` gives for the values
the controller serves (the way it packed them before: one value per variable, looked up at each tick)."""

from __future__ import annotations

import socket
from typing import Any

import numpy as np
import pytest

from drivers.sim import UR_PORTS, free_loopback_address
from drivers.sim import rtde_protocol as rp
from drivers.sim.ur_controller import _POSE_VARIABLES, _STATUS_VALUES, ControllerConfig, _Outputs, _Server
from drivers.sim.ur_obey import ObeyConfig

#: ur_rtde's receive interface's default variables (with the output registers 12..19), and its control interface's
RECEIVE_ALL = (
    "timestamp,target_q,target_qd,target_qdd,target_current,target_moment,actual_q,actual_qd,actual_current,"
    "joint_control_output,actual_TCP_pose,actual_TCP_speed,actual_TCP_force,target_TCP_pose,target_TCP_speed,"
    "actual_digital_input_bits,joint_temperatures,actual_execution_time,robot_mode,joint_mode,safety_mode,"
    "actual_tool_accelerometer,speed_scaling,target_speed_fraction,actual_momentum,actual_main_voltage,"
    "actual_robot_voltage,actual_robot_current,actual_joint_voltage,actual_digital_output_bits,runtime_state,"
    "standard_analog_input0,standard_analog_input1,standard_analog_output0,standard_analog_output1,"
    "robot_status_bits,safety_status_bits,output_int_register_2,"
    + ",".join(f"output_int_register_{i}" for i in range(12, 20))
    + ","
    + ",".join(f"output_double_register_{i}" for i in range(12, 20))
).split(",")
CONTROL = ["robot_status_bits", "safety_status_bits", "runtime_state"] + [
    f"output_int_register_{i}" for i in range(3)
] + [f"output_double_register_{i}" for i in range(6)]  # fmt: skip


def reference_value(name: str, rtype: str, timestamp: float, pose: Any, q: Any, server: _Server) -> Any:
    """What the controller served for ``name`` before the packages were assembled per recipe."""
    if name == "timestamp":
        return timestamp
    if server.obedience is not None:
        value = server.obedience.value(name)
        if value is not None:
            return value
    if name in _POSE_VARIABLES:
        return pose
    if name in ("actual_q", "target_q"):
        return q
    if name in _STATUS_VALUES:
        return _STATUS_VALUES[name]
    n = rp.TYPE_LENGTHS[rtype]
    zero: Any = 0.0 if "D" in rtype else (False if rtype == "BOOL" else 0)
    return zero if n == 1 else (zero,) * n


@pytest.mark.parametrize("obey", [False, True])
def test_packages_are_the_bytes_of_the_served_values(obey: bool) -> None:
    address = free_loopback_address(UR_PORTS)
    listener = socket.socket()
    listener.bind((address, 0))
    config = ControllerConfig(address, 0, obey=ObeyConfig() if obey else None)
    server = _Server(config, listener)
    rng = np.random.default_rng(7)
    try:
        for names in (RECEIVE_ALL, CONTROL, ["timestamp", "actual_TCP_pose"], ["actual_TCP_pose", "actual_q"]):
            types = [rp.output_variable_type(n) for n in names]
            recipe = rp.Recipe(3, names, types)
            outputs = _Outputs(recipe, [server._value_source(n, t) for n, t in zip(names, types, strict=True)])
            for state in range(6):
                if server.obedience is not None:  # the state the getters read, changed between ticks
                    script, arm = server.obedience.script, server.obedience.arm
                    script.out_int[:] = rng.integers(-5, 5, 48).tolist()
                    script.out_double[:] = rng.normal(size=48).tolist()
                    script.runtime_state = 2 if state % 2 else 1
                    arm.v, arm.w, arm.qd = rng.normal(size=3), rng.normal(size=3), rng.normal(size=6)
                    arm.protective_stop = "test" if state == 3 else None
                    arm.emergency_stop = state == 4
                timestamp, pose, q = float(rng.uniform(0, 100)), rng.normal(size=6), rng.normal(size=6)
                values = [reference_value(n, t, timestamp, pose, q, server) for n, t in zip(names, types, strict=True)]
                assert outputs.pack(timestamp, pose, q) == recipe.pack(values), (names[:3], state)
    finally:
        server.close()
        listener.close()
