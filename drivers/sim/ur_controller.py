"""A fake Universal Robots controller serving RTDE protocol v2 on loopback, run in its own process.

The real ``ur_rtde`` client connects to it as to a robot: protocol negotiation, controller version, output
recipe, start, then data packages at the requested rate. It must run in another process: the client's
constructor holds the GIL while it waits for the first data package, so a server thread in the same process
would never run.

Motion comes from a ``world_factory`` (``"module:function"``) imported and called in the child process with
``world_args`` (:func:`drivers.sim.world.load_world`); it returns ``pose_at`` or ``(pose_at, joints_at)`` on the
contract of :mod:`drivers.sim.world`: ``pose_at(t_ns) -> (N, 4, 4)``, ``base_T_flange`` at host-clock instants
``t_ns : (N,) int64``, evaluated for chunks of ticks at a time and sent as UR reports the TCP pose,
``[x, y, z, rx, ry, rz]`` (metres, rotation vector in rad); ``joints_at(t_ns) -> (N, 6)`` joint positions (rad),
zeros when not given.

Controller clock: tick ``k`` is sent at ``monotonic_start + k / frequency_hz`` (sleep until the deadline, no
accumulated drift) and carries ``timestamp = timestamp_origin_s + k / frequency_hz`` (float64 seconds since
"controller start", like the real one). Its pose is ``pose_at(start_host_ns + k / frequency_hz - latency_s)``:
the pose is ``latency_s`` old when sent. :meth:`FakeURController.host_ns_of` inverts this for tests. After a
scheduling hiccup the loop catches up at half-period spacing rather than in a burst (ur_rtde keeps only the
newest of back-to-back packages); more than 10 ticks behind, the ticks due are sent at once, as a burst: the real
controller is a hard real-time machine that sent them on time, and a host that was late receives them late and
bunched, from its socket buffer. Only more than a second behind (a suspended process) are the missed ticks skipped
and counted (``skipped_ticks``), never sent late.
After :meth:`FakeURController.stop`, ``stats`` holds the child's counters (ticks, packages, connections,
lateness, CPU time).

Faults (:class:`Stall`, :class:`Disconnect`) are placed on the controller clock in seconds since start (not
including ``timestamp_origin_s``), each fires once. Clients requesting a rate below ``frequency_hz`` get every
``round(frequency_hz / rate)``-th tick, like the real controller. Speeds, currents and forces are zero.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing.connection
import os
import select
import socket
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.units import NS_PER_S
from drivers.errors import DriverError
from drivers.process import PARENT_CHECK_S, ChildHandle, ChildProcess, parent_alive, send_error, send_last, start_child
from drivers.sim import UR_PORTS, check_loopback, free_loopback_address
from drivers.sim import rtde_protocol as rp
from drivers.sim.ur_obey import Obedience, ObeyConfig
from drivers.sim.world import STATIC_WORLD, load_world, poses_at, ur_pose_from_poses

logger = logging.getLogger(__name__)

RTDE_PORT = 30004

# Constant values of the status variables a client may ask for (a powered robot, normal safety, no program).
_STATUS_VALUES: dict[str, Any] = {
    "robot_mode": 7,  # RUNNING
    "safety_mode": 1,  # NORMAL
    "safety_status": 1,
    "runtime_state": 1,  # STOPPED
    "robot_status_bits": 0b0001,  # power on
    "safety_status_bits": 0b0001,  # normal mode
    "joint_mode": (253,) * 6,  # JOINT_RUNNING
    "speed_scaling": 1.0,
    "target_speed_fraction": 1.0,
    "actual_main_voltage": 48.0,
    "actual_robot_voltage": 48.0,
    "joint_temperatures": (30.0,) * 6,
}
_POSE_VARIABLES = ("actual_TCP_pose", "target_TCP_pose")
_JOINT_VARIABLES = ("actual_q", "target_q")


@dataclass(frozen=True)
class Stall:
    """Send no data packages for ticks in ``[at_s, at_s + duration_s)`` (controller seconds since start)."""

    at_s: float
    duration_s: float


@dataclass(frozen=True)
class Disconnect:
    """Close every client socket at the first tick at or after ``at_s``; new connections are accepted after."""

    at_s: float


@dataclass(frozen=True)
class EmergencyStop:
    """An emergency stop at ``at_s`` (controller seconds since start) of an obeying controller."""

    at_s: float


Fault = Stall | Disconnect | EmergencyStop


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the child process needs (picklable)."""

    address: str
    port: int = RTDE_PORT
    frequency_hz: float = 500.0
    world_factory: str = STATIC_WORLD
    world_args: dict[str, Any] = field(default_factory=dict)
    faults: tuple[Fault, ...] = ()
    timestamp_origin_s: float = 0.0
    latency_s: float = 0.0
    version: rp.ControllerVersion | None = None  # default: 5.11 at 500 Hz (e-Series), 3.15 below (CB3)
    log_level: int = logging.WARNING  # of the child process (stderr)
    parent_pid: int | None = None  # die with this process (see die_with_parent); None: outlive it
    rt_priority: int = 0  # SCHED_FIFO priority of the process (a real controller is hard real-time); 0: off
    obey: ObeyConfig | None = None  # obey ur_rtde's RTDEControlInterface (drivers.sim.ur_obey); None: play the world

    def controller_version(self) -> rp.ControllerVersion:
        if self.version is not None:
            return self.version
        return rp.ControllerVersion(5, 11, 0, 0) if self.frequency_hz > 125.0 else rp.ControllerVersion(3, 15, 0, 0)


