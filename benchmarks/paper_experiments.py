"""The CHESS paper's experiments (section IV) side by side with its baselines and a peer tool.

    python benchmarks/paper_experiments.py [--runs 20] [--quick] [--only noise delay ...] [--jobs 2 | --scheduler ADDR]
    station bench ...                                  (the same, through the station command)

Methods, all on identical inputs per run:

* ``chess``        CHESS as published: GCC time offset, screw-constrained recovery, the solver of [13];
* ``refined``      the project's best: CHESS followed by the joint refinement (``calib.calibrate`` default);
* ``chess-linear`` CHESS with linear (SLERP + lerp) recovery instead of the screw-constrained one;
* ``batch``        the probabilistic, correspondence-free Batch method of [23] on the relative motions between
                   consecutive samples of each stream (:mod:`calib.batch`);
* ``ethz``         angular-speed correlation + Daniilidis, after the ethz-asl tool (:mod:`calib.baselines`);
* ``true-offset``  the refined solver fed the true time offset (the floor the time estimate could reach);
* ``chess-true``, ``chess-linear-true``  ``chess`` and ``chess-linear`` fed the true time offset: the recovery
                   alone, without the error of the cross-correlation.

Experiments: ``noise``, ``delay``, ``interval`` (figs. 5-7), ``delay-error`` (fig. 8, from the runs of the first
three), ``fast`` (fig. 5 with the motion 10x faster: interpolation bias comparable to the noise), ``realistic``
(station rates, offsets up to 1 s, jitter, 50 ppm drift), ``real`` (the ETH recordings) and ``speed``. Results go
to a markdown document and PNG figures.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import zlib
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import fmt_cell, fmt_num, machine_line, markdown_table, median_iqr, plot_median_iqr  # noqa: E402
from calib import se3  # noqa: E402
from calib.baselines import calibrate_ethz_baseline  # noqa: E402
from calib.batch import consecutive_motions, solve_batch  # noqa: E402
from calib.errors import CalibrationError  # noqa: E402
from calib.handeye import estimate_base_T_target  # noqa: E402
from calib.pipeline import calibrate, synchronised_samples  # noqa: E402
from calib.simulation import World, simulate_streams  # noqa: E402
from calib.streams import PoseStream, slow_stream_name  # noqa: E402
from common.units import NS_PER_S  # noqa: E402

log = logging.getLogger("paper_experiments")

METHODS = ("chess", "refined", "chess-linear", "batch", "ethz", "true-offset", "chess-true", "chess-linear-true")
EXPERIMENTS = ("noise", "delay", "interval", "delay-error", "fast", "realistic", "real", "speed")
#: the simulated experiments, in the order they run
SIMULATED = ("noise", "delay", "interval", "fast", "realistic")
#: motion speed of the ``fast`` experiment, in multiples of the simulated world's default speed
FAST_SPEED = 10.0
STYLES = {
    "chess": {"color": "tab:blue"},
    "refined": {"color": "tab:green"},
    "chess-linear": {"color": "tab:orange"},
    "batch": {"color": "tab:red"},
    "ethz": {"color": "tab:purple"},
    "true-offset": {"color": "black", "ls": "--"},
    "chess-true": {"color": "tab:blue", "ls": ":"},
    "chess-linear-true": {"color": "tab:orange", "ls": ":"},
}
#: every method searches the same offset range (s); the simulated world is quasi-periodic, so keep it finite
MAX_OFFSET_S = 2.0
BASE_RATE_HZ = 100.0
#: Batch gets the relative motions between samples this many steps apart in each stream: the same motions when
#: the rates are equal (as [23] needs); single steps are swamped by the paper's noise levels (0.5 deg per pose
#: against about 1.5 deg of motion per 33 Hz step), which would make the comparison pointless
BATCH_STEP = 10


@dataclass(frozen=True)
class Setting:
    """One simulated configuration; ``x`` is its value on the experiment's axis."""

    x: float
    label: str
    hand_rate_hz: float
    eye_rate_hz: float
    duration_s: float
    offset_s: float | tuple[float, float]  # fixed, or a uniform range drawn per run
    hand_noise: tuple[float, float]  # (rad, m), eq. (17)
    eye_noise: tuple[float, float]
    hand_jitter_s: float = 0.0
    eye_jitter_s: float = 0.0
    clock_drift: float = 0.0
    speed: float = 1.0  # motion speed, multiples of the world's default (:meth:`World.with_speed`)


def paper_setting(
    x: float,
    *,
    noise_mm: float = 0.5,
    noise_deg: float = 0.5,
    delay_samples: int = 30,
    hand_interval: int = 4,
    eye_interval: int = 3,
    duration_s: float = 30.0,
    speed: float = 1.0,
) -> Setting:
    """The paper's simulation: a 100 Hz base trajectory; the camera keeps every ``eye_interval``-th sample, the
    robot every ``hand_interval``-th; the camera is delayed by ``delay_samples`` base samples; eq. (17) noise of
    the same size on both streams."""
    noise = (float(np.deg2rad(noise_deg)), noise_mm * 1e-3)
    return Setting(
        x=x,
        label=f"{x:g}",
        hand_rate_hz=BASE_RATE_HZ / hand_interval,
        eye_rate_hz=BASE_RATE_HZ / eye_interval,
        duration_s=duration_s,
        offset_s=-delay_samples / BASE_RATE_HZ,  # eye stamps late: an eye stamp t was taken at hand time t - delay
        hand_noise=noise,
        eye_noise=noise,
        speed=speed,
    )


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    xlabel: str
    settings: tuple[Setting, ...]
    categorical: bool = False


