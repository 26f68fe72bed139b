"""Detection throughput: frames/s of :func:`calib.vision.detection.detect_stream` on JPEG ChArUco frames, per mode.

Frames come from the simulated camera's renderer (8 x 6 ChArUco, 30 mm squares, sensor noise and defocus,
JPEG quality 90, as a recording stores them). Two kinds of frame sets per resolution:

- ``random``: independent poses 0.35-0.9 m away, tilted up to 45 degrees (``--distinct`` of them, cycled):
  nothing to predict from, every frame is detected from scratch;
- ``motion``: ``--frames`` consecutive frames at 30 fps along the simulated world's motion (calib.simulation),
  as a recording holds them: the tracked mode predicts each frame from the ones before (calib.vision.tracking).

Modes: ``scratch-full`` (markers searched at full resolution, no prediction), ``scratch-half`` (markers at half
resolution, corners refined at full resolution), ``tracked`` (the default configuration: half-resolution markers
from 720p on, and prediction along a stream). The table gives the whole decode-detect-PnP throughput with 1 and
2 worker processes (pool start-up included in frames/s, not in 'steady'), the share of frames found by prediction,
the usable fraction and the pose error against the rendered truth.

    python benchmarks/bench_detection.py [--frames 300] [--distinct 60] [--processes 1 2] [--sizes 1280x720]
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
from calib.simulation import World
from calib.vision.board import BoardSpec
from calib.vision.detection import detect_stream
from calib.vision.target import DetectionConfig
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


def motion_frames(
    size: tuple[int, int], count: int, rng: np.random.Generator
) -> tuple[list[tuple[int, bytes]], np.ndarray]:
    """``count`` consecutive 30 fps frames of the simulated world's motion and their true ``eye_T_target``."""
    w, h = size
    world = World()
    renderer = BoardRenderer(CharucoSpec(), default_intrinsics(w, h), w, h, blur_sigma_px=0.6, noise_sigma=2.0, rng=rng)
    t_ns = world.epoch_ns + 2_000_000_000 + np.arange(count, dtype=np.int64) * 33_333_333
    poses = se3.inv(world.target_T_eye((t_ns - world.epoch_ns) / 1e9))
    return [(int(t), encode_jpeg(renderer.render(p), 90)) for t, p in zip(t_ns, poses, strict=True)], poses


MODES = {
    "scratch-full": DetectionConfig(marker_scale=1.0, track=False),
    "scratch-half": DetectionConfig(marker_scale=0.5, track=False),
    "tracked": DetectionConfig(),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300, help="frames per run")
    parser.add_argument("--distinct", type=int, default=60, help="distinct random-pose frames (cycled)")
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--sizes", nargs="+", default=[f"{w}x{h}" for w, h in RESOLUTIONS])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    spec = BoardSpec.from_metadata(CharucoSpec().as_dict())
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{os.cpu_count()} CPUs (load average {load:.1f}); {args.frames} frames per run; {spec.describe()}")
    startup = {n: pool_startup_s(spec, n) for n in args.processes}
    print("pool start-up: " + ", ".join(f"{n} processes {s:.2f} s" for n, s in startup.items()))
    header = (
        f"{'resolution':>10} {'frames':>7} {'mode':>13} {'proc':>4} {'frames/s':>9} {'steady':>7} {'ms/frame':>9} "
        f"{'tracked':>8} {'usable':>7} {'rot err deg (med/max)':>22} {'trans err mm (med/max)':>23}"
    )
    print(header)
    print("-" * len(header))
    for size_text in args.sizes:
        w, h = (int(v) for v in size_text.split("x"))
        rng = np.random.default_rng(args.seed)
        K, distinct, rand_truth = render_frames((w, h), args.distinct, rng)
        idx = np.arange(args.frames) % len(distinct)
        sets = {
            "random": ([(int(k) * 33_333_333, distinct[i]) for k, i in enumerate(idx)], rand_truth[idx]),
            "motion": motion_frames((w, h), args.frames, rng),
        }
        for set_name, (frames, truth) in sets.items():
            t_all = np.array([f[0] for f in frames])
            for mode, config in MODES.items():
                for n_proc in args.processes:
                    clock = time.perf_counter()
                    out = detect_stream(frames, spec, K, processes=n_proc, config=config)
                    elapsed = time.perf_counter() - clock
                    assert out.target_T_eyes is not None
                    ok = np.searchsorted(t_all, out.t_ns)
                    eye_T_targets = se3.inv(out.target_T_eyes)
                    rot = np.rad2deg(se3.rotation_error_rad(eye_T_targets, truth[ok]))
                    trans = se3.translation_error(eye_T_targets, truth[ok]) * 1e3
                    print(
                        f"{size_text:>10} {set_name:>7} {mode:>13} {n_proc:>4} {len(frames) / elapsed:>9.1f} "
                        f"{len(frames) / max(elapsed - startup[n_proc], 1e-9):>7.1f} "
                        f"{1e3 * elapsed / len(frames):>9.2f} {out.frames_tracked / out.frames_total:>8.0%} "
                        f"{len(out) / out.frames_total:>7.0%} {f'{np.median(rot):.4f} / {rot.max():.4f}':>22} "
                        f"{f'{np.median(trans):.3f} / {trans.max():.3f}':>23}",
                        flush=True,
                    )
    print("\nframes/s includes starting the worker pool, 'steady' does not; 'tracked': frames found where the")
    print("previous frames predicted them. Decoding a 720p JPEG (grey) is the floor of every mode.")


if __name__ == "__main__":
    main()
