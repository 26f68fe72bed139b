"""What the fake UR controller serves so that ur_rtde's ``RTDEControlInterface`` can drive it.

Read from ur_rtde's sources (``rtde_control_interface.cpp``, ``script_client.cpp``, ``dashboard_client.cpp`` and
its control script ``rtde_control.script``), the client:

1. connects to the **dashboard server** (port 29999; it reads the greeting line), asks ``PolyscopeVersion`` and,
   on PolyScope 5.6 or later, ``get serial number`` and ``is in remote control`` (for any host but localhost /
   127.0.0.1: "Please enable remote control on the robot!" when it answers false);
2. connects over RTDE (30004): an output recipe of ``robot_status_bits, safety_status_bits, runtime_state``,
   ``output_int_register_0..2`` and ``output_double_register_0..5``, then some twenty input recipes, each
   ``input_int_register_0`` (the command) followed by the command's arguments in ``input_int_register_n`` /
   ``input_double_register_n``; their recipe ids are the fixed numbers 1, 2, ... the client sends commands with;
3. connects to the **script interface** (30003) and sends its control script, ``def rtde_control(): ... end``,
   then waits until ``runtime_state`` says PLAYING (2);
4. sends a command by writing its number and arguments (one data package), then, for a non-real-time command,
   waits until ``output_int_register_0`` reads 2 (done) and clears the command (0), after which the script
   answers 1 (ready). Real-time commands (servoL 24, servoJ 11, speedL 10, ...) are processed every cycle and
   answered with 1 at once. A moveL path is a new script whose ``movel(p[...],a=,v=,r=)`` lines the script runs
   on command 45.

This module emulates that script's main loop (:class:`ControlScript`, one step per controller tick), the
dashboard (:class:`Dashboard`), and the script interface on ports 30001-30003 (only whole programs, ``def ...():``
to a closing ``end``; a program that is not ur_rtde's runs as a no-op). The arm itself is
:class:`drivers.sim.ur_arm.CommandedArm`. What it does not emulate: ``docs/motion.md``.
"""

from __future__ import annotations

import logging
import re
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.sim.ur_arm import ArmLimits, CommandedArm, matrix_of_rotvec

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

DASHBOARD_PORT = 29999
SCRIPT_PORTS = (30001, 30002, 30003)

# runtime_state values (RTDE guide)
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
# the control script's answers in output_int_register_0 (ur_rtde: UR_CONTROLLER_RDY_FOR_CMD / _DONE_WITH_CMD)
READY_FOR_CMD = 1
DONE_WITH_CMD = 2
# safety_mode / safety_status values and safety_status_bits bits (RTDE guide)
SAFETY_NORMAL = 1
SAFETY_PROTECTIVE_STOP = 3
SAFETY_ROBOT_EMERGENCY_STOP = 7
BIT_NORMAL_MODE = 0
BIT_PROTECTIVE_STOPPED = 2
BIT_EMERGENCY_STOPPED = 7
BIT_STOPPED_DUE_TO_SAFETY = 10

# command numbers of ur_rtde's control script
CMD_MOVEJ_IK, CMD_MOVEL, CMD_SPEEDL, CMD_SERVOJ = 2, 3, 10, 11
CMD_SPEED_STOP, CMD_SERVO_STOP, CMD_SERVOL = 15, 16, 24
CMD_PROTECTIVE_STOP, CMD_STOPL, CMD_STOPJ, CMD_MOVE_PATH, CMD_STOP_SCRIPT = 31, 33, 34, 45, 255
#: processed every cycle and answered "ready" at once (the script's main loop)
REALTIME_CMDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58})

_MOVEL_LINE = re.compile(
    r"^\s*movel\(p\[([^\]]*)\]\s*,\s*a\s*=\s*([-+0-9.eE]+)\s*,\s*v\s*=\s*([-+0-9.eE]+)\s*,\s*r\s*=\s*([-+0-9.eE]+)\s*\)",
    re.MULTILINE,
)
_REG_OFFSET = re.compile(r"reg_offset_int\s*=\s*# int register offset\n(\d+)")


