"""Building a station from a configuration: real drivers, or simulated twins fed by the one simulated world.

For a configuration with ``[sim]``, the hand device talks to its twin serving ``World.base_T_flange``: ``ur_rtde``
to a fake UR controller (its own process, real RTDE on the device's loopback address), ``kuka_udp`` to a simulated
controller (its own process) streaming datagrams from its loopback address (``peer_host``, default the driver's
``host``) to the driver's, ``ndi_serial`` to a simulated tracker (its own process) on a pseudo-terminal. The eye
device ``sim_camera`` renders the configured board from ``World.camera_T_target``. The world's epoch is the
station's start on the host clock, so world time ``t = (host_ns - epoch_ns) / 1e9``. With
``[station] setup = "eye-to-hand"`` the world is an eye-to-hand one: the camera twin stands still and the board
is rendered where the flange carries it (the same relative motion, :mod:`calib.simulation`).

Time errors of the twins and the ground-truth time offset (docs/recording_format.md has the derivation): the
fake controller sends, at host time ``t``, the pose true at ``t - hand.latency_s``; the driver maps the controller
clock onto the host clock, so hand stamps are ``true time + e_h`` with ``e_h = hand.latency_s`` (less the driver's
own ``latency_s`` option for ``kuka_udp`` / ``ndi_serial``, which subtract it). The camera
frame exposed at true time ``t`` is stamped ``t + e_e`` with ``e_e = eye.stamp_error_s``. Then an eye sample
stamped ``s`` was taken at true time ``s - e_e``, which the hand stream stamps ``s - e_e + e_h``:
``time_offset_s = e_h - e_e``.
"""

from __future__ import annotations

import ipaddress
import logging
import platform
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import Any

import numpy as np

from calib.setups import EYE_TO_HAND, frames
from calib.simulation import World, eye_to_hand_defaults
from drivers import registry
from drivers.base import Driver, host_time_ns
from drivers.errors import DriverError
from station import __version__
from station.capture.recorder import Intrinsics, StreamSpec
from station.config import DeviceConfig, StationConfig
from station.errors import ConfigError, StationError
from station.recording.topics import (
    FORMAT_VERSION,
    META_GROUND_TRUTH,
    META_STATION,
    META_TARGET,
    StreamTopics,
    default_namespace,
)
from station.sim.twins import HAND_WORLD_FACTORY, eye_T_target_at

log = logging.getLogger(__name__)

#: drivers that have a simulated twin here
SIM_HAND_DRIVERS = frozenset({"ur_rtde", "kuka_udp", "ndi_serial"})
#: hand drivers with a ``latency_s`` option (a known delay they subtract from their stamps)
_LATENCY_OPTION_DRIVERS = frozenset({"kuka_udp", "ndi_serial"})
SIM_EYE_DRIVERS = frozenset({"sim_camera"})
_SIM_CAMERA_RESERVED = frozenset(
    {"pose_at", "K", "D", "squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary"}
)
_SIM_CAMERA_RESERVED |= {"drift_ppm", "device_offset_s", "latency_s"}
_VERSIONED: tuple[str, ...] = ("numpy", "scipy", "opencv-contrib-python-headless", "mcap", "mcap-protobuf-support")
_VERSIONED += ("foxglove-schemas-protobuf", "protobuf", "ur-rtde")


def versions() -> dict[str, str]:
    """Versions of the station, Python and the packages a recording depends on."""
    out = {"station": __version__, "python": platform.python_version(), "format": str(FORMAT_VERSION)}
    for name in _VERSIONED:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def build_world(config: StationConfig, epoch_ns: int) -> World:
    """The simulated world of ``config`` (its ``[sim]`` seed), looking at the centre of the configured board."""
    if config.sim is None:
        raise ConfigError(f"{config.source}: no [sim] section")
    center = config.target.center_m
    setup = config.setup  # eye-to-hand: the camera twin stands still, the board rides on the flange
    if config.sim.random_world:
        return World.random(
            np.random.default_rng(config.sim.seed), epoch_ns=epoch_ns, target_center=center, setup=setup
        )
    if setup == EYE_TO_HAND:
        poses = eye_to_hand_defaults(center)
        return World(poses["hand_T_eye"], poses["base_T_target"], center, epoch_ns=epoch_ns, setup=setup)
    return World(epoch_ns=epoch_ns, target_center=center)


