"""Simulated devices (twins): each speaks its real device's protocol, on loopback only.

The simulated world reaches every twin through one callable, ``pose_at(t_ns) -> (N, 4, 4)`` on the host clock;
:mod:`drivers.sim.world` states the contract. Twins that run in processes of their own (the fake UR controller,
:class:`~drivers.sim.twin_process.TwinProcess`) build it there from a ``world_factory``.
"""

from __future__ import annotations

import ipaddress

from drivers.errors import DriverConnectionError


def check_loopback(address: str, what: str) -> None:
    """Raise :class:`DriverConnectionError` unless ``address`` is an IPv4 loopback address (127.0.0.0/8)."""
    try:
        ip = ipaddress.ip_address(address)
    except ValueError:
        raise DriverConnectionError(f"{what}: address {address!r} is not an IP address (give 127.0.0.x)") from None
    if ip.version != 4 or not ip.is_loopback:
        raise DriverConnectionError(f"{what} serves loopback only (127.0.0.0/8), got {address!r}")