def build_experiments(quick: bool) -> dict[str, Experiment]:
    dur = 20.0 if quick else 30.0
    noise = (0.0, 0.5, 1.0) if quick else (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    delay = (0, 60) if quick else (0, 15, 30, 45, 60, 90)
    interval = (3, 8, 16) if quick else (3, 4, 6, 8, 10, 12, 14, 16)
    real_dur = 20.0 if quick else 60.0
    tracker = (float(np.deg2rad(0.05)), 0.00025)
    robot = (float(np.deg2rad(0.01)), 0.00005)
    camera = (float(np.deg2rad(0.2)), 0.0005)
    realistic = (
        Setting(0, "robot 500 Hz / camera 30 Hz", 500, 30, real_dur, (-1.0, 1.0), robot, camera, 1e-4, 5e-4, 5e-5),
        Setting(1, "tracker 100 Hz / camera 30 Hz", 100, 30, real_dur, (-1.0, 1.0), tracker, camera, 2e-4, 5e-4, 5e-5),
        Setting(2, "tracker 20 Hz / camera 60 Hz", 20, 60, real_dur, (-1.0, 1.0), tracker, camera, 5e-4, 5e-4, 5e-5),
    )
    return {
        "noise": Experiment(
            "noise",
            "Fig. 5: noise sigma_t [mm] = sigma_r [deg] on both streams; delay 30 samples; intervals 3 (camera) / 4",
            "noise [mm] / [deg]",
            tuple(paper_setting(n, noise_mm=n, noise_deg=n, duration_s=dur) for n in noise),
        ),
        "delay": Experiment(
            "delay",
            "Fig. 6: camera delay [base samples at 100 Hz]; noise 0.5 mm / 0.5 deg; intervals 3 / 4",
            "delay [samples]",
            tuple(paper_setting(d, delay_samples=d, duration_s=dur) for d in delay),
        ),
        "interval": Experiment(
            "interval",
            "Fig. 7: robot sampling interval (camera 3); delay 30 samples; noise 0.5 mm / 0.5 deg",
            "robot sampling interval [base samples]",
            tuple(paper_setting(i, hand_interval=i, duration_s=dur) for i in interval),
        ),
        "fast": Experiment(
            "fast",
            f"Fig. 5 at {FAST_SPEED:g}x the motion speed: noise sigma_t [mm] = sigma_r [deg] on both streams; delay "
            "30 samples; intervals 3 / 4",
            "noise [mm] / [deg]",
            tuple(paper_setting(n, noise_mm=n, noise_deg=n, duration_s=dur, speed=FAST_SPEED) for n in noise),
        ),
        "realistic": Experiment(
            "realistic",
            "Station rates: offsets U(-1, 1) s, timestamp jitter, 50 ppm clock drift",
            "configuration",
            realistic,
            categorical=True,
        ),
    }


# ---------------------------------------------------------------------------------------------------- one run


@dataclass(frozen=True)
class Task:
    experiment: str
    index: int
    run: int
    setting: Setting
    methods: tuple[str, ...]
    estimate_drift: bool


@dataclass
class TrialResult:
    """Per method: offset error [ms] (NaN when the method has none), X errors [deg], [mm], run time [s]."""

    task: Task
    errors: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)


def _x_errors(x: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.rad2deg(se3.rotation_error_rad(x, truth))), float(se3.translation_error(x, truth) * 1e3)


def run_task(task: Task) -> TrialResult:
    """Simulate one run of one setting (seeded by experiment, setting and run) and calibrate it with each method."""
    s = task.setting
    rng = np.random.default_rng([zlib.crc32(task.experiment.encode()), task.index, task.run])
    world = World.random(rng).with_speed(s.speed)
    offset = float(rng.uniform(*s.offset_s)) if isinstance(s.offset_s, tuple) else float(s.offset_s)
    hand, eye, truth = simulate_streams(
        world, rng, hand_rate_hz=s.hand_rate_hz, eye_rate_hz=s.eye_rate_hz, duration_s=s.duration_s,
        time_offset_s=offset, hand_noise=s.hand_noise, eye_noise=s.eye_noise, hand_jitter_s=s.hand_jitter_s,
        eye_jitter_s=s.eye_jitter_s, clock_drift=s.clock_drift,
    )  # fmt: skip
    # with drift the offset changes along the record: compare at the eye stream's median stamp (where the
    # drift-estimating refinement reports its offset)
    s_mid = (float(np.median(eye.t_ns)) - world.epoch_ns) / NS_PER_S
    true_offset = truth.time_offset_s + truth.clock_drift * s_mid
    result = TrialResult(task)
    for m in task.methods:
        t0 = time.perf_counter()
        try:
            off_err = float("nan")
            if m == "batch":
                x = solve_batch(
                    consecutive_motions(hand.poses, BATCH_STEP), consecutive_motions(eye.poses, BATCH_STEP)
                ).hand_T_eye
            elif m == "ethz":
                base = calibrate_ethz_baseline(hand, eye, max_offset_s=MAX_OFFSET_S)
                x, off_err = base.hand_T_eye, abs(base.time_offset_s - true_offset) * 1e3
            elif m == "true-offset":
                x = calibrate(hand, eye, "refined", time_offset_s=true_offset).hand_T_eye
            elif m.endswith("-true"):
                x = calibrate(hand, eye, m.removesuffix("-true"), time_offset_s=true_offset).hand_T_eye
            else:
                drift = task.estimate_drift and m == "refined"
                cal = calibrate(hand, eye, m, max_offset_s=MAX_OFFSET_S, estimate_drift=drift)
                x, off_err = cal.hand_T_eye, abs(cal.time_offset_s - true_offset) * 1e3
        except CalibrationError as exc:
            result.failures[m] = str(exc)
            continue
        rot, trans = _x_errors(x, truth.hand_T_eye)
        result.errors[m] = (off_err, rot, trans, time.perf_counter() - t0)
    return result


