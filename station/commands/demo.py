"""``station demo``: simulate a station with known ground truth, calibrate, and score the result.

This version simulates the two pose streams directly from the project's simulated world (a robot at 500 Hz, a
camera pose stream at 30 Hz with eq. (17) noise, timestamp jitter and an unknown offset), writes them as pose
files, runs the same path as ``station calibrate-poses`` and prints estimate, truth and errors.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of simulated motion (default 20)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: a new one each run)")
    parser.add_argument("--hand-rate", type=float, default=500.0, help="robot rate in Hz (default 500)")
    parser.add_argument("--eye-rate", type=float, default=30.0, help="camera rate in Hz (default 30)")
    parser.add_argument("--keep", type=Path, help="keep the simulated pose files in this folder")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from calib.pipeline import calibrate
    from calib.posefile import read_pose_file, write_pose_file
    from calib.simulation import World, simulate_streams
    from station.errors import ConfigError
    from station.report_text import format_calibration
    from station.scoring import format_comparison

    if not 5.0 <= args.duration <= 3600.0:
        raise ConfigError(f"--duration must be between 5 and 3600 s, got {args.duration}")
    seed = args.seed if args.seed is not None else int(np.random.default_rng().integers(2**31))
    rng = np.random.default_rng(seed)
    world = World.random(rng)
    offset = float(rng.uniform(-0.5, 0.5))
    print(f"simulating {args.duration:.0f} s: robot {args.hand_rate:.0f} Hz, camera {args.eye_rate:.0f} Hz, "
          f"eye noise 0.2 deg / 0.5 mm, jitter 0.5 ms, seed {seed}")  # fmt: skip
    hand, eye, truth = simulate_streams(
        world, rng, hand_rate_hz=args.hand_rate, eye_rate_hz=args.eye_rate, duration_s=args.duration,
        time_offset_s=offset, eye_jitter_s=0.0005,
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        write_pose_file(folder / "hand.tum", hand, "tum")
        write_pose_file(folder / "eye.tum", eye, "tum")
        started = time.perf_counter()
        cal = calibrate(read_pose_file(folder / "hand.tum").stream, read_pose_file(folder / "eye.tum").stream)
        elapsed = time.perf_counter() - started
    print(format_calibration(cal))
    print()
    print(format_comparison(cal.hand_T_eye, cal.time_offset_s, truth.hand_T_eye, truth.time_offset_s))
    print(f"\ncalibrated in {elapsed:.2f} s" + (f"; pose files kept in {args.keep}" if args.keep else ""))
    return 0
