"""PoseStream validation at construction."""

from __future__ import annotations

import numpy as np
import pytest

from calib.errors import PoseDataError
from calib.streams import PoseStream, slow_stream_name


def _poses(n: int) -> np.ndarray:
    return np.repeat(np.eye(4)[None], n, axis=0)


def test_stream_is_immutable() -> None:
    s = PoseStream(np.arange(5) * 10, _poses(5))
    with pytest.raises(ValueError):
        s.poses[0, 0, 0] = 2.0
    with pytest.raises(ValueError):
        s.t_ns[0] = 3


@pytest.mark.parametrize(
    ("t", "poses", "message"),
    [
        (np.array([0, 10, 10, 20]), _poses(4), "increase strictly"),
        (np.arange(4), _poses(3), "expected poses of shape"),
        (np.arange(1), _poses(1), "at least 2"),
    ],
)
def test_invalid_streams(t: np.ndarray, poses: np.ndarray, message: str) -> None:
    with pytest.raises(PoseDataError, match=message):
        PoseStream(t, poses)


def test_nan_and_improper_rotation_refused() -> None:
    p = _poses(3)
    p[1, 0, 0] = np.nan
    with pytest.raises(PoseDataError, match="NaN"):
        PoseStream(np.arange(3), p)
    p = _poses(3)
    p[1, :3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(PoseDataError, match="proper rotation"):
        PoseStream(np.arange(3), p)


def test_rate_and_gaps() -> None:
    t = np.concatenate([np.arange(100), np.arange(150, 200)]) * 2_000_000
    s = PoseStream(t, _poses(len(t)))
    assert s.rate_hz == pytest.approx(500.0)
    assert list(s.gaps()) == [99]


def test_time_order_sorts_and_drops_repeats() -> None:
    from calib.streams import time_order

    order, notes = time_order(np.array([30, 10, 20, 20, 40]), "rows")
    assert list(order) == [1, 2, 0, 4]  # the first of the two stamps 20 is kept
    assert notes == [
        "sorted by time: 1 timestamps went backwards",
        "dropped 1 rows with a duplicate timestamp (kept the first)",
    ]
    assert time_order(np.arange(5))[1] == []


def test_gap_free() -> None:
    from calib.streams import gap_free

    t = np.array([0.0, 1.0, 2.0, 5.0, 6.0])
    assert list(gap_free(t, [-0.1, 0.5, 1.5, 3.0, 5.5, 6.0, 6.1], 1.5)) == [False, True, True, False, True, True, False]


def test_robust_statistics() -> None:
    from calib.stats import mad_sigma, summary_stats

    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 2.0, 20000)
    x[:100] = 1e6  # outliers do not move it
    assert mad_sigma(x) == pytest.approx(2.0, rel=0.03)
    assert mad_sigma([]) == 0.0
    s = summary_stats([3.0, 4.0], digits=3)
    assert s == {"median": 3.5, "rms": round(np.sqrt(12.5), 3), "p95": 3.95, "max": 4.0}
    assert np.isnan(summary_stats([])["median"])


def _at_rate(rate_hz: float, n: int = 50) -> PoseStream:
    return PoseStream(np.rint(np.arange(n) * 1e9 / rate_hz).astype(np.int64), _poses(n))


@pytest.mark.parametrize(
    ("hand_hz", "eye_hz", "slow"),
    [(500.0, 30.0, "eye"), (20.0, 60.0, "hand"), (30.0, 30.0, "eye"), (29.9, 30.0, "eye"), (29.0, 30.0, "hand")],
)
def test_the_slower_stream_is_slow_and_the_eye_when_rates_are_within_one_percent(
    hand_hz: float, eye_hz: float, slow: str
) -> None:
    assert slow_stream_name(_at_rate(hand_hz), _at_rate(eye_hz)) == slow
