"""What the camera's timing costs the calibration, and what each modelling step wins back.

    python benchmarks/bench_camera.py [--seeds 12] [--duration 60] [--speed-duration 20] [--only speeds|seeds|timing]

Corners of the one simulated world (``calib.simulation``) as a camera with an exposure and a rolling shutter sees
them (``calib.sim_corners``: each corner at its own row's time, the centroid of its blur over the exposure,
0.15 px detection noise, 500 Hz robot, 30 fps 1280 x 720, 70 deg field of view), calibrated by:

- pose-level, stamps raw: the pipeline on the per-frame PnP poses, the frames stamped at the start of the
  exposure of row 0 (V4L2's usual ``TSTAMP_SRC_SOE``): only the offset differs from the next row (a constant
  shift of every stamp moves the estimated offset by exactly that shift), so it is the next row's offset error
  plus ``exposure / 2 + line_delay * row_ref``;
- pose-level, stamps at the middle of the exposure of the middle row (what ``calib.camera_timing`` does);
- corner-level (``calib.refine_corners``) from the pose-level result, line delay ignored (0);
- corner-level with the line delay estimated.

Errors are against the truth, whose offset refers to the middle of the exposure of the middle row.

Tables: (1) ``speeds``: error against the motion's angular speed (5 speeds up to the blur limit of
``calib.camera_timing.BLUR_LIMIT_PX`` at 8 ms), global and rolling (30 us/row) shutter, exposure 2 / 8 / 20 ms;
(2) ``seeds``: the ideal and the rolling-shutter camera over seeds: errors of pose- vs corner-level on the same
seeds, rms z of the offset and of X's rotation and translation, the line delay estimated vs true;
(3) ``timing``: the corner-level refinement of a 60 s recording (1,800 frames, 35 corners each), wall and CPU time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib import se3
from calib.camera_timing import BLUR_LIMIT_PX
from calib.errors import CalibrationError
from calib.pipeline import calibrate
from calib.refine_corners import CornerRefinement, CornerRefinementOptions, refine_corners
from calib.result import Calibration
from calib.sim_corners import CameraSim, CornerSimulation, _project, board_corners, simulate_corners
from calib.simulation import World
from station.bench.machine import machine_line
from station.bench.tables import markdown_table

LINE_DELAY_S = 30e-6  # 21.6 ms readout of 720 rows: a typical 720p UVC rolling shutter
EXPOSURES_S = (0.002, 0.008, 0.020)
BLUR_EXPOSURE_S = 0.008  # the speeds go up to the blur limit at this exposure
OFFSET_S = 0.0123
#: the simulated detector's view-dependent bias (calib.sim_corners), as measured on the rendered twin (floor table)
TILT_BIAS_PX = -0.017
#: the seeds table's cameras: name, line delay (s per row), exposure (s)
SEED_CAMERAS = (
    ("ideal (global, instantaneous)", 0.0, 0.0),
    ("global shutter, 8 ms", 0.0, 0.008),
    ("rolling shutter 30 us/row, 8 ms", LINE_DELAY_S, 0.008),
)


@dataclass(frozen=True)
class Errors:
    rot_deg: float
    trans_mm: float
    offset_ms: float  # signed
    z_offset: float = float("nan")
    z_rot: tuple[float, ...] = ()
    z_trans: tuple[float, ...] = ()
    sigma: tuple[float, float, float] = (float("nan"),) * 3  # norms of the sigmas: deg, mm, ms


def _errors(x: np.ndarray, offset: float, sim: CornerSimulation, sig: tuple | None = None) -> Errors:
    t = sim.truth
    d_rot = se3.rotvec_from_matrix(x[:3, :3] @ t.hand_T_eye[:3, :3].T)
    d_t = x[:3, 3] - t.hand_T_eye[:3, 3]
    d_off = offset - t.time_offset_s
    e = Errors(float(np.rad2deg(np.linalg.norm(d_rot))), float(np.linalg.norm(d_t) * 1e3), d_off * 1e3)
    if sig is None:
        return e
    s_off, s_rot, s_t = sig
    sigma = (float(np.rad2deg(np.linalg.norm(s_rot))), float(np.linalg.norm(s_t) * 1e3), float(s_off * 1e3))
    return replace(e, z_offset=d_off / s_off, z_rot=tuple(d_rot / s_rot), z_trans=tuple(d_t / s_t), sigma=sigma)


def _pose_level(sim: CornerSimulation) -> Calibration:
    return calibrate(sim.hand, sim.eye)


def _corner_level(sim: CornerSimulation, cal: Calibration, estimate_line_delay: bool) -> CornerRefinement:
    return refine_corners(
        sim.hand, sim.corners, sim.camera.K, sim.camera.D, cal.hand_T_eye, cal.base_T_target, cal.time_offset_s,
        CornerRefinementOptions(estimate_line_delay=estimate_line_delay), eye=sim.eye,
    )  # fmt: skip


def _sigmas_pose(cal: Calibration) -> tuple:
    u = cal.uncertainty
    assert u is not None
    return u.time_offset_s, u.rotation_rad, u.translation_m


def _sigmas_corner(res: CornerRefinement) -> tuple:
    r = res.refinement
    return r.spread.sigma_offset_s, r.spread.sigma_rotation_rad, r.spread.sigma_translation_m


def motion_numbers(world: World, duration_s: float = 20.0) -> tuple[float, float]:
    """rms angular speed of the hand (deg/s) and the 95th percentile of the corners' image speed (px/s)."""
    t = 5.0 + np.arange(0.0, duration_s, 1.0 / 30.0)
    h0, h1 = world.base_T_hand(t), world.base_T_hand(t + 1e-3)
    omega = np.rad2deg(se3.rotation_error_rad(h0[:, :3, :3], h1[:, :3, :3])) / 1e-3
    pts = np.tile(board_corners(), (len(t), 1))
    tt = np.repeat(t, len(board_corners()))
    k, d = np.asarray(CameraSim().K), np.zeros(5)
    v = np.linalg.norm(_project(world, tt + 1e-3, pts, k, d) - _project(world, tt, pts, k, d), axis=1) / 1e-3
    return float(np.sqrt(np.mean(omega**2))), float(np.nanpercentile(v, 95))


