"""A stream's timing summary (rate, gaps, latency) from its per-sample times read in blocks, in memory of one block.

The recorder keeps three int64 numbers per sample for it (:class:`station.capture.writer_thread.TimingLog`, spilled
to a temporary file); loading them whole for the summary at the end made the recorder's peak grow with the length
of the recording (~17 MB at the end of 10 minutes of a 500 Hz robot). Here every count is accumulated block by
block, and the medians and the 99th percentile are exact order statistics found by narrowing a histogram over
repeated passes (:func:`order_statistics`), each pass reading the blocks again.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np

from common.timing import GAP_PERIODS
from common.units import NS_PER_MS, NS_PER_S

#: ``(host_ns, stamp_ns, seq)`` int64 arrays of consecutive samples, in the order written
Block = tuple[np.ndarray, np.ndarray, np.ndarray]
#: called again for every pass: the blocks from the first sample on
Blocks = Callable[[], Iterable[Block]]

#: values gathered and sorted at once when no more than this many fall in the range being narrowed
GATHER_LIMIT = 1 << 16
#: bins of one narrowing pass
BINS = 1024


def order_statistics(values: Callable[[], Iterator[np.ndarray]], ranks: list[int]) -> list[int]:
    """The ``ranks``-th smallest (0-based) of the int64 values ``values()`` yields in blocks, exactly.

    Each rank: a histogram of :data:`BINS` integer bins over the range still possible, the bin holding the rank
    kept, until at most :data:`GATHER_LIMIT` values are left in it (then sorted) or the range is one value.
    """
    lo = hi = None
    for v in values():
        if len(v):
            lo = int(v.min()) if lo is None else min(lo, int(v.min()))
            hi = int(v.max()) if hi is None else max(hi, int(v.max()))
    if lo is None or hi is None:
        raise ValueError("no values")
    out = []
    for k in ranks:
        a, b, below = lo, hi, 0  # the rank's value is in [a, b]; ``below`` values are smaller than a
        while a < b:
            inside = sum(int(np.count_nonzero((v >= a) & (v <= b))) for v in values())
            if inside <= GATHER_LIMIT:
                kept = np.sort(np.concatenate([v[(v >= a) & (v <= b)] for v in values()]))
                a = b = int(kept[k - below])
                break
            width = -(-(b - a + 1) // BINS)
            counts = np.zeros(BINS, np.int64)
            for v in values():
                sel = v[(v >= a) & (v <= b)]
                counts += np.bincount((sel - a) // width, minlength=BINS)[:BINS]
            cum = np.cumsum(counts)
            j = int(np.searchsorted(cum, k - below, side="right"))
            below += int(cum[j - 1]) if j > 0 else 0
            a, b = a + j * width, min(b, a + (j + 1) * width - 1)
        out.append(a)
    return out


def _quantile(values: Callable[[], Iterator[np.ndarray]], n: int, q: float) -> float:
    """``np.percentile(values, q)`` (linear interpolation between the two ranks around ``q``), exactly."""
    pos = q / 100.0 * (n - 1)
    k = math.floor(pos)
    low, high = order_statistics(values, [k, min(k + 1, n - 1)])
    return low + (pos - k) * (high - low)


def timing_summary_of_blocks(blocks: Blocks, nominal_rate_hz: float | None = None) -> dict[str, Any]:
    """:func:`station.recording.inspect.timing_summary` of the samples ``blocks()`` yields (read several times)."""
    n = 0
    first = last = None
    for _, stamp, _ in blocks():
        if len(stamp):
            first = int(stamp[0]) if first is None else first
            last = int(stamp[-1])
            n += len(stamp)
    out: dict[str, Any] = {"samples": n}
    if n < 2 or first is None or last is None:
        return out

    def steps(column: int) -> Iterator[np.ndarray]:
        """Differences between consecutive samples' stamps (column 1) or sequence numbers (2), block by block."""
        prev = None
        for block in blocks():
            x = np.asarray(block[column], dtype=np.int64)
            if not len(x):
                continue
            head = x[:1] - prev if prev is not None else x[:0]
            yield np.concatenate([head, x[1:] - x[:-1]])  # not np.diff: numpy's stubs type it as timedelta64
            prev = int(x[-1])

    def latencies() -> Iterator[np.ndarray]:
        for host, stamp, _ in blocks():
            yield np.asarray(host, dtype=np.int64) - np.asarray(stamp, dtype=np.int64)

    span = (last - first) / NS_PER_S
    median_dt = _quantile(lambda: steps(1), n - 1, 50.0) / NS_PER_S
    rate = (n - 1) / span if span > 0 else 0.0
    period = 1.0 / nominal_rate_hz if nominal_rate_hz else median_dt
    gap_ns = GAP_PERIODS * period * NS_PER_S
    gaps = non_increasing = 0
    max_dt: int | None = None
    for dt in steps(1):
        if len(dt):
            gaps += int(np.count_nonzero(dt > gap_ns)) if period > 0 else 0
            max_dt = int(dt.max()) if max_dt is None else max(max_dt, int(dt.max()))
            non_increasing += int(np.count_nonzero(dt <= 0))
    seq_missing = seq_back = 0
    for step in steps(2):
        seq_missing += int(np.sum(step[step > 1] - 1))
        seq_back += int(np.count_nonzero(step <= 0))
    out.update(
        duration_s=round(span, 6),
        rate_hz=round(float(rate), 4),
        median_rate_hz=round(1.0 / median_dt, 4) if median_dt > 0 else None,
        nominal_rate_hz=nominal_rate_hz,
        rate_pct_of_nominal=round(float(100.0 * rate / nominal_rate_hz), 2) if nominal_rate_hz else None,
        gaps=gaps,
        max_gap_s=round((max_dt or 0) / NS_PER_S, 6),
        stamp_non_increasing=non_increasing,
        seq_missing=seq_missing,
        seq_non_increasing=seq_back,
        latency_ms_median=round(_quantile(latencies, n, 50.0) / NS_PER_MS, 4),
        latency_ms_p99=round(_quantile(latencies, n, 99.0) / NS_PER_MS, 4),
    )
    return out
