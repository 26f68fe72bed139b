"""Benchmark of steps 4-8: screw recovery vs linear interpolation, the CHESS solver vs OpenCV's classic solvers.

Simulated 60 s capture, hand 500 Hz (noise-free or eq. 17 noise), eye 30 Hz with eq. (17) noise, streams
already on one time base (offset 0). Prints tables of time and accuracy against the simulated ground truth.

    python benchmarks/bench_recovery.py [--seed N]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from calib import se3
from calib.classic import CLASSIC_METHODS, solve_classic
from calib.handeye import solve_handeye_screw
from calib.pairs import select_motion_pairs
from calib.recovery import interpolate_linear, recover_screw_consistent
from calib.simulation import World, simulate_streams


def best_time(fn: Callable[[], Any], repeat: int = 5) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def rms_errors(poses: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return (
        float(np.sqrt(np.mean(se3.rotation_error_rad(poses, truth) ** 2))),
        float(np.sqrt(np.mean(se3.translation_error(poses, truth) ** 2))),
    )


def pose_errors(x: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(se3.rotation_error_rad(x, truth)), float(se3.translation_error(x, truth))


def speed_table(world: World) -> None:
    print("\n## Speed (best of 5)")
    print(f"{'case':58s} {'time ms':>9s}")
    slow_t = np.arange(300) / 30.0
    query_t = np.linspace(0.0, slow_t[-1], 7000)
    args = (slow_t, world.target_T_eye(slow_t), world.base_T_hand(slow_t), query_t, world.base_T_hand(query_t))
    for nb in (2, 3, 4):
        dt, _ = best_time(lambda nb=nb: recover_screw_consistent(*args, neighbours=nb))
        print(f"{f'screw recovery, 7000 queries / 300 slow, neighbours={nb}':58s} {dt * 1e3:9.1f}")
    dt, _ = best_time(lambda: interpolate_linear(*args[:2], query_t))
    print(f"{'linear interpolation, 7000 queries':58s} {dt * 1e3:9.1f}")
    t = np.arange(0.0, 60.0, 1 / 30)
    pairs = select_motion_pairs(world.base_T_hand(t), world.target_T_eye(t), t, max_pairs=10_000)
    dt, sol = best_time(lambda: solve_handeye_screw(pairs))
    print(f"{f'solver, {len(pairs)} pairs ({sol.iterations} iterations, noise-free)':58s} {dt * 1e3:9.1f}")


def recovery_table(world: World, seed: int) -> None:
    print("\n## Recovery of the 30 Hz eye at 100 Hz hand instants (RMS error against truth)")
    print(f"{'noise on eye samples':24s} {'method':8s} {'rot deg':>10s} {'trans mm':>10s} {'time ms':>9s}")
    for label, noise in (
        ("none", (0.0, 0.0)),
        ("0.02 deg / 0.05 mm", (np.deg2rad(0.02), 5e-5)),
        ("0.2 deg / 0.5 mm", (np.deg2rad(0.2), 5e-4)),
    ):
        hand, eye, _ = simulate_streams(world, np.random.default_rng(seed), eye_noise=noise)
        origin = world.epoch_ns
        th, te = hand.t_s(origin), eye.t_s(origin)
        query_t = th[(th > te[0]) & (th < te[-1])][::5]
        fast_at_slow = se3.interpolate_poses(th, hand.poses, te)
        fast_at_query = se3.interpolate_poses(th, hand.poses, query_t)
        truth = world.target_T_eye(query_t)
        dt_l, lin = best_time(lambda te=te, eye=eye, q=query_t: interpolate_linear(te, eye.poses, q), 3)
        dt_s, rec = best_time(
            lambda te=te, eye=eye, a=fast_at_slow, q=query_t, b=fast_at_query: recover_screw_consistent(
                te, eye.poses, a, q, b
            ),
            3,
        )
        for name, r, dt in (("linear", lin, dt_l), ("screw", rec, dt_s)):
            rot, trans = rms_errors(r.poses, truth)
            print(f"{label:24s} {name:8s} {np.rad2deg(rot):10.5f} {trans * 1e3:10.5f} {dt * 1e3:9.1f}")


def solver_table(world: World, seed: int) -> None:
    print("\n## Hand-eye from synchronised streams (eye 0.2 deg / 0.5 mm, hand noise-free; error of X)")
    print(f"{'pipeline':52s} {'pairs':>6s} {'rot deg':>9s} {'trans mm':>9s} {'time ms':>9s}")
    hand, eye, truth = simulate_streams(world, np.random.default_rng(seed))
    origin = world.epoch_ns
    th, te = hand.t_s(origin), eye.t_s(origin)
    inside = (te > th[0]) & (te < th[-1])
    te, eye_poses = te[inside], eye.poses[inside]
    hand_at_eye = se3.interpolate_poses(th, hand.poses, te)

    def row(name: str, n: int, x: np.ndarray, dt: float) -> None:
        rot, trans = pose_errors(x, truth.hand_T_eye)
        print(f"{name:52s} {n:6d} {np.rad2deg(rot):9.5f} {trans * 1e3:9.4f} {dt * 1e3:9.1f}")

    t0 = time.perf_counter()
    pairs = select_motion_pairs(hand_at_eye, eye_poses, te)
    sol = solve_handeye_screw(pairs, interpolated="hand")
    row("CHESS solver, hand interpolated at eye instants", len(pairs), sol.hand_T_eye, time.perf_counter() - t0)

    query_t = th[(th > te[0]) & (th < te[-1])][::5]
    fast_at_slow = hand_at_eye
    fast_at_query = se3.interpolate_poses(th, hand.poses, query_t)
    for name, recover in (
        ("screw", lambda: recover_screw_consistent(te, eye_poses, fast_at_slow, query_t, fast_at_query)),
        ("linear", lambda: interpolate_linear(te, eye_poses, query_t)),
    ):
        t0 = time.perf_counter()
        rec = recover()
        pairs = select_motion_pairs(fast_at_query[rec.valid], rec.poses[rec.valid], query_t[rec.valid])
        sol = solve_handeye_screw(pairs, interpolated="eye")
        row(f"CHESS solver, eye {name}-recovered at 100 Hz", len(pairs), sol.hand_T_eye, time.perf_counter() - t0)

    for method in CLASSIC_METHODS:
        t0 = time.perf_counter()
        cl = solve_classic(hand_at_eye, eye_poses, method)
        row(f"OpenCV {method} (80 diverse poses)", len(cl.used_indices), cl.hand_T_eye, time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    world = World.random(np.random.default_rng(args.seed))
    speed_table(world)
    recovery_table(world, args.seed)
    solver_table(world, args.seed)


if __name__ == "__main__":
    main()
