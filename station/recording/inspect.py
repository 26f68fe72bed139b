"""What ``station inspect`` reports of a recording, as plain data: topics, counts, rates, gaps, clock relations."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.units import NS_PER_MS, NS_PER_S, NS_PER_US
from station.recording.clock import fit_recorded_clock
from station.recording.reader import open_recording
from station.recording.topics import RAW_SCHEMA, raw_topic_of
from station.recording.truth import recorded_truth


def timing_summary(
    host_ns: np.ndarray, stamp_ns: np.ndarray, seq: np.ndarray, nominal_rate_hz: float | None = None
) -> dict[str, Any]:
    """Rate, gaps and latency of one stream from its host receive times, stamps and sequence numbers.

    A gap is an interval between consecutive stamps longer than :data:`common.timing.GAP_PERIODS` nominal periods
    (the nominal rate, or the median rate when none is given); ``seq_missing`` counts sequence numbers skipped.
    Latency is ``host_ns - stamp_ns`` (ms). Returns plain numbers, ready for JSON. The recorder computes the same
    from its times read in blocks (:func:`station.recording.timing_stats.timing_summary_of_blocks`).
    """
    from station.recording.timing_stats import timing_summary_of_blocks

    block = (np.asarray(host_ns, np.int64), np.asarray(stamp_ns, np.int64), np.asarray(seq, np.int64))
    return timing_summary_of_blocks(lambda: [block], nominal_rate_hz)


def summarize(path: Path, recover: bool = False) -> dict[str, Any]:
    """Everything ``inspect`` reports, as plain data."""
    rec = open_recording(path, recover=recover)
    topics = rec.topics
    times: dict[str, tuple[list[int], list[int], list[int]]] = {t: ([], [], []) for t in topics}
    raw: dict[str, list[tuple[int, int, int]]] = {t: [] for t, i in topics.items() if i.schema == RAW_SCHEMA}
    for m in rec.iter_messages(decode=False):
        log_, pub, seq = times[m.topic]
        log_.append(m.log_ns)
        pub.append(m.publish_ns)
        seq.append(m.sequence)
        if m.topic in raw:
            body = json.loads(m.message)
            if body.get("device_ns") is not None:
                raw[m.topic].append((int(body["device_ns"]), int(body["host_ns"]), int(body["stamp_ns"])))
    nominal = {d.get("topic"): d.get("nominal_rate_hz") for d in rec.metadata_json("station").get("devices", [])}
    fits = {}  # raw topic -> its device clock fitted over the whole recording, as a calibration stamps the stream
    for main in nominal:
        clock = fit_recorded_clock(rec, main) if isinstance(main, str) else None
        if clock is not None:
            fits[raw_topic_of(main)] = clock.to_dict()
    out_topics = []
    for name, info in topics.items():
        log_ns, pub_ns, seq_arr = (np.array(v, dtype=np.int64) for v in times[name])
        entry: dict[str, Any] = {"topic": name, "schema": info.schema, "count": info.count}
        if info.count >= 2:
            entry.update(timing_summary(log_ns, pub_ns, seq_arr, nominal.get(name)))
            entry["log_rate_hz"] = round(float((len(log_ns) - 1) / ((log_ns[-1] - log_ns[0]) / NS_PER_S)), 4)
        if name in raw and len(raw[name]) >= 2:
            entry["clock"] = clock_relation(np.array(raw[name], dtype=np.int64))
            if name in fits:
                entry["clock"]["whole_recording_fit"] = fits[name]
        out_topics.append(entry)
    firsts = [i.first_log_ns for i in topics.values() if i.first_log_ns is not None]
    lasts = [i.last_log_ns for i in topics.values() if i.last_log_ns is not None]
    report: dict[str, Any] = {
        "file": str(path),
        "library": rec.library,
        "complete": rec.complete,
        "recovery": vars(rec.recovery),
        "duration_s": round((max(lasts) - min(firsts)) / NS_PER_S, 6) if firsts else 0.0,
        "start_ns": min(firsts) if firsts else None,
        "hand_topic": rec.hand_topic,
        "eye_topic": rec.eye_topic,
        "topics": out_topics,
        "calibration_target": rec.calibration_target(),
        "metadata": sorted(rec.metadata),
    }
    gt = recorded_truth(rec)
    if gt is not None:
        report["ground_truth"] = {
            "time_offset_s": gt.time_offset_s,
            "hand_T_eye": gt.hand_T_eye.tolist(),
            "base_T_target": gt.base_T_target.tolist(),
        }
    return report


def clock_relation(rows: NDArray[np.int64]) -> dict[str, Any]:
    """Device clock vs host clock from ``rows`` (N, 3) = (device_ns, host_ns, stamp_ns).

    ``stamp - device`` is fitted with a line in device time: its value at the first sample is the offset the
    driver applied, its slope the drift (ppm); ``host - stamp`` is the transport and processing delay.
    """
    device = rows[:, 0]
    rel_s = (device - device[0]) / NS_PER_S
    applied = (rows[:, 2] - device).astype(np.float64)
    slope, icpt = np.polyfit(rel_s, applied - applied[0], 1) if np.ptp(rel_s) > 0 else (0.0, 0.0)
    resid = applied - applied[0] - (icpt + slope * rel_s)
    delay_ms = (rows[:, 1] - rows[:, 2]) / NS_PER_MS
    return {
        "samples": len(rows),
        "offset_s": round(float(applied[0] + icpt) / NS_PER_S, 9),
        "drift_ppm": round(float(slope) / (NS_PER_S / 1e6), 4),  # ns per s -> ppm,
        "mapping_residual_us_std": round(float(np.std(resid)) / NS_PER_US, 3),
        "host_minus_stamp_ms_min": round(float(delay_ms.min()), 4),
        "host_minus_stamp_ms_median": round(float(np.median(delay_ms)), 4),
    }
