"""Recorder benchmark: a 500 Hz UR robot (real ur_rtde client against the fake controller) and a simulated
30 fps 1280x720 camera, recorded for ``--duration`` seconds, ``--runs`` times.

Prints a table per run (samples, rate vs nominal, gaps, drops per stream; where the robot's gaps came from), the
CPU of the recorder process, of the camera's render worker and of the fake controller, the machine load, and a
summary over the runs; writes a plot of the inter-sample intervals of the last run (``--plot``).

    python benchmarks/bench_record.py --duration 60
    python benchmarks/bench_record.py --duration 30 --runs 3 --camera-mode thread   # rendering in-process
    python benchmarks/bench_record.py --duration 30 --switch-interval default       # Python's 5 ms
    python benchmarks/bench_record.py --duration 30 --config configs/sim_kuka.toml  # another simulated station
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


@dataclass
class RunResult:
    """What one run measured (for the summary over runs)."""

    load_before: tuple[float, float, float]
    robot_pct: float
    robot_dropped: int
    robot_gaps: int
    camera_pct: float
    camera_dropped: int
    cpu_pct: float
    ok: bool


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds to record per run (default 60)")
    ap.add_argument("--runs", type=int, default=1, help="how many recordings (default 1)")
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "sim.toml",
                    help="simulated station to record (default configs/sim.toml)")  # fmt: skip
    ap.add_argument("--host", default="127.0.0.199", help="loopback address of the fake UR controller")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--camera-mode", choices=("process", "thread", "none"), default="process",
                    help="render the simulated camera in a worker process (the station's default), in a thread "
                    "of the recorder process, or record the robot alone")  # fmt: skip
    ap.add_argument("--switch-interval", default="recorder",
                    help="sys.setswitchinterval while recording, seconds; 'recorder' (its default, 0.5 ms) or "
                    "'default' (leave Python's 5 ms)")  # fmt: skip
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority of ur_rtde's receive thread (0: off; needs the privilege)")  # fmt: skip
    ap.add_argument("--render-nice", type=int, default=10, help="niceness of the camera's render worker")
    ap.add_argument("--plot", type=Path, default=Path("bench_record.png"), help="where to write the plot")
    ap.add_argument("--keep", type=Path, help="keep the (last) recording here (default: a temporary file)")
    args = ap.parse_args()
    if args.runs < 1 or args.duration <= 0:
        ap.error("need --runs >= 1 and --duration > 0")

    results = []
    for run in range(1, args.runs + 1):
        print(f"== run {run}/{args.runs}: {_machine_line()}")
        results.append(_one_run(args, plot=run == args.runs))
    if args.runs > 1:
        _print_summary(results)
    return 0 if all(r.ok for r in results) else 1


def _machine_line() -> str:
    load = os.getloadavg()
    return f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores"


def _switch_interval(text: str) -> float | None:
    if text == "recorder":
        return 0.0005
    if text == "default":
        return None
    return float(text)


def _one_run(args: argparse.Namespace, *, plot: bool) -> RunResult:
    from station.config import load_config
    from station.recorder import Recorder
    from station.recording import RecordingWriter, open_recording
    from station.simstation import open_station

    hand = load_config(args.config).device("hand")
    overrides = []
    if hand.driver == "ur_rtde":
        overrides += [f"devices.{hand.name}.options.host={args.host}",
                      f"devices.{hand.name}.options.rt_priority={args.rt_priority}"]  # fmt: skip
    overrides += [
        f"devices.camera.options.width={args.width}",
        f"devices.camera.options.height={args.height}",
        f"devices.camera.options.fps={args.fps}",
        f"devices.camera.options.render_process={'true' if args.camera_mode == 'process' else 'false'}",
    ]
    if args.camera_mode == "process":
        overrides.append(f"devices.camera.options.render_nice={args.render_nice}")
    config = load_config(args.config, overrides)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp) / "bench.mcap"
        rc = config.recorder
        writer = RecordingWriter(out, chunk_size=rc.chunk_size_kib * 1024, force=True)
        with open_station(config) as station:
            streams = [s for s in station.streams if args.camera_mode != "none" or s.role != "eye"]
            twins = station.twins
            recorder = Recorder(streams, writer, station.metadata, queue_size=rc.queue_size,
                                switch_interval_s=_switch_interval(args.switch_interval))  # fmt: skip
            cpu0, wall0 = time.process_time(), time.monotonic()
            result = recorder.run(args.duration)
            cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        drivers = {s.topics.main: s.driver.describe() for s in streams}
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        size_mb = out.stat().st_size / 1e6
        intervals: dict[str, list[int]] = {}
        if plot:
            rec = open_recording(out)
            for topic in result.streams:
                intervals[topic] = [m.publish_ns for m in rec.iter_messages([topic], decode=False)]

    print(f"recorded {result.duration_s:.1f} s ({result.stop_reason}), {result.messages} messages, {size_mb:.1f} MB; "
          f"camera rendering: {args.camera_mode}, switch interval: {args.switch_interval}, "
          f"rt_priority: {args.rt_priority}, render_nice: {args.render_nice}")  # fmt: skip
    print(f"{'stream':<16} {'samples':>8} {'rate Hz':>9} {'nominal':>8} {'rate %':>7} {'gaps':>5} {'max gap':>9} "
          f"{'drops q':>8} {'drops dev':>9} {'latency':>9}")  # fmt: skip
    for topic, s in result.streams.items():
        print(
            f"{topic:<16} {s.get('samples', 0):>8} {s.get('rate_hz', 0):>9.2f} {s.get('nominal_rate_hz') or 0:>8g} "
            f"{s.get('rate_pct_of_nominal') or 0:>7.1f} {s.get('gaps', 0):>5} {1000 * s.get('max_gap_s', 0):>7.1f}ms "
            f"{s['dropped_queue_full']:>8} {s['driver']['dropped']:>9} {s.get('latency_ms_median', 0):>7.2f}ms"
        )
    robot, camera = _find(drivers, hand.driver), _find(drivers, "sim_camera")
    if robot is not None:
        st = robot.get("stats", {})
        received, lost = st.get("samples", 0), st.get("dropped", 0)
        print(f"hand ({hand.driver}): received {received} of {received + lost} sent while recording "
              f"({100 * received / max(received + lost, 1):.2f} %), {st.get('gaps', 0)} gaps")  # fmt: skip
    if robot is not None and hand.driver == "ur_rtde":
        print(f"robot gaps: {robot.get('gaps_poller_late', '?')} with the poller late (> half a period between "
              f"polls), {robot.get('gaps_upstream', '?')} upstream (polled throughout, packets arrived bunched: "
              f"ur_rtde's receive thread or the controller late); longest poll gap "
              f"{robot.get('poll_gap_max_ms', 0):.1f} ms")  # fmt: skip
    for twin in twins:
        st = getattr(twin, "stats", {})
        if "late_max_us" not in st:  # the simulated KUKA controller, the simulated tracker
            print(f"{getattr(twin, 'name', 'twin')}: {', '.join(f'{k} {v}' for k, v in st.items())}")
        else:
            print(f"fake controller: {st['packages']} packages, {st['late_over_half_period']} ticks sent > half a "
                  f"period late (max {st['late_max_us'] / 1000:.1f} ms), {st['skipped_ticks']} skipped, "
                  f"CPU {st.get('cpu_ms', 0) / 1000:.1f} s = {st.get('cpu_ms', 0) / 10 / wall:.1f} %")  # fmt: skip
    print(f"recorder process CPU: {cpu:.1f} s in {wall:.1f} s wall = {100 * cpu / wall:.1f} % of one core")
    for name, t in sorted(result.thread_cpu_s.items()):
        print(f"  {name:<18} {t:7.2f} s CPU = {100 * t / wall:5.1f} %")
    if camera is not None and camera.get("worker_cpu_s") is not None:
        print(f"camera render worker CPU: {camera['worker_cpu_s']:.1f} s = {100 * camera['worker_cpu_s'] / wall:.1f} "
              f"%, {camera['worker_render_ms_mean']:.1f} ms per frame; dropped: {camera['render_dropped']} "
              f"render, {camera['queue_dropped']} queue")  # fmt: skip
    print(f"peak memory (max RSS): {peak_mb:.0f} MB; {_machine_line()} after the run")
    if result.error:
        print(f"ERROR: {result.error}")
    if plot:
        _plot(intervals, args.plot)
    robot_s = _stream(result.streams, drivers, hand.driver)
    camera_s = _stream(result.streams, drivers, "sim_camera")
    return RunResult(
        load_before,
        float(robot_s.get("rate_pct_of_nominal") or 0.0),
        int(robot_s.get("driver", {}).get("dropped", 0)),
        int(robot_s.get("gaps", 0)),
        float(camera_s.get("rate_pct_of_nominal") or 0.0),
        int(camera_s.get("driver", {}).get("dropped", 0)),
        100 * cpu / wall,
        result.ok,
    )


def _find(drivers: dict[str, dict[str, Any]], name: str) -> dict[str, Any] | None:
    return next((d for d in drivers.values() if d.get("driver") == name), None)


def _stream(streams: dict[str, dict[str, Any]], drivers: dict[str, dict[str, Any]], name: str) -> dict[str, Any]:
    """The recorder's summary of the stream whose driver is ``name`` (empty when not recorded)."""
    return next((streams[t] for t, d in drivers.items() if d.get("driver") == name and t in streams), {})


def _print_summary(results: list[RunResult]) -> None:
    print(f"\n{'run':>3} {'load 1m':>8} {'robot %':>8} {'gaps':>6} {'dropped':>8} {'camera %':>9} {'dropped':>8} "
          f"{'CPU %':>6}")  # fmt: skip
    for i, r in enumerate(results, 1):
        print(f"{i:>3} {r.load_before[0]:>8.2f} {r.robot_pct:>8.2f} {r.robot_gaps:>6} {r.robot_dropped:>8} "
              f"{r.camera_pct:>9.2f} {r.camera_dropped:>8} {r.cpu_pct:>6.1f}")  # fmt: skip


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
