"""The simulated twins of a configuration's devices, each serving the one simulated world (:mod:`.world`).

The world reaches each twin as ``pose_at(t_ns) -> (N, 4, 4)`` (the contract of :mod:`drivers.sim.world`): at
host-clock instants ``t_ns`` (int64 ns since the Unix epoch, the clock every sample is stamped with); the world's
time is seconds since ``world.epoch_ns`` on that clock, ``(t_ns - epoch_ns) / NS_PER_S``, integers subtracted
first. A hand twin in its own process builds it there from :data:`HAND_WORLD_FACTORY`.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import logging
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.motion.plan import MotionPlan
from calib.simulation import World
from common.units import NS_PER_S
from drivers.errors import DriverError
from drivers.sim.world import PoseAt
from station.config import DeviceConfig, StationConfig
from station.errors import ConfigError

log = logging.getLogger(__name__)

#: the ``world_factory`` of a hand twin in its own process (:func:`hand_pose_at`)
HAND_WORLD_FACTORY = f"{__name__}:hand_pose_at"

#: drivers that have a simulated twin here
SIM_HAND_DRIVERS = frozenset({"ur_rtde", "kuka_udp", "ndi_serial"})
SIM_EYE_DRIVERS = frozenset({"sim_camera"})
#: the simulated camera's options that come from [sim.eye] and [target], not from the device's options
SIM_CAMERA_RESERVED = frozenset(
    {"pose_at", "K", "D", "squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary"}
    | {"drift_ppm", "device_offset_s", "latency_s"}
)


def _sim_host(device: DeviceConfig, default: str, key: str = "host") -> str:
    """The device's ``key`` option, which must be a loopback IPv4 address in a simulated station."""
    host = str(device.options.get(key, default))
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ConfigError(
            f"device '{device.name}': a simulated device needs a loopback IP {key}, got {host!r}"
        ) from None
    if not ip.is_loopback or ip.version != 4:
        raise ConfigError(f"device '{device.name}': a simulated device needs a loopback {key} (127.x.x.x), got {host}")
    return host


def with_free_host(
    device: DeviceConfig, tcp_ports: tuple[int, ...] = (), udp_ports: tuple[int, ...] = ()
) -> DeviceConfig:
    """``device`` as configured when it names its ``host``; else with a free loopback address drawn for this run
    (:func:`~drivers.sim.free_loopback_address`), so two simulated stations on one machine never meet."""
    if "host" in device.options:
        return device
    from drivers.sim import free_loopback_address

    try:
        host = free_loopback_address(tcp_ports, udp_ports)
    except DriverError as exc:
        exc.within(f"device '{device.name}'")
        raise
    return dataclasses.replace(device, options={**device.options, "host": host})


def _kuka_peer_host(device: DeviceConfig) -> str:
    """The simulated KUKA controller's address: the ``peer_host`` option (loopback), else the driver's ``host``."""
    return _sim_host(device, _sim_host(device, "127.0.0.1"), "peer_host")


def _world_time_s(t_ns: NDArray[np.int64], origin_ns: int) -> NDArray[np.float64]:
    """Seconds since ``origin_ns`` of the host instants ``t_ns``, subtracted in integers (float seconds since 1970
    would lose sub-microsecond resolution)."""
    rel_ns: NDArray[np.int64] = np.atleast_1d(np.asarray(t_ns, dtype=np.int64)) - np.int64(origin_ns)
    return rel_ns / NS_PER_S


def base_T_flange_at(world: World) -> PoseAt:
    """``pose_at`` of the hand twins (robot controllers, tracker): ``world.base_T_flange`` ``(N, 4, 4)`` at host
    instants ``t_ns``; the world's time is seconds since ``world.epoch_ns`` on the host clock."""
    epoch_ns = int(world.epoch_ns)

    def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return world.base_T_flange(_world_time_s(t_ns, epoch_ns))

    return pose_at


