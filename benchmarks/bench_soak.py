"""Soak benchmark: one long ``station record`` of a simulated station (default ``station/configs/sim.toml``: UR at
500 Hz over RTDE and the synthetic 1280x720 camera at 30 fps), run as the user runs it (a child process), watched from
outside.

Every second it reads the resident memory (VmRSS) and the peak (VmHWM) of the recorder and of every process below
it (device processes, the fake controller, the camera's render worker) and the size of the growing file. At the
end it reads the finished file. It prints

- memory per process at 10 s, at every minute and at the end (RSS), the peak, and the change from 1 minute to the
  end;
- file size at every minute and the growth per minute;
- per topic over the whole run: samples, rate, share of the nominal rate, gaps (steps over 1.5 periods) and the
  largest, as the recording's own summary has them.

    nice -n 5 python benchmarks/bench_soak.py --duration 600
    python benchmarks/bench_soak.py --duration 120 --set devices.camera.options.width=640 \
        --set devices.camera.options.height=480
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.support import descendants, machine_line  # noqa: E402

MB = 1024.0  # kB per MB in /proc/<pid>/status
#: seconds after the recording started of the first memory column ("start": every process running)
START_S = 10.0


@dataclass
class ProcessTrace:
    """Memory of one process over the run: (seconds since the recording started, RSS MB) and the peak."""

    label: str
    ppid: int
    rss: list[tuple[float, float]] = field(default_factory=list)
    hwm_mb: float = 0.0

    def rss_at(self, t_s: float) -> float | None:
        """The RSS of the last sample at or before ``t_s`` (None before the first one)."""
        best = None
        for t, mb in self.rss:
            if t <= t_s:
                best = mb
        return best


def _status(pid: int) -> tuple[float, float] | None:
    """(VmRSS MB, VmHWM MB) of ``pid``, None when it is gone."""
    rss = hwm = None
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1]) / MB
                elif line.startswith("VmHWM:"):
                    hwm = int(line.split()[1]) / MB
    except (OSError, ValueError):
        return None
    return None if rss is None or hwm is None else (rss, hwm)


def _label(pid: int, root: int) -> str:
    """What a process of the station is, from its name and command line."""
    if pid == root:
        return "recorder (station record)"
    try:
        with open(f"/proc/{pid}/comm") as f:
            comm = f.read().strip()
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return f"pid {pid}"
    if comm == "station-detect":
        return "detection worker (station-detect)"
    if comm.startswith("station-"):
        return f"device process {comm}"
    if "resource_tracker" in cmd:
        return "multiprocessing resource tracker"
    if "spawn_main" in cmd or "multiprocessing" in cmd:
        return f"spawned child ({comm})"
    return comm


def _ppid(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return 0


def _relabel_spawned(traces: dict[int, ProcessTrace], root: int) -> None:
    """Name the spawned children by their parent: the camera's render worker, the fake controller."""
    for trace in traces.values():
        if not trace.label.startswith("spawned child"):
            continue
        ppid = trace.ppid
        parent = traces.get(ppid)
        if ppid == root:
            trace.label = "simulated hand device (twin process)"
        elif parent is not None and "camera" in parent.label:
            trace.label = "camera render worker"
        elif parent is not None:
            trace.label = f"child of {parent.label}"


def _watch(proc: subprocess.Popen[str], out: Path, t0: float, traces: dict[int, ProcessTrace],
           sizes: list[tuple[float, int]]) -> None:  # fmt: skip
    """Sample memory and file size once a second until ``proc`` ends."""
    next_size = 0.0
    while proc.poll() is None:
        now = time.monotonic() - t0
        for pid in [proc.pid, *descendants(proc.pid)]:
            st = _status(pid)
            if st is None:
                continue
            trace = traces.get(pid)
            if trace is None:
                trace = traces[pid] = ProcessTrace(_label(pid, proc.pid), _ppid(pid))
            elif trace.label.startswith("spawned child"):  # it may name itself once it runs (station-detect)
                trace.label = _label(pid, proc.pid)
            trace.rss.append((now, st[0]))
            trace.hwm_mb = max(trace.hwm_mb, st[1])
        if now >= next_size:
            next_size += 60.0
            try:
                sizes.append((now, out.stat().st_size))
            except OSError:
                sizes.append((now, 0))
        time.sleep(1.0)