def hand_stamp_error_s(config: StationConfig) -> float:
    """``e_h``: how late the hand stamps are, the twin's latency less what the driver subtracts itself."""
    if config.sim is None:
        raise ConfigError(f"{config.source}: no [sim] section")
    hand = config.device("hand")
    known = float(hand.options.get("latency_s", 0.0)) if hand.driver in _LATENCY_OPTION_DRIVERS else 0.0
    return config.sim.hand.latency_s - known


def ground_truth(config: StationConfig, world: World) -> dict[str, Any]:
    """The ``ground_truth`` metadata: hand_T_eye, base_T_target and ``time_offset_s = e_h - e_e`` (module doc)."""
    if config.sim is None:
        raise ConfigError(f"{config.source}: no [sim] section")
    e_h = hand_stamp_error_s(config)
    e_e = config.sim.eye.stamp_error_s
    names = frames(world.setup)
    return {
        names.x_name: world.X.tolist(),
        names.y_name: world.target_pose.tolist(),
        "setup": world.setup,
        "time_offset_s": e_h - e_e,
        "hand_stamp_error_s": e_h,
        "eye_stamp_error_s": e_e,
        "convention": "an eye sample stamped t was taken at hand-stream time t + time_offset_s",
        "seed": config.sim.seed,
        "world": world.to_params(),
    }


@dataclass
class Station:
    """The devices of a configuration, ready to record, and the twins behind them; close it when done."""

    config: StationConfig
    streams: list[StreamSpec]
    metadata: dict[str, dict[str, Any]]
    world: World | None = None
    _twins: list[Any] = field(default_factory=list)

    @property
    def twins(self) -> tuple[Any, ...]:
        """The running simulated devices (fake controllers, trackers), in start order; empty once closed."""
        return tuple(self._twins)

    def close(self) -> None:
        """Stop the twins (drivers are closed by the recorder); harmless twice."""
        while self._twins:
            twin = self._twins.pop()
            try:
                twin.stop()
            except Exception as exc:  # stopping one twin must not keep the others running
                log.warning("stopping %s: %s", type(twin).__name__, exc)

    def __enter__(self) -> Station:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_station(config: StationConfig) -> Station:
    """Create the drivers of ``config`` (not opened) and start the twins of a simulated station.

    Raises
    ------
    ConfigError
        A driver is unavailable or refuses its options, or a device has no twin in a simulated station.
    StationError
        A twin did not start.
    """
    epoch_ns = host_time_ns()
    world = build_world(config, epoch_ns) if config.sim is not None else None
    station = Station(config, [], {}, world)
    try:
        for device in config.devices:
            driver = _create(config, device, world, station)
            station.streams.append(_stream_spec(device, driver))
    except BaseException:
        station.close()
        raise
    station.metadata = _metadata(config, world)
    if world is not None:
        station.metadata[META_GROUND_TRUTH].update(_hand_clock_truth(config, station))
    return station


def _metadata(config: StationConfig, world: World | None) -> dict[str, dict[str, Any]]:
    meta: dict[str, dict[str, Any]] = {
        META_TARGET: config.target.as_metadata(),
        META_STATION: {
            "name": config.name,
            "config_source": config.source,
            "config": config.raw,
            "versions": versions(),
            "format_version": FORMAT_VERSION,
            "simulated": world is not None,
            "setup": config.setup,
        },
    }
    if world is not None:
        meta[META_GROUND_TRUTH] = ground_truth(config, world)
    return meta