@dataclass(frozen=True)
class ObeyConfig:
    """How the fake controller obeys (picklable).

    ``remote_control``: the dashboard's answer to ``is in remote control`` (False: ur_rtde refuses to connect).
    ``polyscope``: the version the dashboard reports. ``joints_factory`` (``"module:function"`` called with
    ``joints_args``): returns the IK ``joints_of`` of :class:`~drivers.sim.ur_arm.CommandedArm` (``None``: joints
    are zeros). ``pose_ring``: name of the :class:`~drivers.sim.pose_ring.PoseRing` the actual pose is published
    in (for the camera twin). Faults placed in the motion: ``disconnect_after_commands`` closes every connection
    once the script has processed that many commands (once), ``emergency_stop_after_commands`` is an emergency stop
    then.
    """

    limits: ArmLimits = field(default_factory=ArmLimits)
    remote_control: bool = True
    polyscope: str = "5.11.1.108318"
    serial_number: str = "20235500042"
    robot_model: str = "UR5"
    joints_factory: str | None = None
    joints_args: dict[str, Any] = field(default_factory=dict)
    pose_ring: str | None = None
    disconnect_after_commands: int | None = None
    emergency_stop_after_commands: int | None = None
    dashboard_port: int = DASHBOARD_PORT
    script_ports: tuple[int, ...] = SCRIPT_PORTS


def pose_from_ur(values: Any) -> FloatArray:
    """``(4, 4)`` of UR's ``[x, y, z, rx, ry, rz]``."""
    v = np.asarray(values, dtype=np.float64).reshape(6)
    out = np.eye(4)
    out[:3, :3] = matrix_of_rotvec(v[3:])
    out[:3, 3] = v[:3]
    return out


def _input_slot(name: str) -> tuple[str, int]:
    """``("int", n)`` / ``("double", n)`` of ``input_int_register_n`` / ``input_double_register_n``; else
    ``("", 0)``."""
    if name.startswith("input_int_register_"):
        return "int", int(name.rsplit("_", 1)[1])
    if name.startswith("input_double_register_"):
        return "double", int(name.rsplit("_", 1)[1])
    return "", 0


class _LineClient:
    def __init__(self, sock: socket.socket, peer: tuple[str, int], kind: str) -> None:
        self.sock = sock
        self.peer = peer
        self.kind = kind
        self.inbox = bytearray()