# -- the server (runs in the child process) ----------------------------------------------------------------
class _Outputs:
    """The data package of one output recipe, assembled at each tick as :meth:`drivers.sim.rtde_protocol.Recipe.pack`
    would from one value per variable: the constants laid out once in the package's flat list of numbers, the
    live values (timestamp, pose, joints, the obeying controller's state) written into their slots."""

    def __init__(self, recipe: rp.Recipe, sources: Sequence[Any]) -> None:
        self.recipe = recipe
        self._flat: list[Any] = [recipe.size, int(rp.PackageType.DATA_PACKAGE), recipe.recipe_id]
        self._timestamp: list[int] = []
        self._vectors: list[tuple[int, int, str]] = []  # slot, length, "pose" / "q"
        self._getters: list[tuple[int, int, Any]] = []  # slot, length, function
        for name, rtype, source in zip(recipe.names, recipe.types, sources, strict=True):
            n = rp.TYPE_LENGTHS[rtype]
            slot = len(self._flat)
            if isinstance(source, str):
                if source == "timestamp":
                    self._timestamp.append(slot)
                else:
                    self._vectors.append((slot, n, source))
                self._flat.extend([0.0] * n)
            elif callable(source):
                self._getters.append((slot, n, source))
                self._flat.extend([0] * n)
            else:
                self._flat.extend([source] if n == 1 else list(source))
            if len(self._flat) != slot + n:
                raise rp.RTDEProtocolError(f"RTDE variable {name} needs {n} values, got {len(self._flat) - slot}")
        self._struct = struct.Struct(">HBB" + "".join(rp.TYPE_FORMATS[t] for t in recipe.types))

    def pack(self, timestamp: float, pose: NDArray[np.float64], q: NDArray[np.float64]) -> bytes:
        """The whole DATA_PACKAGE of this tick (the bytes ``recipe.pack`` gives for the same values)."""
        flat = self._flat
        for slot in self._timestamp:
            flat[slot] = timestamp
        for slot, n, which in self._vectors:
            flat[slot : slot + n] = pose if which == "pose" else q
        for slot, n, getter in self._getters:
            if n == 1:
                flat[slot] = getter()
            else:
                flat[slot : slot + n] = getter()
        try:
            return self._struct.pack(*flat)
        except struct.error as exc:
            raise rp.RTDEProtocolError(f"RTDE recipe {self.recipe.recipe_id} cannot pack {flat[3:]!r}: {exc}") from None