#: the Dask client of ``--scheduler`` while :func:`dask_executor` is active (``station calibrate-many``'s executor)
DASK_CLIENT: Any = None


@contextmanager
def dask_executor(scheduler: str | None) -> Iterator[None]:
    """Send :func:`run_tasks`' runs to the ``dask.distributed`` scheduler at ``scheduler`` (None: nothing)."""
    global DASK_CLIENT
    if scheduler is None:
        yield
        return
    from station.calibration.cluster import dask_client

    # this script is not importable on the workers: its functions travel with the tasks
    by_value = [sys.modules[__name__]] if __name__ != "__main__" else []
    with dask_client(scheduler, pickle_by_value=by_value) as client:
        DASK_CLIENT = client
        try:
            yield
        finally:
            DASK_CLIENT = None


def run_tasks(tasks: list[Task], jobs: int) -> list[TrialResult]:
    if DASK_CLIENT is not None:
        from station.calibration.cluster import map_by_value

        return map_by_value(DASK_CLIENT, run_task, tasks)
    if jobs <= 1 or len(tasks) <= 1:
        return [run_task(t) for t in tasks]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(run_task, tasks, chunksize=1))


# ---------------------------------------------------------------------------------------------- aggregation


@dataclass
class ExperimentResult:
    """``values[method][metric]`` is a list (one per setting) of arrays of run values; metric in
    ``offset_ms``, ``rot_deg``, ``trans_mm``, ``time_s``."""

    experiment: Experiment
    methods: tuple[str, ...]
    values: dict[str, dict[str, list[np.ndarray]]]
    failures: dict[str, list[int]]
    runs: int
    elapsed_s: float

    def medians(self, method: str, metric: str) -> np.ndarray:
        return np.array([median_iqr(v)[0] for v in self.values[method][metric]])


METRICS = ("offset_ms", "rot_deg", "trans_mm", "time_s")


def run_experiment(exp: Experiment, runs: int, jobs: int, methods: Sequence[str] = METHODS) -> ExperimentResult:
    t0 = time.perf_counter()
    drift = exp.name == "realistic"
    tasks = [Task(exp.name, i, r, s, tuple(methods), drift) for i, s in enumerate(exp.settings) for r in range(runs)]
    trials = run_tasks(tasks, jobs)
    values = {m: {k: [np.array([])] * len(exp.settings) for k in METRICS} for m in methods}
    failures = {m: [0] * len(exp.settings) for m in methods}
    for i in range(len(exp.settings)):
        mine = [t for t in trials if t.task.index == i]
        for m in methods:
            rows = np.array([t.errors[m] for t in mine if m in t.errors]).reshape(-1, 4)
            for k, key in enumerate(METRICS):
                values[m][key][i] = rows[:, k]
            failures[m][i] = sum(m in t.failures for t in mine)
            for t in mine:
                if m in t.failures:
                    log.debug(
                        "%s %s run %d: %s failed: %s", exp.name, exp.settings[i].label, t.task.run, m, t.failures[m]
                    )
    return ExperimentResult(exp, tuple(methods), values, failures, runs, time.perf_counter() - t0)


def _cell(res: ExperimentResult, method: str, metric: str, i: int) -> str:
    fails = res.failures[method][i]
    text = fmt_cell(res.values[method][metric][i])
    return text if not fails else f"{text} [{fails} failed]"


def experiment_tables(res: ExperimentResult) -> str:
    exp = res.experiment
    out = []
    for metric, unit in (("rot_deg", "rotation error of X [deg]"), ("trans_mm", "translation error of X [mm]")):
        header = [exp.xlabel, *res.methods]
        rows = [[s.label, *(_cell(res, m, metric, i) for m in res.methods)] for i, s in enumerate(exp.settings)]
        out.append(f"**{unit}**, median (IQR) over {res.runs} runs\n\n" + markdown_table(header, rows))
    fails = {m: sum(f) for m, f in res.failures.items() if sum(f)}
    if fails:
        out.append(
            "Failures (the method raised a CalibrationError; not in the statistics, marked `[n failed]`): "
            + ", ".join(f"{m}: {n}" for m, n in fails.items())
        )
    return "\n\n".join(out)


def plot_experiment(res: ExperimentResult, path: Path) -> None:
    exp = res.experiment
    x = [s.x for s in exp.settings]
    series = {m: (res.values[m]["rot_deg"], res.values[m]["trans_mm"]) for m in res.methods}
    plot_median_iqr(
        path, x, series, xlabel=exp.xlabel, title=exp.title, styles=STYLES,
        xticklabels=[s.label for s in exp.settings] if exp.categorical else None,
    )  # fmt: skip


