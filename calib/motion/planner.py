"""Plan the excitation motion of a calibration: the weakest direction of X and the offset first, within limits.

The family is :class:`calib.motion.trajectory.Excitation` (sinusoids about a pivot on the board, from rest to
rest); its amplitudes are chosen by L-BFGS-B on::

    log || sigma / target ||_8  +  0.05 * mean log(sigma / target)  +  W * sum_c mean_t min(0, margin_c(t))^2

``sigma`` are the predicted marginal one-sigmas (X's translation and rotation along their principal directions,
the offset; :mod:`calib.motion.information`), ``target`` the issue's accuracy targets: the 8-norm is a smooth
maximum, so the weakest direction is improved first, and the mean log (D-optimality) breaks ties. ``margin_c`` are
the normalised margins of :mod:`calib.motion.constraints` on a coarse grid. The optimum is then checked on a fine
grid, with the UR arm's joints solved along it; if any limit is crossed, the whole motion is scaled down (its
amplitudes, bisection) until none is, and the plan says which limit bound.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from calib import se3
from calib.motion import constraints as cons
from calib.motion.gradient import objective_and_gradient
from calib.motion.information import (
    PredictedSigmas,
    bias_gradients,
    corner_frames,
    correlated_middle,
    correlated_scores,
    fast_sigmas,
    frame_information_matrix,
    predicted_sigmas,
    sigma_targets,
)
from calib.motion.joints import joints_along, joints_through_scales, seed_between
from calib.motion.limits import MotionLimits, PlanningProblem
from calib.motion.plan import DEFAULT_RATE_HZ, MotionPlan, MotionPlanError
from calib.motion.trajectory import Excitation, TimeWarp, bootstrap_flanges, n_parameters
from common import ur_kinematics as urk

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: weight of the constraint penalty against the objective
PENALTY_WEIGHT = 1000.0
#: a constraint whose worst normalised margin on the plan is below this is reported as binding
BINDING_MARGIN = 0.05
#: bounds of the amplitudes: rotations (rad) and translations (m) of each harmonic
MAX_ROTATION_AMPLITUDE_RAD = 0.6
MAX_TRANSLATION_AMPLITUDE_M = 0.12
#: the motion scaled below this fraction of the optimum to fit the limits means the start cannot be left
MIN_SCALE = 0.05
#: an optimum the limits scale below this is optimised again from the scaled motion, on a denser grid
RETRY_BELOW_SCALE = 0.8
#: round 2's penalty starts this far inside each limit (normalised margin): an optimum with exact gradients sits
#: on the penalty's edge, a little past it, and the check grid is finer than the optimiser's
RETRY_PENALTY_START = 0.03
#: the plan keeps every normalised margin at least this on its check grid, so a check on any other grid (a plan
#: file checked before it runs) finds none crossed between the samples
SAFETY_MARGIN = 0.01
#: the fine check's rate (Hz) for the camera and flange limits, and the joints
CHECK_RATE_HZ = 50.0
#: round 2 (the optimum scaled below RETRY_BELOW_SCALE) runs at most this many iterations (round 1 runs
#: ``PlanOptions.max_iterations``): it goes on from a motion already near its optimum, within the limits
RETRY_ITERATIONS = 50
#: round 1 converged with at least this many of its iterations left starts again from another orbit-like start
RESTART_ITERATIONS = 30


class PlanningError(MotionPlanError):
    """No motion can be planned: the start pose violates a limit, or the plan cannot leave it within them."""


@dataclass(frozen=True)
class PlanOptions:
    """How to plan: duration, stops (0: continuous), sample rate, limits, optimiser budget."""

    duration_s: float = 30.0
    n_stops: int = 0
    still_s: float = 1.5
    rate_hz: float = DEFAULT_RATE_HZ
    limits: MotionLimits = field(default_factory=MotionLimits)
    max_iterations: int = 150
    seed: int = 0

    def __post_init__(self) -> None:
        if not 4.0 <= self.duration_s <= 600.0:
            raise PlanningError(f"plan duration {self.duration_s:g} s is outside 4..600 s")
        if not 0 <= self.n_stops <= 60:
            raise PlanningError(f"--stops {self.n_stops} is outside 0..60")
        if self.n_stops and self.n_stops * (self.still_s + 1.2) > 0.8 * self.duration_s:
            raise PlanningError(
                f"{self.n_stops} stops of {self.still_s:g} s (and 1.2 s to slow down and start again) do not fit "
                f"in {self.duration_s:g} s: at most {int(0.8 * self.duration_s / (self.still_s + 1.2))}"
            )


@dataclass(frozen=True)
class PlanOutcome:
    """A plan and what it was planned to give.

    ``margins``: worst normalised margin of each limit on the plan (>= 0 holds); ``binding``: the limits at or
    near their bound (the first one is what scaled the motion down when ``scale < 1``); ``timeline``: sampled
    quantities over time for the figure (``t_s``, ``view_margin_px``, ``blur_px``, ``standoff_m``).
    """

    plan: MotionPlan
    predicted: PredictedSigmas
    margins: dict[str, float]
    binding: tuple[str, ...]
    scale: float
    plan_time_s: float
    plan_cpu_s: float
    iterations: int
    timeline: dict[str, list[float]]
    rotation_axes: FloatArray  # (N, 3) unit body rotation axes of the flange where it turns (for the figure)


def choose_start_joints(model: str, base_T_flange: FloatArray, limits: MotionLimits) -> FloatArray:
    """Joints reaching the start pose far from singularities: IK from a spread of seeds, best margin kept."""
    dh = urk.get_model(model)
    shoulder = np.array([0.0, 0.0, dh.d_m[0]])
    if np.linalg.norm(base_T_flange[:3, 3] - shoulder) > dh.reach_m + sum(dh.d_m[3:]):
        pos = np.round(base_T_flange[:3, 3], 3).tolist()
        raise PlanningError(f"the start pose (flange at {pos} m) is out of reach of a {model}")
    seeds = [
        [s0, s1, s2, s3, s4, 0.0]
        for s0 in (-np.pi / 2, 0.0, np.pi / 2, np.pi)
        for s1 in (-1.2, -2.0)
        for s2 in (1.4, -1.4)
        for s3 in (-1.5, -0.5)
        for s4 in (1.5, -1.5)
    ]
    # every seed at once: the seeds that do not converge are dropped
    q_all, residual = urk.inverse_each(model, base_T_flange, np.asarray(seeds))
    q_all = (q_all + np.pi) % (2 * np.pi) - np.pi
    sing = urk.singularity_distances(model, q_all)
    scores = np.minimum.reduce([
        sing.wrist / limits.min_wrist_sin, sing.elbow / limits.min_elbow_sin, sing.shoulder_m / limits.min_shoulder_m,
    ])  # fmt: skip
    scores = np.where(residual < urk.IK_TOLERANCE_M, scores, -np.inf)
    best = None if not np.any(np.isfinite(scores)) else (float(np.max(scores)), q_all[int(np.argmax(scores))])
    if best is None:
        pos = np.round(base_T_flange[:3, 3], 3).tolist()
        raise PlanningError(f"the start pose (flange at {pos} m) is out of reach of a {model}")
    return best[1]


def _check_start(problem: PlanningProblem, limits: MotionLimits, q_start: FloatArray | None) -> None:
    ex = Excitation.around(
        problem.hand_T_eye, problem.base_T_target, problem.base_T_flange_start, problem.board_center, 10.0,
        np.zeros(n_parameters()), TimeWarp(10.0),
    )  # fmt: skip
    s = cons.sample(ex, problem, np.array([0.0]))
    margins = cons.camera_margins(s, problem, limits)
    if q_start is not None and problem.robot_model:
        margins |= cons.kinematic_margins(problem.robot_model, q_start[None, :], np.array([0.0]), limits)
        margins.pop("joint_speed_fraction")
    bad = [name for name, m in margins.items() if m[0] < 0]
    if bad:
        detail = ", ".join(f"{b} (normalised margin {margins[b][0]:+.2f})" for b in bad)
        raise PlanningError(
            f"the start pose already violates {detail}: bring the board into view within the limits and start again"
        )


def _objective_parts(
    ex: Excitation,
    problem: PlanningProblem,
    limits: MotionLimits,
    grid: FloatArray,
    info_w: FloatArray,
    penalty_start: float = 0.0,
) -> tuple[float, float, FloatArray]:
    s = cons.sample(ex, problem, grid)
    stopgo = ex.warp.n_stops > 0
    keep = info_w > 0
    info, bias, middle = motion_information(problem, s, keep, info_w[keep], estimate_offset=not stopgo)
    ratios = fast_sigmas(info, estimate_offset=not stopgo, bias=bias, middle=middle) / sigma_targets(not stopgo)
    ratios = np.maximum(ratios, 1e-9)
    value = float(np.log(np.sum(ratios**8) ** 0.125) + 0.05 * np.mean(np.log(ratios)))
    margins = cons.camera_margins(s, problem, limits) | cons.flange_margins(s, problem.base_T_flange_start, limits)
    penalty = float(sum(np.mean(np.minimum(m - penalty_start, 0.0) ** 2) for m in margins.values()))
    return value, penalty, ratios


def motion_information(
    problem: PlanningProblem,
    s: cons.Sampled,
    keep: NDArray[np.bool_],
    weight: FloatArray | None,
    *,
    estimate_offset: bool,
) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
    """The information of the sampled instants ``keep`` of ``s`` (each standing for ``weight`` frames)."""
    return flange_information(
        problem, s.t_s[keep], s.base_T_flanges[keep], s.omega_body[keep], s.velocity[keep], weight,
        estimate_offset=estimate_offset,
    )  # fmt: skip


def flange_information(
    problem: PlanningProblem,
    t_s: FloatArray,
    base_T_flanges: FloatArray,
    omega_body: FloatArray,
    velocity: FloatArray,
    weight: FloatArray | None,
    *,
    estimate_offset: bool,
) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
    """The information of flange poses (K, 4, 4) at ``t_s`` (K,) moving at ``omega_body``, ``velocity`` (K, 3),
    seen through the rough X at the board's corners (each pose standing for ``weight`` frames, default 1); the
    detection-bias gradients of its floor and the middle of the errors that persist over seconds
    (:class:`~calib.motion.limits.CornerNoise`; both None for still pairs: their pose-level calibration reports no
    floor, and each stop is one pair)."""
    c = problem.corners
    eyes = se3.inv(problem.base_T_target) @ base_T_flanges @ problem.hand_T_eye
    frames = corner_frames(eyes, problem.K, problem.board_points, problem.width_px, problem.height_px, c.pixel_px)
    info, jac = frame_information_matrix(
        base_T_flanges, omega_body, velocity, problem.hand_T_eye, problem.base_T_target, frames,
        estimate_offset=estimate_offset, weight=weight,
    )  # fmt: skip
    if not estimate_offset:
        return info, None, None
    bias = bias_gradients(jac, frames, c.bias_floor_px, c.pixel_px, weight) if c.bias_floor_px > 0 else None
    middle = None
    if max(c.shift_px) > 0 or c.timing_s > 0:
        scores = correlated_scores(jac, frames, c.pixel_px)
        middle = correlated_middle(scores, t_s, np.array([*c.shift_px, c.timing_s]), c.corr_s, weight)
    return info, bias, middle


def _info_weights(grid: FloatArray, warp: TimeWarp, eye_rate_hz: float, still_s: float) -> FloatArray:
    """How many camera frames each grid instant stands for in the information (stop-and-go: the stops only)."""
    if warp.n_stops == 0:
        # every third instant carries the information (it varies slowly), standing for the frames around it
        w = np.zeros(len(grid))
        w[::3] = 3 * float(grid[1] - grid[0]) * eye_rate_hz
        return w
    w = np.zeros(len(grid))
    for a, b in warp.stops():
        i = int(np.argmin(np.abs(grid - 0.5 * (a + b))))
        w[i] = max(1.0, (b - a) * eye_rate_hz)  # the frames of the still part, averaged into one pair
    return w


def _stop_grid(duration_s: float, warp: TimeWarp, n: int) -> FloatArray:
    grid = np.linspace(0.0, duration_s, n)
    if warp.n_stops:
        grid = np.unique(np.concatenate([grid, [0.5 * (a + b) for a, b in warp.stops()]]))
    return grid


#: every margin on the check grid, the grid (s), the joints along it (None: no robot, or unreachable) and the samples
Check = tuple[dict[str, FloatArray], FloatArray, FloatArray | None, cons.Sampled]


def _check(
    ex: Excitation,
    problem: PlanningProblem,
    limits: MotionLimits,
    q_start: FloatArray | None,
    rate_hz: float,
    seed: FloatArray | None = None,
) -> Check:
    """Every margin on a grid at ``rate_hz`` (joints solved along it when a robot model is known, from ``seed``
    (N, 6) when given: :func:`calib.motion.joints.joints_along`)."""
    t = _check_grid(ex.duration_s, rate_hz)
    s = cons.sample(ex, problem, t)
    margins = cons.camera_margins(s, problem, limits) | cons.flange_margins(s, problem.base_T_flange_start, limits)
    q = None
    if problem.robot_model and q_start is not None:
        try:
            q = joints_along(problem.robot_model, s.base_T_flanges, q_start, seed)
        except urk.UnreachablePoseError:
            margins["joint_limits"] = np.full(len(t), -1.0)
        else:
            margins |= cons.kinematic_margins(problem.robot_model, q, t, limits)
    return margins, t, q, s


def _check_grid(duration_s: float, rate_hz: float) -> FloatArray:
    return np.linspace(0.0, duration_s, int(round(duration_s * rate_hz)) + 1)


#: the scales through which the unscaled motion's joints are reached from the start joints (calib.motion.joints)
HOMOTOPY_SCALES = (0.25, 0.5, 0.75, 1.0)


def _feasible(margins: dict[str, FloatArray]) -> bool:
    return all(float(np.min(m)) >= SAFETY_MARGIN for m in margins.values())


def _scale_to_limits(
    ex: Excitation, problem: PlanningProblem, limits: MotionLimits, q_start: FloatArray | None
) -> tuple[float, str | None, Check | None]:
    """The largest factor (<= 1) on the amplitudes that keeps every limit, the limit that stopped it, and the
    check of the motion at that factor (None when no factor above 0 keeps them).

    The joints of each scaled motion are seeded from those of the nearest solved scales (the start joints at
    scale 0), so each check is one vectorised solve rather than a continuation along the motion."""
    solved: dict[float, FloatArray] = {}
    if problem.robot_model and q_start is not None:
        t = _check_grid(ex.duration_s, CHECK_RATE_HZ)
        model = problem.robot_model
        solved = joints_through_scales(model, lambda f: ex.with_params(ex.params * f).base_T_flanges(t), q_start,
                                       HOMOTOPY_SCALES)  # fmt: skip
    check = _check(ex, problem, limits, q_start, CHECK_RATE_HZ, solved.get(1.0))
    margins = check[0]
    if _feasible(margins):
        return 1.0, None, check
    if check[2] is not None:
        solved[1.0] = check[2]
    lo, hi = 0.0, 1.0
    best: Check | None = None
    first = min(margins, key=lambda k: float(np.min(margins[k])))
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        c = _check(ex.with_params(ex.params * mid), problem, limits, q_start, CHECK_RATE_HZ, seed_between(solved, mid))
        if c[2] is not None and solved:
            solved[mid] = c[2]
        m = c[0]
        if _feasible(m):
            lo, best = mid, c
        else:
            hi = mid
            first = min(m, key=lambda k: float(np.min(m[k])))
    return lo, first, best


#: the starting point of the optimiser: an orbit-like motion (tilts, roll about the line of sight, a little
#: sideways and along it) on each coordinate's first harmonic, the second at a third of it
_START_AMPLITUDES = (0.30, 0.30, 0.45, 0.02, 0.02, 0.05)


def _initial_params(rng: np.random.Generator) -> FloatArray:
    p = np.zeros((6, 2, 2))
    phase = rng.uniform(0.0, 2 * np.pi, size=(6, 2))
    amp = np.asarray(_START_AMPLITUDES)[:, None] * np.array([1.0, 1.0 / 3.0])[None, :]
    p[:, :, 0] = amp * np.cos(phase)
    p[:, :, 1] = amp * np.sin(phase)
    return p.ravel()


#: what the optimiser sees for a motion whose objective is not finite
NON_FINITE_OBJECTIVE = 1e12


def plan_excitation(problem: PlanningProblem, options: PlanOptions) -> PlanOutcome:
    """Plan the motion (continuous, or with ``options.n_stops`` stops) that best determines X and the offset."""
    started = time.perf_counter()
    started_cpu = time.process_time()
    limits = options.limits
    q_start = problem.q_start
    if problem.robot_model and q_start is None:
        q_start = choose_start_joints(problem.robot_model, problem.base_T_flange_start, limits)
    _check_start(problem, limits, q_start)
    warp = TimeWarp(options.duration_s, options.n_stops, options.still_s)
    rng = np.random.default_rng(options.seed)
    n = n_parameters()
    p0 = _initial_params(rng)
    bounds = [
        (-MAX_ROTATION_AMPLITUDE_RAD, MAX_ROTATION_AMPLITUDE_RAD) if (i // 4) < 3 else
        (-MAX_TRANSLATION_AMPLITUDE_M, MAX_TRANSLATION_AMPLITUDE_M)
        for i in range(n)
    ]  # fmt: skip
    ex = Excitation.around(
        problem.hand_T_eye, problem.base_T_target, problem.base_T_flange_start, problem.board_center,
        options.duration_s, p0, warp,
    )  # fmt: skip
    unit = np.repeat([0.3, 0.3, 0.3, 0.03, 0.03, 0.03], n // 6)
    z_bounds = [(lo / u, hi / u) for (lo, hi), u in zip(bounds, unit, strict=True)]
    z = p0 / unit
    iterations = 0
    # Round 1 on a coarse grid; when the limits then scale the optimum far down (a limit crossed between the
    # grid's instants, or a start close to a limit), round 2 goes on from the scaled motion on a grid twice as
    # dense with a stronger penalty that starts inside the limits (RETRY_PENALTY_START).
    rounds = (
        (2.5, PENALTY_WEIGHT, 0.0, options.max_iterations),
        (5.0, 5 * PENALTY_WEIGHT, RETRY_PENALTY_START, min(options.max_iterations, RETRY_ITERATIONS)),
    )
    for round_index, (density, weight, start, max_iterations) in enumerate(rounds):
        grid = _stop_grid(options.duration_s, warp, int(np.clip(options.duration_s * density, 40, 240)))
        info_w = _info_weights(grid, warp, problem.eye_rate_hz, options.still_s)

        def fun(
            zz: FloatArray,
            grid: FloatArray = grid,
            info_w: FloatArray = info_w,
            weight: float = weight,
            start: float = start,
        ) -> tuple[float, FloatArray]:
            # the objective and its exact gradient in one pass (calib.motion.gradient): one evaluation per step
            total, grad = objective_and_gradient(
                ex.with_params(zz * unit), problem, limits, grid, info_w, weight, start
            )
            # a motion the information cannot be evaluated on (NaN or inf) is the worst there is: scipy's L-BFGS-B
            # fed a non-finite value or gradient can loop inside setulb forever, holding the GIL
            if not (np.isfinite(total) and np.all(np.isfinite(grad))):
                return NON_FINITE_OBJECTIVE, np.zeros_like(zz)
            return total, grad * unit

        def optimise(z0: FloatArray, n: int) -> Any:
            return minimize(fun, z0, method="L-BFGS-B", jac=True, bounds=z_bounds,
                            options={"maxiter": n, "maxfun": 60 * n})  # fmt: skip

        result = optimise(z, max_iterations)
        iterations += int(result.nit)
        log.debug("optimiser: %d iterations, %d evaluations, %s", result.nit, result.nfev, result.message)
        left = max_iterations - int(result.nit)
        if round_index == 0 and result.success and left >= RESTART_ITERATIONS:
            # converged early, on a local optimum: the budget left goes to another orbit-like start, the better kept
            again = optimise(_initial_params(rng) / unit, left)
            iterations += int(again.nit)
            log.debug("optimiser, restarted: %d iterations, objective %.4f (first %.4f)", again.nit, again.fun,
                      result.fun)  # fmt: skip
            if again.fun < result.fun:
                result = again
        best = ex.with_params(result.x * unit)
        scale, stopped_by, check = _scale_to_limits(best, problem, limits, q_start)
        if scale >= RETRY_BELOW_SCALE:
            break
        z = result.x * max(scale, MIN_SCALE)
    if scale < MIN_SCALE:
        raise PlanningError(
            f"the plan cannot leave the start pose within the limits: {stopped_by} allows only "
            f"{scale * 100:.1f} % of the planned motion"
        )
    final = best.with_params(best.params * scale)
    assert check is not None  # a scale >= MIN_SCALE > 0 was checked
    return _outcome(final, problem, options, q_start, scale, stopped_by, (started, started_cpu), iterations, check)


def _outcome(
    ex: Excitation,
    problem: PlanningProblem,
    options: PlanOptions,
    q_start: FloatArray | None,
    scale: float,
    stopped_by: str | None,
    started: tuple[float, float],
    iterations: int,
    check: Check,
) -> PlanOutcome:
    """The plan of ``ex`` (whose :func:`_check` is ``check``) sampled at the plan's rate, and what it predicts."""
    limits = options.limits
    margins, t_check, q_check, s_check = check
    margins = dict(margins)
    n = int(round(options.duration_s * options.rate_hz)) + 1
    t = np.arange(n) / options.rate_hz
    poses = ex.base_T_flanges(t)
    q = None
    if problem.robot_model and q_start is not None:
        seed = None
        if q_check is not None:  # the check grid's joints, interpolated in time
            seed = np.stack([np.interp(t, t_check, q_check[:, k]) for k in range(6)], axis=-1)
        q = joints_along(problem.robot_model, poses, q_start, seed)
        margins |= cons.kinematic_margins(problem.robot_model, q, t, limits)
    stopgo = options.n_stops > 0
    frames = np.arange(0.0, options.duration_s, 1.0 / problem.eye_rate_hz)
    s = cons.sample(ex, problem, frames)
    weights = _info_weights(frames, ex.warp, problem.eye_rate_hz, options.still_s) if stopgo else None
    keep = np.ones(len(frames), bool) if weights is None else weights > 0
    info, bias, middle = motion_information(
        problem, s, keep, None if weights is None else weights[keep], estimate_offset=not stopgo
    )
    predicted = predicted_sigmas(info, problem.hand_T_eye, estimate_offset=not stopgo, bias=bias, middle=middle)
    worst = {k: float(np.min(v)) for k, v in margins.items()}
    binding = sorted((k for k, v in worst.items() if v < BINDING_MARGIN), key=lambda k: worst[k])
    if stopped_by is not None and stopped_by in binding:
        binding.remove(stopped_by)
        binding.insert(0, stopped_by)
    plan_time = time.perf_counter() - started[0]
    plan_cpu = time.process_time() - started[1]
    edge = cons.camera_margins(s_check, problem, replace(limits, view_margin_px=0.0))["view_margin_px"] * 100.0
    turning = np.linalg.norm(s_check.omega_body, axis=1)
    axes = s_check.omega_body[turning > 0.05] / turning[turning > 0.05, None]
    info_doc: dict[str, Any] = {
        "predicted": predicted.summary(),
        "binding": binding,
        "worst_margins": {k: round(v, 4) for k, v in worst.items()},
        "scale": round(scale, 4),
        "plan_time_s": round(plan_time, 3),
        "plan_cpu_s": round(plan_cpu, 3),
        "iterations": iterations,
        "duration_s": options.duration_s,
        "n_stops": options.n_stops,
        "limits": _limits_doc(limits),
        "q_start_rad": None if q_start is None else [float(v) for v in q_start],
        "hand_T_eye_rough": problem.hand_T_eye.tolist(),
        "base_T_target_rough": problem.base_T_target.tolist(),
    }
    plan = MotionPlan(
        t_s=t, base_T_flanges=poses, q_rad=q, kind="stop-and-go" if stopgo else "excitation",
        stops=ex.warp.stops(), info=info_doc, rate_hz=options.rate_hz,
        robot_model=problem.robot_model if q is not None else None,
    )  # fmt: skip
    log.info("planned %s in %.2f s: scale %.2f, binding %s", plan.plan_id, plan_time, scale, binding)
    timeline = {
        "t_s": t_check.tolist(),
        "view_margin_px": edge.tolist(),
        "blur_px": (s_check.pixel_speed.max(axis=1) * limits.exposure_s).tolist(),
        "standoff_m": s_check.depth_m.tolist(),
    }
    return PlanOutcome(plan, predicted, worst, tuple(binding), scale, plan_time, plan_cpu, iterations, timeline, axes)