class _Client:
    def __init__(self, sock: socket.socket, peer: tuple[str, int]) -> None:
        self.sock = sock
        self.peer = peer
        self.reader = rp.PackageReader()
        self.outbox = bytearray()
        self.recipe: rp.Recipe | None = None
        self.outputs: _Outputs | None = None  # how the recipe's data package is assembled at each tick
        self.divisor = 1
        self.started = False
        self.next_recipe_id = 1
        self.next_input_id = 1  # input recipes count on their own: ur_rtde sends commands with ids 1, 2, ...
        self.inputs: dict[int, rp.Recipe] = {}
        self.overruns = 0


class _Server:
    """Single-threaded select loop: control packages from any number of clients, data on a fixed tick."""

    #: a client whose unsent bytes exceed this has its newest data packages dropped (never partial ones)
    OUTBOX_LIMIT = 1 << 16
    #: fall further behind than this many ticks and the ticks due are sent at once (a burst)
    MAX_LAG_TICKS = 10
    #: fall further behind than this (process suspended) and the missed ticks are skipped
    MAX_CATCH_UP_S = 1.0
    #: ticks of poses evaluated per call of the vectorised ``pose_at``
    CHUNK = 64
    #: an obeying arm integrates at most this many missed ticks at once (a process suspended for longer jumps)
    MAX_CATCH_UP_TICKS = 5000

    def __init__(self, config: ControllerConfig, listener: socket.socket) -> None:
        self.config = config
        self.listener = listener
        self.version = config.controller_version()
        self.period_s = 1.0 / config.frequency_hz
        self.pose_at, self.joints_at = load_world(config.world_factory, config.world_args)
        self.clients: dict[int, _Client] = {}
        self.stalls = [
            (self._tick_of(f.at_s), self._tick_of(f.at_s + f.duration_s)) for f in config.faults if isinstance(f, Stall)
        ]
        self.disconnects = sorted(self._tick_of(f.at_s) for f in config.faults if isinstance(f, Disconnect))
        self.emergency_stops = sorted(self._tick_of(f.at_s) for f in config.faults if isinstance(f, EmergencyStop))
        self.stats = {"ticks": 0, "packages": 0, "connections": 0, "overruns": 0, "skipped_ticks": 0, "disconnects": 0}
        self.stats["burst_ticks"] = 0
        self.stats.update(late_max_us=0, late_over_half_period=0)
        self._chunk_start = 0
        self._chunk_pose = np.zeros((0, 6))
        self._chunk_q = np.zeros((0, 6))
        self.start_mono = time.monotonic()
        self.start_host_ns = time.time_ns()
        self.obedience: Obedience | None = None
        self.control_client: int | None = None  # the client that writes input registers
        self._obeyed_k = -1
        if config.obey is not None:
            start_pose = poses_at(self.pose_at, [self.start_host_ns])[0]
            self.obedience = Obedience(config.obey, config.address, start_pose, self.period_s)
            # the pose sent is latency_s old exactly, between two ticks when the latency is not a whole number of
            # them (the world's truth says latency_s: 4 ms is half a tick at 125 Hz)
            lag = config.latency_s * config.frequency_hz
            self._latency_ticks = math.floor(lag + 1e-9)
            self._latency_frac = lag - self._latency_ticks if lag - self._latency_ticks > 1e-9 else 0.0
            self._history = np.zeros((self._latency_ticks + 2, 6))
            self._history[:] = ur_pose_from_poses(start_pose[None])[0]
            self._q_history = np.zeros((self._latency_ticks + 2, 6))

    def _tick_of(self, t_s: float) -> int:
        return math.ceil(t_s * self.config.frequency_hz - 1e-6)

    def run(self, stop: Any) -> None:
        k = 0
        last_send = -math.inf
        parent_pid = self.config.parent_pid
        next_parent_check = -math.inf
        while not stop.is_set():
            nominal = self.start_mono + k * self.period_s
            # Catch up after a scheduling hiccup by sending at half-period spacing, never in a burst: the client
            # keeps only the newest of back-to-back packages, which a hard real-time controller never causes.
            deadline = max(nominal, last_send + 0.5 * self.period_s)
            now = time.monotonic()
            if now >= next_parent_check:
                next_parent_check = now + PARENT_CHECK_S
                if not parent_alive(parent_pid):
                    logger.warning("parent process %s is gone; stopping", parent_pid)
                    return
            if now >= deadline:
                if self.obedience is not None and now - nominal > self.period_s:
                    # late: read what the client sent meanwhile before stepping the arm through the late ticks, as
                    # a controller that is never late would have (a servoStop or a new target acts from the first
                    # of them, not after them); the deviation the lateness makes is granted, for the late ticks
                    self.obedience.arm.allow_following_lag(min(now - nominal, self.MAX_CATCH_UP_TICKS * self.period_s))
                    self._poll(0.0)
                lag = int((now - nominal) / self.period_s)
                if lag * self.period_s > self.MAX_CATCH_UP_S:
                    self.stats["skipped_ticks"] += lag
                    k += lag
                elif lag > self.MAX_LAG_TICKS:  # sent late, not lost: what a host late for a real controller sees
                    self.stats["burst_ticks"] += lag
                    for _ in range(lag):
                        self._tick(k)
                        k += 1
                late_us = round((now - nominal) * 1e6)
                self.stats["late_max_us"] = max(self.stats["late_max_us"], late_us)
                if late_us > 5e5 * self.period_s:
                    self.stats["late_over_half_period"] += 1
                    logger.debug("tick %d (t = %.3f s) sent %d us late", k, k * self.period_s, late_us)
                last_send = now
                self._tick(k)  # the allowance granted above is spent on the late ticks: granted once, not again
                k += 1
                if self.obedience is None:  # an obeying controller sends the arm's pose, not the world's
                    self._prepare(k)  # in the slack after a send, not at the next deadline
                continue
            self._poll(min(deadline - now, 0.05))

    def _poll(self, timeout_s: float) -> None:
        readable = [self.listener, *(c.sock for c in self.clients.values())]
        if self.obedience is not None:
            readable += self.obedience.sockets()
        writable = [c.sock for c in self.clients.values() if c.outbox]
        r, w, _ = select.select(readable, writable, [], max(timeout_s, 0.0))
        for sock in r:
            if sock is self.listener:
                self._accept()
            elif sock.fileno() in self.clients:
                self._receive(self.clients[sock.fileno()])
            elif self.obedience is not None and self.obedience.owns(sock):
                self.obedience.on_readable(sock)
        for sock in w:
            client = self.clients.get(sock.fileno())
            if client is not None:
                self._flush(client)

    def _accept(self) -> None:
        try:
            sock, peer = self.listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.clients[sock.fileno()] = _Client(sock, peer)
        self.stats["connections"] += 1
        logger.info("RTDE client %s:%d connected", *peer)

    def _drop(self, client: _Client, why: str) -> None:
        logger.info("RTDE client %s:%d closed: %s", *client.peer, why)
        fileno = client.sock.fileno()
        self.clients.pop(fileno, None)
        client.sock.close()
        if self.obedience is not None and fileno == self.control_client:
            self.control_client = None
            self.obedience.on_rtde_client_lost()

    def _receive(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, str(exc))
            return
        if not data:
            self._drop(client, "end of stream")
            return
        try:
            for package in client.reader.feed(data):
                self._handle(client, package)
        except rp.RTDEProtocolError as exc:
            logger.warning("RTDE client %s:%d sent malformed data: %s", *client.peer, exc)
            self._drop(client, "protocol error")

    def _reply(self, client: _Client, data: bytes) -> None:
        client.outbox += data
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.outbox)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, str(exc))
            return
        del client.outbox[:sent]

    def _handle(self, client: _Client, package: rp.Package) -> None:
        T = rp.PackageType
        ptype = package.type
        if ptype == T.REQUEST_PROTOCOL_VERSION:
            version = rp.decode_request_protocol_version(package.payload)
            self._reply(client, rp.encode_accepted(T.REQUEST_PROTOCOL_VERSION, version == rp.PROTOCOL_VERSION))
        elif ptype == T.GET_URCONTROL_VERSION:
            self._reply(client, rp.encode_controller_version(self.version))
        elif ptype == T.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(client, rp.decode_setup_outputs(package.payload))
        elif ptype == T.CONTROL_PACKAGE_SETUP_INPUTS:
            names = rp.decode_setup_inputs(package.payload)
            types = tuple(rp.input_variable_type(n) for n in names)
            ok = rp.NOT_FOUND not in types
            recipe_id = client.next_input_id if ok else 0
            if ok:
                client.inputs[recipe_id] = rp.Recipe(recipe_id, names, types)
            else:
                logger.warning("RTDE client %s:%d asked for unknown inputs %s", *client.peer, ",".join(names))
            client.next_input_id = client.next_input_id % 255 + 1  # keep the fixed numbering of ur_rtde
            self._reply(client, rp.encode_setup_reply(T.CONTROL_PACKAGE_SETUP_INPUTS, rp.SetupReply(recipe_id, types)))
        elif ptype == T.CONTROL_PACKAGE_START:
            client.started = client.recipe is not None
            self._reply(client, rp.encode_accepted(T.CONTROL_PACKAGE_START, client.started))
        elif ptype == T.CONTROL_PACKAGE_PAUSE:
            client.started = False
            self._reply(client, rp.encode_accepted(T.CONTROL_PACKAGE_PAUSE, True))
        elif ptype == T.TEXT_MESSAGE:
            msg = rp.decode_text_message(package.payload)
            logger.info("RTDE client text (%s, level %d): %s", msg.source, msg.level, msg.message)
        elif ptype == T.DATA_PACKAGE:
            self._inputs(client, package.payload)
        if logger.isEnabledFor(logging.DEBUG):  # 500 commands a second: not even the arguments unless logged
            logger.debug("RTDE client %s:%d sent %s %r", *client.peer, ptype.name, package.payload[:200])

    def _inputs(self, client: _Client, payload: bytes) -> None:
        """Input registers: the commands of an obeying controller, else accepted and ignored."""
        if self.obedience is None or not payload:
            return
        recipe = client.inputs.get(payload[0])
        if recipe is None:
            raise rp.RTDEProtocolError(f"RTDE data package for input recipe {payload[0]}, which was not set up")
        self.control_client = client.sock.fileno()
        self.obedience.on_inputs(recipe.names, recipe.unpack(payload))

    def _setup_outputs(self, client: _Client, request: rp.SetupOutputs) -> None:
        T = rp.PackageType
        types = tuple(rp.output_variable_type(n) for n in request.names)
        logger.info(
            "RTDE client %s:%d asks for %s at %.1f Hz", *client.peer, ",".join(request.names), request.frequency_hz
        )
        rate = self.config.frequency_hz
        if rp.NOT_FOUND in types or not 0 < request.frequency_hz <= rate:
            if rp.NOT_FOUND not in types:
                text = f"output frequency {request.frequency_hz} Hz outside (0, {rate}] Hz"
                self._reply(client, rp.encode_text_message(rp.TextMessage(text, "RTDE", 1)))
            self._reply(client, rp.encode_setup_reply(T.CONTROL_PACKAGE_SETUP_OUTPUTS, rp.SetupReply(0, types)))
            return
        client.recipe = rp.Recipe(client.next_recipe_id, request.names, types)
        sources = [self._value_source(n, t) for n, t in zip(request.names, types, strict=True)]
        client.outputs = _Outputs(client.recipe, sources)
        client.next_recipe_id = client.next_recipe_id % 255 + 1
        client.divisor = max(1, round(rate / request.frequency_hz))
        reply = rp.SetupReply(client.recipe.recipe_id, types)
        self._reply(client, rp.encode_setup_reply(T.CONTROL_PACKAGE_SETUP_OUTPUTS, reply))

    def _prepare(self, k: int) -> None:
        """Evaluate the motion for ticks ``k .. k + CHUNK - 1`` unless the current chunk covers ``k``."""
        if 0 <= k - self._chunk_start < len(self._chunk_pose):
            return
        ticks = np.arange(k, k + self.CHUNK, dtype=np.int64)
        host_ns = self.start_host_ns + np.rint(ticks * (NS_PER_S / self.config.frequency_hz)).astype(np.int64)
        host_ns -= round(self.config.latency_s * NS_PER_S)
        self._chunk_pose = ur_pose_from_poses(poses_at(self.pose_at, host_ns))
        q = np.zeros((self.CHUNK, 6)) if self.joints_at is None else self.joints_at(host_ns)
        self._chunk_q = np.asarray(q, dtype=np.float64).reshape(self.CHUNK, 6)
        self._chunk_start = k

    def _state(self, k: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self._prepare(k)
        i = k - self._chunk_start
        return self._chunk_pose[i], self._chunk_q[i]

    def _obey(self, k: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Step the obeying arm to tick ``k`` (every tick since the last, skipped ones too: the arm's time is the
        controller's); the pose and joints sent, ``latency_s`` old."""
        assert self.obedience is not None
        while self.emergency_stops and k >= self.emergency_stops[0]:
            self.emergency_stops.pop(0)
            self.obedience.trigger_emergency_stop()
        for kk in range(max(self._obeyed_k + 1, k - self.MAX_CATCH_UP_TICKS), k + 1):
            host_ns = self.start_host_ns + round(kk * NS_PER_S / self.config.frequency_hz)
            _, q = self.obedience.tick(host_ns)
            slot = kk % len(self._history)  # a ring: slot kk - latency is the pose sent now
            self._history[slot] = self.obedience.arm.ur_pose()
            self._q_history[slot] = q
        self._obeyed_k = k
        sent = (k - self._latency_ticks) % len(self._history)
        if self._latency_frac == 0.0:
            return self._history[sent], self._q_history[sent]
        older = (k - self._latency_ticks - 1) % len(self._history)
        return _between(self._history[sent], self._history[older], self._latency_frac), (
            (1.0 - self._latency_frac) * self._q_history[sent] + self._latency_frac * self._q_history[older]
        )

    def _tick(self, k: int) -> None:
        self.stats["ticks"] += 1
        obeyed = self._obey(k) if self.obedience is not None else None
        if self.obedience is not None and self.obedience.wants_disconnect:
            self.obedience.wants_disconnect = False
            self.stats["disconnects"] += 1
            for client in list(self.clients.values()):
                self._drop(client, f"disconnect fault at tick {k}")
            self.obedience.drop_clients()
        while self.disconnects and k >= self.disconnects[0]:
            self.disconnects.pop(0)
            self.stats["disconnects"] += 1
            for client in list(self.clients.values()):
                self._drop(client, f"disconnect fault at tick {k}")
            if self.obedience is not None:
                self.obedience.drop_clients()
        if any(a <= k < b for a, b in self.stalls):
            return
        streaming = [
            (c, c.recipe) for c in self.clients.values() if c.started and c.recipe is not None and k % c.divisor == 0
        ]
        if not streaming:
            return
        pose, q = obeyed if obeyed is not None else self._state(k)
        timestamp = self.config.timestamp_origin_s + k * self.period_s
        for client, _ in streaming:
            if len(client.outbox) > self.OUTBOX_LIMIT:
                client.overruns += 1
                self.stats["overruns"] += 1
                continue
            assert client.outputs is not None  # set with the recipe
            client.outbox += client.outputs.pack(timestamp, pose, q)
            self.stats["packages"] += 1
            self._flush(client)

    def _value_source(self, name: str, rtype: str) -> Any:
        """Where the output variable ``name`` comes from at each tick: ``"timestamp"``, ``"pose"``, ``"q"``, a
        function of no arguments (the obeying controller's state), or the constant value itself (a tuple for a
        vector): a status variable's fixed value, else zeros (speeds, currents, forces)."""
        if name == "timestamp":
            return "timestamp"
        if self.obedience is not None:
            getter = self.obedience.getter(name)
            if getter is not None:
                return getter
        if name in _POSE_VARIABLES:
            return "pose"
        if name in _JOINT_VARIABLES:
            return "q"
        if name in _STATUS_VALUES:
            return _STATUS_VALUES[name]
        n = rp.TYPE_LENGTHS[rtype]
        zero: Any = 0.0 if "D" in rtype else (False if rtype == "BOOL" else 0)
        return zero if n == 1 else (zero,) * n

    def close(self) -> None:
        for client in list(self.clients.values()):
            self._drop(client, "controller stopping")
        if self.obedience is not None:
            self.stats.update(self.obedience.stats)
            self.obedience.close()


def _serve(config: ControllerConfig, stop: Any, conn: multiprocessing.connection.Connection) -> None:
    """Child-process entry point: listen, report readiness (or the error) through ``conn``, serve until ``stop``."""
    start_child(config.log_level, "fake-ur", config.parent_pid, config.rt_priority, "fake UR controller")
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((config.address, config.port))
        listener.listen(8)
        listener.setblocking(False)
        server = _Server(config, listener)
    except Exception as exc:  # reported to the parent, which raises it as a project error
        listener.close()
        send_error(conn, exc)
        return
    port = listener.getsockname()[1]
    conn.send(("ready", {"start_host_ns": server.start_host_ns, "version": server.version, "port": port}))
    try:
        server.run(stop)
    finally:
        server.close()
        listener.close()
        send_last(conn, {**server.stats, "cpu_ms": round(time.process_time() * 1e3)})


# -- the parent-side handle -------------------------------------------------------------------------------
class FakeURController(ChildHandle):
    """Run the fake controller in a ``spawn`` process; a context manager (``stop`` twice is harmless).

    Parameters
    ----------
    address : IPv4 loopback address to listen on (e.g. ``"127.0.0.42"``); anything else is refused. Default: a
        free one drawn for this controller (:func:`~drivers.sim.free_loopback_address`), so two runs on one machine
        never meet; :attr:`address` says which.
    port : TCP port (the ur_rtde client always uses 30004; 0 picks a free one, :attr:`port` says which once
        started: for the stream client, which can be told a port).
    frequency_hz : controller rate: 500 (e-Series) or 125 (CB3); also chooses the reported controller version.
    world_factory, world_args : ``"module:function"`` and its keyword arguments, called in the child to get
        ``pose_at`` or ``(pose_at, joints_at)`` (see the module docstring).
    faults : :class:`Stall` / :class:`Disconnect` on the controller clock (seconds since start).
    timestamp_origin_s : controller ``timestamp`` at start (a robot booted this long ago).
    latency_s : age of the pose when it is sent.
    version : controller version to report (default 5.11 at >125 Hz, else 3.15).
    ready_timeout_s : how long :meth:`start` waits for the port to listen.
    die_with_parent : the controller process dies with the process that started it, even after ``kill -9``
        (:func:`die_with_parent`; call :meth:`start` from a thread that outlives the controller, e.g. the main
        thread). Default True.
    rt_priority : ``SCHED_FIFO`` priority of the controller process, 1..99 (0, the default: normal scheduling).
        The real controller is a hard real-time machine; on a loaded host the simulated one is late without it.
        Needs the privilege; without it the controller runs normally and logs a warning.
    obey : serve ur_rtde's ``RTDEControlInterface`` too (dashboard on 29999, script interface on 30001-30003,
        the control script's registers) and move as commanded from the world's pose at start
        (:mod:`drivers.sim.ur_obey`); ``None`` (default): the pose follows the world.
    """

    def __init__(
        self,
        address: str | None = None,
        port: int = RTDE_PORT,
        frequency_hz: float = 500.0,
        world_factory: str = STATIC_WORLD,
        world_args: dict[str, Any] | None = None,
        faults: Sequence[Fault] = (),
        timestamp_origin_s: float = 0.0,
        latency_s: float = 0.0,
        version: rp.ControllerVersion | None = None,
        ready_timeout_s: float = 20.0,
        log_level: int = logging.WARNING,
        die_with_parent: bool = True,
        rt_priority: int = 0,
        obey: ObeyConfig | None = None,
    ) -> None:
        super().__init__()
        if address is None:
            ports = UR_PORTS if obey is not None else ((port,) if port else ())
            address = free_loopback_address(tcp_ports=ports)
        check_loopback(address, "fake UR controller")
        if not 0 <= rt_priority <= 99:
            raise DriverError(f"fake UR controller rt_priority must be in 0..99, got {rt_priority}")
        if not 1.0 <= frequency_hz <= 1000.0:
            raise DriverError(f"fake UR controller frequency must be in [1, 1000] Hz, got {frequency_hz}")
        if latency_s < 0 or not math.isfinite(timestamp_origin_s):
            raise DriverError(f"need latency_s >= 0 and a finite origin, got {latency_s}, {timestamp_origin_s}")
        self.config = ControllerConfig(
            address, int(port), float(frequency_hz), world_factory, dict(world_args or {}), tuple(faults),
            float(timestamp_origin_s), float(latency_s), version, log_level, obey=obey,
        )  # fmt: skip
        self.ready_timeout_s = ready_timeout_s
        self.die_with_parent = bool(die_with_parent)
        self.rt_priority = int(rt_priority)
        self.start_host_ns: int | None = None

    @property
    def address(self) -> str:
        return self.config.address

    @property
    def port(self) -> int:
        return self.config.port

    def start(self) -> FakeURController:
        """Start the process and wait until it listens; raise :class:`DriverConnectionError` if it cannot."""
        if self._child is not None:
            return self
        config = dataclasses.replace(
            self.config, parent_pid=os.getpid() if self.die_with_parent else None, rt_priority=self.rt_priority
        )
        what = f"fake UR controller on {self.address}:{self.port}"
        detail = self._start_child(
            ChildProcess(_serve, (config,), f"fake-ur-{self.address}", what), self.ready_timeout_s
        )
        self.start_host_ns = int(detail["start_host_ns"])
        self.config = dataclasses.replace(self.config, port=int(detail["port"]))  # the port asked for, or 0's pick
        logger.info(
            "fake UR controller listening on %s:%d at %.0f Hz", self.address, self.port, self.config.frequency_hz
        )
        return self

    def host_ns_of(self, timestamp_s: float) -> int:
        """Host time (ns) whose pose the packet with controller ``timestamp_s`` carries (latency included)."""
        if self.start_host_ns is None:
            raise DriverError("fake UR controller is not started")
        k = round((timestamp_s - self.config.timestamp_origin_s) * self.config.frequency_hz)
        return (
            self.start_host_ns
            + round(k * NS_PER_S / self.config.frequency_hz)
            - round(self.config.latency_s * NS_PER_S)
        )

    def true_minus_device_ns(self) -> int:
        """Host time of a packet's pose minus its controller timestamp (ns), the same for every packet."""
        origin_s = self.config.timestamp_origin_s
        return self.host_ns_of(origin_s) - round(origin_s * NS_PER_S)

    def __enter__(self) -> FakeURController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _between(newer: NDArray[np.float64], older: NDArray[np.float64], frac: float) -> NDArray[np.float64]:
    """The UR pose ``[x, y, z, rx, ry, rz]`` ``frac`` of the way from ``newer`` back to ``older`` (adjacent ticks:
    position linear, rotation along the relative rotation; safe where the rotation vector flips near pi)."""
    from scipy.spatial.transform import Rotation

    r_new = Rotation.from_rotvec(newer[3:])
    step = (r_new.inv() * Rotation.from_rotvec(older[3:])).as_rotvec()
    out = np.empty(6)
    out[:3] = (1.0 - frac) * newer[:3] + frac * older[:3]
    out[3:] = (r_new * Rotation.from_rotvec(frac * step)).as_rotvec()
    return out
