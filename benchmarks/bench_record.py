"""Recorder benchmark: a 500 Hz UR robot (the fake controller over RTDE, read by the configured client: the RTDE
stream reader by default, ``--client ur_rtde`` polls the ur_rtde client) and a simulated 30 fps 1280x720 camera,
recorded for ``--duration`` seconds, ``--runs`` times.

Modes (``--mode``):

- ``headless`` (default): what ``station record`` does: each device reads in a process of its own
  (:mod:`station.capture.acquisition`), the recorder in this process writes what they hand over;
- ``tui``: the real terminal UI (:class:`station.tui.app.StationApp`) driven headless by Textual's Pilot at its
  normal redraw rate with the capture coach running: ``r`` starts the recording, ``r`` stops it;
- ``inprocess``: the devices read in threads of the recorder process (the layout before the acquisition
  processes), for comparison.

``--calibrate`` (``--mode tui``): after the second ``r``, press ``c`` as soon as the file is finalised and time,
from the second ``r``, the file, the result on screen and the report written (the issue's "second r to the
result on screen"); ``--no-warm`` without the calibration process the TUI starts when the recording starts.

``--background-calibration`` first records ``--calibration-recording`` seconds, then calibrates that file in the
background (the TUI's ``c``: a niced process of its own) while the measured recording runs.

Per run it prints, from the recorded file: robot samples against the controller's sequence (``seq`` counts the
requested periods, so missing samples are exact), gaps above 1.5 and 2 periods, where the robot's gaps came from
(the fake controller's skipped ticks are gaps upstream), the camera's frames against its frame counter, the
delay from the request to the first written sample; and the CPU and peak memory (VmHWM) of every process of the
station, and the machine's load average before and after.

    python benchmarks/bench_record.py --duration 60
    python benchmarks/bench_record.py --duration 60 --mode tui
    python benchmarks/bench_record.py --duration 60 --mode tui --background-calibration
    python benchmarks/bench_record.py --duration 60 --mode tui --no-detect  # without detection while recording
    python benchmarks/bench_record.py --duration 60 --mode tui --calibrate [--no-warm]  # second r to the result
    python benchmarks/bench_record.py --duration 30 --config sim_kuka  # another simulated station
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from common.threads import limit_blas_threads  # noqa: E402

limit_blas_threads()  # before numpy loads, as `station tui` does (its processes inherit it)

import numpy as np  # noqa: E402

from benchmarks.support import descendants  # noqa: E402

CpuMark = dict[int, tuple[str, int, float, float]]

_CLK = os.sysconf("SC_CLK_TCK")


# -- the processes of the station -------------------------------------------------------------------------------
def _proc_info(pid: int) -> tuple[str, int, float, float] | None:
    """(name, parent pid, CPU s, VmHWM MB) of ``pid``, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        ppid = int(fields[1])
        cpu = (int(fields[11]) + int(fields[12])) / _CLK
        hwm = 0.0
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    hwm = int(line.split()[1]) / 1024.0
        return name, ppid, cpu, hwm
    except (OSError, ValueError, IndexError):
        return None


class ProcessSampler:
    """Samples this process and its descendants every 0.5 s: CPU between :meth:`mark` and :meth:`stop`, peak
    memory; a process that ends in between keeps its last sample."""

    def __init__(self) -> None:
        self.first: dict[int, float] = {}
        self.last: dict[int, tuple[str, int, float, float]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="bench-sampler", daemon=True)
        self.t0 = self.t1 = 0.0

    def _sample(self) -> None:
        me = os.getpid()
        for pid in [me, *descendants(me)]:
            info = _proc_info(pid)
            if info is not None:
                self.last[pid] = info
                self.first.setdefault(pid, info[2])

    def _loop(self) -> None:
        while not self._stop.wait(0.5):
            self._sample()

    def mark(self) -> None:
        self._sample()
        self.first = {pid: info[2] for pid, info in self.last.items()}
        self.t0 = time.monotonic()
        self._thread.start()

    def stop(self) -> None:
        self._sample()
        self.t1 = time.monotonic()
        self._stop.set()
        self._thread.join()

    def table(self, labels: dict[int, str]) -> list[str]:
        wall = max(1e-9, self.t1 - self.t0)
        me = os.getpid()
        lines = [f"  {'process':<34} {'pid':>7} {'CPU s':>7} {'% core':>7} {'peak MB':>8}"]
        for pid, (name, ppid, cpu, hwm) in sorted(self.last.items()):
            label = labels.get(pid) or ("this process (" + name + ")" if pid == me else name)
            if pid not in labels and ppid in labels:
                label = f"{name}, child of {labels[ppid]}"
            used = cpu - self.first.get(pid, 0.0)
            lines.append(f"  {label:<34} {pid:>7} {used:>7.1f} {100 * used / wall:>7.1f} {hwm:>8.0f}")
        return lines