class PlayStart:
    """When the simulated controller starts the plan it plays: one host instant (int64 ns) in shared memory, not
    yet set (:data:`NOT_YET`) until the station sets it once every stream delivers (:meth:`set`), so the recording
    sees the robot at rest first however long the devices took to start. :meth:`create` in the station's process,
    :meth:`attach` in a twin's process of its own (a forked one reads the creator's), :meth:`close` everywhere (the
    creator's unlinks the block)."""

    #: the plan has not started: the flange rests at its start
    NOT_YET = int(np.iinfo(np.int64).max)

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self._shm = shm
        self.owner = owner
        self._cell = np.ndarray((1,), dtype=np.int64, buffer=shm.buf)

    @classmethod
    def create(cls) -> PlayStart:
        start = cls(shared_memory.SharedMemory(create=True, size=8), owner=True)
        start._cell[0] = cls.NOT_YET
        return start

    @classmethod
    def attach(cls, name: str) -> PlayStart:
        try:
            shm = shared_memory.SharedMemory(name=name)
        except FileNotFoundError:
            raise DriverError(f"the played plan's start {name!r} does not exist (its station has gone)") from None
        # as drivers.sim.pose_ring: a spawn child shares its creator's resource tracker, which unlinks the block
        return cls(shm, owner=False)

    @property
    def name(self) -> str:
        return self._shm.name

    @property
    def start_ns(self) -> int:
        return int(self._cell[0])

    def set(self, start_ns: int) -> None:
        self._cell[0] = int(start_ns)

    def close(self) -> None:
        del self._cell  # the block's buffer must have no views left when it closes
        self._shm.close()
        if self.owner:
            self._shm.unlink()


@dataclass(frozen=True)
class PlayedPlan:
    """A plan the simulated controller plays (``station record --config sim_kuka --motion PLAN.json``), as a KUKA
    runs the plan's KRL program: the flange rests at the plan's start until ``start`` is set (host clock), follows
    the plan's poses from then on and rests at its end after. Every twin of the station sees that one motion."""

    plan: MotionPlan
    start: PlayStart

    @classmethod
    def create(cls, plan: MotionPlan) -> PlayedPlan:
        """The plan, not started yet."""
        return cls(plan, PlayStart.create())

    def flange_at(self) -> PoseAt:
        """``pose_at`` of the flange (``base_T_flange``, ``(N, 4, 4)``) at host instants ``t_ns``."""
        plan, start = self.plan, self.start

        def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
            # clamped to the plan: at rest outside it (and at its start while NOT_YET: seconds far below zero)
            return np.asarray(plan.pose_at(_world_time_s(t_ns, start.start_ns)))

        return pose_at

    def world_args(self) -> dict[str, Any]:
        """``played`` of :func:`hand_pose_at` (for a twin in its own process: pickled, the plan with it)."""
        return {"plan": self.plan, "start": self.start.name}

    def close(self) -> None:
        self.start.close()


def hand_pose_at(world_params: dict[str, Any], played: dict[str, Any] | None = None) -> PoseAt:
    """The ``world_factory`` of a hand twin in its own process (:data:`HAND_WORLD_FACTORY`):
    :func:`base_T_flange_at` of the world given as :meth:`World.to_params`, or the plan it plays
    (``played``: :meth:`PlayedPlan.world_args`)."""
    if played is not None:
        return PlayedPlan(played["plan"], PlayStart.attach(played["start"])).flange_at()
    return base_T_flange_at(World.from_params(world_params))