def _limits_doc(limits: MotionLimits) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in limits.__dataclass_fields__:
        v = getattr(limits, name)
        out[name] = list(v) if isinstance(v, tuple) else v
    return out


def scripted_information_sigmas(
    problem: PlanningProblem, base_T_flanges: FloatArray, t_s: FloatArray
) -> PredictedSigmas:
    """The predicted sigmas of any flange motion sampled at the camera's frames (e.g. the demo's scripted orbit,
    or a recorded hand motion), with the same noise model as a plan: for comparing plans with it."""
    poses = np.asarray(base_T_flanges)
    w = se3.rotvec_from_matrix(np.swapaxes(poses[:-2, :3, :3], 1, 2) @ poses[2:, :3, :3])
    dt = (np.asarray(t_s[2:]) - np.asarray(t_s[:-2]))[:, None]
    v = (poses[2:, :3, 3] - poses[:-2, :3, 3]) / dt
    info, bias, middle = flange_information(
        problem, np.asarray(t_s[1:-1]), poses[1:-1], w / dt, v, None, estimate_offset=True
    )
    return predicted_sigmas(info, problem.hand_T_eye, estimate_offset=True, bias=bias, middle=middle)


def bootstrap_plan(
    base_T_flange_start: FloatArray,
    *,
    duration_s: float = 12.0,
    angle_rad: float = float(np.deg2rad(4.0)),
    shift_m: float = 0.02,
    rate_hz: float = DEFAULT_RATE_HZ,
    robot_model: str | None = None,
    q_start: FloatArray | None = None,
    limits: MotionLimits | None = None,
) -> MotionPlan:
    """Stage 1: a short small wiggle about the flange's three axes around the start pose, from rest to rest."""
    if not (0 < angle_rad <= np.deg2rad(10.0) and 0 <= shift_m <= 0.05 and 3.0 <= duration_s <= 60.0):
        raise PlanningError(
            f"a bootstrap wiggle is small: angle {np.rad2deg(angle_rad):.1f} deg (<= 10), shift {shift_m * 1e3:.0f} "
            f"mm (<= 50), duration {duration_s:g} s (3..60)"
        )
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    poses = bootstrap_flanges(np.asarray(base_T_flange_start, dtype=np.float64), t, angle_rad, shift_m)
    from calib.motion.checks import PlanLimitError, check_plan

    lim = limits or MotionLimits()
    q = None
    if robot_model:
        q0 = q_start if q_start is not None else choose_start_joints(robot_model, poses[0], lim)
        try:
            q = urk.inverse_along(robot_model, poses, q0)
        except urk.UnreachablePoseError as exc:
            raise PlanningError(f"the bootstrap wiggle cannot leave the start pose: {exc}") from None
    info = {"angle_deg": float(np.rad2deg(angle_rad)), "shift_mm": shift_m * 1e3, "duration_s": duration_s,
            "limits": _limits_doc(lim)}  # fmt: skip
    plan = MotionPlan(t, poses, q_rad=q, kind="bootstrap", info=info, rate_hz=rate_hz,
                      robot_model=robot_model if q is not None else None)  # fmt: skip
    try:
        check_plan(plan, lim)
    except PlanLimitError as exc:
        raise PlanningError(f"the bootstrap wiggle cannot leave the start pose within the limits: {exc}") from None
    return plan
