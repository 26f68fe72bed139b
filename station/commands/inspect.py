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
            fit = c.get("whole_recording_fit")
            if fit:
                drifts = ", ".join(
                    f"{s['drift_ppm']:+.2f} ppm{' (held at the limit)' if s.get('drift_at_limit') else ''} over "
                    f"{s['span_s']:.1f} s"
                    for s in fit["sessions"]
                )
                moved = fit["recorded_minus_fitted_us"]
                lines.append(
                    f"  {'':<22} calibration refits it over the whole recording: drift {drifts}; the recorded stamps "
                    f"are {moved['rms_about_median']:.1f} us rms (max {moved['max_abs']:.1f} us) off the fit"
                )
    if r.get("calibration_target"):
        lines.append(f"calibration target: {json.dumps(r['calibration_target'])}")
    if "ground_truth" in r:
        lines.append(f"ground truth: time_offset_s = {r['ground_truth']['time_offset_s']:+.6f}")
    lines.append(f"metadata records: {', '.join(r['metadata']) or 'none'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from station.recording.inspect import summarize

    report = summarize(args.recording, recover=args.recover)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(format_summary(report))
    return 0