# -- analysis of the recorded file ------------------------------------------------------------------------------
@dataclass
class RunResult:
    mode: str
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float] = (0.0, 0.0, 0.0)
    robot_expected: int = 0
    robot_recorded: int = 0
    robot_gaps_2p: int = 0
    robot_max_gap_ms: float = 0.0
    upstream_skipped: int = 0
    camera_expected: int = 0
    camera_recorded: int = 0
    first_sample_ms: float | None = None
    calibration_overlap_s: float | None = None
    #: --calibrate: seconds from the second r to the file, the result on screen, the report
    second_r: dict[str, float] = field(default_factory=dict)
    #: --calibrate: CPU s of each process of the station from the second r to the file and from the file to the
    #: result on screen (label -> (to the file, to the result))
    second_r_cpu: dict[str, tuple[float, float]] = field(default_factory=dict)
    error: str | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def robot_pct(self) -> float:
        return 100.0 * self.robot_recorded / self.robot_expected if self.robot_expected else 0.0

    @property
    def camera_pct(self) -> float:
        return 100.0 * self.camera_recorded / self.camera_expected if self.camera_expected else 0.0


def _analyse(
    path: Path, rate_hz: float, fps: float, res: RunResult, start_ns: int | None, camera_info: dict[str, Any]
) -> None:
    from station.recording.reader import open_recording
    from station.recording.topics import CAMERA_IMAGE, ROBOT_POSE

    rec = open_recording(path)
    robot = rec.read_pose_stream(rec.hand_topic or ROBOT_POSE)
    seq = robot.seq
    res.robot_recorded = len(seq)
    res.robot_expected = int(seq[-1] - seq[0] + 1) if len(seq) else 0
    dt = np.diff(robot.t_ns) / 1e9
    res.robot_gaps_2p = int(np.count_nonzero(dt > 2.0 / rate_hz))
    res.robot_max_gap_ms = float(dt.max() * 1e3) if len(dt) else 0.0
    frames = [m.sequence for m in rec.iter_messages([rec.eye_topic or CAMERA_IMAGE], decode=False)]
    res.camera_recorded = len(frames)
    res.camera_expected = int(frames[-1] - frames[0] + 1) if frames else 0
    if start_ns is not None and len(robot.log_ns):
        res.first_sample_ms = (int(robot.log_ns[0]) - start_ns) / 1e6
    print(f"robot: {res.robot_recorded} of {res.robot_expected} samples = {res.robot_pct:.3f} %, "
          f"{res.robot_expected - res.robot_recorded} missing; {res.robot_gaps_2p} gaps above 2 periods, largest "
          f"{res.robot_max_gap_ms:.1f} ms")  # fmt: skip
    print(f"camera: {res.camera_recorded} of {res.camera_expected} frames = {res.camera_pct:.2f} % "
          f"(nominal {fps:g} fps)")  # fmt: skip
    if camera_info:
        print(f"camera twin: {camera_info.get('render_dropped', '?')} frames not rendered in time (upstream), "
              f"{camera_info.get('queue_dropped', '?')} dropped in the driver's queue")  # fmt: skip
    if res.first_sample_ms is not None:
        print(f"first robot sample written {res.first_sample_ms:.2f} ms after the request (one period "
              f"{1e3 / rate_hz:.1f} ms)")  # fmt: skip