def _print_memory(traces: dict[int, ProcessTrace], end_s: float) -> None:
    minutes = [60.0 * m for m in range(1, int(end_s // 60.0) + 1)]
    print(f"\nmemory per process (RSS MB at {START_S:g} s, at every minute and at the end, {end_s:.0f} s; peak VmHWM)")
    print(f"  {'process':<40} {'pid':>7} {START_S:>5.0f}s " + " ".join(f"{m / 60:>5.0f}m" for m in minutes)
          + f" {'end':>7} {'1m->end':>8} {'peak':>7}")  # fmt: skip
    for pid, tr in sorted(traces.items()):
        at = [tr.rss_at(m) for m in [START_S, *minutes]]
        at1, end = tr.rss_at(60.0), tr.rss_at(end_s)
        change = "" if at1 is None or end is None else f"{end - at1:+8.1f}"
        cols = " ".join("      " if v is None else f"{v:6.1f}" for v in at)
        fe = "" if end is None else f"{end:7.1f}"
        print(f"  {tr.label:<40} {pid:>7} {cols} {fe:>7} {change:>8} {tr.hwm_mb:7.1f}")


def _print_sizes(sizes: list[tuple[float, int]], final: int, end_s: float) -> None:
    print("\nfile size")
    print(f"  {'t s':>7} {'MB':>9} {'MB in the last minute':>22}")
    prev = None
    for t, size in [*sizes, (end_s, final)]:
        growth = "" if prev is None else f"{(size - prev) / 1e6:22.1f}"
        print(f"  {t:7.0f} {size / 1e6:9.1f} {growth:>22}")
        prev = size
    if end_s > 0:
        print(f"  mean {final / 1e6 / (end_s / 60.0):.1f} MB per minute")


def _print_streams(path: Path) -> None:
    from station.recording.reader import open_recording

    rec = open_recording(path)
    stats = rec.stats() or {}
    print("\nstreams over the whole run (the recording's summary)")
    print(f"  {'topic':<22} {'samples':>8} {'rate Hz':>9} {'% nominal':>10} {'gaps':>6} {'max gap ms':>11}"
          f" {'dropped':>8}")  # fmt: skip
    for topic, s in stats.items():
        print(f"  {topic:<22} {s.get('samples', 0):>8} {s.get('rate_hz', 0.0):>9.2f} "
              f"{s.get('rate_pct_of_nominal', float('nan')):>10.3f} {s.get('gaps', 0):>6} "
              f"{1e3 * s.get('max_gap_s', 0.0):>11.1f} {s.get('dropped_queue_full', 0):>8}")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0, help="seconds to record (default 600)")
    ap.add_argument("--config", type=Path, default=ROOT / "station" / "configs" / "sim.toml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed to station record")
    ap.add_argument("--keep", type=Path, help="keep the recording here (default: a temporary file)")
    args = ap.parse_args()
    print(machine_line())
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp) / "soak.mcap"
        cmd = [sys.executable, "-m", "station.cli", "record", "--config", str(args.config),
               "--duration", str(args.duration), "--out", str(out), "--overwrite"]  # fmt: skip
        for item in args.set:
            cmd += ["--set", item]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        errors = open(Path(tmp) / "stderr.txt", "w+")  # the recorder's warnings and its last error line
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=errors, text=True)
        assert proc.stdout is not None
        first = proc.stdout.readline()  # "recording ... to ... until ...": the devices stream
        t0 = time.monotonic()
        print(first.strip())
        traces: dict[int, ProcessTrace] = {}
        sizes: list[tuple[float, int]] = []
        _watch(proc, out, t0, traces, sizes)
        end_s = time.monotonic() - t0
        rest = proc.stdout.read()
        _relabel_spawned(traces, proc.pid)
        print(f"station record exited with {proc.returncode} after {end_s:.0f} s")
        print(rest.strip())
        errors.seek(0)
        warned = errors.read().strip().splitlines()
        errors.close()
        if warned:
            print(f"stderr ({len(warned)} lines, the last 10):")
            print("\n".join(f"  {line}" for line in warned[-10:]))
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        _print_memory(traces, end_s - 2.0)
        if out.exists():
            _print_sizes(sizes, out.stat().st_size, end_s)
            if proc.returncode == 0:
                _print_streams(out)
    return 0 if proc.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
