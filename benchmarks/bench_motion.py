"""Planned motion: plan quality on random rigs, and continuous against stop-and-go at the same duration.

    python benchmarks/bench_motion.py [--rigs 10] [--seeds 3] [--duration 30] [--stops 8] [--skip-rigs] [--skip-stopgo]
        [--no-persisting]

1. Plan quality (``--rigs``): for random simulated rigs (``World.random``: board pose, mount), the plan's
   predicted sigmas (weakest direction of X's translation and rotation, the offset) against the scripted orbit's
   (``station demo``'s motion) over the same duration with the same noise model; the fraction of frames with the
   whole board in view (>= the view margin) for both; the limits the orbit crosses; planning wall and CPU time.
   The rigs are planned without a robot model (random rigs often put the flange out of a UR's reach; the
   simulated station plans for its UR10e in ``station plan``). The orbit does not keep every limit the plan keeps
   (the workspace box, the view margin, the blur), so it is also shown scaled to keep them: its amplitudes (tilt,
   roll, standoff swing, wobble) multiplied by the largest factor <= 1 (bisection) with every camera and flange
   margin >= 0 on a 50 Hz grid. ``--no-persisting``: the noise model without the errors that persist over
   seconds (``CornerNoise.shift_px``, ``timing_s`` at 0: white corner noise and the detection-bias floor only),
   for plan and orbit alike.
2. Continuous against stop-and-go (``--seeds``): the default rig, a plan of ``--duration`` s and one of the same
   duration with ``--stops`` stops; each simulated (500 Hz hand, 30 fps eye with the planner's noise model: each
   frame's pose noise drawn from what its board corners give; a 12 ms offset) and calibrated: continuous by the
   default pipeline (CHESS + joint refinement, its
   reported sigma), stop-and-go as ``station calibrate`` does it (the still segments found in the streams, each
   averaged, ``calib.stops.calibrate_stops``: refined least squares, its reported sigma; and Park's AX = XB on the
   plan's stops for comparison). X error against the truth, sigma, wall time.

Timings on a shared machine are under load: compare them with each other, not with a quiet machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib import se3
from calib.classic import solve_classic
from calib.motion import constraints as cons
from calib.motion.information import corner_frames
from calib.motion.limits import CornerNoise, MotionLimits, PlanningProblem
from calib.motion.plan import MotionPlan
from calib.motion.planner import PlanOptions, plan_excitation, scripted_information_sigmas
from calib.pipeline import calibrate
from calib.simulation import World
from calib.stops import calibrate_stops, stops_from_streams
from calib.streams import PoseStream
from calib.vision.board import BoardSpec

CENTER = (0.105, 0.075, 0.0)
K = np.array([[914.0, 0.0, 639.5], [0.0, 914.0, 359.5], [0.0, 0.0, 1.0]])
BOARD = BoardSpec.charuco(8, 6, 0.03, 0.022, "DICT_5X5_100")
OFFSET_S = 0.012
EPOCH_NS = 1_767_225_600 * 10**9


def problem_of(world: World, corners: CornerNoise | None = None) -> PlanningProblem:
    start = world.base_T_flange(np.array([0.0]))[0]
    return PlanningProblem(world.X, world.target_pose, start, K, 1280, 720, np.asarray(BOARD.object_points()),
                           np.array(world.target_center), corners=corners or CornerNoise())  # fmt: skip


def orbit_scaled(world: World, factor: float) -> World:
    """The scripted orbit with its amplitudes (tilt, roll, standoff swing, wobble) times ``factor``."""
    return replace(
        world, tilt_rad=world.tilt_rad * factor, roll_rad=world.roll_rad * factor,
        standoff_amplitude_m=world.standoff_amplitude_m * factor, wobble_m=world.wobble_m * factor,
    )  # fmt: skip


def _orbit_margins(world: World, problem: PlanningProblem, duration_s: float, limits: MotionLimits) -> float:
    t = np.arange(0.0, duration_s, 1.0 / 50.0)
    s = cons.sample_motion(world.base_T_flange, problem, t)
    m = cons.camera_margins(s, problem, limits) | cons.flange_margins(s, problem.base_T_flange_start, limits)
    return min(float(v.min()) for v in m.values())


def orbit_within_limits(world: World, problem: PlanningProblem, duration_s: float, limits: MotionLimits) -> float:
    """The largest factor <= 1 on the orbit's amplitudes that keeps every camera and flange limit (bisection)."""
    if _orbit_margins(world, problem, duration_s, limits) >= 0:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        scaled = orbit_scaled(world, mid)
        ok = _orbit_margins(scaled, replace(problem, base_T_flange_start=scaled.base_T_flange(np.array([0.0]))[0]),
                            duration_s, limits) >= 0  # fmt: skip
        lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def _orbit_view(world: World, problem: PlanningProblem, duration_s: float, limits: MotionLimits) -> tuple:
    t = np.arange(0.0, duration_s, 1.0 / 30.0)
    s = cons.sample_motion(world.base_T_flange, problem, t)
    cam = cons.camera_margins(s, problem, limits)
    flange = cons.flange_margins(s, problem.base_T_flange_start, limits)
    crossed = sorted(k for k, m in (cam | flange).items() if float(m.min()) < 0)
    return float(np.mean(cam["view_margin_px"] >= 0)), crossed


