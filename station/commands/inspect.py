"""``station inspect run.mcap [--recover] [--json]``: topics, counts, rates, gaps, duration and clock relations."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="an .mcap recording")
    parser.add_argument("--recover", action="store_true", help="read a damaged file (recorder killed) up to the damage")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def summarize(path: Path, recover: bool = False) -> dict[str, Any]:
    """Everything ``inspect`` reports, as plain data."""
    import numpy as np

    from station.capture.recorder import timing_summary
    from station.recording.reader import open_recording
    from station.recording.topics import RAW_SCHEMA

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
    out_topics = []
    for name, info in topics.items():
        log_ns, pub_ns, seq_arr = (np.array(v, dtype=np.int64) for v in times[name])
        entry: dict[str, Any] = {"topic": name, "schema": info.schema, "count": info.count}
        if info.count >= 2:
            entry.update(timing_summary(log_ns, pub_ns, seq_arr, nominal.get(name)))
            entry["log_rate_hz"] = round(float((len(log_ns) - 1) / ((log_ns[-1] - log_ns[0]) / 1e9)), 4)
        if name in raw and len(raw[name]) >= 2:
            entry["clock"] = clock_relation(np.array(raw[name], dtype=np.int64))
        out_topics.append(entry)
    firsts = [i.first_log_ns for i in topics.values() if i.first_log_ns is not None]
    lasts = [i.last_log_ns for i in topics.values() if i.last_log_ns is not None]
    report: dict[str, Any] = {
        "file": str(path),
        "library": rec.library,
        "complete": rec.complete,
        "recovery": vars(rec.recovery),
        "duration_s": round((max(lasts) - min(firsts)) / 1e9, 6) if firsts else 0.0,
        "start_ns": min(firsts) if firsts else None,
        "hand_topic": rec.hand_topic,
        "eye_topic": rec.eye_topic,
        "topics": out_topics,
        "calibration_target": rec.calibration_target(),
        "metadata": sorted(rec.metadata),
    }
    gt = rec.ground_truth()
    if gt is not None:
        report["ground_truth"] = {
            "time_offset_s": gt.time_offset_s,
            "hand_T_eye": gt.hand_T_eye.tolist(),
            "base_T_target": gt.base_T_target.tolist(),
        }
    return report


def clock_relation(rows: Any) -> dict[str, Any]:
    """Device clock vs host clock from ``rows`` (N, 3) = (device_ns, host_ns, stamp_ns).

    ``stamp - device`` is fitted with a line in device time: its value at the first sample is the offset the
    driver applied, its slope the drift (ppm); ``host - stamp`` is the transport and processing delay.
    """
    import numpy as np

    device = rows[:, 0]
    rel_s = (device - device[0]) / 1e9
    applied = (rows[:, 2] - device).astype(np.float64)
    slope, icpt = np.polyfit(rel_s, applied - applied[0], 1) if np.ptp(rel_s) > 0 else (0.0, 0.0)
    resid = applied - applied[0] - (icpt + slope * rel_s)
    delay_ms = (rows[:, 1] - rows[:, 2]) / 1e6
    return {
        "samples": len(rows),
        "offset_s": round(float(applied[0] + icpt) / 1e9, 9),
        "drift_ppm": round(float(slope) / 1e3, 4),
        "mapping_residual_us_std": round(float(np.std(resid)) / 1e3, 3),
        "host_minus_stamp_ms_min": round(float(delay_ms.min()), 4),
        "host_minus_stamp_ms_median": round(float(np.median(delay_ms)), 4),
    }


def format_summary(r: dict[str, Any]) -> str:
    rec = r["recovery"]
    lines = [f"{r['file']}  ({rec['file_bytes'] / 1e6:.2f} MB, {r['library']})"]
    if r["complete"]:
        lines.append(f"complete; {r['duration_s']:.3f} s; hand {r['hand_topic']}, eye {r['eye_topic']}")
    else:
        lines.append(
            f"RECOVERED {rec['messages']} messages ({rec['good_bytes']} of {rec['file_bytes']} bytes; stopped by "
            f"{rec['stopped_by'] or 'missing footer'}); {r['duration_s']:.3f} s"
        )
    lines.append(
        f"  {'topic':<22} {'schema':<28} {'count':>7} {'rate Hz':>9} {'%nom':>6} {'gaps':>5} {'max gap':>9} "
        f"{'latency':>9}"
    )
    for t in r["topics"]:
        pct = t.get("rate_pct_of_nominal")
        lat = t.get("latency_ms_median")
        lines.append(
            f"  {t['topic']:<22} {t['schema']:<28} {t['count']:>7} {t.get('rate_hz', 0.0):>9.2f} "
            f"{'-' if pct is None else f'{pct:.1f}':>6} {t.get('gaps', 0):>5} "
            f"{1000 * t.get('max_gap_s', 0.0):>7.1f}ms {'-' if lat is None else f'{lat:.2f}ms':>9}"
        )
    clocks = [t for t in r["topics"] if "clock" in t]
    if clocks:
        lines.append("clock relations (device -> host, from the raw channels):")
        for t in clocks:
            c = t["clock"]
            lines.append(
                f"  {t['topic']:<22} offset {c['offset_s']:.6f} s, drift {c['drift_ppm']:+.2f} ppm, mapping residual "
                f"{c['mapping_residual_us_std']:.1f} us, host - stamp min {c['host_minus_stamp_ms_min']:.3f} ms "
                f"median {c['host_minus_stamp_ms_median']:.3f} ms"
            )
    if r.get("calibration_target"):
        lines.append(f"calibration target: {json.dumps(r['calibration_target'])}")
    if "ground_truth" in r:
        lines.append(f"ground truth: time_offset_s = {r['ground_truth']['time_offset_s']:+.6f}")
    lines.append(f"metadata records: {', '.join(r['metadata']) or 'none'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    report = summarize(args.recording, recover=args.recover)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(format_summary(report))
    return 0