def _hand_clock_truth(config: StationConfig, station: Station) -> dict[str, Any]:
    """``hand_true_minus_device_ns`` for a hand twin that knows it: a sample with device time ``d`` (ns) shows the
    world at host time ``d + hand_true_minus_device_ns``. The driver's clock mapping stamps it later by the
    minimum delay it sees (send lateness, loopback, polling), which the configuration cannot know: the reader
    measures ``e_h`` from the recorded (stamp, device time) pairs
    (:meth:`~station.recording.reader.Recording.ground_truth`).
    """
    assert config.sim is not None  # checked by the caller
    for twin in station.twins:
        host_ns_of = getattr(twin, "host_ns_of", None)
        if callable(host_ns_of):  # the fake UR controller: packet timestamp (s) -> host ns of its pose
            origin_s = config.sim.hand.clock_offset_s
            return {"hand_true_minus_device_ns": int(host_ns_of(origin_s)) - round(origin_s * 1e9)}
    return {}


def _stream_spec(device: DeviceConfig, driver: Driver) -> StreamSpec:
    namespace = device.namespace or default_namespace(device.driver, device.role)
    intrinsics = None
    if device.intrinsics is not None:
        i = device.intrinsics
        intrinsics = Intrinsics(np.array(i.K, dtype=np.float64), np.array(i.D, dtype=np.float64), i.width, i.height)
    elif callable(getattr(driver, "intrinsics", None)):
        K, D, width, height = driver.intrinsics()  # type: ignore[attr-defined]
        intrinsics = Intrinsics(np.asarray(K, dtype=np.float64), np.asarray(D, dtype=np.float64), width, height)
    return StreamSpec(device.name, device.role, driver, StreamTopics(namespace, driver.kind), device.nominal_rate_hz,
                      intrinsics)  # fmt: skip