def _plan_view(plan: MotionPlan, problem: PlanningProblem, limits: MotionLimits) -> float:
    t = np.arange(0.0, plan.duration_s, 1.0 / 30.0)
    s = cons.sample_motion(plan.pose_at, problem, np.clip(t, cons.DIFF_STEP_S, plan.duration_s - cons.DIFF_STEP_S))
    return float(np.mean(cons.camera_margins(s, problem, limits)["view_margin_px"] >= 0))


def rigs(n: int, duration_s: float, corners: CornerNoise) -> None:
    model = "white corner noise + floor" if max(corners.shift_px) == 0 and corners.timing_s == 0 else "full model"
    print(f"\n## Plan against the scripted orbit, {n} random rigs, {duration_s:g} s (predicted one-sigma, {model})\n")
    print("| rig | plan t (mm) | orbit t (mm) | scaled orbit t (mm) | plan r (deg) | orbit r (deg) "
          "| scaled orbit r (deg) | plan offset (ms) | orbit offset (ms) | scaled orbit offset (ms) | orbit scale "
          "| in view plan / orbit | orbit crosses | binding | plan wall / CPU (s) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    ratios, scaled_ratios, cpu = [], [], []
    for seed in range(1, n + 1):
        world = World.random(np.random.default_rng(seed), target_center=CENTER)
        problem = problem_of(world, corners)
        limits = MotionLimits()
        try:
            out = plan_excitation(problem, PlanOptions(duration_s=duration_s, limits=limits))
        except Exception as exc:  # a rig whose start violates a limit: say so and go on
            print(f"| {seed} | refused: {exc} |")
            continue
        t = np.arange(0.0, duration_s, 1.0 / 30.0)
        orbit = scripted_information_sigmas(problem, world.base_T_flange(t), t)
        factor = orbit_within_limits(world, problem, duration_s, limits)
        small = orbit_scaled(world, factor)
        small_problem = replace(problem, base_T_flange_start=small.base_T_flange(np.array([0.0]))[0])
        scaled = scripted_information_sigmas(small_problem, small.base_T_flange(t), t)
        p = out.predicted
        view_orbit, crossed = _orbit_view(world, problem, duration_s, limits)
        view_plan = _plan_view(out.plan, problem, limits)
        for rows, o in ((ratios, orbit), (scaled_ratios, scaled)):
            rows.append([o.translation_m[0] / p.translation_m[0], o.rotation_rad[0] / p.rotation_rad[0],
                         (o.offset_s or 0) / (p.offset_s or 1)])  # fmt: skip
        cpu.append(out.plan_cpu_s)
        print(f"| {seed} | {p.translation_m[0] * 1e3:.4f} | {orbit.translation_m[0] * 1e3:.4f} | "
              f"{scaled.translation_m[0] * 1e3:.4f} | {np.degrees(p.rotation_rad[0]):.5f} | "
              f"{np.degrees(orbit.rotation_rad[0]):.5f} | {np.degrees(scaled.rotation_rad[0]):.5f} | "
              f"{(p.offset_s or 0) * 1e3:.4f} | {(orbit.offset_s or 0) * 1e3:.4f} | {(scaled.offset_s or 0) * 1e3:.4f} "
              f"| {factor:.3f} | {view_plan:.3f} / {view_orbit:.3f} | {', '.join(crossed) or '-'} | "
              f"{', '.join(out.binding[:3])} | {out.plan_time_s:.1f} / {out.plan_cpu_s:.1f} |")  # fmt: skip
    if ratios:
        for label, rows in (("orbit", ratios), ("orbit scaled to the limits", scaled_ratios)):
            r = np.median(np.asarray(rows), axis=0)
            print(f"\nmedian {label} sigma / plan sigma (weakest direction): translation {r[0]:.2f}, rotation "
                  f"{r[1]:.2f}, offset {r[2]:.2f}")  # fmt: skip
        print(f"\nplanning CPU: median {np.median(cpu):.1f} s, largest {np.max(cpu):.1f} s")


def simulate(plan: MotionPlan, world: World, problem: PlanningProblem, rng: np.random.Generator) -> tuple:
    """Hand stream at the plan's 500 Hz and an eye stream at 30 fps seen through the true X, noisy (each frame's
    pose drawn from the covariance its board corners give, the planner's noise model), stamped ``OFFSET_S``
    early."""
    t_hand = plan.t_s
    s_eye = np.arange(0.2, plan.duration_s - 0.2, 1.0 / 30.0)
    true_eye = se3.inv(world.target_pose) @ plan.pose_at(s_eye + OFFSET_S) @ world.X
    c = problem.corners
    info = corner_frames(true_eye, problem.K, problem.board_points, problem.width_px, problem.height_px, c.pixel_px)
    chol = np.linalg.cholesky(np.linalg.inv(info.information))  # (K, 6, 6): rotation, translation (target frame)
    d = np.einsum("kij,kj->ki", chol, rng.standard_normal((len(s_eye), 6)))
    noisy = true_eye.copy()
    noisy[:, :3, :3] = true_eye[:, :3, :3] @ se3.matrix_from_pos_rotvec(np.zeros((len(s_eye), 3)), d[:, :3])[:, :3, :3]
    noisy[:, :3, 3] += d[:, 3:]
    hand = PoseStream(EPOCH_NS + np.rint(t_hand * 1e9).astype(np.int64), plan.base_T_flanges, "plan-hand")
    eye = PoseStream(EPOCH_NS + np.rint(s_eye * 1e9).astype(np.int64), noisy, "plan-eye")
    return hand, eye


def _errors(x: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    d = se3.inv(truth) @ x
    return float(np.degrees(se3.rotation_angle(d[:3, :3]))), float(np.linalg.norm(x[:3, 3] - truth[:3, 3]) * 1e3)


def still_pairs(plan: MotionPlan, hand: PoseStream, eye: PoseStream) -> tuple[np.ndarray, np.ndarray]:
    """Each stop's hand and eye poses averaged over its still part (the first and last 0.2 s left out)."""
    hands, eyes = [], []
    th = (hand.t_ns - EPOCH_NS) / 1e9
    te = (eye.t_ns - EPOCH_NS) / 1e9
    for a, b in plan.stops:
        mh = (th >= a + 0.2) & (th <= b - 0.2)
        me = (te >= a + 0.2) & (te <= b - 0.2)
        hands.append(se3.mean_pose(hand.poses[mh]))
        eyes.append(se3.mean_pose(eye.poses[me]))
    return np.asarray(hands), np.asarray(eyes)


def stop_and_go(seeds: int, duration_s: float, n_stops: int) -> None:
    world = World(target_center=CENTER)
    problem = problem_of(world)
    rows = []
    park_line = ""
    for kind, stops in (("continuous", 0), (f"stop-and-go ({n_stops} stops)", n_stops)):
        t0 = time.perf_counter()
        out = plan_excitation(problem, PlanOptions(duration_s=duration_s, n_stops=stops))
        plan_s = time.perf_counter() - t0
        rot_err, trans_err, walls, sig_t, sig_r = [], [], [], [], []
        park: list[tuple[float, float]] = []
        for seed in range(seeds):
            hand, eye = simulate(out.plan, world, problem, np.random.default_rng(100 + seed))
            t0 = time.perf_counter()
            # what `station calibrate` does with each kind: the stops found in the streams, each averaged, and
            # calibrate_stops (its refined least squares and Gauss-Newton sigma), or the streaming pipeline
            cal = calibrate_stops(stops_from_streams(hand, eye), hand=hand, eye=eye) if stops else calibrate(hand, eye)
            x = cal.hand_T_eye
            u = cal.uncertainty
            sig_t.append(float(np.max(u.translation_m)) if u is not None else float("nan"))
            sig_r.append(float(np.max(u.rotation_rad)) if u is not None else float("nan"))
            if stops:
                park.append(_errors(solve_classic(*still_pairs(out.plan, hand, eye), "park").hand_T_eye, world.X))
            walls.append(time.perf_counter() - t0)
            r, t = _errors(x, world.X)
            rot_err.append(r)
            trans_err.append(t)
        rows.append((kind, out, plan_s, rot_err, trans_err, sig_r, sig_t, walls))
        if park:
            rms = np.sqrt(np.mean(np.square(park), axis=0))
            park_line = (f"Park's AX = XB on the plan's stops (each averaged over its still part): X error rms "
                         f"{rms[0]:.4f} deg / {rms[1]:.4f} mm.")  # fmt: skip
    print(f"\n## Continuous against stop-and-go, {duration_s:g} s each, {seeds} noise seeds, default rig\n")
    print("| motion | X rot err rms (deg) | X trans err rms (mm) | sigma rot (deg) | sigma trans (mm) | "
          "predicted weakest t (mm) / r (deg) / offset (ms) | calibrate wall (s) | plan wall (s) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for kind, out, plan_s, rot_err, trans_err, sig_r, sig_t, walls in rows:
        p = out.predicted
        off = "-" if p.offset_s is None else f"{p.offset_s * 1e3:.4f}"
        print(f"| {kind} | {np.sqrt(np.mean(np.square(rot_err))):.4f} | {np.sqrt(np.mean(np.square(trans_err))):.4f} "
              f"| {np.degrees(np.median(sig_r)):.4f} | {np.median(sig_t) * 1e3:.4f} | {p.translation_m[0] * 1e3:.4f} / "
              f"{np.degrees(p.rotation_rad[0]):.5f} / {off} | {np.median(walls):.2f} | {plan_s:.1f} |")  # fmt: skip
    print(
        "\nsigma: the reported one-sigma, largest hand axis (continuous: the pipeline's HAC sandwich; stop-and-go: "
        "calibrate_stops' Gauss-Newton covariance of the stops found in the streams); predicted: the planner's."
    )
    print(park_line)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--stops", type=int, default=8)
    ap.add_argument("--skip-rigs", action="store_true")
    ap.add_argument("--skip-stopgo", action="store_true")
    ap.add_argument("--no-persisting", action="store_true", help="white corner noise and the floor only")
    args = ap.parse_args()
    if not args.skip_rigs:
        rigs(
            args.rigs,
            args.duration,
            CornerNoise(shift_px=(0.0, 0.0), timing_s=0.0) if args.no_persisting else CornerNoise(),
        )
    if not args.skip_stopgo:
        stop_and_go(args.seeds, args.duration, args.stops)


if __name__ == "__main__":
    main()
