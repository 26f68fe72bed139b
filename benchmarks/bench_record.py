"""Recorder benchmark: a 500 Hz UR robot (real ur_rtde client against the fake controller) and a simulated
30 fps 1280x720 camera, recorded for ``--duration`` seconds.

Prints a table per stream (samples, rate vs nominal, gaps, drops), the recorder's CPU (process time / wall, and
per thread), its peak memory, and writes a plot of the inter-sample intervals (``--plot``).

    python benchmarks/bench_record.py --duration 60
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main() -> int:
    from station.config import load_config
    from station.recorder import Recorder
    from station.recording import RecordingWriter, open_recording
    from station.simstation import open_station

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds to record (default 60)")
    ap.add_argument("--host", default="127.0.0.199", help="loopback address of the fake UR controller")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--plot", type=Path, default=Path("bench_record.png"), help="where to write the plot")
    ap.add_argument("--keep", type=Path, help="keep the recording here (default: a temporary file)")
    args = ap.parse_args()

    overrides = [
        f"devices.robot.options.host={args.host}",
        f"devices.camera.options.width={args.width}",
        f"devices.camera.options.height={args.height}",
    ]
    config = load_config(ROOT / "configs" / "sim.toml", overrides)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp) / "bench.mcap"
        rc = config.recorder
        writer = RecordingWriter(out, chunk_size=rc.chunk_size_kib * 1024, force=True)
        with open_station(config) as station:
            recorder = Recorder(station.streams, writer, station.metadata, queue_size=rc.queue_size)
            cpu0, wall0 = time.process_time(), time.monotonic()
            result = recorder.run(args.duration)
            cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        size_mb = out.stat().st_size / 1e6
        rec = open_recording(out)
        intervals = {}
        for topic in result.streams:
            t = [m.publish_ns for m in rec.iter_messages([topic], decode=False)]
            intervals[topic] = t

    print(f"recorded {result.duration_s:.1f} s ({result.stop_reason}), {result.messages} messages, {size_mb:.1f} MB")
    print(f"{'stream':<16} {'samples':>8} {'rate Hz':>9} {'nominal':>8} {'rate %':>7} {'gaps':>5} {'max gap':>9} "
          f"{'drops q':>8} {'drops dev':>9} {'latency':>9}")  # fmt: skip
    for topic, s in result.streams.items():
        print(
            f"{topic:<16} {s.get('samples', 0):>8} {s.get('rate_hz', 0):>9.2f} {s.get('nominal_rate_hz') or 0:>8g} "
            f"{s.get('rate_pct_of_nominal') or 0:>7.1f} {s.get('gaps', 0):>5} {1000 * s.get('max_gap_s', 0):>7.1f}ms "
            f"{s['dropped_queue_full']:>8} {s['driver']['dropped']:>9} {s.get('latency_ms_median', 0):>7.2f}ms"
        )
    print(f"recorder process CPU: {cpu:.1f} s in {wall:.1f} s wall = {100 * cpu / wall:.1f} % of one core "
          f"(includes the in-process simulated camera's rendering)")  # fmt: skip
    for name, t in sorted(result.thread_cpu_s.items()):
        print(f"  {name:<18} {t:7.2f} s CPU = {100 * t / wall:5.1f} %")
    print(f"peak memory (max RSS): {peak_mb:.0f} MB")
    if result.error:
        print(f"ERROR: {result.error}")
    _plot(intervals, args.plot)
    return 0 if result.ok else 1


def _plot(stamps: dict[str, list[int]], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
    except ImportError:
        print("matplotlib missing: no plot")
        return
    fig, axes = plt.subplots(len(stamps), 1, figsize=(9, 2.6 * len(stamps)), squeeze=False)
    for ax, (topic, t) in zip(axes[:, 0], stamps.items(), strict=True):
        t_ns = np.asarray(t, dtype=np.int64)
        if len(t_ns) > 1:
            ax.plot((t_ns[1:] - t_ns[0]) / 1e9, np.diff(t_ns) / 1e6, ".", ms=2)
        ax.set_title(f"{topic}: interval between stamps")
        ax.set_ylabel("ms")
    axes[-1, 0].set_xlabel("s since start")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"plot written to {path}")


if __name__ == "__main__":
    sys.exit(main())
