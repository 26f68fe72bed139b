"""The live numbers of one stream for the UI and the capture coach, fed by :mod:`station.capture.acquisition`."""

from __future__ import annotations

import threading
import time
from array import array
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from common.timing import GAP_PERIODS
from common.units import NS_PER_MS, NS_PER_S
from drivers.base import ImagePayload, PosePayload, Sample

#: seconds of stamps kept per stream for the live rate and latency
LIVE_WINDOW_S = 2.0
#: the coach keeps hand poses at most this often (ns): 100 Hz is plenty for its guidance numbers
COACH_POSE_INTERVAL_NS = 10_000_000


class LiveStream:
    """Live numbers of one stream for the UI: a window of stamps, gaps, the newest image, thinned hand poses."""

    def __init__(self, nominal_rate_hz: float | None) -> None:
        self.nominal_rate_hz = nominal_rate_hz
        size = int(max(16, min(4096, LIVE_WINDOW_S * (nominal_rate_hz or 500.0))))
        self._lock = threading.Lock()
        self._host: deque[int] = deque(maxlen=size)
        self._stamp: deque[int] = deque(maxlen=size)
        self._gap_ns = int(GAP_PERIODS * NS_PER_S / nominal_rate_hz) if nominal_rate_hz else None
        self._last_stamp: int | None = None
        self._last_mono: float | None = None
        self.samples = 0
        self.gaps = 0
        self.max_gap_ns = 0
        self._collect = False
        self._pose_t = array("q")
        self._pose_v = array("d")  # x y z qx qy qz qw per pose
        self._latest_image: tuple[int, ImagePayload] | None = None

    def observe(self, sample: Sample) -> None:
        payload = sample.payload
        with self._lock:
            self.samples += 1
            self._host.append(sample.host_ns)
            self._stamp.append(sample.stamp_ns)
            last = self._last_stamp
            if last is not None:
                step = sample.stamp_ns - last
                if self._gap_ns is not None and step > self._gap_ns:
                    self.gaps += 1
                self.max_gap_ns = max(self.max_gap_ns, step)
            self._last_stamp = sample.stamp_ns
            self._last_mono = time.monotonic()
            if isinstance(payload, ImagePayload):
                self._latest_image = (sample.seq, payload)
            elif self._collect and isinstance(payload, PosePayload):
                if not self._pose_t or sample.stamp_ns >= self._pose_t[-1] + COACH_POSE_INTERVAL_NS:
                    self._pose_t.append(sample.stamp_ns)
                    self._pose_v.extend(payload.position_m)
                    self._pose_v.extend(payload.quat_xyzw)

    def reset_window(self) -> None:
        """Forget the window and the gap counters (a recording starts)."""
        with self._lock:
            self._host.clear()
            self._stamp.clear()
            self._last_stamp = self._last_mono = None
            self.gaps = self.max_gap_ns = 0

    def collect_poses(self, on: bool) -> None:
        """Start (clearing what was kept) or stop keeping poses for the coach; stopping keeps them."""
        with self._lock:
            if on:
                self._pose_t = array("q")
                self._pose_v = array("d")
            self._collect = on

    def live(self) -> dict[str, Any]:
        """Rate (Hz, from the stamps of the window), median latency (ms), gaps, max gap (ms), age of the last (s)."""
        with self._lock:
            host = np.fromiter(self._host, np.int64, len(self._host))
            stamp = np.fromiter(self._stamp, np.int64, len(self._stamp))
            last, gaps, max_gap = self._last_mono, self.gaps, self.max_gap_ns
        rate, latency = window_stats(host, stamp)
        return {
            "rate_hz": rate,
            "latency_ms": latency,
            "gaps": gaps,
            "max_gap_ms": max_gap / NS_PER_MS,
            "age_s": None if last is None else time.monotonic() - last,
        }

    def hand_poses(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The kept poses: ``t_ns`` (N,) int64 and ``base_T_hands`` (N, 4, 4)."""
        with self._lock:
            t = np.frombuffer(self._pose_t, np.int64).copy() if self._pose_t else np.zeros(0, np.int64)
            v = np.frombuffer(self._pose_v, np.float64).copy() if self._pose_v else np.zeros(0)
        v = v[: 7 * len(t)].reshape(-1, 7)
        if len(t) == 0:
            return t, np.zeros((0, 4, 4))
        return t, se3.matrix_from_pos_quat(v[:, :3], v[:, 3:])

    def latest_image(self) -> tuple[int, ImagePayload] | None:
        """(sequence number, payload) of the newest image, or None before the first."""
        with self._lock:
            return self._latest_image


def window_stats(host_ns: NDArray[np.int64], stamp_ns: NDArray[np.int64]) -> tuple[float | None, float | None]:
    """(rate Hz over the window from the stamps, median latency ``host - stamp`` ms) of recent samples."""
    if len(stamp_ns) < 2:
        return None, (float(np.median(host_ns - stamp_ns)) / NS_PER_MS if len(stamp_ns) else None)
    span = float(stamp_ns.max() - stamp_ns.min()) / NS_PER_S
    rate = (len(stamp_ns) - 1) / span if span > 0 else None
    return rate, float(np.median(host_ns - stamp_ns)) / NS_PER_MS
