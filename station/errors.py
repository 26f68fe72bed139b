"""The project's root exception and the phase-specific families the CLI reports as one line."""

from __future__ import annotations

from calib.errors import CalibrationError


class StationError(Exception):
    """Root of the station's own errors (configuration, recording, devices)."""


class ConfigError(StationError):
    """A station configuration file or command-line option is invalid."""


class RecordingFormatError(StationError):
    """A recording is not in the station's format, or is damaged beyond recovery."""


#: Errors the CLI reports as a single line with a non-zero exit; anything else is a bug and shows its traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (StationError, CalibrationError)
