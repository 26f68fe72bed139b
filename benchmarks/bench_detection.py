"""Detection throughput: frames/s of :func:`calib.detection.detect_stream` on JPEG ChArUco frames.

Frames come from the simulated camera's renderer (8 x 6 ChArUco, 30 mm squares, sensor noise and defocus,
JPEG quality 90, as a recording stores them) at random poses 0.35-0.9 m away, tilted up to 45 degrees. A
distinct set of frames is rendered per resolution and cycled to ``--frames`` frames. The table gives the
throughput with 1 and 2 worker processes (pool start-up included), the usable fraction, and the pose error
against the rendered truth. The goal: at least 30 frames/s at 1280x720, so that detecting a recording takes no
longer than recording it.

    python benchmarks/bench_detection.py [--frames 600] [--distinct 60] [--processes 1 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

# the project root first: run as a script, this folder (with its common.py) would hide the project's `common`
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib import se3
from calib.board import BoardSpec
from calib.detection import DetectionConfig, detect_stream
from drivers.sim.render import BoardRenderer, CharucoSpec, default_intrinsics, encode_jpeg

RESOLUTIONS = ((1280, 720), (1920, 1080))


def render_frames(
    size: tuple[int, int], count: int, rng: np.random.Generator
) -> tuple[np.ndarray, list[bytes], np.ndarray]:
    """K (3, 3), ``count`` JPEG frames and their true ``eye_T_target`` (count, 4, 4)."""
    w, h = size
    K = default_intrinsics(w, h)
    charuco = CharucoSpec()
    renderer = BoardRenderer(charuco, K, w, h, blur_sigma_px=0.6, noise_sigma=2.0, rng=rng)
    centre = np.array([charuco.size_m[0] / 2.0, charuco.size_m[1] / 2.0, 0.0])
    frames, poses = [], []
    for _ in range(count):
        axis = rng.normal(size=3)
        axis[2] *= 0.3
        rot = Rotation.from_rotvec(np.deg2rad(rng.uniform(0.0, 45.0)) * axis / np.linalg.norm(axis)).as_matrix()
        dist = rng.uniform(0.35, 0.9)
        offset = np.array([rng.uniform(-0.15, 0.15) * dist, rng.uniform(-0.08, 0.08) * dist, dist])
        pose = se3.make_poses(rot, offset - rot @ centre)
        frames.append(encode_jpeg(renderer.render(pose), 90))
        poses.append(pose)
    return K, frames, np.array(poses)


def pool_startup_s(spec: BoardSpec, processes: int) -> float:
    """Wall time of a one-frame run: starting (and stopping) the worker pool."""
    if processes == 1:
        return 0.0
    blank = [(0, np.full((720, 1280), 128, np.uint8))]
    clock = time.perf_counter()
    detect_stream(blank, spec, default_intrinsics(1280, 720), processes=processes)
    return time.perf_counter() - clock


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=600, help="frames per run (cycled from the distinct ones)")
    parser.add_argument("--distinct", type=int, default=60, help="distinct rendered frames per resolution")
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    spec = BoardSpec.from_metadata(CharucoSpec().as_dict())
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{os.cpu_count()} CPUs (load average {load:.1f}); {args.frames} frames per run; {spec.describe()}")
    startup = {n: pool_startup_s(spec, n) for n in args.processes}
    print("pool start-up: " + ", ".join(f"{n} processes {s:.2f} s" for n, s in startup.items()))
    header = (
        f"{'resolution':>10} {'proc':>4} {'frames/s':>9} {'steady':>7} {'ms/frame':>9} {'usable':>7} {'jpeg kB':>8} "
        f"{'rot err deg (med/max)':>22} {'trans err mm (med/max)':>23} {'markers':>8}"
    )
    print(header)
    print("-" * len(header))
    for w, h in RESOLUTIONS:
        rng = np.random.default_rng(args.seed)
        K, distinct, truth = render_frames((w, h), args.distinct, rng)
        idx = np.arange(args.frames) % len(distinct)
        frames = [(int(k) * 33_333_333, distinct[i]) for k, i in enumerate(idx)]
        kb = np.mean([len(f) for f in distinct]) / 1e3
        for scale_name, scale in (("auto", None), ("full", 1.0)):
            if scale_name == "full" and min(w, h) < 1000:
                continue  # auto is full resolution here already
            for n_proc in args.processes:
                clock = time.perf_counter()
                out = detect_stream(frames, spec, K, processes=n_proc, config=DetectionConfig(marker_scale=scale))
                elapsed = time.perf_counter() - clock
                assert out.target_T_eyes is not None
                ok_idx = idx[np.searchsorted(np.array([f[0] for f in frames]), out.t_ns)]
                eye_T_targets = se3.inv(out.target_T_eyes)
                rot = np.rad2deg(se3.rotation_error_rad(eye_T_targets, truth[ok_idx]))
                trans = se3.translation_error(eye_T_targets, truth[ok_idx]) * 1e3
                print(
                    f"{f'{w}x{h}':>10} {n_proc:>4} {args.frames / elapsed:>9.1f} "
                    f"{args.frames / max(elapsed - startup[n_proc], 1e-9):>7.1f} {1e3 * elapsed / args.frames:>9.1f} "
                    f"{len(out) / out.frames_total:>7.0%} {kb:>8.0f} "
                    f"{f'{np.median(rot):.3f} / {rot.max():.3f}':>22} "
                    f"{f'{np.median(trans):.3f} / {trans.max():.3f}':>23} {scale_name:>8}"
                )
    print("\nframes/s includes starting the worker pool, 'steady' does not; 'markers': the resolution the ArUco")
    print("markers are searched at (auto: half for a shorter side >= 1000 px); corners are refined at full resolution.")


if __name__ == "__main__":
    main()
