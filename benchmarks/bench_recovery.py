"""Benchmark of step 4, the recovery of the slower stream: screw-constrained (eqs. (8)-(12)) against linear.

A recovery is judged by what it is for, the hand-eye transform: every recovery feeds the same motion-pair
selection and the solver of [13], and the tables give the error of the estimated X against the truth, and how
well A X = X B holds for the recovered poses with the true X (the residual of ``inv(Y) base_T_hand X`` against
``target_T_eye``, both streams at the faster stream's instants). Both streams are on the true time base, so
this is recovery alone, without the error of the time offset. Also the speed at the paper's real-data size.

    python benchmarks/bench_recovery.py [--runs 10] [--jobs 2] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.support import fmt_cell, machine_line, markdown_table  # noqa: E402
from calib import se3  # noqa: E402
from calib.errors import CalibrationError  # noqa: E402
from calib.handeye import solve_handeye_screw  # noqa: E402
from calib.pairs import select_motion_pairs  # noqa: E402
from calib.recovery import (  # noqa: E402
    RecoveredPoses,
    interpolate_linear,
    recover_screw_consistent,
    synchronised_instants,
)
from calib.simulation import World, simulate_streams  # noqa: E402
from calib.streams import slow_stream_name  # noqa: E402


def best_time(fn: Callable[[], Any], repeat: int = 3) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


@dataclass(frozen=True)
class Case:
    label: str
    hand_rate_hz: float
    eye_rate_hz: float
    speed: float
    hand_noise: tuple[float, float]  # (deg, mm)
    eye_noise: tuple[float, float]


#: the paper's grid (100 Hz base; robot every 4th sample = 25 Hz, the slow stream; camera every 3rd = 33.3 Hz),
#: at the world's default speed and 10x faster, and station rates (robot 500 Hz, camera 30 Hz)
CASES = (
    *(
        Case(f"25 / 33.3 Hz, speed x{v:g}, noise {n:g} deg / {n:g} mm", 25.0, 100 / 3, v, (n, n), (n, n))
        for v in (1.0, 10.0)
        for n in (0.0, 0.1, 0.5)
    ),
    *(
        Case(f"500 / 30 Hz, speed x{v:g}, camera 0.2 deg / 0.5 mm", 500.0, 30.0, v, (0.01, 0.05), (0.2, 0.5))
        for v in (1.0, 10.0)
    ),
)
METHODS = ("linear", "screw", "screw-all-slow", "screw-5s")
#: the slow stream is recovered at most at this many of the fast stream's instants (evenly thinned)
MAX_QUERIES = 3000
METHOD_NOTES = {
    "linear": "SLERP + lerp between the bracketing slow samples (`chess-linear`)",
    "screw": "eqs. (8)-(12) over all synchronised instants, as `chess` (the coincident samples when at least a "
    "fifth of the slow samples have one, else the fast stream interpolated at every slow sample)",
    "screw-all-slow": "the same at every slow sample (none thinned), the fast stream interpolated where it has no "
    "sample",
    "screw-5s": "`screw` with the synchronised instants within 5 s only",
}


def _recover(
    method: str, slow_t: np.ndarray, slow: np.ndarray, fast_t: np.ndarray, fast: np.ndarray, query: np.ndarray
) -> RecoveredPoses:
    """Recover the slow stream at the fast samples ``query`` (a mask) with ``method``."""
    if method == "linear":
        return interpolate_linear(slow_t, slow, fast_t[query])
    if method == "screw-all-slow":
        fast_at_slow = se3.interpolate_poses(fast_t, fast, slow_t)
        ok = (slow_t >= fast_t[0]) & (slow_t <= fast_t[-1])
        return recover_screw_consistent(
            slow_t, slow, fast_at_slow, fast_t[query], fast[query], synchronised=ok, max_equations=None
        )
    sync = synchronised_instants(fast_t, fast, slow_t)
    return recover_screw_consistent(
        slow_t, slow, sync.fast_at_slow, fast_t[query], fast[query], synchronised=sync.use,
        window_s=5.0 if method == "screw-5s" else None,
        coincidence_s=sync.tolerance_s,
    )  # fmt: skip


def run_case(args: tuple[Case, int]) -> dict[str, tuple[float, float, float, float]]:
    """One seeded run: per method (X rotation deg, X translation mm, A X = X B residual deg, mm)."""
    case, seed = args
    rng = np.random.default_rng([seed, int(case.hand_rate_hz), int(case.speed), int(case.eye_noise[0] * 10)])
    world = World.random(rng).with_speed(case.speed)
    hand, eye, truth = simulate_streams(
        world, rng, hand_rate_hz=case.hand_rate_hz, eye_rate_hz=case.eye_rate_hz, duration_s=30.0,
        hand_noise=(float(np.deg2rad(case.hand_noise[0])), case.hand_noise[1] * 1e-3),
        eye_noise=(float(np.deg2rad(case.eye_noise[0])), case.eye_noise[1] * 1e-3),
    )  # fmt: skip
    origin = world.epoch_ns
    slow_name = slow_stream_name(hand, eye)
    fast_s, slow_s = (eye, hand) if slow_name == "hand" else (hand, eye)
    fast_t, slow_t = fast_s.t_s(origin), slow_s.t_s(origin)
    inside = (fast_t > slow_t[0] + 0.5) & (fast_t < slow_t[-1] - 0.5)
    keep = np.zeros_like(inside)
    keep[np.flatnonzero(inside)[:: max(1, int(np.count_nonzero(inside)) // MAX_QUERIES)]] = True
    inside = keep
    out: dict[str, tuple[float, float, float, float]] = {}
    for m in METHODS:
        rec = _recover(m, slow_t, slow_s.poses, fast_t, fast_s.poses, inside)
        ok = rec.valid
        fast = fast_s.poses[inside]
        hand_q, eye_q = (rec.poses[ok], fast[ok]) if slow_name == "hand" else (fast[ok], rec.poses[ok])
        pred = se3.inv(truth.base_T_target) @ hand_q @ truth.hand_T_eye
        cons_r = float(np.median(np.rad2deg(se3.rotation_error_rad(pred, eye_q))))
        cons_t = float(np.median(se3.translation_error(pred, eye_q)) * 1e3)
        try:
            pairs = select_motion_pairs(hand_q, eye_q, fast_t[inside][ok])
            x = solve_handeye_screw(pairs, interpolated=slow_name).hand_T_eye
        except CalibrationError:
            out[m] = (float("nan"), float("nan"), cons_r, cons_t)
            continue
        out[m] = (
            float(np.rad2deg(se3.rotation_error_rad(x, truth.hand_T_eye))),
            float(se3.translation_error(x, truth.hand_T_eye) * 1e3),
            cons_r,
            cons_t,
        )
    return out


def accuracy_tables(runs: int, jobs: int, seed: int) -> str:
    tasks = [(c, seed + r) for c in CASES for r in range(runs)]
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            results = list(pool.map(run_case, tasks, chunksize=1))
    else:
        results = [run_case(t) for t in tasks]
    parts = []
    for k, title in (
        (0, "rotation error of X [deg]"),
        (1, "translation error of X [mm]"),
        (2, "A X = X B residual with the true X, rotation [deg] (median over instants)"),
        (3, "A X = X B residual with the true X, translation [mm]"),
    ):
        rows = []
        for i, c in enumerate(CASES):
            mine = results[i * runs : (i + 1) * runs]
            rows.append([c.label, *(fmt_cell([r[m][k] for r in mine]) for m in METHODS)])
        parts.append(f"**{title}**, median (IQR) over {runs} runs\n\n" + markdown_table(["setting", *METHODS], rows))
    return "\n\n".join(parts)


def speed_table() -> str:
    """The paper's real-data size: 7,000 poses of a 700 Hz stream, 300 of a 30 Hz one (10 s)."""
    world = World()
    rng = np.random.default_rng(3)
    slow_t = np.arange(300) / 30.0
    fast_t = np.arange(7000) / 700.0
    fast = world.base_T_hand(fast_t)
    rows = []
    for noise_label, sigma in (("noise-free", 0.0), ("camera 0.2 deg / 0.5 mm", 1.0)):
        slow = world.target_T_eye(slow_t)
        if sigma:
            from calib.simulation import perturb_poses

            slow = perturb_poses(slow, np.deg2rad(0.2), 5e-4, rng)
        sync = synchronised_instants(fast_t, fast, slow_t)
        for label, window in (("all instants", None), ("within 10 s", 10.0), ("within 2 s", 2.0)):
            dt, rec = best_time(
                lambda slow=slow, sync=sync, window=window: recover_screw_consistent(
                    slow_t, slow, sync.fast_at_slow, fast_t, fast, synchronised=sync.use, window_s=window,
                    coincidence_s=sync.tolerance_s,
                )
            )  # fmt: skip
            rows.append([f"screw, {label} ({rec.sync_instants} synchronised)", noise_label, f"{dt * 1e3:.0f}"])
        dt, _ = best_time(lambda slow=slow: interpolate_linear(slow_t, slow, fast_t))
        rows.append(["linear", noise_label, f"{dt * 1e3:.1f}"])
    return (
        "**Speed**, 7,000 query instants (700 Hz) / 300 slow samples (30 Hz), best of 3; the paper reports 975 s "
        "for synchronisation and recovery at this size\n\n" + markdown_table(["recovery", "data", "time [ms]"], rows)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="seeded runs per setting (default 10)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    t0 = time.perf_counter()
    print(f"# Recovery benchmark ({machine_line()})\n")
    print(markdown_table(["method", "what it is"], [[f"`{m}`", METHOD_NOTES[m]] for m in METHODS]) + "\n")
    print(speed_table() + "\n")
    print(accuracy_tables(args.runs, args.jobs, args.seed))
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
