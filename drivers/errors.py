"""Driver errors by phase (python-can's CanError family is the model), beneath :class:`common.errors.DriverError`."""

from __future__ import annotations

from common.errors import DriverError

__all__ = [
    "DriverConnectionError",
    "DriverError",
    "DriverIOError",
    "DriverTimeoutError",
    "DriverUnavailableError",
]


class DriverUnavailableError(DriverError):
    """The driver's vendor package or OS facility is missing; the message says how to install it."""


class DriverConnectionError(DriverError):
    """Could not connect to the device, or the connection was lost and could not be re-established."""


class DriverIOError(DriverError):
    """The device answered with malformed, corrupt or unexpected data."""


class DriverTimeoutError(DriverError):
    """No sample arrived within the read timeout."""