def delay_error_section(results: dict[str, ExperimentResult], fig_path: Path) -> str:
    """Fig. 8: the error of the time-offset estimate itself, from the runs of the noise / delay / interval
    experiments."""
    methods = ("chess", "refined", "ethz")
    parts = []
    for name in ("noise", "delay", "interval"):
        if name not in results:
            continue
        res = results[name]
        rows = [
            [s.label, *(fmt_cell(res.values[m]["offset_ms"][i]) for m in methods)]
            for i, s in enumerate(res.experiment.settings)
        ]
        parts.append(
            f"*{name}* (offset error [ms], median (IQR))\n\n" + markdown_table([res.experiment.xlabel, *methods], rows)
        )
    if not parts:
        return "(needs the noise, delay or interval experiment)"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in ("noise", "delay", "interval") if n in results]
    fig, axes = plt.subplots(1, len(names), figsize=(3.3 * len(names), 3.0), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        res = results[name]
        x = [s.x for s in res.experiment.settings]
        for m in methods:
            stats = np.array([median_iqr(v) for v in res.values[m]["offset_ms"]])
            (line,) = ax.plot(x, stats[:, 0], marker="o", ms=3, label=m, **STYLES[m])
            ax.fill_between(x, stats[:, 1], stats[:, 2], color=line.get_color(), alpha=0.18, lw=0)
        ax.set_yscale("log")
        ax.set_xlabel(res.experiment.xlabel, fontsize=8)
        ax.set_ylabel("time-offset error [ms]")
        ax.grid(True, which="both", alpha=0.25)
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Fig. 8: error of the time-offset estimate", fontsize=9)
    fig.tight_layout()
    fig_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(fig_path, dpi=80)
    plt.close(fig)
    return "\n\n".join(parts)


# ------------------------------------------------------------------------------------------------ real data

#: (directory under ../shared/data, hand file, eye file)
REAL_SETS = (
    ("ethz_robot_arm_real", "robot_arm_complete_bag_color_and_ir_base_link_sr300_hinge.csv",
     "robot_arm_complete_bag_color_and_ir_target_ir.csv"),
    ("ethz_prime_sense_1", "2017-04-09-18-13-10_vicon_prime_sense.csv",
     "2017-04-09-18-13-10_W_camera_rgb_image_raw.csv"),
)  # fmt: skip
REAL_METHODS = ("chess", "refined", "chess-linear", "batch", "ethz")


def shared_data_dir() -> Path:
    return ROOT / ".." / "shared" / "data"


def pose_residuals(hand: PoseStream, eye: PoseStream, x: np.ndarray, offset_s: float) -> tuple[float, float]:
    """Median residual (deg, mm) of every slow-stream pose against ``inv(Y) base_T_hand X`` at ``offset_s``,
    with ``Y = base_T_target`` fitted to the synchronised poses: the same yardstick for every method."""
    eye_sync = eye.shifted(int(round(offset_s * NS_PER_S)))
    slow = slow_stream_name(hand, eye)
    hand_at, eye_at, _ = synchronised_samples(hand, eye_sync, int(hand.t_ns[0]), slow)
    y = estimate_base_T_target(hand_at, eye_at, x)
    pred = se3.inv(y) @ hand_at @ x
    return (
        float(np.median(np.rad2deg(se3.rotation_error_rad(eye_at, pred)))),
        float(np.median(se3.translation_error(eye_at, pred)) * 1e3),
    )


def real_data_section(repeats: int) -> str:
    from calib.posefile import read_pose_file

    data = shared_data_dir()
    if not data.is_dir():
        return "(skipped: the shared data folder ../shared/data is not present)"
    parts = []
    for set_name, hand_file, eye_file in REAL_SETS:
        if not (data / set_name / hand_file).is_file():
            parts.append(f"{set_name}: not found, skipped")
            continue
        hand = read_pose_file(data / set_name / hand_file).stream
        eye = read_pose_file(data / set_name / eye_file).stream
        rows = []
        for m in REAL_METHODS:

            def solve(m: str = m, hand: PoseStream = hand, eye: PoseStream = eye) -> tuple[np.ndarray, float]:
                if m == "batch":
                    return solve_batch(
                        consecutive_motions(hand.poses, BATCH_STEP), consecutive_motions(eye.poses, BATCH_STEP)
                    ).hand_T_eye, 0.0
                if m == "ethz":
                    b = calibrate_ethz_baseline(hand, eye, max_offset_s=MAX_OFFSET_S)
                    return b.hand_T_eye, b.time_offset_s
                cal = calibrate(hand, eye, m, max_offset_s=MAX_OFFSET_S)
                return cal.hand_T_eye, cal.time_offset_s

            try:
                times = []
                for _ in range(max(1, repeats)):
                    t0 = time.perf_counter()
                    x, off = solve()
                    times.append(time.perf_counter() - t0)
                rot, trans = pose_residuals(hand, eye, x, off)
                off_txt = "- (none; 0 used)" if m == "batch" else f"{off * 1e3:.1f}"
                rows.append([m, off_txt, fmt_num(rot), fmt_num(trans), f"{np.median(times):.2f}"])
            except CalibrationError as exc:
                rows.append([m, f"failed: {exc}", "-", "-", "-"])
        head = (
            f"**{set_name}**: hand {len(hand)} poses at {hand.rate_hz:.0f} Hz, eye {len(eye)} poses at "
            f"{eye.rate_hz:.0f} Hz, {hand.duration_s:.0f} s"
        )
        table = markdown_table(
            ["method", "time offset [ms]", "median residual [deg]", "median residual [mm]", "run time [s]"], rows
        )
        parts.append(head + "\n\n" + table)
    return "\n\n".join(parts)


# ---------------------------------------------------------------------------------------------------- speed


def speed_section(quick: bool, fig_path: Path) -> str:
    from benchmarks.common import median_time

    rng = np.random.default_rng(7)
    world = World()
    parts = []
    hand, eye, _ = simulate_streams(
        world, rng, hand_rate_hz=700, eye_rate_hz=30, duration_s=10, time_offset_s=0.2, eye_jitter_s=0.0005
    )
    calibrate(hand, eye, "chess")  # warm-up: imports, FFT plans
    rows = []
    reps = 1 if quick else 5
    for m in ("chess", "chess-linear", "refined"):
        t, _ = median_time(lambda m=m: calibrate(hand, eye, m, max_offset_s=MAX_OFFSET_S), reps)
        cal = calibrate(hand, eye, m, max_offset_s=MAX_OFFSET_S)
        sync = cal.quality.elapsed_s.get("time_offset", 0.0) + cal.quality.elapsed_s.get("recovery", 0.0)
        rows.append([m, f"{sync:.3f}", f"{t:.3f}"])
    t_ethz, _ = median_time(lambda: calibrate_ethz_baseline(hand, eye, max_offset_s=MAX_OFFSET_S), reps)
    rows.append(["ethz", "-", f"{t_ethz:.3f}"])
    parts.append(
        f"**The paper's real-data size**: {len(hand)} hand poses at 700 Hz + {len(eye)} camera poses at 30 Hz "
        f"(median of {reps}); the paper reports 975 s for synchronisation and recovery on a 2.5 GHz i5-7200U.\n\n"
        + markdown_table(["method", "synchronisation + recovery [s]", "whole calibration [s]"], rows)
    )
    sizes = [1_000, 3_000, 10_000] if quick else [1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000]
    times = []
    rows = []
    for n in sizes:
        h, e, _ = simulate_streams(
            world, rng, hand_rate_hz=500, eye_rate_hz=30, duration_s=n / 500, time_offset_s=0.1, eye_jitter_s=0.0005
        )
        r = 1 if (quick or n >= 300_000) else 3
        t, _ = median_time(lambda h=h, e=e: calibrate(h, e, "refined", max_offset_s=MAX_OFFSET_S), r)
        times.append(t)
        rows.append([str(len(h)), str(len(e)), f"{n / 500:.0f}", str(r), f"{t:.3f}"])
    slope = float(np.polyfit(np.log(sizes), np.log(times), 1)[0])
    parts.append(
        "**Scaling** of the whole pipeline (``refined``, 500 Hz hand + 30 Hz camera, offset searched within "
        f"±{MAX_OFFSET_S:g} s): fitted exponent **time ~ N^{slope:.2f}**\n\n"
        + markdown_table(["hand samples", "eye samples", "duration [s]", "repeats", "median time [s]"], rows)
    )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.6, 3.2))
    ax.loglog(sizes, times, "o-", color="tab:green", label="refined (measured)")
    fit = np.exp(np.polyval(np.polyfit(np.log(sizes), np.log(times), 1), np.log(sizes)))
    ax.loglog(sizes, fit, "--", color="gray", label=f"fit: N^{slope:.2f}")
    ax.set_xlabel("hand samples")
    ax.set_ylabel("calibration time [s]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(fig_path, dpi=80)
    plt.close(fig)
    if (ROOT / "calib" / "detection.py").is_file() and (ROOT / "benchmarks" / "bench_detection.py").is_file():
        parts.append(
            "**Board detection** throughput (1280x720 and 1920x1080, one and two processes) is measured by "
            "`python benchmarks/bench_detection.py`."
        )
    else:
        parts.append(
            "**Board detection** throughput: TODO: measured by `benchmarks/bench_detection.py` (calib/detection.py "
            "did not exist when this document was generated)."
        )
    if (ROOT / "benchmarks" / "bench_record.py").is_file():
        parts.append(
            "**Recording** throughput (500 Hz UR through the real ur_rtde client + 30 fps 1280x720 camera): "
            "`python benchmarks/bench_record.py --duration 60` prints rates, drops and the recorder's CPU."
        )
    return "\n\n".join(parts)


# ------------------------------------------------------------------------------------------ claims and doc


def _ratio_summary(results: dict[str, ExperimentResult], num: str, den: str, names: Sequence[str]) -> dict[str, Any]:
    """Per-setting ratios of median errors ``num / den`` (rotation and translation) over the given experiments."""
    rot, trans = [], []
    for n in names:
        if n not in results or num not in results[n].methods or den not in results[n].methods:
            continue
        res = results[n]
        rot += list(res.medians(num, "rot_deg") / res.medians(den, "rot_deg"))
        trans += list(res.medians(num, "trans_mm") / res.medians(den, "trans_mm"))
    r, t = np.asarray(rot), np.asarray(trans)
    r, t = r[np.isfinite(r)], t[np.isfinite(t)]
    return {
        "settings": len(r),
        "rot_better": int(np.sum(r < 1.0)),
        "trans_better": int(np.sum(t < 1.0)),
        "rot_median": float(np.median(r)) if len(r) else float("nan"),
        "trans_median": float(np.median(t)) if len(t) else float("nan"),
        "rot_range": (float(r.min()), float(r.max())) if len(r) else (float("nan"),) * 2,
        "trans_range": (float(t.min()), float(t.max())) if len(t) else (float("nan"),) * 2,
    }


def _claim_line(label: str, s: dict[str, Any], num: str, den: str) -> str:
    if s["settings"] == 0:
        return f"- {label}: not measured in this run."
    return (
        f"- {label}: `{num}` has the lower median rotation error in {s['rot_better']} of {s['settings']} settings "
        f"and the lower median translation error in {s['trans_better']} of {s['settings']}; the ratio of medians "
        f"`{num}`/`{den}` is {s['rot_median']:.2f} for rotation (range {s['rot_range'][0]:.2f}–"
        f"{s['rot_range'][1]:.2f}) and {s['trans_median']:.2f} for translation (range {s['trans_range'][0]:.2f}–"
        f"{s['trans_range'][1]:.2f})."
    )


def claims_section(results: dict[str, ExperimentResult]) -> str:
    paper = ("noise", "delay", "interval")
    lines = ["Computed from the tables above (ratios < 1 favour the first method)."]
    lines.append(
        _claim_line(
            "CHESS better than linear interpolation",
            _ratio_summary(results, "chess", "chess-linear", paper),
            "chess",
            "chess-linear",
        )
    )
    # rates differ in every setting of noise/delay and in interval > 3
    sub: dict[str, ExperimentResult] = {}
    for n in paper:
        if n in results:
            res = results[n]
            keep = [i for i, s in enumerate(res.experiment.settings) if abs(s.hand_rate_hz - s.eye_rate_hz) > 1e-9]
            sub[n] = _subset(res, keep)
    lines.append(
        _claim_line(
            "linear interpolation better than the probabilistic Batch method when the rates differ",
            _ratio_summary(sub, "chess-linear", "batch", paper),
            "chess-linear",
            "batch",
        )
    )
    if "interval" in results:
        res = results["interval"]
        eq = [i for i, s in enumerate(res.experiment.settings) if abs(s.hand_rate_hz - s.eye_rate_hz) < 1e-9]
        if eq:
            i = eq[0]
            b_rot, b_tr = res.values["batch"]["rot_deg"][i], res.values["batch"]["trans_mm"][i]
            c_rot, c_tr = res.values["chess"]["rot_deg"][i], res.values["chess"]["trans_mm"][i]
            lines.append(
                f"- With equal rates (interval 3 / 3) Batch reaches {fmt_cell(b_rot)} deg and {fmt_cell(b_tr)} mm "
                f"against CHESS's {fmt_cell(c_rot)} deg and {fmt_cell(c_tr)} mm."
            )
    lines.append(
        _claim_line(
            "CHESS better than linear interpolation, both at the true offset (the recovery alone)",
            _ratio_summary(results, "chess-true", "chess-linear-true", paper),
            "chess-true",
            "chess-linear-true",
        )
    )
    lines.append(
        _claim_line(
            "CHESS better than linear interpolation, 10x faster motion",
            _ratio_summary(results, "chess", "chess-linear", ("fast",)),
            "chess",
            "chess-linear",
        )
    )
    lines.append(
        _claim_line(
            "CHESS better than linear interpolation, 10x faster motion, at the true offset",
            _ratio_summary(results, "chess-true", "chess-linear-true", ("fast",)),
            "chess-true",
            "chess-linear-true",
        )
    )
    lines.append(
        _claim_line(
            "`refined` against CHESS at the true offset, 10x faster motion",
            _ratio_summary(results, "refined", "chess-true", ("fast",)),
            "refined",
            "chess-true",
        )
    )
    lines.append(
        _claim_line(
            "The project's best (`refined`) against CHESS as published, paper experiments",
            _ratio_summary(results, "refined", "chess", paper),
            "refined",
            "chess",
        )
    )
    lines.append(
        _claim_line(
            "`refined` against CHESS at station rates",
            _ratio_summary(results, "refined", "chess", ("realistic",)),
            "refined",
            "chess",
        )
    )
    lines.append(
        _claim_line(
            "`ethz` baseline against CHESS, all simulations",
            _ratio_summary(results, "ethz", "chess", (*paper, "fast", "realistic")),
            "ethz",
            "chess",
        )
    )
    lines.append(
        _claim_line(
            "`refined` against the same solver fed the true offset, all simulations",
            _ratio_summary(results, "refined", "true-offset", (*paper, "fast", "realistic")),
            "refined",
            "true-offset",
        )
    )
    return "\n".join(lines)


def _subset(res: ExperimentResult, keep: list[int]) -> ExperimentResult:
    exp = replace(res.experiment, settings=tuple(res.experiment.settings[i] for i in keep))
    values = {m: {k: [v[i] for i in keep] for k, v in d.items()} for m, d in res.values.items()}
    failures = {m: [f[i] for i in keep] for m, f in res.failures.items()}
    return ExperimentResult(exp, res.methods, values, failures, res.runs, res.elapsed_s)


@dataclass
class Report:
    """Everything one invocation produced: markdown sections by experiment, and the raw results."""

    sections: dict[str, str]
    results: dict[str, ExperimentResult]
    elapsed_s: float
    command: str
    runs: int
    quick: bool
    #: per section: the command that produced it and its wall time (s), when results are stored
    origin: dict[str, tuple[str, float]] = field(default_factory=dict)


def _store(path: Path, name: str, entry: dict[str, Any]) -> None:
    data = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    data[name] = entry
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data), encoding="utf-8")