def _fmt(e: Errors) -> str:
    return f"{e.rot_deg:.4f} / {e.trans_mm:.3f} / {e.offset_ms:+.3f}"


def speeds(seeds: int, duration_s: float) -> None:
    base = World.random(np.random.default_rng(4200))
    _, v95 = motion_numbers(base)
    top = BLUR_LIMIT_PX / (BLUR_EXPOSURE_S * v95)  # speed factor where the p95 corner blurs 2 px in 8 ms
    factors = top * np.linspace(0.2, 1.0, 5)
    print(f"## Error against the speed of the motion ({duration_s:.0f} s, median over {seeds} seed(s))\n")
    print("Cells: X rotation error (deg) / X translation error (mm) / offset error (ms, signed). Blur: the 95th "
          "percentile of the corners' motion during the exposure (px).\n")  # fmt: skip
    header = ["rms speed deg/s", "shutter", "exposure ms", "blur p95 px", "pose, stamps raw: offset ms",
              "pose, stamps mid-exposure", "corners, line delay 0", "corners, line delay estimated",
              "line delay est. us"]  # fmt: skip
    rows = []
    for factor in factors:
        world_speed, v95_f = motion_numbers(base.with_speed(factor))
        for line_delay in (0.0, LINE_DELAY_S):
            for exposure in EXPOSURES_S:
                cam = CameraSim(line_delay_s=line_delay, exposure_s=exposure, tilt_bias_px=TILT_BIAS_PX)
                shift_s = exposure / 2 + line_delay * cam.row_ref
                cells: dict[str, list[Errors]] = {"pose": [], "c0": [], "cl": []}
                delays = []
                for seed in range(seeds):
                    world = World.random(np.random.default_rng(4200 + seed)).with_speed(factor)
                    sim = simulate_corners(world, np.random.default_rng(seed), cam, duration_s=duration_s,
                                           time_offset_s=OFFSET_S)  # fmt: skip
                    try:
                        cal = _pose_level(sim)
                        c0 = _corner_level(sim, cal, False)
                        cl = _corner_level(sim, cal, True)
                    except CalibrationError as exc:
                        print(f"factor {factor:.2f} seed {seed}: {exc}", file=sys.stderr)
                        continue
                    cells["pose"].append(_errors(cal.hand_T_eye, cal.time_offset_s, sim))
                    cells["c0"].append(_errors(c0.refinement.hand_T_eye, c0.refinement.time_offset_s, sim))
                    cells["cl"].append(_errors(cl.refinement.hand_T_eye, cl.refinement.time_offset_s, sim))
                    delays.append(cl.line_delay_s * 1e6)
                med = {k: _median(v) for k, v in cells.items()}
                rows.append([
                    f"{world_speed:.0f}", "rolling" if line_delay else "global", f"{exposure * 1e3:.0f}",
                    f"{v95_f * exposure:.2f}", f"{med['pose'].offset_ms + shift_s * 1e3:+.3f}", _fmt(med["pose"]),
                    _fmt(med["c0"]), _fmt(med["cl"]), f"{np.median(delays):.2f}" if delays else "-",
                ])  # fmt: skip
                print("| " + " | ".join(rows[-1]) + " |", file=sys.stderr, flush=True)
    print(markdown_table(header, rows))
    print()


