"""A device's clock fitted over the whole recording, and its samples stamped from that fit.

A driver that maps its device clock online (:class:`drivers.clock.ClockMapper`) stamps each sample from the
recent past only; the recording keeps every sample's device time and receive time (``<ns>/raw``), so a reader
can fit the mapping over the whole recording (:func:`drivers.clock.fit_device_clock`) and stamp the samples from
it. The file is never rewritten: the recorded stamps stay as they are, and ``fitted_ns`` is what a calibration
uses. A stream is fitted only when its device's metadata says how the driver stamped it (``clock_mapping`` in the
``station`` record's device, written by drivers that map a device clock); other devices' stamps (a camera's
buffer timestamps) and other tools' files are left alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.units import NS_PER_US
from drivers.clock import MAPPING_METHOD, MAX_DRIFT, ClockFit, fit_device_clock
from station.errors import RecordingFormatError
from station.recording.reader import PoseStreamData, Recording
from station.recording.topics import META_STATION, raw_topic_of

#: what the summary says of a session whose drift was held at :data:`drivers.clock.MAX_DRIFT`: the delays' floor
#: moved with the host's load (a short recording), or the clock drifts more than a crystal, and its stamps then
#: drift from the truth by the difference
HELD = f" (held at the {MAX_DRIFT * 1e6:.0f} ppm limit)"


@dataclass(frozen=True)
class RecordedClock:
    """The whole-recording clock fit of one stream, with the samples it stamps.

    Arrays are ``(N,)`` int64 over the raw samples that carry a device time, in file order: ``log_ns`` and
    ``recorded_ns`` (the message's ``log_time`` and ``publish_time``) find a sample of the main topic,
    ``device_ns``/``host_ns`` were fitted, ``fitted_ns`` is the new stamp.
    """

    topic: str
    driver: str
    fit: ClockFit
    log_ns: NDArray[np.int64]
    recorded_ns: NDArray[np.int64]
    device_ns: NDArray[np.int64]
    host_ns: NDArray[np.int64]

    @property
    def fitted_ns(self) -> NDArray[np.int64]:
        return self.fit.stamp_ns

    def restamp(self, log_ns: NDArray[np.int64], stamp_ns: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
        """The fitted stamps of the main topic's samples given by their ``(log_ns, stamp_ns)``, and how many had no
        raw sample (those keep their recorded stamp). A sample's raw sample is the one of the same log time and
        recorded stamp (the last of them: its stamp from the fit)."""
        log_sorted = np.asarray(self.log_ns, np.int64)
        order = np.argsort(log_sorted, kind="stable")
        log_sorted = log_sorted[order]
        if len(log_sorted) and not np.any(log_sorted[1:] == log_sorted[:-1]):  # a station's: one per log time
            q_log, q_stamp = np.asarray(log_ns, np.int64), np.asarray(stamp_ns, np.int64)
            i = np.minimum(np.searchsorted(log_sorted, q_log), len(log_sorted) - 1)
            found = (log_sorted[i] == q_log) & (np.asarray(self.recorded_ns, np.int64)[order][i] == q_stamp)
            fitted_ns = np.asarray(self.fitted_ns, np.int64)[order][i]
            return np.where(found, fitted_ns, q_stamp).astype(np.int64), int(np.count_nonzero(~found))
        pairs = zip(self.log_ns.tolist(), self.recorded_ns.tolist(), strict=True)
        fitted = dict(zip(pairs, self.fitted_ns.tolist(), strict=True))
        keys = list(zip(np.asarray(log_ns).tolist(), np.asarray(stamp_ns).tolist(), strict=True))
        out = [fitted.get(k, k[1]) for k in keys]
        missing = sum(k not in fitted for k in keys)
        return np.array(out, dtype=np.int64), missing

    def to_dict(self) -> dict[str, Any]:
        """What the result JSON says of the mapping used: per session of the device clock its offset, drift and
        delays above the fitted line, and how far the recorded (online) stamps were from the fitted ones."""
        moved = (self.recorded_ns - self.fitted_ns).astype(np.float64)
        return {
            "stamps": "fitted",
            "method": "whole-recording lower envelope of host - device (linear program, per clock session)",
            "topic": self.topic,
            "driver": self.driver,
            "min_delay_ns": self.fit.min_delay_ns,
            "sessions": [s.to_dict() for s in self.fit.segments],
            "recorded_minus_fitted_us": {
                "median": round(float(np.median(moved)) / NS_PER_US, 2),
                "rms": round(float(np.sqrt(np.mean(moved**2))) / NS_PER_US, 2),
                "rms_about_median": round(float(np.std(moved - np.median(moved))) / NS_PER_US, 2),
                "max_abs": round(float(np.max(np.abs(moved))) / NS_PER_US, 2),
            },
        }

    def summary(self) -> str:
        """One line for the calibration's notes."""
        parts = [
            f"drift {s.drift * 1e6:+.2f} ppm{HELD if abs(s.drift) >= MAX_DRIFT else ''} over {s.span_s:.1f} s, "
            f"delays above the line median {s.delay_median_ns / NS_PER_US:.0f} us / p95 "
            f"{s.delay_p95_ns / NS_PER_US:.0f} us"
            for s in self.fit.segments
        ]
        sessions = f"{len(parts)} clock sessions: " if len(parts) > 1 else ""
        return (f"hand stamps: {self.topic}'s device clock fitted over the whole recording ({sessions}"
                f"{'; '.join(parts)}); --recorded-stamps uses the recorded ones")  # fmt: skip


def clock_mapping_of(rec: Recording, topic: str) -> tuple[str, dict[str, Any]] | None:
    """``(driver, clock_mapping)`` of the device on main ``topic`` when its driver recorded how it maps its clock
    (:meth:`drivers.clock.ClockMapper.mapping_record`), else None; :class:`RecordingFormatError` for a mapping whose
    ``min_delay_ns`` is not a whole number."""
    station = rec.metadata_json(META_STATION) if META_STATION in rec.metadata else {}
    devices = station.get("devices")
    for dev in devices if isinstance(devices, list) else []:
        if not isinstance(dev, dict) or dev.get("topic") != topic:
            continue
        mapping = dev.get("clock_mapping")
        if isinstance(mapping, dict) and mapping.get("method") == MAPPING_METHOD:
            delay = mapping.get("min_delay_ns", 0)
            if isinstance(delay, bool) or not isinstance(delay, int):
                raise RecordingFormatError(
                    f"{rec.path}: the clock_mapping of {topic}'s device has min_delay_ns {delay!r} (need whole ns); "
                    "--recorded-stamps calibrates with the recorded stamps"
                )
            return str(dev.get("driver", "")), mapping
    return None


def fit_recorded_clock(rec: Recording, topic: str) -> RecordedClock | None:
    """The whole-recording fit of the device clock of main ``topic`` (module docstring); None when the device
    does not map a clock, or its raw samples carry no device time."""
    found = clock_mapping_of(rec, topic)
    raw_topic = raw_topic_of(topic)
    if found is None or raw_topic not in rec.topics:
        return None
    driver, mapping = found
    # log_ns, publish_ns, device_ns, log_ns (the sample's host receive time) of the samples with a device time
    a = rec.raw_clock_table(raw_topic)[:, [0, 1, 3, 0]]
    if len(a) == 0:
        return None
    fit = fit_device_clock(a[:, 2], a[:, 3], int(mapping.get("min_delay_ns", 0)))
    return RecordedClock(topic, driver, fit, a[:, 0], a[:, 1], a[:, 2], a[:, 3])


def fitted_pose_stream(rec: Recording, topic: str) -> PoseStreamData:
    """``rec.read_pose_stream(topic)`` stamped from the whole-recording clock fit where there is one."""
    data = rec.read_pose_stream(topic)
    clock = fit_recorded_clock(rec, topic)
    if clock is None:
        return data
    t_ns, _ = clock.restamp(data.log_ns, data.t_ns)
    return PoseStreamData(data.topic, t_ns, data.poses, data.frame_id, data.log_ns, data.seq)
