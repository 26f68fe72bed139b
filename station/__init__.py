"""The hand-eye calibration station: configuration, recorder, recording format, CLI and terminal UI."""

__version__ = "0.1.0"
