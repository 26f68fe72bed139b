"""The device factory: the drivers of a station configuration, real or (with ``[sim]``) talking to simulated twins.

:func:`open_station` creates every configured driver (unopened: the acquisition opens them in their own
processes) and, for a simulated station, starts the twins behind them (:mod:`station.sim`).
"""

from __future__ import annotations

import logging
import platform
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import Any

from calib.motion.plan import MotionPlan
from calib.simulation import World
from calib.vision.intrinsics import Intrinsics, IntrinsicsError
from drivers import registry
from drivers.base import Driver, host_time_ns
from drivers.errors import DriverError
from station import __version__
from station.config import DeviceConfig, StationConfig
from station.errors import ConfigError
from station.recording.topics import (
    FORMAT_VERSION,
    META_GROUND_TRUTH,
    META_STATION,
    META_TARGET,
    StreamTopics,
    default_namespace,
)
from station.sim.twins import PlayedPlan, sim_driver_options, start_twin
from station.sim.world import build_world, ground_truth, hand_clock_truth

log = logging.getLogger(__name__)


_VERSIONED: tuple[str, ...] = ("numpy", "scipy", "opencv-contrib-python-headless", "mcap", "mcap-protobuf-support")
_VERSIONED += ("foxglove-schemas-protobuf", "protobuf", "ur-rtde")


@dataclass
class StreamSpec:
    """One device to record: its driver (not yet open), role and channels."""

    name: str
    role: str
    driver: Driver
    topics: StreamTopics
    nominal_rate_hz: float | None = None
    intrinsics: Intrinsics | None = None  # an image stream's camera, written to its calibration channel


def versions() -> dict[str, str]:
    """Versions of the station, Python and the packages a recording depends on."""
    out = {"station": __version__, "python": platform.python_version(), "format": str(FORMAT_VERSION)}
    for name in _VERSIONED:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@dataclass
class Station:
    """The devices of a configuration, ready to record, and the twins behind them; close it when done."""

    config: StationConfig
    streams: list[StreamSpec]
    metadata: dict[str, dict[str, Any]]
    world: World | None = None
    _twins: list[Any] = field(default_factory=list)
    #: the commanded world's pose ring (``open_station(..., commanded=True)``), closed with the station
    ring: Any = None
    #: the address of the simulated hand's controller (drawn when its twin started); ``None`` on a real station
    hand_host: str | None = None
    #: the plan the simulated controller plays (``open_station(..., played=PLAN)``) and its start, set by the caller
    played: PlayedPlan | None = None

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
        if self.ring is not None:
            self.ring.close()
            self.ring = None
        if self.played is not None:
            self.played.close()
            self.played = None

    def __enter__(self) -> Station:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_station(config: StationConfig, *, commanded: bool = False, played: MotionPlan | None = None) -> Station:
    """Create the drivers of ``config`` (not opened) and start the twins of a simulated station.

    ``commanded``: the simulated robot stands at the world's start and moves only as commanded (the fake UR
    controller obeys ``RTDEControlInterface``; :mod:`station.sim.commanded`); the camera renders its pose.
    ``played``: the simulated KUKA controller plays this plan once :attr:`Station.played`'s start is set
    (:class:`~station.sim.twins.PlayedPlan`), as a KUKA runs the plan's KRL program; the camera renders it.

    Raises
    ------
    ConfigError
        A driver refuses its options, or a device has no twin in a simulated station.
    DriverError
        A driver is unavailable or refuses an option value, or a twin did not start (the message names the device).
    """
    epoch_ns = host_time_ns()
    world = build_world(config, epoch_ns) if config.sim is not None else None
    station = Station(config, [], {}, world)
    if commanded:
        if world is None or config.device("hand").driver != "ur_rtde":
            raise ConfigError(f"{config.source}: commanded motion needs a simulated station with a ur_rtde hand")
        from station.sim.commanded import open_ring

        station.ring = open_ring(world, epoch_ns)
    if played is not None:
        if world is None or config.device("hand").driver != "kuka_udp":
            raise ConfigError(f"{config.source}: a played plan needs a simulated station with a kuka_udp hand")
        station.played = PlayedPlan.create(played)
    try:
        for device in config.devices:
            driver = _create(config, device, world, station)
            station.streams.append(_stream_spec(device, driver))
    except BaseException:  # also Ctrl-C while a twin starts: stop the twins already started
        station.close()
        raise
    station.metadata = _metadata(config, world)
    if world is not None:
        station.metadata[META_GROUND_TRUTH].update(hand_clock_truth(config, station.twins))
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


def _stream_spec(device: DeviceConfig, driver: Driver) -> StreamSpec:
    namespace = device.namespace or default_namespace(device.driver, device.role)
    intrinsics = None
    try:
        if device.intrinsics is not None:
            i = device.intrinsics
            intrinsics = Intrinsics.from_matrix(i.K, i.D, (i.width, i.height))
        elif callable(getattr(driver, "intrinsics", None)):
            K, D, width, height = driver.intrinsics()  # type: ignore[attr-defined]
            intrinsics = Intrinsics.from_matrix(K, D, (width, height))
    except IntrinsicsError as exc:
        raise ConfigError(f"device '{device.name}': intrinsics: {exc}") from None
    return StreamSpec(device.name, device.role, driver, StreamTopics(namespace, driver.kind), device.nominal_rate_hz,
                      intrinsics)  # fmt: skip


def _create(config: StationConfig, device: DeviceConfig, world: World | None, station: Station) -> Driver:
    options = dict(device.options)
    if world is not None:
        options.update(sim_driver_options(config, device, world, station.ring, station.played))
    driver = create_driver(device, options)
    if world is not None:
        started = start_twin(config, device, world, station.ring, station.played)
        if started is not None:
            station._twins.append(started.twin)
            if device.role == "hand" and "host" in started.driver_options:
                station.hand_host = str(started.driver_options["host"])
            if started.driver_options:  # e.g. the pseudo-terminal the simulated tracker serves
                driver = create_driver(device, {**options, **started.driver_options})
    return driver


def create_driver(device: DeviceConfig, options: dict[str, Any]) -> Driver:
    """The (unopened) driver of ``device`` with ``options``: creating it checks the options without touching it.

    Raises :class:`~station.errors.ConfigError` for an option value the driver cannot take, and the driver's
    :class:`~drivers.errors.DriverError` (its message prefixed with the device) when it is unavailable or refuses one.
    """
    try:
        return registry.create(device.driver, **options)
    except DriverError as exc:  # unavailable, or the driver refused an option value
        exc.within(f"device '{device.name}' ({device.driver})")
        raise
    except (TypeError, ValueError, ArithmeticError) as exc:  # a driver converting or dividing by a bad option value
        raise ConfigError(f"device '{device.name}' ({device.driver}): bad option: {exc}") from None