class ControlScript:
    """ur_rtde's control script as the controller runs it (module docstring), over a :class:`CommandedArm`."""

    def __init__(self, arm: CommandedArm) -> None:
        self.arm = arm
        self.runtime_state = RUNTIME_STOPPED
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.in_int: dict[int, int] = {}
        self.in_double: dict[int, float] = {}
        self.offset = 0
        self.path: list[tuple[FloatArray, float, float, float]] = []
        self.executing = False
        self.blocked_on: int | None = None  # a command that blocks the script until the arm is done
        self.unknown: set[int] = set()
        self.commands = 0
        self._input_slots: dict[tuple[str, ...], tuple[tuple[str, int], ...]] = {}

    @property
    def playing(self) -> bool:
        return self.runtime_state == RUNTIME_PLAYING

    def load(self, program: str) -> bool:
        """Run ``program`` (a whole ``def ...(): ... end``); False when the safety state forbids it."""
        if self.arm.protective_stop is not None or self.arm.emergency_stop:
            logger.warning("program refused: the robot is %s", "emergency stopped" if self.arm.emergency_stop else
                           "protective stopped (unlock it on the dashboard first)")  # fmt: skip
            return False
        self.executing = False
        self.blocked_on = None
        if "def rtde_control" not in program:
            logger.info("ran a program that is not ur_rtde's control script (%d bytes): no motion", len(program))
            self.runtime_state = RUNTIME_STOPPED
            return True
        match = _REG_OFFSET.search(program)
        self.offset = int(match.group(1)) if match else 0
        self.path = [
            (pose_from_ur([float(x) for x in m.group(1).split(",")]), float(m.group(3)), float(m.group(2)),
             float(m.group(4)))
            for m in _MOVEL_LINE.finditer(program)
        ]  # fmt: skip
        self.runtime_state = RUNTIME_PLAYING
        self.out_int[self.offset] = READY_FOR_CMD
        logger.info("control script running (register offset %d, %d path waypoints)", self.offset, len(self.path))
        return True

    def stop_program(self, why: str) -> None:
        if self.playing:
            logger.info("control script stopped: %s", why)
        self.runtime_state = RUNTIME_STOPPED
        self.blocked_on = None
        self.executing = False
        if not self.arm.at_rest and self.arm.protective_stop is None and not self.arm.emergency_stop:
            self.arm.stop(self.arm.limits.protective_decel_m_s2)

    def set_inputs(self, names: tuple[str, ...], values: tuple[Any, ...]) -> None:
        slots = self._input_slots.get(names)
        if slots is None:  # an input recipe's names, parsed once (a servo command comes 500 times a second)
            slots = self._input_slots[names] = tuple(_input_slot(name) for name in names)
        for (kind, i), value in zip(slots, values, strict=True):
            if kind == "int":
                self.in_int[i] = int(value)
            elif kind == "double":
                self.in_double[i] = float(value)

    def _d(self, i: int) -> float:
        return self.in_double.get(self.offset + i, 0.0)

    def _i(self, i: int) -> int:
        return self.in_int.get(self.offset + i, 0)

    def _pose_arg(self) -> FloatArray:
        return pose_from_ur([self._d(i) for i in range(6)])

    def step(self) -> None:
        """One pass of the script's main loop (before the arm's step of this tick)."""
        if not self.playing:
            return
        if self.arm.protective_stop is not None or self.arm.emergency_stop:
            self.stop_program("protective stop" if self.arm.protective_stop is not None else "emergency stop")
            return
        reg = self.offset
        if self.blocked_on is not None:
            if self.arm.busy:
                return
            self.blocked_on = None
            self.out_int[reg] = DONE_WITH_CMD
            return
        cmd = self._i(0)
        if cmd in REALTIME_CMDS:
            self._process(cmd)
            self.out_int[reg] = READY_FOR_CMD
        elif cmd == 0:
            self.executing = False
            self.out_int[reg] = READY_FOR_CMD
        elif not self.executing:
            self.executing = True
            if self._process(cmd) and self.blocked_on is None and self.playing:
                self.out_int[reg] = DONE_WITH_CMD

    def _process(self, cmd: int) -> bool:
        """Do ``cmd``; False for the stop-script command (the script ends)."""
        self.commands += 1
        arm = self.arm
        if cmd == CMD_SERVOL:
            arm.servo(self._pose_arg(), self._d(9))
        elif cmd == CMD_SPEEDL:
            arm.speed(np.array([self._d(i) for i in range(6)]), self._d(6), self._d(7))
        elif cmd in (CMD_MOVEL, CMD_MOVEJ_IK):
            arm.move([(self._pose_arg(), self._d(6), self._d(7), 0.0)])
            self.blocked_on = None if self._i(1) == 1 else cmd
        elif cmd == CMD_MOVE_PATH:
            arm.move(self.path)
            self.blocked_on = None if self._i(1) == 1 else cmd
        elif cmd in (CMD_SPEED_STOP, CMD_SERVO_STOP):
            arm.stop(self._d(0))
            self.blocked_on = cmd
        elif cmd in (CMD_STOPL, CMD_STOPJ):
            arm.stop(self._d(0))
            self.blocked_on = None if self._i(1) == 1 else cmd
        elif cmd == CMD_PROTECTIVE_STOP:
            arm.trigger_protective_stop("protective stop requested by the client")
        elif cmd == CMD_STOP_SCRIPT:
            self.stop_program("the client stopped the script")
            return False
        elif cmd not in self.unknown:
            self.unknown.add(cmd)
            logger.warning("control script command %d is not emulated by the twin; answered done", cmd)
        return True


#: dashboard requests answered with a fixed line
_FIXED_REPLIES = {
    "robotmode": "Robotmode: RUNNING",
    "pause": "Failed to execute: pause",
    "play": "Failed to execute: play",
    "close safety popup": "closing safety popup",
    "close popup": "closing popup",
    "power on": "Powering on",
    "power off": "Powering off",
    "brake release": "Brake releasing",
}


