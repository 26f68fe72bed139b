"""Drivers by name, imported only when asked for, so a missing vendor package fails for that driver alone."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from drivers.base import Driver
from drivers.errors import DriverUnavailableError


@dataclass(frozen=True)
class DriverEntry:
    name: str
    target: str  # "module:Class"
    requires: tuple[str, ...]  # importable modules the driver needs
    install_hint: str
    summary: str


_REGISTRY: dict[str, DriverEntry] = {}


def register(entry: DriverEntry) -> None:
    _REGISTRY[entry.name] = entry


def entries() -> list[DriverEntry]:
    return sorted(_REGISTRY.values(), key=lambda e: e.name)


def availability(name: str) -> tuple[bool, str]:
    """(available, reason): whether the driver's requirements import, and why not."""
    entry = _entry(name)
    for module in entry.requires:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            return False, f"{module} not importable ({exc}); {entry.install_hint}"
    return True, "ok"


def create(name: str, **options: Any) -> Driver:
    """Instantiate the driver ``name`` with ``options``; raise :class:`DriverUnavailableError` with a hint."""
    entry = _entry(name)
    ok, reason = availability(name)
    if not ok:
        raise DriverUnavailableError(f"driver '{name}' is unavailable: {reason}")
    module_name, cls_name = entry.target.split(":")
    cls = getattr(importlib.import_module(module_name), cls_name)
    driver: Driver = cls(**options)
    return driver


def _entry(name: str) -> DriverEntry:
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(sorted(_REGISTRY)) or "none"
        raise DriverUnavailableError(f"unknown driver '{name}' (known: {known})") from None


# The built-in drivers. Each module is imported only by create().
for _entry_args in (
    (
        "ur_rtde",
        "drivers.ur_rtde:URRTDEDriver",
        ("rtde_receive",),
        "pip install ur-rtde",
        "Universal Robots TCP pose over RTDE (ur_rtde client)",
    ),
    (
        "kuka_udp",
        "drivers.kuka_udp:KukaUDPDriver",
        (),
        "no extra package needed",
        "KUKA FRI-like UDP monitoring stream (station's datagram format)",
    ),
    (
        "ndi_serial",
        "drivers.ndi_serial:NDISerialDriver",
        ("serial",),
        "pip install pyserial",
        "optical tracker over serial, NDI combined API style (INIT, TSTART, TX)",
    ),
    (
        "v4l2_camera",
        "drivers.v4l2_camera:V4L2CameraDriver",
        ("cv2",),
        "pip install opencv-contrib-python-headless",
        "V4L2 camera through OpenCV (MJPG passthrough, buffer timestamps)",
    ),
    (
        "sim_camera",
        "drivers.sim.synthetic_camera:SyntheticCameraDriver",
        ("cv2",),
        "pip install opencv-contrib-python-headless",
        "simulated camera rendering a ChArUco board from a pose callable (twin of v4l2_camera)",
    ),
):
    register(DriverEntry(*_entry_args))
