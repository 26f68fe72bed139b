"""The planner: its trajectories start and end at rest, its plans keep every limit, and it says what binds."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from calib import se3
from calib.motion import constraints as cons
from calib.motion import planner
from calib.motion.information import lean_motion_jacobian
from calib.motion.limits import CornerNoise, MotionLimits, PlanningProblem
from calib.motion.planner import (
    PlanningError,
    PlanOptions,
    bootstrap_plan,
    plan_excitation,
    scripted_information_sigmas,
)
from calib.motion.trajectory import Excitation, TimeWarp, n_parameters
from calib.refine import motion_jacobian
from calib.simulation import World

from .conftest import make_problem

FAST = {"max_iterations": 4}


def _excitation(problem: PlanningProblem, warp: TimeWarp, seed: int = 1) -> Excitation:
    params = np.random.default_rng(seed).normal(0.0, 1.0, n_parameters()) * np.repeat([0.2] * 3 + [0.02] * 3, 4)
    return Excitation.around(
        problem.hand_T_eye, problem.base_T_target, problem.base_T_flange_start, problem.board_center,
        warp.duration_s, params, warp,
    )  # fmt: skip


def test_the_lean_jacobian_is_the_refinements(problem: PlanningProblem) -> None:
    ex = _excitation(problem, TimeWarp(12.0))
    s = cons.sample(ex, problem, np.linspace(0.5, 11.5, 40))
    args = (s.base_T_flanges, s.omega_body, s.velocity, problem.hand_T_eye, problem.base_T_target)
    np.testing.assert_allclose(lean_motion_jacobian(*args, True), motion_jacobian(*args, estimate_offset=True),
                               atol=1e-12)  # fmt: skip


def test_an_excitation_starts_and_ends_at_rest_at_the_start_pose(problem: PlanningProblem) -> None:
    ex = _excitation(problem, TimeWarp(12.0))
    poses = ex.base_T_flanges(np.array([0.0, 12.0]))
    np.testing.assert_allclose(poses, np.stack([problem.base_T_flange_start] * 2), atol=1e-9)
    s = cons.sample(ex, problem, np.array([0.02, 11.98]))
    # 20 ms from rest the quintic ramp has barely started: speed ~ t^2, acceleration ~ t (no jump at rest)
    assert np.abs(s.velocity).max() < 1e-3 and np.abs(s.omega_body).max() < 1e-2
    assert np.abs(s.acceleration).max() < 5e-2
    mid = cons.sample(ex, problem, np.linspace(1.0, 11.0, 200))
    assert np.linalg.norm(mid.omega_body, axis=1).max() > 0.05  # and it does move in between


def test_a_stop_and_go_excitation_is_still_in_its_stops(problem: PlanningProblem) -> None:
    warp = TimeWarp(20.0, n_stops=3)
    ex = _excitation(problem, warp)
    assert len(warp.stops()) == 3
    for a, b in warp.stops():
        s = cons.sample(ex, problem, np.linspace(a + 0.02, b - 0.02, 20))
        assert np.abs(s.velocity).max() < 1e-9 and np.abs(s.omega_body).max() < 1e-9
    assert warp.motion_s < 20.0 - 3 * 1.5


def _margins_on(plan_poses: np.ndarray, t: np.ndarray, problem: PlanningProblem, limits: MotionLimits) -> dict:
    def flanges_at(q: np.ndarray) -> np.ndarray:
        idx = np.clip(np.round(q / (t[1] - t[0])).astype(int), 0, len(t) - 1)
        return plan_poses[idx]

    s = cons.sample_motion(flanges_at, problem, t[5:-5:25])
    return cons.camera_margins(s, problem, limits)


def test_a_plan_keeps_every_limit_and_names_what_binds(problem: PlanningProblem) -> None:
    limits = MotionLimits(max_speed_m_s=0.2)
    outcome = plan_excitation(problem, PlanOptions(duration_s=10.0, limits=limits, **FAST))
    plan = outcome.plan
    assert plan.kind == "excitation" and plan.duration_s == pytest.approx(10.0)
    assert all(v >= 0.0 for v in outcome.margins.values()), outcome.margins
    # independently of the planner's own bookkeeping: the camera-side limits on the plan's poses themselves
    margins = _margins_on(plan.base_T_flanges, plan.t_s, problem, limits)
    assert all(float(m.min()) >= -1e-3 for m in margins.values()), {k: m.min() for k, m in margins.items()}
    speed = np.linalg.norm(np.diff(plan.base_T_flanges[:, :3, 3], axis=0), axis=1) * plan.rate_hz
    assert speed.max() <= 0.2 * 1.01
    assert outcome.binding and outcome.binding[0] in outcome.margins
    assert np.all(np.isfinite(outcome.predicted.translation_m)) and outcome.predicted.offset_s is not None
    np.testing.assert_allclose(plan.base_T_flanges[0], problem.base_T_flange_start, atol=1e-9)


def test_a_plan_determines_more_than_a_timid_version_of_itself(problem: PlanningProblem) -> None:
    outcome = plan_excitation(problem, PlanOptions(duration_s=10.0, **FAST))
    timid = plan_excitation(
        problem, PlanOptions(duration_s=10.0, limits=MotionLimits(max_angular_speed_rad_s=0.03), **FAST)
    )
    assert "max_angular_speed_rad_s" in timid.binding
    assert outcome.predicted.worst_ratio() < timid.predicted.worst_ratio()


def test_a_default_plan_determines_x_translation_well_below_the_scripted_orbit() -> None:
    # a random rig under white corner noise and the detection-bias floor (the rendered camera's errors), 30 s: the
    # optimiser's default budget runs to where X's weakest translation direction is 1.7x better than the scripted
    # orbit's (0.0040 against 0.0068 mm; the orbit as scripted, which leaves the workspace box on this rig), its
    # rotation 2.4x; 60 iterations, the budget before, stopped at 1.2x (0.0056 mm) with the objective still falling
    world = World.random(np.random.default_rng(1), target_center=(0.105, 0.075, 0.0))
    problem = replace(make_problem(world), corners=CornerNoise(shift_px=(0.0, 0.0), timing_s=0.0))
    outcome = plan_excitation(problem, PlanOptions(duration_s=30.0))
    t = np.arange(0.0, 30.0, 1.0 / 30.0)
    orbit = scripted_information_sigmas(problem, world.base_T_flange(t), t)
    assert outcome.predicted.translation_m[0] * 1.6 < orbit.translation_m[0]
    assert outcome.predicted.rotation_rad[0] * 2.0 < orbit.rotation_rad[0]


@pytest.mark.parametrize("restart_iterations", [None, 1], ids=["restart-as-planned", "restart-cut-short"])
def test_a_plan_that_converges_early_starts_again_with_the_iterations_left(
    monkeypatch: pytest.MonkeyPatch, restart_iterations: int | None
) -> None:
    # Which start converges early depends on the machine's floating point: numpy's AVX-512 kernels take L-BFGS-B
    # along another path than its AVX2 ones (rig 5 of benchmarks/bench_motion.py converged after 49 of its 150
    # iterations on one machine and used all 150 on another). So the first start here is made to converge early,
    # for real (a loose tolerance on the objective's reduction), and the restart is checked for what it does: it
    # runs from another start on the iterations left, and the better of the two optima is the one planned: the
    # restart's (as planned) or the first start's (the restart cut short to ``restart_iterations``).
    calls: list[dict[str, Any]] = []
    real_minimize = planner.minimize

    def minimize(fun: Any, x0: Any, **kwargs: Any) -> Any:
        asked = kwargs["options"]["maxiter"]
        if not calls:
            kwargs["options"] = {**kwargs["options"], "ftol": 1e-2}
        elif len(calls) == 1 and restart_iterations is not None:
            kwargs["options"] = {**kwargs["options"], "maxiter": restart_iterations}
        result = real_minimize(fun, x0, **kwargs)
        calls.append({"x0": np.array(x0), "maxiter": asked, "result": result})
        return result

    scaled: list[np.ndarray] = []
    real_scale = planner._scale_to_limits

    def scale_to_limits(best: Excitation, *args: Any) -> Any:
        scaled.append(best.params.copy())
        return real_scale(best, *args)

    monkeypatch.setattr(planner, "minimize", minimize)
    monkeypatch.setattr(planner, "_scale_to_limits", scale_to_limits)
    world = World.random(np.random.default_rng(5), target_center=(0.105, 0.075, 0.0))
    options = PlanOptions(duration_s=30.0)
    plan_excitation(make_problem(world), options)
    first, again = calls[0], calls[1]
    assert first["result"].success and options.max_iterations - first["result"].nit >= planner.RESTART_ITERATIONS
    assert again["maxiter"] == options.max_iterations - first["result"].nit
    assert not np.allclose(again["x0"], first["x0"])
    # what round 1 planned is the better optimum's parameters (in the optimiser's units, those of the first start)
    unit = planner._initial_params(np.random.default_rng(options.seed)) / first["x0"]
    better, worse = sorted((first["result"], again["result"]), key=lambda r: r.fun)
    assert better is (first if restart_iterations else again)["result"]  # both cases are met
    np.testing.assert_allclose(scaled[0], better.x * unit, rtol=1e-9)
    assert not np.allclose(scaled[0], worse.x * unit, rtol=1e-3)


def test_stop_and_go_plans_still_pairs(problem: PlanningProblem) -> None:
    outcome = plan_excitation(problem, PlanOptions(duration_s=16.0, n_stops=4, **FAST))
    plan = outcome.plan
    assert plan.kind == "stop-and-go" and len(plan.stops) == 4
    still = plan.base_T_flanges[plan.still_mask()]
    assert len(still) > 4 * 0.5 * plan.rate_hz
    for a, b in plan.stops:
        seg = plan.base_T_flanges[(plan.t_s >= a) & (plan.t_s <= b)]
        assert np.abs(seg - seg[0]).max() < 1e-9
    assert outcome.predicted.offset_s is None  # still pairs say nothing about the offset, and need nothing


def test_a_start_without_the_board_in_view_is_refused(problem: PlanningProblem) -> None:
    turned = problem.base_T_flange_start @ se3.matrix_from_pos_rotvec([0.0, 0.0, 0.0], [1.2, 0.0, 0.0])
    with pytest.raises(PlanningError, match=r"start pose already violates .*view_margin_px"):
        plan_excitation(replace(problem, base_T_flange_start=turned), PlanOptions(duration_s=8.0, **FAST))


def test_a_start_out_of_reach_is_refused(problem: PlanningProblem) -> None:
    far = problem.base_T_flange_start.copy()
    far[:3, 3] = [2.5, 0.0, 0.3]
    bad = replace(problem, base_T_flange_start=far, robot_model="UR5e")
    with pytest.raises(PlanningError, match="out of reach of a UR5e"):
        plan_excitation(bad, PlanOptions(duration_s=8.0, **FAST))


@pytest.mark.parametrize(("kwargs", "match"), [({"duration_s": 1.0}, "duration"), ({"n_stops": 30}, "do not fit")])
def test_bad_options_are_one_clear_error(kwargs: dict, match: str) -> None:
    with pytest.raises(PlanningError, match=match):
        PlanOptions(**kwargs)


def test_the_bootstrap_wiggle_is_small_and_safe(problem: PlanningProblem) -> None:
    plan = bootstrap_plan(problem.base_T_flange_start, duration_s=12.0)
    rel = se3.inv(problem.base_T_flange_start) @ plan.base_T_flanges
    assert np.degrees(se3.rotation_angle(rel[:, :3, :3])).max() <= 4.0 + 1e-6
    assert np.abs(rel[:, :3, 3]).max() <= 0.03
    # about all three flange axes
    rv = se3.rotvec_from_matrix(rel[:, :3, :3])
    assert (np.abs(rv).max(axis=0) > np.radians(3.0)).all()
    np.testing.assert_allclose(plan.base_T_flanges[[0, -1]], np.stack([problem.base_T_flange_start] * 2), atol=1e-12)
    with pytest.raises(PlanningError, match="small"):
        bootstrap_plan(problem.base_T_flange_start, angle_rad=np.radians(30.0))


def test_a_plan_checked_against_tighter_limits_names_the_limit(problem: PlanningProblem) -> None:
    from calib.motion.checks import PlanLimitError, check_plan

    outcome = plan_excitation(problem, PlanOptions(duration_s=10.0, **FAST))
    check_plan(outcome.plan, MotionLimits(), problem)  # the limits it was planned for: quiet
    with pytest.raises(PlanLimitError, match=r"crosses max_speed_m_s at t = .* nothing moves"):
        check_plan(outcome.plan, MotionLimits(max_speed_m_s=0.01))


def test_joints_that_do_not_reach_the_poses_are_refused() -> None:
    from calib.motion.checks import PlanLimitError, check_plan
    from calib.motion.plan import MotionPlan
    from common import ur_kinematics as urk

    q0 = np.array([0.3, -1.4, 1.6, -1.8, -1.5, 0.2])
    plan = bootstrap_plan(urk.forward("UR5e", q0), duration_s=4.0, robot_model="UR5e", q_start=q0)
    check_plan(plan, MotionLimits())
    assert plan.q_rad is not None
    wrong = MotionPlan(plan.t_s, plan.base_T_flanges, q_rad=plan.q_rad + np.array([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]),
                       kind="bootstrap", robot_model="UR5e")  # fmt: skip
    with pytest.raises(PlanLimitError, match="joints_reach_poses"):
        check_plan(wrong, MotionLimits())