class Dashboard:
    """The dashboard server's answers (one line each) to what ur_rtde asks, from the script's and arm's state."""

    def __init__(self, config: ObeyConfig, script: ControlScript) -> None:
        self.config = config
        self.script = script

    def _safety(self, name: str) -> str:
        arm = self.script.arm
        state = "NORMAL"
        if arm.emergency_stop:
            state = "ROBOT_EMERGENCY_STOP"
        elif arm.protective_stop is not None:
            state = "PROTECTIVE_STOP"
        return f"{name}: {state}"

    def _stop(self) -> str:
        self.script.stop_program("dashboard stop")
        return "Stopped"

    def _unlock(self) -> str:
        if self.script.arm.unlock_protective_stop():
            return "Protective stop releasing"
        return "Cannot unlock protective stop: the robot is still moving"

    def answer(self, line: str) -> tuple[str, bool]:
        """``(reply, close)`` for one request line."""
        cmd = line.strip()
        low = cmd.lower()
        if low == "quit":
            return "Disconnected", True
        if low in _FIXED_REPLIES:
            return _FIXED_REPLIES[low], False
        playing = self.script.playing
        answers = {
            "polyscopeversion": lambda: f"URSoftware {self.config.polyscope} (Jul 02 2021)",
            "get serial number": lambda: self.config.serial_number,
            "is in remote control": lambda: "true" if self.config.remote_control else "false",
            "get robot model": lambda: self.config.robot_model,
            "safetystatus": lambda: self._safety("Safetystatus"),
            "safetymode": lambda: self._safety("Safetymode"),
            "running": lambda: f"Program running: {'true' if playing else 'false'}",
            "programstate": lambda: "PLAYING rtde_control" if playing else "STOPPED <unnamed>",
            "stop": self._stop,
            "unlock protective stop": self._unlock,
        }
        reply = answers.get(low)
        return (reply() if reply is not None else f"could not understand: '{cmd}'"), False


