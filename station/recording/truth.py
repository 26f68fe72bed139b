"""The ground truth a simulated recording carries (its ``ground_truth`` metadata, written by :mod:`station.sim.world`).

Simulation knowledge kept out of the reader: which poses a set-up's truth names (:func:`calib.setups.frames`) and
the hand stamps' measured error. The configured ``e_h`` misses the driver's clock-mapping delay (about 0.1-0.2 ms
on loopback, more over a pty), so when the twin recorded how its device times map onto the world's time
(``hand_true_minus_device_ns``, :func:`station.sim.world.hand_clock_truth`) and the hand's raw topic has the device
times, ``e_h`` is measured as the median ``stamp - true time`` of the hand samples and the time offset follows
from it (``time_offset_s = e_h - e_e``); the configured value stays as ``hand_stamp_error_nominal_s``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.setups import EYE_IN_HAND, EYE_TO_HAND, frames
from common.units import NS_PER_S
from station.errors import RecordingFormatError
from station.recording.clock import RecordedClock, fit_recorded_clock
from station.recording.reader import Recording
from station.recording.topics import META_GROUND_TRUTH


@dataclass(frozen=True)
class GroundTruthRecord:
    """The ``ground_truth`` metadata of a simulated recording (see docs for the time-offset convention).

    ``hand_T_eye`` / ``base_T_target`` are the pipeline's X and Y: ``base_T_camera`` / ``flange_T_target`` of an
    eye-to-hand recording (``setup``).
    """

    hand_T_eye: NDArray[np.float64]
    base_T_target: NDArray[np.float64]
    time_offset_s: float
    values: dict[str, Any] = field(default_factory=dict)

    @property
    def setup(self) -> str:
        return str(self.values.get("setup", EYE_IN_HAND))


#: which hand stamps :func:`recorded_truth` measures: the whole-recording clock fit's, or the recorded ones
TRUTH_STAMPS = ("fitted", "recorded")


def recorded_truth(
    rec: Recording, *, stamps: str = "fitted", hand_clock: RecordedClock | None = None
) -> GroundTruthRecord | None:
    """The ground truth of ``rec``, with the hand stamps' measured error when it can be measured; None for a
    recording that is not simulated. ``stamps``: measure the whole-recording clock fit's stamps (``hand_clock``
    when given, else fitted here) or the recorded ones (module docstring)."""
    if stamps not in TRUTH_STAMPS:
        raise ValueError(f"stamps must be one of {TRUTH_STAMPS}, got {stamps!r}")
    if META_GROUND_TRUTH not in rec.metadata:
        return None
    values = rec.metadata_json(META_GROUND_TRUTH)
    names = frames(EYE_TO_HAND if values.get("setup") == EYE_TO_HAND else EYE_IN_HAND)
    try:
        x = np.array(values[names.x_name], dtype=np.float64)
        target = np.array(values[names.y_name], dtype=np.float64)
        offset = float(values["time_offset_s"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingFormatError(f"{rec.path}: ground_truth metadata is malformed ({exc})") from None
    if x.shape != (4, 4) or target.shape != (4, 4):
        raise RecordingFormatError(f"{rec.path}: ground_truth poses must be 4x4, got {x.shape}, {target.shape}")
    measured = _measured_hand_stamp_error_s(rec, values)
    if measured is not None:
        values["hand_stamp_error_recorded_s"] = measured
        values["hand_stamps"] = "recorded"
        if stamps == "fitted" and rec.hand_topic:
            clock = hand_clock if hand_clock is not None else fit_recorded_clock(rec, rec.hand_topic)
            if clock is not None and len(clock.device_ns):
                errors = clock.fitted_ns - clock.device_ns - int(values["hand_true_minus_device_ns"])
                measured = float(np.median(errors)) / NS_PER_S
                values["hand_stamps"] = "fitted"
        values["hand_stamp_error_nominal_s"] = values.get("hand_stamp_error_s")
        values["hand_stamp_error_s"] = measured
        offset = measured - float(values["eye_stamp_error_s"])
        values["time_offset_s"] = offset
    return GroundTruthRecord(x, target, offset, values)


def _measured_hand_stamp_error_s(rec: Recording, values: Mapping[str, Any]) -> float | None:
    """Median ``stamp - true time`` of the hand samples, when the twin recorded how device time maps to the
    world's time (``hand_true_minus_device_ns``) and the hand's raw topic has the device times."""
    if "hand_true_minus_device_ns" not in values or "eye_stamp_error_s" not in values or not rec.hand_topic:
        return None
    clock = rec.device_clock(rec.hand_topic)
    if clock is None or len(clock) == 0:
        return None
    errors = clock[:, 0] - clock[:, 1] - int(values["hand_true_minus_device_ns"])
    return float(np.median(errors)) / NS_PER_S