def _twin_lines(twins: Any, wall: float, res: RunResult) -> None:
    for twin in twins:
        st = getattr(twin, "stats", {})
        if "late_max_us" in st:
            res.upstream_skipped = int(st["skipped_ticks"])
            print(f"fake controller: {st['packages']} packages, {st['skipped_ticks']} ticks skipped (gaps upstream), "
                  f"{st.get('burst_ticks', 0)} sent late in bursts, "
                  f"{st['late_over_half_period']} sent > half a period late (max {st['late_max_us'] / 1000:.1f} ms),"
                  f" CPU {st.get('cpu_ms', 0) / 1000:.1f} s")  # fmt: skip


# -- the modes --------------------------------------------------------------------------------------------------
def _hand_rate_hz(args: argparse.Namespace) -> float:
    """The hand device's nominal rate in the station recorded (what a gap of two periods is measured against)."""
    rate = _config(args).device("hand").nominal_rate_hz
    return float(rate) if rate else 500.0


def _config(args: argparse.Namespace) -> Any:
    from station.config import load_config

    hand = load_config(args.config).device("hand")
    overrides = [
        f"devices.camera.options.width={args.width}",
        f"devices.camera.options.height={args.height}",
        f"devices.camera.options.fps={args.fps}",
        f"recorder.detect={'false' if args.no_detect else 'true'}",
    ]
    if hand.driver == "ur_rtde":  # the UR twin's address and client; the other twins keep their config's
        if args.host:  # else the station draws a free loopback address for its fake controller
            overrides.append(f'devices.{hand.name}.options.host="{args.host}"')
        if args.client:
            overrides.append(f'devices.{hand.name}.options.client="{args.client}"')
        if args.rt_priority is not None:
            overrides.append(f"devices.{hand.name}.options.rt_priority={args.rt_priority}")
    return load_config(args.config, overrides)


def _calibration_recording(config: Any, out: Path, seconds: float) -> Path:
    from station.capture.headless import record_session
    from station.errors import StationError

    path = out / "for-calibration.mcap"
    result = record_session(config, path, seconds, force=True)
    if result.error is not None:
        raise StationError(result.error)
    return path


def _run_headless(args: argparse.Namespace, tmp: Path, res: RunResult, sampler: ProcessSampler) -> Path:
    from station.capture.acquisition import Acquisition
    from station.capture.inprocess import InProcessAcquisition
    from station.capture.recorder import Recorder, open_writer
    from station.devices import open_station
    from station.tui.background import calibrate_in_background

    config = _config(args)
    calib_thread = None
    calib_span: list[float] = []
    if args.background_calibration:
        source = _calibration_recording(config, tmp, args.calibration_recording)

        def calibrate() -> None:
            t0 = time.monotonic()
            try:
                calibrate_in_background(source, tmp)
            except Exception as exc:  # reported, the benchmark goes on
                res.notes.append(f"background calibration: {exc}")
            calib_span.extend([t0, time.monotonic()])

        calib_thread = threading.Thread(target=calibrate, name="bench-calibration")
    out = args.keep or tmp / "bench.mcap"
    rc = config.recorder
    writer = open_writer(out, rc, force=True)
    with open_station(config) as station:
        twins = station.twins
        labels = {t.pid: "fake UR controller" for t in twins if getattr(t, "pid", None)}
        source_acq: Acquisition | InProcessAcquisition
        if args.mode == "inprocess":
            source_acq = InProcessAcquisition(station.streams, read_timeout_s=rc.read_timeout_s).start()
        else:
            source_acq = Acquisition(station.streams, read_timeout_s=rc.read_timeout_s).start()
            for topic, pid in source_acq.pids().items():
                labels[pid] = f"device process {topic}"
        streams = source_acq.streams
        try:
            recorder = Recorder(source_acq, writer, station.metadata, config=rc)
            if calib_thread is not None:
                calib_thread.start()
            sampler.mark()
            start_ns = time.time_ns()
            result = recorder.run(args.duration)
            sampler.stop()
        finally:
            source_acq.close()
        if calib_thread is not None:
            calib_thread.join()
            if calib_span:
                res.calibration_overlap_s = min(calib_span[1], sampler.t1) - max(calib_span[0], sampler.t0)
    _twin_lines(twins, sampler.t1 - sampler.t0, res)  # their statistics arrive when they stop
    res.error = result.error
    robot = next((s.driver.describe() for s in streams if s.driver.name == "ur_rtde"), {})
    print(
        f"robot driver: {robot.get('gaps_poller_late', '?')} gaps with the poller late, "
        f"{robot.get('gaps_upstream', '?')} upstream; longest poll gap {robot.get('poll_gap_max_ms', 0):.1f} ms"
    )
    labels[os.getpid()] = "recorder (writer" + (", devices)" if args.mode == "inprocess" else ")")
    camera = next((s.driver.describe() for s in streams if s.driver.name == "sim_camera"), {})
    _analyse(out, _hand_rate_hz(args), args.fps, res, None if args.mode == "inprocess" else start_ns, camera)
    print("\n".join(sampler.table(labels)))
    return out