class Obedience:
    """The sockets and state of an obeying controller, driven by the fake controller's select loop.

    ``start_pose`` (4, 4) is where the arm stands at start; :meth:`tick` steps script and arm once per controller
    period and publishes the pose.
    """

    def __init__(self, config: ObeyConfig, address: str, start_pose: FloatArray, period_s: float) -> None:
        from drivers.process import import_function
        from drivers.sim.pose_ring import PoseRing

        self.config = config
        self.period_s = period_s
        joints_of = None
        if config.joints_factory is not None:
            joints_of = import_function(config.joints_factory)(**config.joints_args)
        self.arm = CommandedArm(start_pose, config.limits, joints_of)
        self.script = ControlScript(self.arm)
        self.dashboard = Dashboard(config, self.script)
        self.ring = PoseRing.attach(config.pose_ring) if config.pose_ring else None
        self.listeners: list[tuple[socket.socket, str]] = []
        try:
            for port, kind in [(config.dashboard_port, "dashboard"), *((p, "script") for p in config.script_ports)]:
                sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self.listeners.append((sock, kind))
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((address, port))
                sock.listen(4)
                sock.setblocking(False)
        except OSError:
            self.close()
            raise
        self.clients: dict[int, _LineClient] = {}
        self.stats = {"protective_stops": 0, "scripts": 0, "dashboard_requests": 0}
        self._was_stopped = False
        self._faulted: dict[str, bool] = {}
        #: set once by a disconnect fault; the controller closes every connection and clears it
        self.wants_disconnect = False

    def sockets(self) -> list[socket.socket]:
        return [s for s, _ in self.listeners] + [c.sock for c in self.clients.values()]

    def owns(self, sock: socket.socket) -> bool:
        return any(sock is s for s, _ in self.listeners) or sock.fileno() in self.clients

    def on_readable(self, sock: socket.socket) -> None:
        for listener, kind in self.listeners:
            if sock is listener:
                self._accept(listener, kind)
                return
        client = self.clients.get(sock.fileno())
        if client is None:
            return
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        client.inbox += data
        if client.kind == "dashboard":
            self._dashboard_lines(client)
        else:
            self._script_text(client)

    def _accept(self, listener: socket.socket, kind: str) -> None:
        try:
            sock, peer = listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(True)  # replies are a line; a blocking send of a few bytes never waits on loopback
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.clients[sock.fileno()] = _LineClient(sock, peer, kind)
        logger.info("%s client %s:%d connected", kind, *peer)
        if kind == "dashboard":
            self._send(self.clients[sock.fileno()], "Connected: Universal Robots Dashboard Server")

    def _send(self, client: _LineClient, line: str) -> None:
        try:
            client.sock.sendall((line + "\n").encode())
        except OSError:
            self._drop(client)

    def _drop(self, client: _LineClient) -> None:
        self.clients.pop(client.sock.fileno(), None)
        client.sock.close()

    def _dashboard_lines(self, client: _LineClient) -> None:
        while b"\n" in client.inbox:
            raw, _, rest = bytes(client.inbox).partition(b"\n")
            client.inbox = bytearray(rest)
            self.stats["dashboard_requests"] += 1
            reply, close = self.dashboard.answer(raw.decode("utf-8", errors="replace"))
            logger.debug("dashboard %r -> %r", raw, reply)
            self._send(client, reply)
            if close:
                self._drop(client)
                return

    def _script_text(self, client: _LineClient) -> None:
        text = client.inbox.decode("utf-8", errors="replace")
        # a whole program: "def name():" ... a closing "end" at the start of a line (inner blocks are indented)
        match = re.search(r"^def \w+\(\):.*?^end[ \t]*$", text, re.MULTILINE | re.DOTALL)
        if match is None:
            return
        client.inbox = bytearray(text[match.end() :].encode())
        self.stats["scripts"] += 1
        self.script.load(match.group(0))

    def drop_clients(self) -> None:
        """Close the dashboard and script connections (a disconnect fault)."""
        for client in list(self.clients.values()):
            self._drop(client)

    def on_inputs(self, names: tuple[str, ...], values: tuple[Any, ...]) -> None:
        """An RTDE data package of an input recipe."""
        self.script.set_inputs(names, values)

    def on_rtde_client_lost(self) -> None:
        """The control client's RTDE connection is gone: the script's watchdog of a real set-up would stop the
        robot; the twin stops the script and the arm."""
        self.script.stop_program("the RTDE connection of the control client was lost")

    def trigger_emergency_stop(self) -> None:
        logger.warning("emergency stop")
        self.arm.trigger_emergency_stop()

    def tick(self, host_ns: int) -> tuple[FloatArray, FloatArray]:
        """Step the script and the arm by one period; publish the pose; return the pose ``(4, 4)`` and q ``(6,)``."""
        self.script.step()
        n = self.script.commands
        if self.config.emergency_stop_after_commands is not None and n >= self.config.emergency_stop_after_commands:
            if not self.arm.emergency_stop and not self._faulted.get("estop"):
                self._faulted["estop"] = True
                self.trigger_emergency_stop()
        if self.config.disconnect_after_commands is not None and n >= self.config.disconnect_after_commands:
            if not self._faulted.get("disconnect"):
                self._faulted["disconnect"] = True
                self.wants_disconnect = True
        self.arm.step(self.period_s)
        stopped = self.arm.protective_stop is not None
        if stopped and not self._was_stopped:
            self.stats["protective_stops"] += 1
        self._was_stopped = stopped
        pose = self.arm.pose()
        if self.ring is not None:
            self.ring.write(host_ns, pose)
        return pose, self.arm.q

    def value(self, name: str) -> Any:
        """The output variable ``name`` the script and arm determine, or ``None`` for the controller's default."""
        getter = self.getter(name)
        return None if getter is None else getter()

    def getter(self, name: str) -> Callable[[], Any] | None:
        """A function of no arguments giving the output variable ``name`` as the script and arm determine it at the
        time of the call (:meth:`value`), or ``None`` for the controller's default; looked up once per recipe, called
        at each tick."""
        if name == "runtime_state":
            return lambda: self.script.runtime_state
        if name == "robot_status_bits":
            return lambda: 0b0001 | (0b0010 if self.script.playing else 0)
        if name in ("safety_mode", "safety_status"):
            return self._safety_mode
        if name == "safety_status_bits":
            return self._safety_status_bits
        if name in ("actual_TCP_speed", "target_TCP_speed"):
            return lambda: tuple(self.arm.tcp_speed())
        if name in ("actual_qd", "target_qd"):
            return lambda: tuple(self.arm.qd)
        if name.startswith("output_int_register_"):
            i = int(name.rsplit("_", 1)[1])
            return lambda: self.script.out_int[i]
        if name.startswith("output_double_register_"):
            i = int(name.rsplit("_", 1)[1])
            return lambda: self.script.out_double[i]
        return None

    def _safety_mode(self) -> int:
        arm = self.arm
        if arm.emergency_stop:
            return SAFETY_ROBOT_EMERGENCY_STOP
        return SAFETY_PROTECTIVE_STOP if arm.protective_stop is not None else SAFETY_NORMAL

    def _safety_status_bits(self) -> int:
        arm = self.arm
        if arm.emergency_stop:
            return (1 << BIT_EMERGENCY_STOPPED) | (1 << BIT_STOPPED_DUE_TO_SAFETY)
        if arm.protective_stop is not None:
            return (1 << BIT_PROTECTIVE_STOPPED) | (1 << BIT_STOPPED_DUE_TO_SAFETY)
        return 1 << BIT_NORMAL_MODE

    def close(self) -> None:
        for client in list(self.clients.values()):
            self._drop(client)
        for sock, _ in self.listeners:
            sock.close()
        self.listeners = []
        if self.ring is not None:
            self.ring.close()
            self.ring = None