def eye_T_target_at(world: World, stamp_error_s: float = 0.0) -> PoseAt:
    """``pose_at`` of the camera twin: ``world.camera_T_target`` ``(N, 4, 4)`` at host instants ``t_ns``; the frame
    stamped ``t_ns`` was truly exposed ``stamp_error_s`` earlier (the error the calibration finds)."""
    origin_ns = int(world.epoch_ns) + round(stamp_error_s * NS_PER_S)

    def pose_at(t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        return world.camera_T_target(_world_time_s(t_ns, origin_ns))

    return pose_at


def _kuka_port(device: DeviceConfig) -> int:
    return int(device.options.get("port", 30200))


def _kuka_driver_options(device: DeviceConfig) -> dict[str, Any]:
    """The kuka_udp driver's options towards its twin: without a ``host`` (not drawn yet) loopback's first, which is
    checked here and replaced by the drawn one when the twin starts."""
    return {"host": _sim_host(device, "127.0.0.1"), "peer_host": _kuka_peer_host(device), "peer_port": None}


def _start_kuka(config: StationConfig, device: DeviceConfig, world: World, played: PlayedPlan | None = None) -> Any:
    assert config.sim is not None  # checked by the caller
    host = _sim_host(device, "127.0.0.1")
    port = _kuka_port(device)
    rate = device.nominal_rate_hz or 250.0
    world_args: dict[str, Any] = {"world_params": world.to_params()}
    if played is not None:
        world_args["played"] = played.world_args()
    options = {
        "target": (host, port),
        "bind": (_kuka_peer_host(device), 0),
        "world_factory": HAND_WORLD_FACTORY,
        "world_args": world_args,
        "period_s": 1.0 / rate,
        "clock_offset_s": config.sim.hand.clock_offset_s,
        "latency_s": config.sim.hand.latency_s,
    }
    # its own process, as the controller is its own machine: at 1 kHz a thread here would compete with the
    # driver for this interpreter
    twin = _start_process_twin("kuka_streamer", options, "simulated KUKA controller", config, device)
    log.info("simulated KUKA controller streaming the simulated world to %s:%d at %.0f Hz", host, port, rate)
    return twin


def _start_ndi(config: StationConfig, device: DeviceConfig, world: World) -> Any:
    assert config.sim is not None  # checked by the caller
    options = {
        "world_factory": HAND_WORLD_FACTORY,
        "world_args": {"world_params": world.to_params()},
        "rate_hz": float(device.options.get("rate_hz", 60.0)),
        "latency_s": config.sim.hand.latency_s,
    }
    # its own process, as the tracker is its own device; the driver opens the pseudo-terminal it serves
    return _start_process_twin("ndi_tracker", options, "simulated tracker", config, device)


def _start_process_twin(
    factory: str, options: dict[str, Any], name: str, config: StationConfig, device: DeviceConfig
) -> Any:
    """Start the twin ``drivers.sim.twin_process:<factory>`` in a process of its own, at the hand twin's priority."""
    from drivers.sim.twin_process import TwinProcess

    assert config.sim is not None  # checked by the caller
    twin = TwinProcess(
        f"drivers.sim.twin_process:{factory}", options, name=name, rt_priority=config.sim.hand.rt_priority
    )
    try:
        twin.start()
    except DriverError as exc:
        exc.within(f"device '{device.name}'")
        raise
    return twin


def _start_fake_ur(config: StationConfig, device: DeviceConfig, world: World, ring: Any = None) -> Any:
    from drivers.sim.ur_controller import RTDE_PORT, FakeURController
    from station.sim.commanded import START_WORLD_FACTORY

    assert config.sim is not None  # checked by the caller
    host = _sim_host(device, "127.0.0.1")
    if host == "127.0.0.1":
        raise ConfigError(
            f"device '{device.name}': the fake UR controller needs a loopback address other than 127.0.0.1 "
            f"(its port 30004 may be taken), e.g. 127.0.0.42, or none to draw a free one; got {host}"
        )
    frequency = float(device.options.get("frequency", 500.0))
    try:
        # The controller process dies with this one (FakeURController's die_with_parent): a recorder killed with
        # kill -9 cannot stop its twins, and the controller would keep serving and holding its address.
        controller = FakeURController(
            host,
            RTDE_PORT,
            frequency,
            world_factory=HAND_WORLD_FACTORY if ring is None else START_WORLD_FACTORY,
            world_args={"world_params": world.to_params()},
            latency_s=config.sim.hand.latency_s,
            timestamp_origin_s=config.sim.hand.clock_offset_s,
            die_with_parent=True,
            # the client's real-time priority, if asked for, also goes to the twin of the hard real-time controller
            rt_priority=int(device.options.get("rt_priority", 0)),
            # commanded motion: the controller obeys RTDEControlInterface and publishes its pose for the camera
            obey=None if ring is None else obey_config(config, ring.name),
        ).start()
    except DriverError as exc:
        exc.within(f"device '{device.name}': fake UR controller on {host} did not start")
        raise
    log.info("fake UR controller serving the simulated world on %s at %.0f Hz", host, frequency)
    return controller


def obey_config(config: StationConfig, ring_name: str | None) -> Any:
    """The obeying controller of a commanded simulated station: the arm of ``[motion] robot_model`` (its safety
    box: a cube of 1.1 times the arm's reach about the base), publishing its pose in the ring ``ring_name``."""
    from common import ur_kinematics as urk
    from drivers.sim.ur_arm import ArmLimits
    from drivers.sim.ur_obey import ObeyConfig

    model = config.motion.robot_model or "UR5e"
    half = 1.1 * urk.get_model(model).reach_m
    limits = ArmLimits(workspace_min_m=(-half, -half, -half), workspace_max_m=(half, half, half))
    return ObeyConfig(limits=limits, robot_model=model, pose_ring=ring_name)


def _sim_camera_options(
    config: StationConfig, device: DeviceConfig, world: World, ring: Any = None, played: PlayedPlan | None = None
) -> dict[str, Any]:
    assert config.sim is not None  # checked by the caller
    reserved = sorted(SIM_CAMERA_RESERVED & set(device.options))
    if reserved:
        raise ConfigError(
            f"{config.source}: device '{device.name}': set '{reserved[0]}' in [sim.eye] or [target], not in options"
        )
    eye = config.sim.eye
    target = config.target
    if target.type != "charuco":
        raise ConfigError(
            f"{config.source}: the simulated camera renders ChArUco boards only, [target] is {target.type}"
        )
    if ring is not None:
        pose_at = _commanded_eye(world, ring, eye)
    elif played is not None:
        from station.sim.commanded import eye_T_target_of_flange

        pose_at = eye_T_target_of_flange(world, played.flange_at(), eye.stamp_error_s)
    else:
        pose_at = eye_T_target_at(world, eye.stamp_error_s)
    options: dict[str, Any] = {
        "pose_at": pose_at,
        "latency_s": eye.latency_s,
        "drift_ppm": eye.drift_ppm,
        "device_offset_s": eye.clock_offset_s,
        "squares_x": target.squares_x,
        "squares_y": target.squares_y,
        "square_length_m": target.square_length_m,
        "marker_length_m": target.marker_length_m,
        "dictionary": target.dictionary,
        "seed": int(device.options.get("seed", config.sim.seed)),
        # Render in a worker process: rendering in a thread here competes for the GIL and a core with the
        # polling drivers (ur_rtde loses a packet whenever its poller is 2 ms late).
        "render_process": bool(device.options.get("render_process", True)),
    }
    if eye.K is not None:
        options["K"] = np.array(eye.K, dtype=np.float64)
    if eye.D is not None:
        options["D"] = np.array(eye.D, dtype=np.float64)
    return options


def _commanded_eye(world: World, ring: Any, eye: Any) -> PoseAt:
    from station.sim.commanded import eye_T_target_commanded

    return eye_T_target_commanded(world, ring, eye.stamp_error_s)


def sim_driver_options(
    config: StationConfig, device: DeviceConfig, world: World, ring: Any = None, played: PlayedPlan | None = None
) -> dict[str, Any]:
    """The driver options that point ``device`` at its twin (its loopback addresses, the rendered world; with
    ``ring``, a :class:`~drivers.sim.pose_ring.PoseRing`, the world the robot's commands drive; with ``played``,
    the plan the simulated controller plays).

    Raises :class:`ConfigError` for a device without a simulated twin.
    """
    if device.driver in SIM_HAND_DRIVERS and device.role == "hand":
        if device.driver == "kuka_udp":  # the simulated controller sends from its own loopback address
            return _kuka_driver_options(device)
        if device.driver == "ndi_serial":
            return {"port": "(the simulated tracker's pseudo-terminal)"}
        return {}
    if device.driver in SIM_EYE_DRIVERS and device.role == "eye":
        return _sim_camera_options(config, device, world, ring, played)
    raise ConfigError(
        f"{config.source}: device '{device.name}' ({device.driver}, {device.role}) has no simulated twin; "
        f"a [sim] station supports hand {sorted(SIM_HAND_DRIVERS)} and eye {sorted(SIM_EYE_DRIVERS)}"
    )


@dataclass(frozen=True)
class StartedTwin:
    """A running twin (``stop()`` ends it) and the driver options known only once it runs."""

    twin: Any
    driver_options: dict[str, Any]


def start_twin(
    config: StationConfig, device: DeviceConfig, world: World, ring: Any = None, played: PlayedPlan | None = None
) -> StartedTwin | None:
    """Start the twin a hand device talks to (in its own process); ``None`` for a device whose driver renders the
    world itself (the simulated camera).

    Raises :class:`~drivers.errors.DriverError` when the twin does not start.
    """
    if device.role != "hand":
        return None
    if device.driver == "ur_rtde":
        from drivers.sim import UR_PORTS
        from drivers.sim.ur_controller import RTDE_PORT

        # an obeying controller also serves the dashboard and script ports ur_rtde's control client connects to
        device = with_free_host(device, tcp_ports=UR_PORTS if ring is not None else (RTDE_PORT,))
        return StartedTwin(_start_fake_ur(config, device, world, ring), {"host": device.options["host"]})
    if device.driver == "kuka_udp":
        device = with_free_host(device, udp_ports=(_kuka_port(device),))
        return StartedTwin(_start_kuka(config, device, world, played), _kuka_driver_options(device))
    twin = _start_ndi(config, device, world)
    return StartedTwin(twin, {"port": str(twin.reach)})
