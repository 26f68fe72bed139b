"""Accuracy and speed of the calibration core on simulated data with known ground truth.

    python benchmarks/bench_calib.py [--runs 20] [--quick] [--plot docs/figures/scaling.png]

Prints, per scenario, the offset error and the hand_T_eye errors of each method, the ratio of the default
method's X error to the same solver fed the true offset, then the speed on the paper's real-data size (7,000
hand poses at 700 Hz + 30 Hz camera) and the growth of run time from 1e3 to 1e6 hand samples.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# One BLAS thread, as the station command sets (common/threads.py), before numpy loads; OPENBLAS_NUM_THREADS=2 etc.
# in the environment override it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from calib import se3
from calib.errors import CalibrationError
from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.result import Calibration
from calib.simulation import World, simulate_streams


@dataclass(frozen=True)
class Scenario:
    name: str
    hand_rate_hz: float
    eye_rate_hz: float
    duration_s: float = 60.0
    hand_noise: tuple[float, float] = (0.0, 0.0)
    eye_noise: tuple[float, float] = (np.deg2rad(0.2), 0.0005)
    eye_jitter_s: float = 0.0005
    offset_range_s: tuple[float, float] = (-1.0, 1.0)
    hand_span_s: tuple[float, float] | None = None
    eye_span_s: tuple[float, float] | None = None


SCENARIOS = [
    Scenario("robot 500 Hz / camera 30 Hz (target case)", 500, 30),
    Scenario("robot 500 Hz / camera 30 Hz, offset > 0", 500, 30, offset_range_s=(0.05, 1.0)),
    Scenario("robot 500 Hz / camera 30 Hz, offset < 0", 500, 30, offset_range_s=(-1.0, -0.05)),
    Scenario(
        "500/30 Hz, streams start and stop apart", 500, 30, duration_s=70, hand_span_s=(0, 60), eye_span_s=(8, 70)
    ),
    Scenario("tracker 20 Hz / camera 60 Hz (eye faster)", 20, 60, hand_noise=(np.deg2rad(0.05), 0.00025)),
    Scenario("tracker 100 Hz / camera 30 Hz", 100, 30, hand_noise=(np.deg2rad(0.05), 0.00025)),
    Scenario("equal rates 30 Hz / 30 Hz", 30, 30, hand_noise=(np.deg2rad(0.02), 0.0001)),
]


def run_scenario(sc: Scenario, runs: int, methods: list[str]) -> dict[str, np.ndarray]:
    rows: dict[str, list[tuple[float, float, float]]] = {m: [] for m in [*methods, "true-offset"]}
    failures: dict[str, int] = dict.fromkeys(rows, 0)
    for seed in range(runs):
        rng = np.random.default_rng(1000 + seed)
        world = World.random(rng)
        offset = float(rng.uniform(*sc.offset_range_s))
        hand, eye, truth = simulate_streams(
            world, rng, hand_rate_hz=sc.hand_rate_hz, eye_rate_hz=sc.eye_rate_hz, duration_s=sc.duration_s,
            time_offset_s=offset, eye_noise=sc.eye_noise, hand_noise=sc.hand_noise, eye_jitter_s=sc.eye_jitter_s,
            hand_span_s=sc.hand_span_s, eye_span_s=sc.eye_span_s,
        )  # fmt: skip
        for m in rows:
            try:
                if m == "true-offset":
                    cal = calibrate(hand, eye, CalibrationOptions(method="refined", time_offset_s=truth.time_offset_s))
                else:
                    cal = calibrate(hand, eye, CalibrationOptions(method=m))
            except CalibrationError:
                failures[m] += 1
                continue
            rows[m].append(
                (
                    abs(cal.time_offset_s - truth.time_offset_s) * 1e3,
                    float(np.rad2deg(se3.rotation_error_rad(cal.hand_T_eye, truth.hand_T_eye))),
                    float(se3.translation_error(cal.hand_T_eye, truth.hand_T_eye) * 1e3),
                )
            )
    out = {m: np.array(v).reshape(-1, 3) for m, v in rows.items()}
    out["_failures"] = np.array([failures[m] for m in rows])
    return out


def accuracy(runs: int, quick: bool) -> None:
    methods = ["refined", "chess", "chess-linear", "park", "daniilidis"]
    scenarios = SCENARIOS[:1] + SCENARIOS[4:5] if quick else SCENARIOS
    print(f"## Accuracy ({runs} seeded runs per scenario; eye noise 0.2 deg / 0.5 mm per eq. (17))\n")
    for sc in scenarios:
        res = run_scenario(sc, runs, methods)
        print(f"### {sc.name}: {sc.duration_s:.0f} s, offsets in {sc.offset_range_s} s\n")
        print("| method | offset err median [ms] | p95 [ms] | max [ms] | X rot err median [deg] | "
              "X trans err median [mm] | failures |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for k, m in enumerate([*methods, "true-offset"]):
            e = res[m]
            fails = int(res["_failures"][k])
            if len(e) == 0:
                print(f"| {m} | - | - | - | - | - | {fails} |")
                continue
            off = "0 (given)" if m == "true-offset" else f"{np.median(e[:, 0]):.4f}"
            p95 = "-" if m == "true-offset" else f"{np.percentile(e[:, 0], 95):.4f}"
            mx = "-" if m == "true-offset" else f"{e[:, 0].max():.4f}"
            print(f"| {m} | {off} | {p95} | {mx} | {np.median(e[:, 1]):.4f} | {np.median(e[:, 2]):.4f} | {fails} |")
        ref, tru = res["refined"], res["true-offset"]
        if len(ref) and len(tru):
            print(
                f"\nX error ratio refined / true-offset (median over runs): rotation "
                f"{np.median(ref[:, 1]) / np.median(tru[:, 1]):.3f}, translation "
                f"{np.median(ref[:, 2]) / np.median(tru[:, 2]):.3f}\n"
            )


def _time(fn, repeats: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Median wall time and minimum CPU time of the process (s) over ``repeats`` calls: on a shared machine the
    CPU time is the figure to compare (wall time there measures the queue for the cores)."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.min(cpu))


def speed(quick: bool, plot: Path | None) -> None:
    rng = np.random.default_rng(7)
    world = World()
    hand, eye, _ = simulate_streams(
        world, rng, hand_rate_hz=700, eye_rate_hz=30, duration_s=10, time_offset_s=0.2, eye_jitter_s=0.0005
    )
    print("## Speed: the paper's real-data size, 7,000 hand poses at 700 Hz + 300 camera poses at 30 Hz\n")
    print("| method | median wall time [s] | min CPU time [s] |")
    print("|---|---|---|")
    calibrate(hand, eye)  # warm-up (imports, caches)
    for m in ("refined", "chess", "chess-linear", "park"):
        wall, cpu = _time(lambda m=m: calibrate(hand, eye, CalibrationOptions(method=m)), 5)
        print(f"| {m} | {wall:.3f} | {cpu:.3f} |")
    print("\n(the paper: 975 s for synchronisation and recovery on a 2.5 GHz laptop)\n")
    sizes = [1_000, 3_000, 10_000, 30_000, 100_000] if quick else [1_000, 3_000, 10_000, 30_000, 100_000, 300_000,
                                                                   1_000_000]  # fmt: skip
    print("## Scaling: whole pipeline (refined) against the number of hand samples (500 Hz hand, 30 Hz eye)\n")
    print("(the steps: wall time of the last run, `Calibration.quality.elapsed_s`)\n")
    steps = ("time_offset", "recovery", "solve", "refinement", "cross_validation", "fixed_frame_drift")
    print("| hand samples | duration [s] | eye samples | wall time [s] | CPU time [s] | "
          + " | ".join(f"{s} [s]" for s in steps) + " |")  # fmt: skip
    print("|---|---|---|---|---|" + "---|" * len(steps))
    times = []
    for n in sizes:
        h, e, _ = simulate_streams(
            world, rng, hand_rate_hz=500, eye_rate_hz=30, duration_s=n / 500, time_offset_s=0.1,
            eye_jitter_s=0.0005,
        )  # fmt: skip
        last: list[Calibration] = []
        wall, cpu = _time(lambda h=h, e=e, last=last: last.append(calibrate(h, e)), 3 if n <= 100_000 else 1)
        times.append(cpu)
        elapsed = last[-1].quality.elapsed_s  # wall seconds per step of the last run
        print(f"| {len(h)} | {n / 500:.0f} | {len(e)} | {wall:.3f} | {cpu:.3f} | "
              + " | ".join(f"{elapsed.get(s, 0.0):.3f}" for s in steps) + " |")  # fmt: skip
    slope = np.polyfit(np.log(sizes), np.log(times), 1)[0]
    print(f"\nfitted exponent: CPU time ~ N^{slope:.2f}\n")
    if plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.loglog(sizes, times, "o-")
        ax.set_xlabel("hand samples")
        ax.set_ylabel("calibration CPU time [s]")
        ax.set_title(f"refined pipeline, time ~ N^{slope:.2f}")
        ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(plot, dpi=120)
        print(f"plot written to {plot}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--quick", action="store_true", help="fewer scenarios and sizes")
    parser.add_argument("--skip-accuracy", action="store_true")
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--plot", type=Path)
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}\n")  # fmt: skip
    if not args.skip_accuracy:
        accuracy(args.runs, args.quick)
    if not args.skip_speed:
        speed(args.quick, args.plot)


if __name__ == "__main__":
    main()
