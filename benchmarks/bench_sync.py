"""Accuracy and speed of the CHESS time-offset estimate (screw invariants + masked GCC), printed as tables.

Every case simulates the one world (:mod:`calib.simulation`) with random X, target and motion phases, an offset
drawn uniformly in +-1 s, eq. (17) noise on the eye (0.2 deg, 0.5 mm) and 0.5 ms eye timestamp jitter, over
``--seeds`` seeds. Errors are ``|estimate - truth|`` in ms; ``sigma`` is the median reported one-sigma, to be
compared with the rms error. Refusals (CalibrationError) are counted, not hidden.

Usage: python benchmarks/bench_sync.py [--seeds 20] [--no-speed]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

# the project root first: run as a script, this folder (with its common.py) would hide the project's `common`
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib.errors import CalibrationError
from calib.simulation import World, simulate_streams
from calib.streams import PoseStream
from calib.sync import estimate_time_offset

NOISE = (np.deg2rad(0.2), 0.0005)


def with_gaps(eye: PoseStream, rng: np.random.Generator, n_gaps: int = 3, gap_s: float = 0.7) -> PoseStream:
    """Drop ``n_gaps`` windows of ``gap_s`` from a stream (at random places in its middle 80 %)."""
    t = eye.t_s(int(eye.t_ns[0]))
    keep = np.ones(len(t), dtype=bool)
    for start in rng.uniform(0.1 * t[-1], 0.9 * t[-1] - gap_s, n_gaps):
        keep &= ~((t >= start) & (t < start + gap_s))
    return eye.select(keep, note=f"{n_gaps} gaps of {gap_s} s")


CASES: dict[str, dict[str, Any]] = {
    "500 Hz hand / 30 Hz eye": {},
    "20 Hz hand / 60 Hz eye": {"hand_rate_hz": 20.0, "eye_rate_hz": 60.0},
    "equal rates 30 / 30 Hz": {"hand_rate_hz": 30.0, "eye_rate_hz": 30.0},
    "eye 8-50 s of hand 0-60 s": {"eye_span_s": (8.0, 50.0)},
    "hand 5-60 s, eye 0-45 s": {"hand_span_s": (5.0, 60.0), "eye_span_s": (0.0, 45.0)},
    "3 gaps of 0.7 s in the eye": {"gaps": True},
}


def run_case(params: dict[str, Any], seeds: int, max_offset_s: float | None) -> dict[str, float]:
    errors, sigmas, peaks, ambiguities, times = [], [], [], [], []
    refused = 0
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        world = World.random(rng)
        offset = float(rng.uniform(-1.0, 1.0))
        kw = {k: v for k, v in params.items() if k != "gaps"}
        hand, eye, truth = simulate_streams(
            world, rng, duration_s=60.0, time_offset_s=offset, eye_noise=NOISE, eye_jitter_s=0.0005, **kw
        )
        if params.get("gaps"):
            eye = with_gaps(eye, rng)
        t0 = time.perf_counter()
        try:
            est = estimate_time_offset(hand, eye, max_offset_s=max_offset_s)
        except CalibrationError:
            refused += 1
            continue
        times.append(time.perf_counter() - t0)
        errors.append(abs(est.offset_s - truth.time_offset_s))
        sigmas.append(est.sigma_s)
        peaks.append(est.peak)
        ambiguities.append(est.ambiguity)
    err = np.asarray(errors) * 1e3
    nan = float("nan")
    return {
        "median": float(np.median(err)) if err.size else nan,
        "p90": float(np.percentile(err, 90)) if err.size else nan,
        "max": float(err.max()) if err.size else nan,
        "rms": float(np.sqrt(np.mean(err**2))) if err.size else nan,
        "sigma": float(np.median(sigmas)) * 1e3 if sigmas else nan,
        "peak": float(np.min(peaks)) if peaks else nan,
        "amb": float(np.max(ambiguities)) if ambiguities else nan,
        "ms": float(np.median(times)) * 1e3 if times else nan,
        "refused": refused,
    }


def accuracy_table(seeds: int) -> None:
    for max_offset in (2.0, None):
        label = f"+-{max_offset:g} s" if max_offset else "default (half the shorter stream)"
        print(f"\nTime-offset error over {seeds} seeds, offsets U(-1, 1) s, search range {label}")
        header = (
            f"{'case':<28} {'median':>7} {'p90':>7} {'max':>7} {'rms':>7} {'sigma':>7} "
            f"{'minpeak':>7} {'maxamb':>7} {'time':>7} {'refused':>7}"
        )
        print(header)
        print(f"{'':<28} {'ms':>7} {'ms':>7} {'ms':>7} {'ms':>7} {'ms':>7} {'':>7} {'':>7} {'ms':>7}")
        for name, params in CASES.items():
            r = run_case(params, seeds, max_offset)
            print(
                f"{name:<28} {r['median']:7.2f} {r['p90']:7.2f} {r['max']:7.2f} {r['rms']:7.2f} {r['sigma']:7.2f} "
                f"{r['peak']:7.3f} {r['amb']:7.2f} {r['ms']:7.1f} {r['refused']:7d}"
            )


def _timed(fn: Callable[[], object], repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def speed_table() -> None:
    print("\nSpeed (best of 3, whole estimate_time_offset)")
    print(f"{'hand samples':>12} {'eye samples':>11} {'time s':>8}  recording")
    for duration, hand_rate, eye_rate, max_offset in ((10.0, 700.0, 30.0, None), (2000.0, 500.0, 30.0, 2.0)):
        rng = np.random.default_rng(0)
        hand, eye, _ = simulate_streams(
            World.random(rng), rng, hand_rate_hz=hand_rate, eye_rate_hz=eye_rate, duration_s=duration,
            time_offset_s=0.123, eye_noise=NOISE, eye_jitter_s=0.0005,
        )  # fmt: skip
        repeat = 3 if duration < 100 else 1
        for mo in (max_offset, None) if max_offset else (None,):
            label = f"{duration:g} s, {hand_rate:g}/{eye_rate:g} Hz, search " + (f"+-{mo:g} s" if mo else "default")
            try:
                t = _timed(partial(estimate_time_offset, hand, eye, max_offset_s=mo), repeat)
            except CalibrationError as exc:  # still timed: the refusal is the answer
                t0 = time.perf_counter()
                with contextlib.suppress(CalibrationError):
                    estimate_time_offset(hand, eye, max_offset_s=mo)
                t = time.perf_counter() - t0
                label += f"  (refused: {exc})"
            print(f"{len(hand):12d} {len(eye):11d} {t:8.3f}  {label}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--no-speed", action="store_true")
    args = parser.parse_args()
    accuracy_table(args.seeds)
    if not args.no_speed:
        speed_table()


if __name__ == "__main__":
    main()
