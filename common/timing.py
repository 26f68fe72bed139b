"""Gaps in a stream of samples: what counts as one, and which ones the calibration bridges. One place for both.

A *gap* is an interval between consecutive samples longer than :data:`GAP_PERIODS` nominal periods: at least one
sample is missing. The drivers, the recorder, ``station inspect`` and the calibration's input notes count gaps by
it, so they give the same number for the same stream.

The calibration interpolates (and differences) a stream across an interval of up to :data:`BRIDGE_PERIODS`
periods, so a single missing sample is bridged and two or more are not. Measured (simulated 500 Hz robot / 30 Hz
camera, eq. (17) noise, 6 seeds, camera frames dropped at random): bridging only 1.5 periods, i.e. treating every
single lost frame as a hole, left the default method's results as they were at 5 % dropped frames but at 15 %
refused 3 of 6 runs and took CHESS's offset error from 1.0 ms to 18 ms, because every screw invariant spanning a
lost frame became invalid. On the real ETH recordings (``../shared/data``) it moved the default result by 0.01 ms
and 2 um.
"""

from __future__ import annotations

#: An interval longer than this many nominal periods is a gap: at least one sample is missing (one lost sample
#: leaves two periods), with half a period of room for jitter.
GAP_PERIODS = 1.5

#: The calibration interpolates a stream across intervals of up to this many nominal periods: one lost sample is
#: bridged, two are not.
BRIDGE_PERIODS = 2.5


def gap_threshold_s(rate_hz: float) -> float:
    """The longest interval (s) between two samples of a ``rate_hz`` stream that is not a gap."""
    return GAP_PERIODS / rate_hz


def bridge_s(rate_hz: float) -> float:
    """The longest interval (s) of a ``rate_hz`` stream the calibration interpolates across."""
    return BRIDGE_PERIODS / rate_hz
