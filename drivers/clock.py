"""Mapping a device clock onto the host clock from (device time, host receive time) pairs.

Transport delay is never negative, so ``host - device`` is bounded below by the clock offset. The mapper keeps
the minimum of ``host - device`` per bucket of device time and fits the lower envelope of the recent bucket
minima, a line below all of them (the linear-programming estimate of Moon, Skelly and Towsley): the intercept is
the offset, the slope the relative drift. Late packets, even a whole bucket of them, lie above the envelope and
cannot move it.

:func:`fit_device_clock` is the same estimate over a whole recording, for the calibration: one line per clock
session over every sample, so a loaded start or a late stretch cannot tilt it and the drift is that of the whole
span. The online mapper, with only the recent past, can be fooled at the start (a few late first buckets give
a line of hundreds of ppm) and its stamps wander as the window slides.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.units import NS_PER_MS, NS_PER_S, NS_PER_US

#: the device clock was reset (a new session of it) where the device time does not increase, or where the lower
#: envelope of ``host - device`` steps by more than this between the second before a sample and the second from it
#: on (a late stretch raises the envelope for a moment only; a side with less than half a second of samples is
#: cut off only when its envelope is the lower one, see _sessions)
CLOCK_STEP_NS = 100 * NS_PER_MS
CLOCK_STEP_WINDOW_NS = NS_PER_S
#: the whole-recording fit's buckets of device time (narrowed to make at least FIT_MIN_BUCKETS of a short
#: recording, widened to keep at most FIT_MAX_BUCKETS): each one's least delay is a point of the envelope whose
#: slope is the drift. The drift is the median of all the buckets' pairwise slopes: 500 buckets are 125,000 pairs
#: (~6 MB at the peak; 2,000 were 2 million, +92 MB for a 20-minute recording)
FIT_BUCKET_NS = NS_PER_S // 2
FIT_MIN_BUCKETS = 20
FIT_MAX_BUCKETS = 500
#: a bucket whose least delay is this far above the convex-hull line (and beyond five of the buckets' robust
#: spreads) was late throughout, such as the first buckets of a start on a loaded host: it does not enter the drift
LATE_BUCKET_NS = 200 * NS_PER_US
#: a device clock's crystal keeps within about 100 ppm of its nominal rate, as does the host's: a fitted drift
#: beyond this is the floor of the delays moving with the host's load (a short recording on a busy host), not a
#: clock, and is held to it
MAX_DRIFT = 200e-6
#: what ``describe()`` of a driver that maps its device clock with :class:`ClockMapper` records of it
MAPPING_METHOD = "min_delay_envelope"


class ClockMapper:
    """Online estimate of ``host_ns ~= device_ns + offset + drift * (device_ns - ref)``.

    Parameters
    ----------
    bucket_s : width of a device-time bucket whose minimum delay is kept.
    window_s : how much device-time history the line fit uses.
    min_delay_ns : known minimum transport delay (added back, so mapped times estimate when the device sampled).
    """

    def __init__(self, bucket_s: float = 0.5, window_s: float = 30.0, min_delay_ns: int = 0) -> None:
        if bucket_s <= 0 or window_s < bucket_s:
            raise ValueError(f"need 0 < bucket_s <= window_s, got {bucket_s}, {window_s}")
        self._bucket_ns = int(bucket_s * NS_PER_S)
        self._max_buckets = max(2, int(window_s / bucket_s))
        self._buckets: deque[tuple[int, int, int]] = deque()  # (bucket index, device_ns, host - device)
        self._min_delay_ns = int(min_delay_ns)
        self._ref_ns: int | None = None
        self._fit: tuple[float, float] | None = None  # (offset_ns at ref, drift)

    def update(self, device_ns: int, host_ns: int) -> int:
        """Add one observation and return the device time mapped onto the host clock (ns)."""
        if self._ref_ns is None:
            self._ref_ns = device_ns
        delta = host_ns - device_ns
        index = (device_ns - self._ref_ns) // self._bucket_ns
        if self._buckets and self._buckets[-1][0] == index:
            if delta < self._buckets[-1][2]:
                self._buckets[-1] = (index, device_ns, delta)
                self._fit = None
        else:
            self._buckets.append((index, device_ns, delta))
            while len(self._buckets) > self._max_buckets:
                self._buckets.popleft()
            self._fit = None
        return self.to_host(device_ns)

    @property
    def started(self) -> bool:
        """True once an observation was added (:meth:`to_host` needs one)."""
        return self._ref_ns is not None

    def to_host(self, device_ns: int) -> int:
        """Map a device time onto the host clock with the current estimate (ns)."""
        if self._ref_ns is None:
            raise ValueError("ClockMapper.to_host() before any update()")
        offset, drift = self._estimate()
        return int(device_ns + offset + drift * (device_ns - self._ref_ns)) - self._min_delay_ns

    @property
    def offset_ns(self) -> float:
        """Current offset estimate ``host - device`` at the reference device time (ns)."""
        return self._estimate()[0] - self._min_delay_ns

    @property
    def drift(self) -> float:
        """Current relative drift estimate (dimensionless; 1e-6 = 1 ppm)."""
        return self._estimate()[1]

    def mapping_record(self) -> dict[str, Any]:
        """How stamps are made, for the recording's device metadata: the method and the known minimum delay
        removed from them (``min_delay_ns``), so a whole-recording fit (:func:`fit_device_clock`) stamps alike."""
        return {"method": MAPPING_METHOD, "min_delay_ns": self._min_delay_ns}

    def summary(self) -> dict[str, float]:
        """``clock_offset_s`` and ``clock_drift_ppm`` of the current estimate (empty before any update)."""
        if self._ref_ns is None:
            return {}
        return {"clock_offset_s": self.offset_ns / NS_PER_S, "clock_drift_ppm": self.drift * 1e6}

    def _estimate(self) -> tuple[float, float]:
        if self._fit is None:
            ref = self._ref_ns or 0
            dev = np.array([b[1] - ref for b in self._buckets], dtype=np.float64)
            dly = np.array([b[2] for b in self._buckets], dtype=np.float64)
            if len(dev) >= 3 and np.ptp(dev) > 0:
                self._fit = _lower_envelope_line(dev, dly)
            else:
                self._fit = (float(dly.min()), 0.0)
        return self._fit


def _lower_envelope_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """``(intercept, slope)`` of the line below every point that minimises the summed distance to them.

    The linear-programming skew estimate of Moon, Skelly and Towsley (INFOCOM 1999): its optimum is the edge of
    the lower convex hull that spans the mean of ``x``. Points above the envelope (a bucket whose every packet
    was late, such as datagrams queued while the reader was not yet reading) cannot move it, unlike a
    least-squares fit.
    """
    return _edge_over(_lower_hull(x, y), float(x.mean()), float(y.min()))


def _lower_hull(x: np.ndarray, y: np.ndarray) -> list[tuple[float, float]]:
    """The vertices of the lower convex hull of the points, by increasing ``x`` (Andrew's monotone chain)."""
    order = np.argsort(x, kind="stable")
    hull: list[tuple[float, float]] = []
    for px, py in zip(x[order].tolist(), y[order].tolist(), strict=True):
        while len(hull) >= 2:
            (ax, ay), (bx, by) = hull[-2], hull[-1]
            if (bx - ax) * (py - ay) - (by - ay) * (px - ax) > 0:  # b is strictly below a-p: keep it
                break
            hull.pop()
        if hull and hull[-1][0] == px:  # equal x: the lower point is already kept
            continue
        hull.append((px, py))
    return hull


def _edge_over(hull: list[tuple[float, float]], mean_x: float, y_min: float) -> tuple[float, float]:
    """``(intercept, slope)`` of the hull edge that spans ``mean_x`` (the least point's level without an edge)."""
    if len(hull) < 2:
        return (y_min, 0.0)
    for (ax, ay), (bx, by) in pairwise(hull):
        if bx >= mean_x:
            slope = (by - ay) / (bx - ax)
            return (ay - slope * ax, slope)
    raise AssertionError("unreachable: the hull spans every x")  # pragma: no cover


def _hull_candidates(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points that can be vertices of the lower hull (``x`` increasing), found without a Python loop.

    A shear ``y - s x`` keeps the lower hull's vertices; after one by the slope between the least points of the
    two halves, a point is kept only when it is below every point before it or below every point after it (one
    at or under it on each side puts it on or above their chord).
    """
    half = len(x) // 2
    a, b = int(np.argmin(y[:half])), half + int(np.argmin(y[half:]))
    s = (y[b] - y[a]) / (x[b] - x[a]) if x[b] > x[a] else 0.0
    z = y - s * x
    before = np.concatenate(([np.inf], np.minimum.accumulate(z)[:-1]))
    after = np.concatenate((np.minimum.accumulate(z[::-1])[::-1][1:], [np.inf]))
    keep = (z < before) | (z < after)
    return x[keep], y[keep]


@dataclass(frozen=True)
class ClockSegment:
    """One session of the device clock: ``host = device + offset_ns + drift * (device - ref_device_ns) + delay``.

    ``start``/``stop`` index the samples given to :func:`fit_device_clock`; the delays (ns) are those of its
    samples above the line (0 for the samples it rests on): their median, 95th percentile and maximum.
    """

    start: int
    stop: int
    ref_device_ns: int
    offset_ns: float
    drift: float
    span_s: float
    delay_median_ns: float
    delay_p95_ns: float
    delay_max_ns: float

    @property
    def samples(self) -> int:
        return self.stop - self.start

    def to_dict(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "span_s": round(self.span_s, 3),
            "ref_device_ns": self.ref_device_ns,
            "offset_s": self.offset_ns / NS_PER_S,
            "drift_ppm": round(self.drift * 1e6, 4),
            "drift_at_limit": abs(self.drift) >= MAX_DRIFT,
            "delay_us": {
                "median": round(self.delay_median_ns / NS_PER_US, 2),
                "p95": round(self.delay_p95_ns / NS_PER_US, 2),
                "max": round(self.delay_max_ns / NS_PER_US, 2),
            },
        }


@dataclass(frozen=True)
class ClockFit:
    """The device clock mapped onto the host clock over a whole recording (:func:`fit_device_clock`).

    ``stamp_ns`` : (N,) int64, each sample's device time on the host clock, less ``min_delay_ns``.
    """

    segments: tuple[ClockSegment, ...]
    min_delay_ns: int
    stamp_ns: NDArray[np.int64]


def fit_device_clock(device_ns: NDArray[np.int64], host_ns: NDArray[np.int64], min_delay_ns: int = 0) -> ClockFit:
    """Map device times onto the host clock from every ``(device_ns, host_ns)`` pair of a recording.

    The samples are taken in the order the device sent them. Each session of the device clock (split where the
    device time does not increase, or where the delays' lower envelope steps by more than :data:`CLOCK_STEP_NS`)
    gets the line below all its ``host - device`` that minimises their summed distance to it (the linear program
    of Moon, Skelly and Towsley: the edge of the lower convex hull over the mean device time, as in the convex-hull
    clock synchronisation of TICSync): late samples, a late start or a late stretch lie above it and do not move
    it, and the drift is that of the whole session. ``min_delay_ns`` (the driver's known minimum delay) is taken
    off the stamps, as :class:`ClockMapper` does.
    """
    device = np.asarray(device_ns, dtype=np.int64)
    host = np.asarray(host_ns, dtype=np.int64)
    if device.shape != host.shape or device.ndim != 1:
        raise ValueError(f"need two (N,) arrays, got {device.shape} and {host.shape}")
    stamps = np.empty(device.shape, dtype=np.int64)
    segments = []
    for start, stop in _sessions(device, host - device):
        seg = _fit_session(device[start:stop], host[start:stop], start)
        rel = (device[start:stop] - seg.ref_device_ns).astype(np.float64)
        mapped = np.round(seg.offset_ns + seg.drift * rel).astype(np.int64)
        stamps[start:stop] = device[start:stop] + mapped - int(min_delay_ns)
        segments.append(seg)
    return ClockFit(tuple(segments), int(min_delay_ns), stamps)


def _envelope_drift(x: np.ndarray, y: np.ndarray, icpt: float, slope: float) -> float:
    """The drift of a session: the median of the pairwise slopes (Theil-Sen) of its buckets' least delays, the
    late buckets left out against the linear program's line ``icpt + slope x`` (which rests on two samples only,
    so a floor of delays that moves by tens of microseconds with the host's load tilts it by ppm); held within
    :data:`MAX_DRIFT`."""
    span = float(np.ptp(x))
    width = max(min(float(FIT_BUCKET_NS), span / FIT_MIN_BUCKETS), span / FIT_MAX_BUCKETS)
    bucket = np.floor(x / width).astype(np.int64)
    order = np.lexsort((y, bucket))
    first = order[np.r_[True, np.diff(bucket[order]) != 0]]
    bx, by = x[first], y[first]
    r = by - (icpt + slope * bx)
    spread = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    keep = r <= float(np.median(r)) + max(5.0 * spread, float(LATE_BUCKET_NS))
    bx, by = bx[keep], by[keep]
    if len(bx) < 3:
        return float(np.clip(slope, -MAX_DRIFT, MAX_DRIFT))
    i, j = np.triu_indices(len(bx), 1)
    return float(np.clip(np.median((by[j] - by[i]) / (bx[j] - bx[i])), -MAX_DRIFT, MAX_DRIFT))


def _sessions(device: NDArray[np.int64], delta: NDArray[np.int64]) -> list[tuple[int, int]]:
    """``(start, stop)`` of each session of the device clock (:func:`fit_device_clock`)."""
    n = len(device)
    if n == 0:
        return []
    cuts = set((np.flatnonzero(np.diff(device) <= 0) + 1).tolist())
    for i in (np.flatnonzero(np.abs(np.diff(delta)) > CLOCK_STEP_NS) + 1).tolist():
        if i in cuts:
            continue
        lo = max((c for c in cuts if c < i), default=0)
        hi = min((c for c in cuts if c > i), default=n)
        j = lo + int(np.searchsorted(device[lo:i], device[i - 1] - CLOCK_STEP_WINDOW_NS))
        k = i + int(np.searchsorted(device[i:hi], device[i] + CLOCK_STEP_WINDOW_NS))
        step = int(delta[i:k].min()) - int(delta[j:i].min())
        if abs(step) <= CLOCK_STEP_NS:
            continue
        # a side with less than half a window (a session's first or last samples) is cut off only when its least
        # delay is below the other side's: above it, it may be samples read late (a recording's first ones) and the
        # line below both stamps them right; below it, it is a clock step, and left in it would move every stamp of
        # the other side by the step (a clock set forward 0.2 s before the end put the rest 1 s early)
        short_before = device[i - 1] - device[j] < CLOCK_STEP_WINDOW_NS // 2
        short_after = device[k - 1] - device[i] < CLOCK_STEP_WINDOW_NS // 2
        if short_before and short_after:
            continue
        if (short_before and step < 0) or (short_after and step > 0):
            continue
        cuts.add(i)
    bounds = [0, *sorted(cuts), n]
    return list(pairwise(bounds))


def _fit_session(device: NDArray[np.int64], host: NDArray[np.int64], start: int) -> ClockSegment:
    ref = int(device[0])
    x = (device - ref).astype(np.float64)
    delta = host - device
    base = int(delta.min())
    y = (delta - base).astype(np.float64)
    slope = 0.0
    if len(x) >= 2 and np.ptp(x) > 0:
        # the optimum of the linear program over every sample: the hull edge over their mean (not the candidates')
        icpt, slope = _edge_over(_lower_hull(*_hull_candidates(x, y)), float(x.mean()), float(y.min()))
        slope = _envelope_drift(x, y, icpt, slope)
    # the line of that slope below every sample: no stamp after its own receive time
    icpt = float(np.min(y - slope * x))
    delays = y - (icpt + slope * x)
    return ClockSegment(
        start=start, stop=start + len(x), ref_device_ns=ref, offset_ns=base + icpt, drift=slope,
        span_s=float(np.ptp(x)) / NS_PER_S if len(x) else 0.0, delay_median_ns=float(np.median(delays)),
        delay_p95_ns=float(np.percentile(delays, 95)), delay_max_ns=float(delays.max()),
    )  # fmt: skip
