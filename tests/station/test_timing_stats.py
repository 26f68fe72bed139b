"""Exact order statistics of values read in blocks (station.recording.timing_stats), as the recorder's summary
finds its medians and 99th percentile without holding the recording's times."""

from __future__ import annotations

import numpy as np
import pytest

from station.recording import timing_stats
from station.recording.timing_stats import order_statistics


@pytest.mark.parametrize(
    "values",
    [
        np.arange(1000, dtype=np.int64)[::-1],
        np.full(5000, 2_000_000, np.int64),  # one value: a 500 Hz stream's steps
        np.random.default_rng(1).integers(-(10**15), 10**15, 20_000),
        np.concatenate([np.full(9000, 7, np.int64), np.random.default_rng(2).integers(0, 10**12, 3000)]),
        np.array([-5, 3], np.int64),
    ],
    ids=["descending", "constant", "wide", "mostly-one-value", "two"],
)
def test_order_statistics_are_those_of_the_sorted_values(values: np.ndarray, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(timing_stats, "GATHER_LIMIT", 100)  # narrow by histograms, not by sorting at once
    blocks = np.array_split(values, 7)
    ranks = sorted({0, len(values) // 2, (99 * (len(values) - 1)) // 100, len(values) - 1})
    got = order_statistics(lambda: iter(blocks), ranks)
    assert got == [int(v) for v in np.sort(values)[ranks]]


def test_no_values_is_an_error() -> None:
    with pytest.raises(ValueError, match="no values"):
        order_statistics(lambda: iter([np.zeros(0, np.int64)]), [0])
