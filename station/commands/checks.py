"""Checks of command-line values the subcommands share: each raises :class:`~station.errors.ConfigError` naming the
option and the value, so bad input ends in one line before any work starts (argparse only checks the type)."""

from __future__ import annotations

import math
from pathlib import Path

from common.units import NS_PER_S
from station.errors import ConfigError

#: the largest time in seconds an int64 nanosecond stamp holds
MAX_ABS_S = (2**63 - 1) / NS_PER_S


def positive(option: str, value: float | None) -> None:
    """A finite number above zero (NaN and infinity refused), or not given."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{option} must be positive and finite, got {value}")


def non_negative(option: str, value: float | None) -> None:
    """A finite number of at least zero, or not given."""
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{option} must be finite and at least 0, got {value}")


def seconds(option: str, value: float | None) -> None:
    """A finite time in seconds that int64 nanoseconds can hold (|value| < 9.2e9 s), or not given."""
    if value is not None and not (math.isfinite(value) and abs(value) < MAX_ABS_S):
        raise ConfigError(f"{option} must be a finite number of seconds within +-{MAX_ABS_S:.3g}, got {value}")


def folder(option: str, path: Path | None) -> None:
    """A folder to write into: absent (it is created) or a folder, not a file."""
    if path is not None and path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path} is a file; give a folder")
