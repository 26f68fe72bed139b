"""The planner's objective gradient (calib.motion.gradient) is the derivative of the objective the planner had."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calib.motion.gradient import eyes_with_tangents, objective_and_gradient
from calib.motion.limits import CornerNoise, MotionLimits, PlanningProblem
from calib.motion.planner import (
    PENALTY_WEIGHT,
    RETRY_PENALTY_START,
    _info_weights,
    _objective_parts,
    _stop_grid,
)
from calib.motion.trajectory import Excitation, TimeWarp, n_parameters

#: the amplitudes' scales (rotations rad, translations m) of the optimiser's unit
UNIT = np.repeat([0.3] * 3 + [0.03] * 3, 4)


def _excitation(problem: PlanningProblem, warp: TimeWarp, rng: np.random.Generator, size: float) -> Excitation:
    params = rng.normal(0.0, size, n_parameters()) * UNIT
    return Excitation.around(
        problem.hand_T_eye, problem.base_T_target, problem.base_T_flange_start, problem.board_center,
        warp.duration_s, params, warp,
    )  # fmt: skip


def _objective(
    ex: Excitation, problem: PlanningProblem, grid: np.ndarray, info_w: np.ndarray, start: float = 0.0
) -> float:
    value, penalty, _ = _objective_parts(ex, problem, MotionLimits(), grid, info_w, start)
    return value + PENALTY_WEIGHT * penalty


def _central_differences(
    ex: Excitation,
    problem: PlanningProblem,
    grid: np.ndarray,
    info_w: np.ndarray,
    step: float = 1e-6,
    start: float = 0.0,
) -> np.ndarray:
    out = np.zeros(n_parameters())
    for i in range(n_parameters()):
        d = np.zeros(n_parameters())
        d[i] = step
        plus = _objective(ex.with_params(ex.params + d), problem, grid, info_w, start)
        minus = _objective(ex.with_params(ex.params - d), problem, grid, info_w, start)
        out[i] = (plus - minus) / (2 * step)
    return out


@pytest.mark.parametrize(
    ("seed", "size", "n_stops"),
    [(0, 0.5, 0), (1, 1.0, 0), (2, 2.0, 0), (3, 1.0, 3)],  # small, planner-sized, crossing limits; stop-and-go
)
def test_the_gradient_is_the_objectives_derivative(
    problem: PlanningProblem, seed: int, size: float, n_stops: int
) -> None:
    rng = np.random.default_rng(seed)
    warp = TimeWarp(20.0, n_stops)
    ex = _excitation(problem, warp, rng, size)
    grid = _stop_grid(20.0, warp, 50)
    info_w = _info_weights(grid, warp, problem.eye_rate_hz, warp.still_s)
    value, grad = objective_and_gradient(ex, problem, MotionLimits(), grid, info_w, PENALTY_WEIGHT)
    assert value == pytest.approx(_objective(ex, problem, grid, info_w), rel=1e-9, abs=1e-12)
    fd = _central_differences(ex, problem, grid, info_w)
    assert np.linalg.norm(fd) > 1.0  # the objective moves with the amplitudes
    assert np.linalg.norm(grad - fd) / np.linalg.norm(fd) < 1e-5


def test_the_penalty_is_part_of_the_gradient(problem: PlanningProblem) -> None:
    """Amplitudes that cross limits: the penalty dominates the gradient, and it is the penalty's derivative."""
    rng = np.random.default_rng(5)
    warp = TimeWarp(15.0)
    ex = _excitation(problem, warp, rng, 3.0)
    grid = _stop_grid(15.0, warp, 40)
    info_w = _info_weights(grid, warp, problem.eye_rate_hz, warp.still_s)
    penalty = _objective_parts(ex, problem, MotionLimits(), grid, info_w)[1]
    assert penalty > 1e-3
    _, grad = objective_and_gradient(ex, problem, MotionLimits(), grid, info_w, PENALTY_WEIGHT)
    _, grad_no_penalty = objective_and_gradient(ex, problem, MotionLimits(), grid, info_w, 0.0)
    fd = _central_differences(ex, problem, grid, info_w)
    assert np.linalg.norm(grad - grad_no_penalty) > 10 * np.linalg.norm(grad_no_penalty)
    assert np.linalg.norm(grad - fd) / np.linalg.norm(fd) < 1e-5
    # round 2's penalty, starting inside the limits
    value, grad = objective_and_gradient(ex, problem, MotionLimits(), grid, info_w, PENALTY_WEIGHT, RETRY_PENALTY_START)
    assert value == pytest.approx(_objective(ex, problem, grid, info_w, RETRY_PENALTY_START), rel=1e-9)
    fd = _central_differences(ex, problem, grid, info_w, start=RETRY_PENALTY_START)
    assert np.linalg.norm(grad - fd) / np.linalg.norm(fd) < 1e-5


def test_white_corner_noise_alone(problem: PlanningProblem) -> None:
    """No detection-bias floor and no persisting errors: the information alone."""
    white = replace(problem, corners=CornerNoise(bias_floor_px=0.0, shift_px=(0.0, 0.0), timing_s=0.0))
    rng = np.random.default_rng(7)
    warp = TimeWarp(12.0)
    ex = _excitation(white, warp, rng, 1.0)
    grid = _stop_grid(12.0, warp, 40)
    info_w = _info_weights(grid, warp, white.eye_rate_hz, warp.still_s)
    _, grad = objective_and_gradient(ex, white, MotionLimits(), grid, info_w, PENALTY_WEIGHT)
    fd = _central_differences(ex, white, grid, info_w)
    assert np.linalg.norm(grad - fd) / np.linalg.norm(fd) < 1e-5


def test_the_camera_pose_tangents(problem: PlanningProblem) -> None:
    """The poses are the trajectory's, and their derivative by each amplitude its central difference."""
    rng = np.random.default_rng(11)
    warp = TimeWarp(10.0)
    ex = _excitation(problem, warp, rng, 1.0)
    t = np.linspace(0.0, 10.0, 37)
    et = eyes_with_tangents(ex, t)
    np.testing.assert_allclose(et.eyes, ex.target_T_eyes(t), atol=1e-12)
    d = et.by_params(et.local)
    for i in range(n_parameters()):
        step = np.zeros(n_parameters())
        step[i] = 1e-6
        fd = ex.with_params(ex.params + step).target_T_eyes(t) - ex.with_params(ex.params - step).target_T_eyes(t)
        np.testing.assert_allclose(d[i], fd / 2e-6, atol=1e-6)
