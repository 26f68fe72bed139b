"""The options of a calibration: one frozen :class:`CalibrationOptions`, built once (the command line builds it
from its flags, :mod:`station.calibration.options`) and passed whole to :func:`calib.pipeline.calibrate`,
:func:`calib.stops.calibrate_stops` and the station's services.

Light on purpose (no numerics imported): a command builds its options before the pipeline is imported.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from calib.observability import FixedComponent

#: the CHESS methods of :mod:`calib.pipeline`, the default first
CHESS_METHODS: tuple[str, ...] = ("refined", "chess", "chess-linear")
#: the classic solvers of :mod:`calib.classic` (OpenCV's hand-eye, then its robot-world methods)
CLASSIC_METHODS: tuple[str, ...] = ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li")
#: every method :func:`calib.pipeline.calibrate` takes (the command line's choices, named here so that a parser
#: is built without importing the pipeline)
METHODS: tuple[str, ...] = (*CHESS_METHODS, *CLASSIC_METHODS)
#: the default method: CHESS, then the joint refinement
DEFAULT_METHOD = "refined"
#: the refinement levels of a recording (``--refine``, :mod:`calib.corner_pipeline`): corner-level (recordings with
#: detections) or pose-level (any pose streams)
REFINE_LEVELS: tuple[str, ...] = ("corners", "poses")
#: the default for recordings (benchmarks/bench_camera.py, docs/calibration_accuracy.md)
DEFAULT_RECORDING_REFINE = "corners"
#: the set-ups' spellings (the values of :class:`calib.setups.Setup`), for the command line's choices
SETUPS: tuple[str, ...] = ("eye-in-hand", "eye-to-hand")
#: default search range of the time offset (s): streams recorded by one host are rarely more than a few hundred
#: milliseconds apart, and a wider search over long, repetitive motion only invites ambiguous peaks
DEFAULT_MAX_OFFSET_S = 10.0
#: contiguous time folds of the cross-validation by default (:mod:`calib.crossval`)
DEFAULT_FOLDS = 4


@dataclass(frozen=True)
class CalibrationOptions:
    """How to calibrate two pose streams (or static stops).

    method : one of :data:`METHODS`; ``refined`` (default) is the most accurate.
    max_offset_s : search range of the time offset, ``|offset| <= max_offset_s`` (default
        :data:`DEFAULT_MAX_OFFSET_S`, at most half the shorter stream).
    time_offset_s : a known offset: skips the estimation and keeps it fixed (the reference "true offset" run).
    estimate_drift : also estimate a linear clock drift (``refined`` only).
    min_rotation_deg : motion pairs rotating less are not used by the relative-motion solvers.
    strict : refuse a weak or ambiguous correlation peak (:class:`calib.errors.TimeOffsetError`); False takes the
        highest peak anyway and reports the problem in ``quality.warnings`` (the CLI's ``--accept-unreliable``).
    folds : contiguous time folds of the cross-validation (:mod:`calib.crossval`, ``refined`` only); 0: none.
    fixed : known translation components of X kept fixed (``--fix hand_T_eye.z=0.05``; ``refined`` only).
    invert_hand, invert_eye : invert the stream first (files holding ``hand_T_base`` / ``eye_T_target``).
    auto_convention : when another pose convention fits clearly better, recalibrate with it and warn, instead of
        refusing (:mod:`calib.convention`).
    check_convention : look for another convention when no rigid X fits (or when the roles of X and
        base_T_target look swapped).

    Static stops (:func:`calib.stops.calibrate_stops`) use ``method``, ``fixed`` and the convention fields; they
    have no clock, so the time fields do not apply there.
    """

    method: str = DEFAULT_METHOD
    max_offset_s: float | None = None
    time_offset_s: float | None = None
    estimate_drift: bool = False
    min_rotation_deg: float = 2.0
    strict: bool = True
    folds: int = DEFAULT_FOLDS
    fixed: tuple[FixedComponent, ...] = ()
    invert_hand: bool = False
    invert_eye: bool = False
    auto_convention: bool = False
    check_convention: bool = True