def _create(config: StationConfig, device: DeviceConfig, world: World | None, station: Station) -> Driver:
    options = dict(device.options)
    hand_world: World | None = None
    if world is not None:
        if device.driver in SIM_HAND_DRIVERS and device.role == "hand":
            hand_world = world
            if device.driver == "kuka_udp":  # the simulated controller sends from its own loopback address
                options.update(host=_sim_host(device, "127.0.0.1"), peer_host=_kuka_peer_host(device), peer_port=None)
            elif device.driver == "ndi_serial":
                options["port"] = "(the simulated tracker's pseudo-terminal)"
        elif device.driver in SIM_EYE_DRIVERS and device.role == "eye":
            options.update(_sim_camera_options(config, device, world))
        else:
            raise ConfigError(
                f"{config.source}: device '{device.name}' ({device.driver}, {device.role}) has no simulated twin; "
                f"a [sim] station supports hand {sorted(SIM_HAND_DRIVERS)} and eye {sorted(SIM_EYE_DRIVERS)}"
            )
    try:  # creating a driver checks its options without touching the device
        driver = registry.create(device.driver, **options)
    except DriverError as exc:  # unavailable, or the driver refused an option value
        raise ConfigError(f"device '{device.name}' ({device.driver}): {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"device '{device.name}' ({device.driver}): bad option: {exc}") from None
    if hand_world is not None:
        if device.driver == "ur_rtde":
            _start_fake_ur(config, device, hand_world, station)
        elif device.driver == "kuka_udp":
            _start_kuka(config, device, hand_world, station)
        else:
            port = _start_ndi(config, device, hand_world, station)
            driver = registry.create(device.driver, **{**options, "port": port})
    return driver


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


def _kuka_peer_host(device: DeviceConfig) -> str:
    """The simulated KUKA controller's address: the ``peer_host`` option (loopback), else the driver's ``host``."""
    return _sim_host(device, _sim_host(device, "127.0.0.1"), "peer_host")


def _start_kuka(config: StationConfig, device: DeviceConfig, world: World, station: Station) -> None:
    from drivers.sim.twin_process import TwinProcess

    assert config.sim is not None  # checked by the caller
    host = _sim_host(device, "127.0.0.1")
    port = int(device.options.get("port", 30200))
    rate = device.nominal_rate_hz or 250.0
    options = {
        "target": (host, port),
        "bind": (_kuka_peer_host(device), 0),
        "world_factory": HAND_WORLD_FACTORY,
        "world_args": {"world_params": world.to_params()},
        "period_s": 1.0 / rate,
        "clock_offset_s": config.sim.hand.clock_offset_s,
        "latency_s": config.sim.hand.latency_s,
    }
    # its own process, as the controller is its own machine: at 1 kHz a thread here would compete with the
    # driver for this interpreter
    twin = TwinProcess("drivers.sim.twin_process:kuka_streamer", options, name="simulated KUKA controller",
                       rt_priority=config.sim.hand.rt_priority)  # fmt: skip
    try:
        twin.start()
    except DriverError as exc:
        raise StationError(f"device '{device.name}': {exc}") from None
    station._twins.append(twin)
    log.info("simulated KUKA controller streaming the simulated world to %s:%d at %.0f Hz", host, port, rate)


def _start_ndi(config: StationConfig, device: DeviceConfig, world: World, station: Station) -> str:
    from drivers.sim.twin_process import TwinProcess

    assert config.sim is not None  # checked by the caller
    options = {
        "world_factory": HAND_WORLD_FACTORY,
        "world_args": {"world_params": world.to_params()},
        "rate_hz": float(device.options.get("rate_hz", 60.0)),
        "latency_s": config.sim.hand.latency_s,
    }
    # its own process, as the tracker is its own device; the driver opens the pseudo-terminal it serves
    twin = TwinProcess("drivers.sim.twin_process:ndi_tracker", options, name="simulated tracker",
                       rt_priority=config.sim.hand.rt_priority)  # fmt: skip
    try:
        twin.start()
    except DriverError as exc:
        raise StationError(f"device '{device.name}': {exc}") from None
    station._twins.append(twin)
    return str(twin.reach)


def _start_fake_ur(config: StationConfig, device: DeviceConfig, world: World, station: Station) -> None:
    from drivers.sim.ur_controller import RTDE_PORT, FakeURController

    assert config.sim is not None  # checked by the caller
    host = _sim_host(device, "127.0.0.1")
    if host == "127.0.0.1":
        raise ConfigError(
            f"device '{device.name}': the fake UR controller needs a loopback address other than 127.0.0.1 "
            f"(its port 30004 may be taken), e.g. 127.0.0.42; got {host}"
        )
    frequency = float(device.options.get("frequency", 500.0))
    try:
        # The controller process dies with this one (FakeURController's die_with_parent): a recorder killed with
        # kill -9 cannot stop its twins, and the controller would keep serving and holding its address.
        controller = FakeURController(
            host,
            RTDE_PORT,
            frequency,
            world_factory=HAND_WORLD_FACTORY,
            world_args={"world_params": world.to_params()},
            latency_s=config.sim.hand.latency_s,
            timestamp_origin_s=config.sim.hand.clock_offset_s,
            die_with_parent=True,
            # the client's real-time priority, if asked for, also goes to the twin of the hard real-time controller
            rt_priority=int(device.options.get("rt_priority", 0)),
        ).start()
    except DriverError as exc:
        raise StationError(f"device '{device.name}': fake UR controller on {host} did not start: {exc}") from None
    station._twins.append(controller)
    log.info("fake UR controller serving the simulated world on %s at %.0f Hz", host, frequency)


def _sim_camera_options(config: StationConfig, device: DeviceConfig, world: World) -> dict[str, Any]:
    assert config.sim is not None  # checked by the caller
    reserved = sorted(_SIM_CAMERA_RESERVED & set(device.options))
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
    options: dict[str, Any] = {
        "pose_at": eye_T_target_at(world, eye.stamp_error_s),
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