def _store_result(path: Path, res: ExperimentResult, command: str, quick: bool) -> None:
    values = {m: {k: [v.tolist() for v in lst] for k, lst in d.items()} for m, d in res.values.items()}
    entry = {"command": command, "quick": quick, "runs": res.runs, "elapsed_s": res.elapsed_s}
    entry |= {"methods": list(res.methods), "values": values, "failures": res.failures}
    _store(path, res.experiment.name, entry)


def load_results(
    path: Path, exps: dict[str, Experiment], quick: bool
) -> tuple[dict[str, ExperimentResult], dict[str, str], dict[str, tuple[str, float]]]:
    """Results stored by earlier invocations (same mode): simulated experiments, text sections, and per
    experiment the command that produced it with its wall time."""
    if not path.is_file():
        return {}, {}, {}
    results: dict[str, ExperimentResult] = {}
    texts: dict[str, str] = {}
    origin: dict[str, tuple[str, float]] = {}
    for name, e in json.loads(path.read_text(encoding="utf-8")).items():
        if e.get("quick") != quick:
            continue
        if "text" in e:
            texts[name] = e["text"]
        elif name in exps and len(exps[name].settings) == len(next(iter(e["failures"].values()))):
            values = {m: {k: [np.asarray(v) for v in lst] for k, lst in d.items()} for m, d in e["values"].items()}
            results[name] = ExperimentResult(
                exps[name], tuple(e["methods"]), values, e["failures"], int(e["runs"]), float(e["elapsed_s"])
            )
        else:
            continue
        origin[name] = (e["command"], float(e.get("elapsed_s", 0.0)))
    return results, texts, origin


