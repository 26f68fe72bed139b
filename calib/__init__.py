"""CHESS hand-eye calibration core: screw invariants, synchronisation, screw-constrained recovery, solvers.

Pure numerics (numpy, scipy, OpenCV); knows nothing of drivers, files or terminals. The public API::

    from calib import calibrate, CalibrationOptions, Setup

    cal = calibrate(hand, eye, CalibrationOptions(method="refined"), setup=Setup.EYE_IN_HAND)

Importing ``calib`` (or any of its light modules, such as :mod:`calib.options`) loads neither numpy nor SciPy:
the names below that need them are imported when first used (PEP 562), so a command line builds its parser
and options from :mod:`calib.options` without the pipeline. Type checkers see the real imports.
"""

from typing import TYPE_CHECKING

from calib.errors import (
    CalibrationError,
    InsufficientMotionError,
    NotConvergedError,
    PoseDataError,
    TimeOffsetError,
)
from calib.options import DEFAULT_METHOD, METHODS, CalibrationOptions

if TYPE_CHECKING:  # the real signatures for type checkers; imported lazily at run time (below)
    from calib.pipeline import calibrate
    from calib.result import Calibration
    from calib.setups import Setup
    from calib.streams import PoseStream

#: name -> the module that defines it, imported on first use (numpy, SciPy, OpenCV)
_LAZY = {
    "calibrate": "calib.pipeline",
    "Calibration": "calib.result",
    "Setup": "calib.setups",
    "PoseStream": "calib.streams",
}


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'calib' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later lookups do not come here
    return value


__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "Calibration",
    "CalibrationError",
    "CalibrationOptions",
    "InsufficientMotionError",
    "NotConvergedError",
    "PoseDataError",
    "PoseStream",
    "Setup",
    "TimeOffsetError",
    "calibrate",
]
