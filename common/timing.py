"""What counts as a gap in a stream of samples: one rule for the drivers, the recorder, inspect and calibration."""

from __future__ import annotations

#: An interval between consecutive samples longer than this many nominal periods is a gap: at least one sample
#: is missing (one lost sample leaves two periods), with half a period of room for jitter. The drivers and the
#: recorder count gaps by it, and the calibration interpolates a stream only across intervals no longer than it.
GAP_PERIODS = 1.5


def gap_threshold_s(rate_hz: float) -> float:
    """The longest interval (s) between two samples of a ``rate_hz`` stream that is not a gap."""
    return GAP_PERIODS / rate_hz