async def _until(pilot: Any, cond: Any, timeout_s: float, what: str) -> None:
    """Let the app run until ``cond()`` holds; RuntimeError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        await pilot.pause(0.1)


async def _second_r(args: argparse.Namespace, pilot: Any, app: Any) -> tuple[float, CpuMark]:
    """Press the second ``r`` and wait for the file; when it was pressed and (``--calibrate``) the CPU then."""
    previous = app.last_recording
    cpu = _cpu_now() if args.calibrate else {}
    t = time.monotonic()
    await pilot.press("r")
    await _until(pilot, lambda: app.last_recording not in (None, previous), 30, "the file")
    return t, cpu


def _cpu_now() -> CpuMark:
    """:func:`_proc_info` of this process and of every process below it, now."""
    me = os.getpid()
    found = {pid: _proc_info(pid) for pid in [me, *descendants(me)]}
    return {pid: info for pid, info in found.items() if info is not None}


def _cpu_between(marks: list[CpuMark], labels: dict[int, str]) -> dict[str, tuple[float, ...]]:
    """CPU s of each process between consecutive ``marks``, by label: a process that started in between counts
    from 0, one that ended in between (its last CPU unknown) counts 0."""
    out: dict[str, tuple[float, ...]] = {}
    pids = sorted({pid for m in marks for pid in m})
    for pid in pids:
        info = next(m[pid] for m in reversed(marks) if pid in m)
        name, ppid = info[0], info[1]
        label = labels.get(pid) or (f"{name}, child of {labels[ppid]}" if ppid in labels else name)
        cpus = [m[pid][2] if pid in m else None for m in marks]
        steps = [0.0 if b is None else b - (a or 0.0) for a, b in itertools.pairwise(cpus)]
        out[f"{label} ({pid})"] = tuple(steps)
    return out


async def _second_r_to_result(args: argparse.Namespace, pilot: Any, app: Any, t_r2: float, res: RunResult,
                              cpu_r2: CpuMark, labels: dict[int, str]) -> None:  # fmt: skip
    """``--calibrate``: press ``c`` once the file is there; the times from the second ``r`` to the file, the result
    on screen and the report written, and the CPU of every process from the second ``r`` to the file and from the
    file to the result (``cpu_r2``: :func:`_cpu_now` at the second ``r``)."""
    from station.tui.widgets import ResultPanel

    if not args.calibrate:
        return
    t_file = time.monotonic()
    cpu_file = _cpu_now()
    await pilot.press("c")
    worker = app._jobs["calibrate"]
    panel = app.query_one("#result", ResultPanel)
    shown = lambda: app.outcome is not None or getattr(panel, "refusal", None)  # noqa: E731
    await _until(pilot, shown, 600, "the result on screen")
    t_result = time.monotonic()
    cpu_result = _cpu_now()
    await _until(pilot, lambda: worker.is_finished, 600, "the report")
    t_report = time.monotonic()
    verdict = app.outcome.verdict if app.outcome is not None else "refused"
    res.notes.append(f"calibration: {verdict}")
    from station.commands.record_print import format_detection
    from station.recording.reader import open_recording
    from station.recording.topics import META_DETECTION_STATS

    rec = open_recording(app.last_recording)  # what the calibration had to detect itself
    if META_DETECTION_STATS in rec.metadata:
        res.notes.append(format_detection(rec.metadata_json(META_DETECTION_STATS)).strip())
    res.second_r = {"file finalised": t_file - t_r2, "result on screen": t_result - t_r2,
                    "report written": t_report - t_r2}  # fmt: skip
    labels = {**labels, os.getpid(): "UI (Textual, writer, coach)"}
    steps = _cpu_between([cpu_r2, cpu_file, cpu_result], labels)
    res.second_r_cpu = {k: (v[0], v[1]) for k, v in steps.items() if v[0] + v[1] >= 0.005}


def _run_tui(args: argparse.Namespace, tmp: Path, res: RunResult, sampler: ProcessSampler) -> Path:
    from station.tui.app import StationApp
    from station.tui.widgets import CalibrationRow

    config = _config(args)
    source = _calibration_recording(config, tmp, args.calibration_recording) if args.background_calibration else None
    app = StationApp(config, tmp, processes=None)
    app._warm_calibration = (lambda *_: None) if args.no_warm else app._warm_calibration  # type: ignore[method-assign]
    labels: dict[int, str] = {}
    twins: list[Any] = []
    camera_info: dict[str, Any] = {}
    out: list[Path] = []
    start: list[int] = []
    calib_span: list[float] = []

    async def scenario() -> None:
        async with app.run_test(size=(160, 48)) as pilot:
            calibration = app.query_one("#calib_row", CalibrationRow)
            # a loaded machine starts the devices slowly (the camera's render worker may need a second try)
            preview = lambda: app.session is not None and app.session.mode == "preview"  # noqa: E731
            await _until(pilot, preview, args.start_timeout, "the preview")
            session = app.session
            assert session is not None
            for t in session.station.twins:
                if getattr(t, "pid", None):
                    labels[t.pid] = "fake UR controller"
            for topic, pid in session.acquisition.pids().items():
                labels[pid] = f"device process {topic}"
            if source is not None:
                app.last_recording = source
                await pilot.press("c")
                await _until(pilot, lambda: calibration.progress is not None, 10, "the calibration to start")
                calib_span.append(time.monotonic())
            sampler.mark()
            await pilot.press("r")
            await _until(pilot, lambda: session.mode == "recording", 10, "the recording")
            t_end = time.monotonic() + args.duration
            while time.monotonic() < t_end:
                await pilot.pause(0.5)
                if calib_span and len(calib_span) == 1 and calibration.progress is None:
                    calib_span.append(time.monotonic())
            start.append(session.requested_ns or 0)
            sampler.stop()
            t_r2, cpu_r2 = await _second_r(args, pilot, app)
            await _second_r_to_result(args, pilot, app, t_r2, res, cpu_r2, labels)
            if calib_span and len(calib_span) == 1:
                calib_span.append(time.monotonic())
            assert app.last_recording is not None
            out.append(app.last_recording)
            twins.extend(session.station.twins)
            robot = next((s.driver.describe() for s in session.acquisition.streams if s.driver.name == "ur_rtde"), {})
            camera_info.update(next((s.driver.describe() for s in session.acquisition.streams
                                     if s.driver.name == "sim_camera"), {}))  # fmt: skip
            print(f"robot driver: {robot.get('gaps_poller_late', '?')} gaps with the poller late, "
                  f"{robot.get('gaps_upstream', '?')} upstream; longest poll gap "
                  f"{robot.get('poll_gap_max_ms', 0):.1f} ms")  # fmt: skip
            res.notes.extend(app.errors)
            await pilot.press("q")
            await _until(pilot, lambda: not app.is_running, 60, "the app to quit")

    asyncio.run(scenario())
    _twin_lines(twins, sampler.t1 - sampler.t0, res)  # their statistics arrive when they stop
    if len(calib_span) == 2:
        res.calibration_overlap_s = min(calib_span[1], sampler.t1) - max(calib_span[0], sampler.t0)
    labels[os.getpid()] = "UI (Textual, writer, coach)"
    _analyse(out[0], _hand_rate_hz(args), args.fps, res, start[0], camera_info)
    print("\n".join(sampler.table(labels)))
    return out[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds to record per run (default 60)")
    ap.add_argument("--runs", type=int, default=1, help="how many recordings (default 1)")
    ap.add_argument("--mode", choices=("headless", "tui", "inprocess"), default="headless")
    ap.add_argument("--tui", action="store_const", const="tui", dest="mode", help="same as --mode tui")
    ap.add_argument("--background-calibration", action="store_true",
                    help="calibrate a first, short recording in the background while recording")  # fmt: skip
    ap.add_argument("--calibration-recording", type=float, default=15.0, metavar="S",
                    help="length of that first recording (default 15 s)")  # fmt: skip
    ap.add_argument("--config", type=Path, default=ROOT / "station" / "configs" / "sim.toml",
                    help="simulated station to record, a file or a bundled name (default sim)")  # fmt: skip
    ap.add_argument("--host", help="loopback address of the fake UR controller (default: a free one drawn per run)")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--rt-priority", type=int,
                    help="SCHED_FIFO priority of the robot's client threads and its twin (0: off; needs the "
                    "privilege; default: the config's)")  # fmt: skip
    ap.add_argument("--client", choices=("ur_rtde", "stream"),
                    help="the robot driver's client: read the RTDE stream itself, or poll ur_rtde (default: the "
                    "config's, else stream)")  # fmt: skip
    ap.add_argument("--start-timeout", type=float, default=180.0, metavar="S",
                    help="--mode tui: how long to wait for the preview (default 180 s)")  # fmt: skip
    ap.add_argument(
        "--no-detect",
        action="store_true",
        help="record without detecting the board while recording (recorder.detect = false), to compare",
    )
    ap.add_argument("--calibrate", action="store_true",
                    help="--mode tui: press c after the second r and time it to the result on screen")  # fmt: skip
    ap.add_argument("--no-warm", action="store_true",
                    help="--calibrate without the calibration process started with the recording")  # fmt: skip
    ap.add_argument("--keep", type=Path, help="keep the (last) recording here (default: a temporary file)")
    args = ap.parse_args()
    if args.runs < 1 or args.duration <= 0:
        ap.error("need --runs >= 1 and --duration > 0")
    results = []
    for run in range(1, args.runs + 1):
        load = os.getloadavg()
        hand_options = _config(args).device("hand").options
        rt, client = hand_options.get("rt_priority", 0), hand_options.get("client", "stream (default)")
        print(
            f"== run {run}/{args.runs}, mode {args.mode}, robot client {client}, rt_priority {rt}"
            f"{', calibrating in the background' if args.background_calibration else ''}: {_machine_line()}"
        )
        res = RunResult(args.mode, load)
        with tempfile.TemporaryDirectory() as tmp:
            (_run_tui if args.mode == "tui" else _run_headless)(args, Path(tmp), res, ProcessSampler())
        res.load_after = os.getloadavg()
        if res.second_r:
            print("| from the second r to | s |\n| --- | --- |")
            for what, dt in res.second_r.items():
                print(f"| {what} | {dt:.2f} |")
        if res.second_r_cpu:
            print("| CPU s of | second r to the file | the file to the result |\n| --- | --- | --- |")
            for what, (to_file, to_result) in res.second_r_cpu.items():
                print(f"| {what} | {to_file:.2f} | {to_result:.2f} |")
        if res.calibration_overlap_s is not None:
            print(f"the background calibration ran during {res.calibration_overlap_s:.1f} s of the recording")
        for note in res.notes:
            print(f"note: {note}")
        if res.error:
            print(f"ERROR: {res.error}")
        print(f"{_machine_line()} after the run")
        results.append(res)
    _print_summary(results)
    return 0 if all(r.error is None for r in results) else 1


def _machine_line() -> str:
    load = os.getloadavg()
    return f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores"


def _print_summary(results: list[RunResult]) -> None:
    print(f"\n{'run':>3} {'mode':<9} {'load':>11} {'robot %':>8} {'missing':>8} {'gaps>2p':>8} {'max gap':>8} "
          f"{'upstream':>8} {'camera %':>9} {'first ms':>9} {'calib s':>8}")  # fmt: skip
    for i, r in enumerate(results, 1):
        first = "-" if r.first_sample_ms is None else f"{r.first_sample_ms:.2f}"
        cal = "-" if r.calibration_overlap_s is None else f"{r.calibration_overlap_s:.0f}"
        print(f"{i:>3} {r.mode:<9} {r.load_before[0]:>5.2f}/{r.load_after[0]:<5.2f} {r.robot_pct:>8.3f} "
              f"{r.robot_expected - r.robot_recorded:>8} {r.robot_gaps_2p:>8} {r.robot_max_gap_ms:>6.1f}ms "
              f"{r.upstream_skipped:>8} {r.camera_pct:>9.2f} {first:>9} {cal:>8}")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