def _median(errs: list[Errors]) -> Errors:
    if not errs:
        return Errors(float("nan"), float("nan"), float("nan"))
    return Errors(
        float(np.median([e.rot_deg for e in errs])),
        float(np.median([e.trans_mm for e in errs])),
        float(np.median([e.offset_ms for e in errs])),
    )


def _rms(v: list[float]) -> float:
    a = np.asarray(v, dtype=np.float64)
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def seeds_table(seeds: int, duration_s: float) -> None:
    print(f"## Pose- vs corner-level on the same {seeds} seeds ({duration_s:.0f} s each)\n")
    print("Median errors (X rotation deg / X translation mm / |offset| ms) and rms z over seeds (offset; X "
          "rotation and translation per hand axis).\n")  # fmt: skip
    header = ["camera", "method", "median errors", "rms z offset", "rms z X rot", "rms z X trans",
              "line delay est. us (mean ± sd)", "s / run"]  # fmt: skip
    rows = []
    for name, line_delay, exposure in SEED_CAMERAS:
        cam = CameraSim(line_delay_s=line_delay, exposure_s=exposure, tilt_bias_px=TILT_BIAS_PX)
        runs: dict[str, list[Errors]] = {"pose-level": [], "corners, line delay 0": [], "corners, estimated": []}
        secs: dict[str, list[float]] = {k: [] for k in runs}
        delays = []
        for seed in range(seeds):
            world = World.random(np.random.default_rng(7000 + seed))
            sim = simulate_corners(world, np.random.default_rng(seed), cam, duration_s=duration_s,
                                   time_offset_s=OFFSET_S)  # fmt: skip
            try:
                t0 = time.perf_counter()
                cal = _pose_level(sim)
                t1 = time.perf_counter()
                c0 = _corner_level(sim, cal, False)
                t2 = time.perf_counter()
                cl = _corner_level(sim, cal, True)
                t3 = time.perf_counter()
            except CalibrationError as exc:
                print(f"{name} seed {seed}: {exc}", file=sys.stderr)
                continue
            runs["pose-level"].append(_errors(cal.hand_T_eye, cal.time_offset_s, sim, _sigmas_pose(cal)))
            runs["corners, line delay 0"].append(
                _errors(c0.refinement.hand_T_eye, c0.refinement.time_offset_s, sim, _sigmas_corner(c0))
            )
            runs["corners, estimated"].append(
                _errors(cl.refinement.hand_T_eye, cl.refinement.time_offset_s, sim, _sigmas_corner(cl))
            )
            for key, dt in zip(runs, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                secs[key].append(dt)
            delays.append(cl.line_delay_s * 1e6)
            print(f"{name} seed {seed} done", file=sys.stderr, flush=True)
        for key, errs in runs.items():
            if not errs:
                continue
            med = Errors(float(np.median([e.rot_deg for e in errs])), float(np.median([e.trans_mm for e in errs])),
                         float(np.median([abs(e.offset_ms) for e in errs])))  # fmt: skip
            ld = f"{np.mean(delays):.2f} ± {np.std(delays):.2f} (true {line_delay * 1e6:.0f})" if key.endswith(
                "estimated") else "-"  # fmt: skip
            rows.append([
                name, key, f"{med.rot_deg:.4f} / {med.trans_mm:.4f} / {med.offset_ms:.4f}",
                f"{_rms([e.z_offset for e in errs]):.2f}", f"{_rms([z for e in errs for z in e.z_rot]):.2f}",
                f"{_rms([z for e in errs for z in e.z_trans]):.2f}", ld, f"{np.median(secs[key]):.2f}",
            ])  # fmt: skip
    print(markdown_table(header, rows))
    print()


def timing(duration_s: float, repeats: int = 3) -> None:
    cam = CameraSim(line_delay_s=LINE_DELAY_S, exposure_s=0.008)
    world = World.random(np.random.default_rng(99))
    sim = simulate_corners(world, np.random.default_rng(1), cam, duration_s=duration_s, time_offset_s=OFFSET_S)
    x0 = world.X @ se3.exp(np.array([0.002, -0.001, 0.002, 0.004, -0.005, 0.003]))
    y0 = world.target_pose @ se3.exp(np.array([0.003, 0.002, -0.002, 0.003, 0.004, -0.002]))
    print(f"## Speed: corner-level refinement of {duration_s:.0f} s ({len(sim.corners)} frames, "
          f"{sim.corners.n_corners} corners)\n")  # fmt: skip
    print(f"{machine_line()}; load average {os.getloadavg()[0]:.1f} (shared machine: wall time is inflated)\n")
    header = ["estimated", "wall s (median)", "CPU s (median)", "model evaluations", "noise px"]
    rows = []
    for label, opts in (
        ("X, target, offset", CornerRefinementOptions()),
        ("+ line delay", CornerRefinementOptions(estimate_line_delay=True)),
        ("+ line delay + fx fy cx cy", CornerRefinementOptions(estimate_line_delay=True, estimate_intrinsics=True)),
    ):
        walls, cpus = [], []
        res = None
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            res = refine_corners(sim.hand, sim.corners, cam.K, cam.D, x0, y0, OFFSET_S + 0.002, opts)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        assert res is not None
        rows.append([label, f"{np.median(walls):.2f}", f"{np.median(cpus):.2f}", str(res.refinement.iterations),
                     f"{res.noise_px:.3f}"])  # fmt: skip
    print(markdown_table(header, rows))
    print()


def _rendered(seed: int, duration_s: float, cache: Path | None = None) -> tuple[CornerSimulation, np.ndarray]:
    """The world's frames rendered by the station's camera twin (``drivers.sim.render``, its defaults, JPEG 90)
    and detected by ``calib.vision.detection``: the corners and PnP poses of those detections at exact stamps (an
    ideal camera: no exposure, global shutter); and every detected corner's error against the truth (P, 2) px.
    ``cache``: a directory where the detections of each seed and duration are kept (rendering is the slow part)."""
    from calib.refine_corners import CornerObservations
    from calib.streams import PoseStream
    from calib.vision.board import BoardSpec
    from calib.vision.target import TargetDetector
    from drivers.sim.render import BoardRenderer, CharucoSpec, default_intrinsics, encode_jpeg

    world = World.random(np.random.default_rng(9000 + seed))
    k = default_intrinsics(1280, 720)
    cam = CameraSim(K=tuple((float(r[0]), float(r[1]), float(r[2])) for r in k), noise_px=0.0)
    base = simulate_corners(world, np.random.default_rng(seed), cam, duration_s=duration_s, time_offset_s=OFFSET_S)
    path = None if cache is None else cache / f"render_{seed}_{duration_s:g}.npz"
    if path is not None and path.exists():
        z = np.load(path)
        s_kept, frame = z["s"], z["frame"]
        img = [z["img"][frame == i] for i in range(len(s_kept))]
        obj = [z["obj"][frame == i] for i in range(len(s_kept))]
        poses = list(z["poses"])
    else:
        renderer = BoardRenderer(CharucoSpec(), k, 1280, 720)
        detector = TargetDetector(BoardSpec.charuco(8, 6, 0.03, 0.022, "DICT_5X5_100"), k, np.zeros(5))
        kept, img, obj, poses = [], [], [], []
        s_all = (base.hand.t_ns[0] - world.epoch_ns) / 1e9 + np.arange(0.0, duration_s, 1.0 / cam.rate_hz)
        for s in s_all:
            d = detector.detect(encode_jpeg(renderer.render(world.camera_T_target(np.array([s + OFFSET_S]))[0]), 90))
            if not d.ok or d.target_T_eye is None:
                continue
            kept.append(s)
            img.append(d.image_points)
            obj.append(d.object_points)
            poses.append(d.target_T_eye)
        s_kept = np.array(kept)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, s=s_kept, frame=np.repeat(np.arange(len(img)), [len(i) for i in img]),
                     img=np.concatenate(img), obj=np.concatenate(obj), poses=np.array(poses))  # fmt: skip
    stamps = world.epoch_ns + np.rint(s_kept * 1e9).astype(np.int64)
    errs = []
    for s, u, p in zip(s_kept, img, obj, strict=True):
        truth = world.camera_T_target(np.array([s + OFFSET_S]))[0]
        pc = p @ truth[:3, :3].T + truth[:3, 3]
        errs.append(u - (pc[:, :2] / pc[:, 2:3] * np.array([k[0, 0], k[1, 1]]) + k[:2, 2]))
    corners = CornerObservations.from_views(stamps, img, obj, (1280, 720))
    eye = PoseStream(np.array(stamps), np.array(poses), "rendered")
    return replace(base, corners=corners, eye=eye, camera=cam), np.concatenate(errs)