def _section(res: ExperimentResult) -> str:
    return (
        f"![{res.experiment.name}](figures/exp_{res.experiment.name}.png)\n\n{res.experiment.title}. "
        f"{res.runs} runs per setting; wall time of the experiment: {res.elapsed_s:.0f} s.\n\n"
        f"{experiment_tables(res)}"
    )


def run_all(
    only: Sequence[str] | None = None,
    *,
    runs: int = 20,
    quick: bool = False,
    jobs: int = 1,
    fig_dir: Path = ROOT / "docs" / "figures",
    command: str = "",
    results_path: Path | None = None,
) -> Report:
    """Run the chosen experiments; figures go to ``fig_dir``; returns the markdown sections.

    With ``results_path``, every experiment's raw results are stored there as it finishes, and the report also
    holds the experiments that earlier invocations stored (same mode): a full document can be built by several
    shorter invocations with ``--only``.
    """
    wanted = list(EXPERIMENTS) if not only else list(only)
    unknown = [w for w in wanted if w not in EXPERIMENTS]
    if unknown:
        raise ValueError(f"unknown experiment(s) {', '.join(unknown)}; choose from {', '.join(EXPERIMENTS)}")
    t0 = time.perf_counter()
    exps = build_experiments(quick)
    results: dict[str, ExperimentResult] = {}
    sections: dict[str, str] = {}
    needed = set(wanted)
    stored, texts, origin = load_results(results_path, exps, quick) if results_path else ({}, {}, {})
    if "delay-error" in needed and not stored.keys() & {"noise", "delay", "interval"}:
        needed |= {"noise", "delay", "interval"} if not (needed & {"noise", "delay", "interval"}) else set()
    for name in SIMULATED:
        if name not in needed:
            continue
        res = run_experiment(exps[name], runs, jobs)
        results[name] = res
        plot_experiment(res, fig_dir / f"exp_{name}.png")
        log.info("%s: %.0f s", name, res.elapsed_s)
        if results_path:
            _store_result(results_path, res, command, quick)
            origin[name] = (command, res.elapsed_s)
        if name in wanted:
            sections[name] = _section(res)
    for name, res in stored.items():  # from earlier invocations
        if name not in results:
            results[name] = res
            sections[name] = _section(res)
    for name in ("real", "speed"):
        if name not in wanted:
            continue
        clock = time.perf_counter()
        if name == "real":
            texts[name] = real_data_section(1 if quick else 3)
        else:
            speed = speed_section(quick, fig_dir / "speed_scaling.png")
            texts[name] = "![speed](figures/speed_scaling.png)\n\n" + speed
        if results_path:
            entry = {"command": command, "quick": quick, "text": texts[name], "elapsed_s": time.perf_counter() - clock}
            _store(results_path, name, entry)
            origin[name] = (command, time.perf_counter() - clock)
    sections |= texts
    if "delay-error" in wanted or (stored and results.keys() & {"noise", "delay", "interval"}):
        fig = fig_dir / "exp_delay_error.png"
        sections["delay-error"] = f"![delay-error](figures/{fig.name})\n\n" + delay_error_section(results, fig)
    if results:
        sections["claims"] = claims_section(results)
    return Report(sections, results, time.perf_counter() - t0, command, runs, quick, origin)


