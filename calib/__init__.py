"""CHESS hand-eye calibration core: screw invariants, synchronisation, screw-constrained recovery, solvers.

Pure numerics (numpy, scipy, OpenCV); knows nothing of drivers, files or terminals.
"""

from calib.errors import (
    CalibrationError,
    InsufficientMotionError,
    NotConvergedError,
    PoseDataError,
    TimeOffsetError,
)
from calib.streams import PoseStream


def __getattr__(name: str) -> object:
    # The pipeline pulls in scipy and OpenCV: import it only when asked for.
    if name in ("calibrate", "Calibration", "METHODS", "DEFAULT_METHOD"):
        from calib import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'calib' has no attribute {name!r}")


__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "Calibration",
    "CalibrationError",
    "InsufficientMotionError",
    "NotConvergedError",
    "PoseDataError",
    "PoseStream",
    "TimeOffsetError",
    "calibrate",
]