def floor(
    seeds: int, duration_s: float, first_seed: int = 0, save: Path | None = None, cache: Path | None = None
) -> None:
    """Detection and rendering bias: the corner errors of rendered frames and the z-scores they leave."""
    print(f"## Rendered frames (the station's camera twin), {seeds} seeds x {duration_s:.0f} s, ideal timing\n")
    errs_all, rows = [], []
    runs: dict[str, list[Errors]] = {"pose-level": [], "corner-level": []}
    lag1 = []
    for seed in range(first_seed, first_seed + seeds):
        sim, err = _rendered(seed, duration_s, cache)
        errs_all.append(err)
        # frame-to-frame persistence of the corner errors (same corner slot in consecutive frames)
        per_frame = np.array([np.mean(e) for e in np.array_split(err[:, 0], len(sim.corners))])
        lag1.append(float(np.corrcoef(per_frame[1:], per_frame[:-1])[0, 1]))
        try:
            cal = _pose_level(sim)
            cr = _corner_level(sim, cal, False)
        except CalibrationError as exc:
            print(f"rendered seed {seed}: {exc}", file=sys.stderr)
            continue
        runs["pose-level"].append(_errors(cal.hand_T_eye, cal.time_offset_s, sim, _sigmas_pose(cal)))
        runs["corner-level"].append(
            _errors(cr.refinement.hand_T_eye, cr.refinement.time_offset_s, sim, _sigmas_corner(cr))
        )
        print(f"rendered seed {seed}: {len(sim.corners)} frames", file=sys.stderr, flush=True)
    e = np.concatenate(errs_all)
    if save is not None:
        np.savez(save, errors=e, **{f"{k}_{f}": np.array([getattr(x, f) for x in v], dtype=object)
                                    for k, v in runs.items() for f in ("rot_deg", "trans_mm", "offset_ms", "z_offset",
                                                                       "z_rot", "z_trans", "sigma")})  # fmt: skip
    print(f"corner error against the truth: mean ({e[:, 0].mean():+.4f}, {e[:, 1].mean():+.4f}) px, rms "
          f"({np.sqrt(np.mean(e[:, 0] ** 2)):.4f}, {np.sqrt(np.mean(e[:, 1] ** 2)):.4f}) px, 99th percentile "
          f"{np.percentile(np.linalg.norm(e, axis=1), 99):.3f} px; lag-one correlation of the per-frame mean "
          f"error {np.median(lag1):.2f} (median over seeds)\n")  # fmt: skip
    header = ["method", "median errors (deg / mm / ms)", "rms z offset", "rms z X rot", "rms z X trans",
              "rms error (deg / mm / ms)", "rms sigma (deg / mm / ms)"]  # fmt: skip
    for key, errs in runs.items():
        if not errs:
            continue
        rows.append([
            key,
            f"{np.median([x.rot_deg for x in errs]):.4f} / {np.median([x.trans_mm for x in errs]):.4f} / "
            f"{np.median([abs(x.offset_ms) for x in errs]):.4f}",
            f"{_rms([x.z_offset for x in errs]):.2f}", f"{_rms([z for x in errs for z in x.z_rot]):.2f}",
            f"{_rms([z for x in errs for z in x.z_trans]):.2f}",
            f"{_rms([x.rot_deg for x in errs]):.4f} / {_rms([x.trans_mm for x in errs]):.4f} / "
            f"{_rms([x.offset_ms for x in errs]):.4f}",
            _sigma_cell(errs),
        ])  # fmt: skip
    print(markdown_table(header, rows))
    print()