TITLES = {
    "noise": "1. Increasing noise (paper Fig. 5)",
    "delay": "2. Increasing time delay (paper Fig. 6)",
    "interval": "3. Increasing difference in sampling interval (paper Fig. 7)",
    "delay-error": "4. Error of the time-delay estimate (paper Fig. 8)",
    "fast": "4b. Increasing noise with 10x faster motion (paper Fig. 5, fast)",
    "realistic": "5. Station rates, offsets up to 1 s, jitter and clock drift",
    "real": "6. Real data: the ETH recordings",
    "speed": "7. Speed",
    "claims": "Do the paper's claims hold?",
}

METHOD_NOTES = (
    ("chess", "CHESS as published: GCC time offset on the screw signal, screw-constrained recovery (eqs. (8)-(12), "
     "over all synchronised instants, no prior), the solver of [13]"),
    ("refined", "the project's default: `chess` followed by the joint robust refinement of X, the target pose and "
     "the offset (with clock drift in experiment 5)"),
    ("chess-linear", "CHESS with linear (SLERP + lerp) recovery instead of the screw-constrained one: the paper's "
     "\"linear interpolation\""),
    ("batch", "the probabilistic correspondence-free Batch method of Ma, Li and Chirikjian (ICRA 2016, the paper's "
     "[23]) on the relative motions between samples 10 apart in each stream (`calib/batch.py`)"),
    ("ethz", "angular-speed cross-correlation at integer lags + Daniilidis' dual-quaternion solver, after the "
     "ethz-asl hand_eye_calibration tool (`calib/baselines.py`; OpenCV's Daniilidis)"),
    ("true-offset", "the `refined` solver fed the true time offset: what a perfect time estimate would give"),
    ("chess-true", "`chess` fed the true time offset: the screw-constrained recovery alone, without the "
     "cross-correlation's offset error"),
    ("chess-linear-true", "`chess-linear` fed the true time offset: linear recovery alone"),
)  # fmt: skip

