"""The reliability rules in one place: a :class:`Problem` (a code, the message with its numbers, the numbers
themselves) and the one table of which codes refuse a result (:data:`REFUSES`).

A problem is found where its numbers are (the time-offset estimate, the motion, the convention check, the
observability analysis, the time folds, the recording's detections); whether it refuses is decided here only,
never by matching the text of a message.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum

#: the hand's rotation axes must spread at least this much (``rotation_axis_spread_deg``, deg of
#: :func:`calib.handeye.axis_spread_deg`: two axes turned alike this far apart): below it a result is warned about,
#: and a recording's result refused (the 15 deg of the former atan(sqrt(l2/l1)), which was half this angle)
MIN_AXIS_SPREAD_DEG = 30.0
#: below this spread (the same number) the [13] solver does not solve at all: the axes are (nearly) parallel
SOLVABLE_AXIS_SPREAD_DEG = 2.0


class Code(StrEnum):
    """What a problem is about."""

    OFFSET_PEAK_LOW = "offset.peak_low"  # correlation peak below the strict limit (accepted unreliable)
    OFFSET_AMBIGUOUS = "offset.ambiguous"  # second correlation peak too close to the first (accepted unreliable)
    OFFSET_PEAK_WEAK = "offset.peak_weak"  # a peak accepted by the strict limit but below WEAK_PEAK
    CONVENTION = "convention"  # another pose convention fits clearly better (calib.convention)
    UNOBSERVABLE = "observability"  # a direction of X the motion does not determine (calib.observability)
    FOLDS = "fold_check"  # the time folds disagree beyond the reported sigma (calib.crossval)
    DETECTIONS_FEW = "detection.too_few"  # too few board detections in a recording
    AXES_PARALLEL = "motion.parallel_axes"  # the hand's rotation axes spread less than MIN_AXIS_SPREAD_DEG
    ROTATION_SMALL = "motion.too_little_rotation"  # the hand hardly turns away from its mean orientation


class Scope(StrEnum):
    """Where a result is judged: any calibration (``calibrate-poses``, the library), or a recording's
    (``station calibrate``, ``calibrate-many``, the TUI), which is held to more of the rules."""

    ANY = "any"
    RECORDING = "recording"


#: which problems refuse a result (exit 3 unless accepted), by the scope that refuses them; a code not here only
#: warns. A recording's result is refused for everything any result is, and more.
REFUSES: Mapping[Code, Scope] = {
    Code.CONVENTION: Scope.ANY,
    Code.UNOBSERVABLE: Scope.ANY,
    Code.FOLDS: Scope.ANY,
    Code.OFFSET_PEAK_LOW: Scope.RECORDING,
    Code.OFFSET_AMBIGUOUS: Scope.RECORDING,
    Code.OFFSET_PEAK_WEAK: Scope.RECORDING,
    Code.DETECTIONS_FEW: Scope.RECORDING,
    Code.AXES_PARALLEL: Scope.RECORDING,
    Code.ROTATION_SMALL: Scope.RECORDING,
}


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a result: ``code``, a one-line ``message`` with the numbers, and the ``numbers``."""

    code: Code
    message: str
    numbers: Mapping[str, float] = field(default_factory=dict)

    def __str__(self) -> str:
        return self.message

    def refuses(self, scope: Scope) -> bool:
        """Whether this problem refuses a result judged in ``scope`` (:data:`REFUSES`)."""
        where = REFUSES.get(self.code)
        return where is not None and (where is Scope.ANY or scope is Scope.RECORDING)


def refusals(problems: Iterable[Problem], scope: Scope) -> list[Problem]:
    """The problems that refuse a result in ``scope``, in their order."""
    return [p for p in problems if p.refuses(scope)]