def _sigma_cell(errs: list[Errors]) -> str:
    """rms over seeds of the reported sigmas (norms over X's axes)."""
    return " / ".join(f"{_rms([x.sigma[i] for x in errs]):.4f}" for i in range(3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=12)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per recording of the seeds table")
    parser.add_argument("--speed-duration", type=float, default=20.0, help="seconds per recording, speeds table")
    parser.add_argument("--speed-seeds", type=int, default=1)
    parser.add_argument("--only", choices=("speeds", "seeds", "timing", "floor"))
    parser.add_argument("--floor-seeds", type=int, default=12)
    parser.add_argument("--floor-duration", type=float, default=20.0)
    parser.add_argument("--floor-first-seed", type=int, default=0, help="to split the rendered seeds over processes")
    parser.add_argument("--save", type=Path, help="floor: also save the per-seed errors and sigmas (.npz) here")
    parser.add_argument(
        "--render-cache", type=Path, help="floor: keep (and reuse) each seed's rendered detections here"
    )
    args = parser.parse_args()
    print(f"{machine_line()}\n")
    if args.only in (None, "timing"):
        timing(60.0)
    if args.only in (None, "speeds"):
        speeds(args.speed_seeds, args.speed_duration)
    if args.only in (None, "seeds"):
        seeds_table(args.seeds, args.duration)
    if args.only in (None, "floor"):
        floor(args.floor_seeds, args.floor_duration, args.floor_first_seed, args.save, args.render_cache)


if __name__ == "__main__":
    main()