INTRO = """# Benchmarks: the CHESS paper's experiments, side by side

Generated by `benchmarks/paper_experiments.py` (also `station bench`); do not edit the generated sections by hand.

Methods, all fed identical inputs in every run:

{methods_table}

Simulation (experiments 1-4), as in the paper's section IV-A: a base trajectory of the project's one simulated world
(`calib.simulation.World`, random X, target pose and motion phases per run) sampled at 100 Hz; the camera keeps
every 3rd sample (33.3 Hz) and the robot every 4th (25 Hz) unless varied; the camera is delayed by 30 base samples
(0.3 s) unless varied; eq. (17) noise of the same size (0.5 mm / 0.5 deg unless varied) on every pose of both
streams; 30 s records. Errors are those of the estimated hand_T_eye against the truth: median line with the
interquartile band in the figures, `median (q25–q75)` in the tables. Every method searches the offset within ±2 s.
At the true offset the two streams' samples coincide every 12 base samples (8.3 Hz), and `chess-true` takes the
synchronised instants there, where both streams are measured; at an estimated offset the samples coincide only
when the offset is within 1 % of the camera interval of the truth, otherwise the faster stream is interpolated at
the slower one's samples. Experiment 4b is experiment 1 with the world's motion
10x faster (`World.with_speed`: angular speeds up to about 5 rad/s), where linear interpolation over the 40 ms
robot interval errs by about as much as the noise.
"""


#: everything after this line in an existing document is kept when the document is regenerated
HAND_WRITTEN_MARKER = "<!-- hand-written below this line: kept when the document is regenerated -->"


def render_markdown(report: Report, machine: str) -> str:
    table = markdown_table(["name", "what it is"], [[f"`{m}`", d] for m, d in METHOD_NOTES])
    lines = [INTRO.replace("{methods_table}", table)]
    mode = "quick mode (few runs, small sizes)" if report.quick else f"{report.runs} seeded runs per setting"
    commands: dict[str, list[str]] = {}
    elapsed: dict[str, float] = {}
    for name, (cmd, secs) in report.origin.items():
        commands.setdefault(cmd, []).append(name)
        elapsed[cmd] = elapsed.get(cmd, 0.0) + secs
    if len(commands) > 1:
        made = "; ".join(f"`{c}` ({', '.join(n)}; {elapsed[c] / 60:.1f} min)" for c, n in commands.items())
        lines.append(
            f"**These runs**, on {machine}: {made}. The machine was shared with other engineers' test runs while "
            "they ran, so the timings are noisy (accuracy numbers are not affected: every run is seeded).\n"
        )
    else:
        lines.append(
            f"**This run**: `{report.command}`: {mode}; total wall time {report.elapsed_s / 60:.1f} min on "
            f"{machine}. The machine was shared with other engineers' test runs while this ran, so the timings are "
            "noisy (accuracy numbers are not affected: every run is seeded).\n"
        )
    for key in ("noise", "delay", "interval", "delay-error", "fast", "realistic", "real", "speed", "claims"):
        if key in report.sections:
            lines.append(f"## {TITLES[key]}\n\n{report.sections[key]}\n")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    log.setLevel(logging.INFO if args.verbose else logging.WARNING)
    cmd = "python benchmarks/paper_experiments.py " + " ".join(argv if argv is not None else sys.argv[1:])
    return run_cli(args, cmd.strip())


def add_arguments(parser: argparse.ArgumentParser, progress_flag: str = "--verbose") -> None:
    """The options of this script and of ``station bench`` (which names the progress flag ``--progress``)."""
    parser.add_argument("--runs", type=int, help="seeded runs per setting (default 20; 2 with --quick)")
    parser.add_argument("--quick", action="store_true", help="few runs, fewer settings, short records")
    parser.add_argument(
        "--only", nargs="+", choices=EXPERIMENTS, metavar="NAME", help=f"any of: {', '.join(EXPERIMENTS)}"
    )
    parser.add_argument("--jobs", type=int, default=1, help="worker processes for the simulated runs (default 1)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run the simulated runs on this dask.distributed "
                        "scheduler instead (its workers need the project installed)")  # fmt: skip
    parser.add_argument("--doc", type=Path, help="write the markdown document here (e.g. docs/benchmarks.md)")
    parser.add_argument("--figures", type=Path, help="directory for the PNG figures (default: next to --doc, figures/)")
    parser.add_argument(
        "--results", type=Path,
        help="raw results, kept across invocations so that --only runs add up to one document (default: next to "
        "--doc, <doc>_results.json)",
    )  # fmt: skip
    parser.add_argument(progress_flag, dest="verbose", action="store_true", help="log progress per experiment")


def run_cli(args: argparse.Namespace, command: str) -> int:
    runs = args.runs if args.runs is not None else (2 if args.quick else 20)
    if runs < 1:
        raise ValueError(f"--runs must be at least 1, got {runs}")
    if args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {args.jobs}")
    fig_dir = args.figures or ((args.doc.parent / "figures") if args.doc else ROOT / "docs" / "figures")
    results_path = args.results or (args.doc.with_name(args.doc.stem + "_results.json") if args.doc else None)
    with dask_executor(args.scheduler):
        report = run_all(
            args.only, runs=runs, quick=args.quick, jobs=args.jobs, fig_dir=fig_dir, command=command,
            results_path=results_path,
        )  # fmt: skip
    text = render_markdown(report, machine_line())
    if args.doc:
        args.doc.parent.mkdir(parents=True, exist_ok=True)
        if args.doc.is_file():  # keep the hand-written reading of the results
            old = args.doc.read_text(encoding="utf-8")
            if HAND_WRITTEN_MARKER in old:
                text = text.rstrip() + "\n\n" + old[old.index(HAND_WRITTEN_MARKER) :]
        args.doc.write_text(text, encoding="utf-8")
        print(f"wrote {args.doc} and figures in {fig_dir} ({report.elapsed_s:.0f} s)")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
