"""The cross-validation's check of the reported sigma: how often it refuses good data, and what it catches.

    python benchmarks/bench_fold_check.py [--seeds 100] [--other-seeds N] [--duration 30] [--limit 2.5] [--skip-bad]
        [--only TEXT] [--stops 8 12]

The time folds' differences from the full result, in their own sigmas, have an rms (``fold_z_rms``) of about 1
when the reported sigmas are honest (``calib.crossval``). The result is refused as unreliable when that rms is
over :data:`calib.crossval.FOLD_Z_LIMIT` in rotation or in translation. Per scenario of the simulated world
(500 Hz robot / 30 Hz camera, eye noise 0.2 deg / 0.5 mm), over seeded runs of the default pipeline: the median,
99th percentile and largest fold z rms, and the fraction refused at the limit.

Good data (``docs/uncertainty.md``): white eye noise, AR(1) eye noise, a random-walk eye frame, an eye frame
drifting 1 % of the distance travelled (detected: the result and its folds come from relative motions,
``calib.crossval_relative``), and ``--stops`` sets of static stops (the leave-one-stop-out refits); the
false-refusal rate there must stay under 1 %. Also shown: how often the sigma shown is the fold-implied one
(``calib.result.widen_to_folds``) and the z of the truth in the sigma shown. Limits of the check (``--skip-bad``
leaves them out): an error the noise model lacks that biases every fold alike (the eye translations scaled by 3 %,
as a wrong board square size gives, with the eye's noise correlated over 3 s) leaves the folds in agreement, and
the check cannot see it (measured: fold z rms as for good data, none refused); a mount that slips half way shows
in the residuals and inflates the folds' and the reported sandwich alike (not refused either).
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib import se3
from calib.crossval import FOLD_Z_LIMIT
from calib.errors import CalibrationError
from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.problems import Code
from calib.simulation import World, perturb_poses, simulate_streams
from calib.stops import Stops, calibrate_stops
from calib.streams import PoseStream


@dataclass(frozen=True)
class Scenario:
    name: str
    good: bool
    correlation_s: float = 0.0
    frame_walk: tuple[float, float] = (0.0, 0.0)
    eye_scale: float = 1.0
    frame_drift: float = 0.0  # the eye's fixed frame drifts this fraction of the distance travelled (detected)
    mount_shift: tuple[float, float] = (0.0, 0.0)  # (mm, deg): the eye moves on the hand half way through


SCENARIOS = [
    Scenario("white eye noise", True),
    Scenario("AR(1) eye noise, 0.3 s", True, correlation_s=0.3),
    Scenario("drifting eye frame (random walk)", True, frame_walk=(np.deg2rad(0.01), 0.00005)),
    Scenario("eye frame drifting 1 % (relative-motion fit)", True, frame_drift=0.01),
    Scenario("eye translations scaled 3 % + AR(1) 3 s (alike in every fold)", False, correlation_s=3.0, eye_scale=1.03),
    Scenario("mount slips 2 mm / 0.2 deg half way", False, mount_shift=(2.0, 0.2)),
    Scenario("mount slips 2 mm / 0.2 deg half way, eye frame drifting 1 %", False, frame_drift=0.01,
             mount_shift=(2.0, 0.2)),
]  # fmt: skip


def _scaled(stream: PoseStream, scale: float) -> PoseStream:
    poses = stream.poses.copy()
    poses[:, :3, 3] *= scale
    return PoseStream(stream.t_ns, poses, stream.name)


def _mount_slipped(stream: PoseStream, shift: tuple[float, float], rng: np.random.Generator) -> PoseStream:
    """From the middle of the recording on the eye sits ``shift`` (mm, deg, random directions) elsewhere on the
    hand: ``target_T_eye`` becomes ``target_T_eye @ delta`` (X becomes ``X delta``)."""
    d = rng.standard_normal((2, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    delta = se3.matrix_from_pos_rotvec(d[0] * shift[0] * 1e-3, d[1] * np.deg2rad(shift[1]))
    poses = stream.poses.copy()
    late = stream.t_ns >= stream.t_ns[len(stream) // 2]
    poses[late] = poses[late] @ delta
    return PoseStream(stream.t_ns, poses, stream.name)


def run(sc: Scenario, seeds: int, duration: float, limit: float) -> str:
    rows = []
    failures = 0
    for seed in range(seeds):
        rng = np.random.default_rng(7000 + seed)
        world = World.random(rng)
        hand, eye, truth = simulate_streams(
            world, rng, duration_s=duration, time_offset_s=float(rng.uniform(-0.5, 0.5)), eye_jitter_s=0.0005,
            eye_noise_correlation_s=sc.correlation_s, eye_frame_walk=sc.frame_walk, eye_frame_drift=sc.frame_drift,
        )  # fmt: skip
        if sc.eye_scale != 1.0:
            eye = _scaled(eye, sc.eye_scale)
        if sc.mount_shift != (0.0, 0.0):
            eye = _mount_slipped(eye, sc.mount_shift, rng)
        try:
            cal = calibrate(hand, eye)
        except CalibrationError as exc:
            print(f"{sc.name} seed {seed}: {exc}", file=sys.stderr)
            failures += 1
            continue
        cv = cal.quality.cross_validation
        if cv is None or not cv.fold_z_rms:
            failures += 1
            continue
        refused = any(p.code is Code.FOLDS for p in cal.quality.problems())
        relative = cv.basis == "relative-spans"
        if max(cv.fold_z_rms["rotation"], cv.fold_z_rms["translation"]) > limit:
            print(f"{sc.name} seed {seed}: fold z rms {cv.fold_z_rms}", file=sys.stderr)
        u = cal.uncertainty
        assert u is not None
        err_r = se3.rotvec_from_matrix(cal.hand_T_eye[:3, :3] @ truth.hand_T_eye[:3, :3].T)
        z_true = np.concatenate(
            [err_r / u.rotation_rad, (cal.hand_T_eye[:3, 3] - truth.hand_T_eye[:3, 3]) / u.translation_m]
        )
        rows.append((cv.fold_z_rms["rotation"], cv.fold_z_rms["translation"], float(refused), float(relative),
                     float(bool(u.widened_to_folds)), *z_true))  # fmt: skip
    a = np.array(rows).reshape(-1, 11)

    worst = np.maximum(a[:, 0], a[:, 1])
    return (
        f"| {sc.name} | {'good' if sc.good else 'bad'} | {len(a)} | {_stats(a[:, 0])} | {_stats(a[:, 1])} | "
        f"{np.mean(a[:, 3]):.0%} | {np.mean(worst > limit):.1%} | {np.mean(a[:, 2]):.1%} | {np.mean(a[:, 4]):.0%} | "
        f"{np.sqrt(np.mean(a[:, 5:8] ** 2)):.2f} / {np.sqrt(np.mean(a[:, 8:11] ** 2)):.2f} | {failures} |"
    )


def run_stops(n_stops: int, seeds: int, limit: float) -> str:
    """Good static stops: ``n_stops`` poses of the simulated world over 60 s, eye noise 0.2 deg / 0.5 mm (eq. 17),
    calibrated by :func:`calib.stops.calibrate_stops`; the leave-one-stop-out fold z rms."""
    rows = []
    for seed in range(seeds):
        rng = np.random.default_rng(9000 + seed)
        world = World.random(rng)
        t = (np.arange(n_stops) + rng.uniform(0.0, 0.5, n_stops)) * 60.0 / n_stops
        eyes = perturb_poses(world.target_T_eye(t), np.deg2rad(0.2), 0.0005, rng)
        cal = calibrate_stops(Stops.from_poses(world.base_T_hand(t), eyes), CalibrationOptions(check_convention=False))
        cv = cal.quality.cross_validation
        assert cv is not None
        refused = any(p.code is Code.FOLDS for p in cal.quality.problems())
        rows.append((cv.fold_z_rms["rotation"], cv.fold_z_rms["translation"], float(refused)))
    a = np.array(rows)
    worst = np.maximum(a[:, 0], a[:, 1])
    return (
        f"| {n_stops} static stops (jackknife) | good | {len(a)} | {_stats(a[:, 0])} | {_stats(a[:, 1])} | - | "
        f"{np.mean(worst > limit):.1%} | {np.mean(a[:, 2]):.1%} | - | - | 0 |"
    )


def _stats(v: np.ndarray) -> str:
    return f"{np.median(v):.2f} / {np.percentile(v, 99):.2f} / {v.max():.2f}" if len(v) else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=100, help="runs of the white-noise scenario")
    parser.add_argument("--other-seeds", type=int, default=None, help="runs of the others (default: --seeds)")
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--limit", type=float, default=FOLD_Z_LIMIT, help="fold z rms limit to count refusals at")
    parser.add_argument("--skip-bad", action="store_true")
    parser.add_argument("--only", default=None, help="only the scenarios whose name contains this text")
    parser.add_argument("--stops", type=int, nargs="*", default=[8, 12],
                        help="numbers of static stops to run --seeds good runs of (none: no stops)")  # fmt: skip
    args = parser.parse_args()
    print(f"## Fold check: {args.seeds} seeds, 500 Hz / 30 Hz, {args.duration:.0f} s, limit {args.limit}\n")
    print("| scenario | data | runs | fold z rot median / p99 / max | fold z trans median / p99 / max | "
          "folds of relative motions | over the limit | refused by the pipeline | sigma widened to the folds' | "
          "z of the truth in the sigma shown rot / trans (rms) | failed |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for sc in SCENARIOS:
        if (sc.good or not args.skip_bad) and (args.only is None or args.only in sc.name):
            seeds = args.seeds if sc is SCENARIOS[0] or args.other_seeds is None else args.other_seeds
            print(run(sc, seeds, args.duration, args.limit), flush=True)
    for n_stops in (n for n in args.stops if args.only is None or args.only in f"{n} static stops"):
        print(run_stops(n_stops, args.seeds, args.limit), flush=True)


if __name__ == "__main__":
    main()
