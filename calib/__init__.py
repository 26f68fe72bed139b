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

__all__ = [
    "CalibrationError",
    "InsufficientMotionError",
    "NotConvergedError",
    "PoseDataError",
    "PoseStream",
    "TimeOffsetError",
]
