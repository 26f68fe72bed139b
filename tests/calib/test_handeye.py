"""Hand-eye solver of Algorithm 1 (step 5, eqs. (13)-(16)) on synthetic ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import InsufficientMotionError, NotConvergedError
from calib.handeye import (
    _k_normal_matrix,
    axis_spread_deg,
    estimate_base_T_target,
    motion_residuals,
    solve_handeye_screw,
)
from calib.pairs import MotionPairs, select_motion_pairs
from calib.simulation import World, perturb_poses
from tests.calib.strategies import motion_batches, pose_batches, poses, random_poses

SIGMA_ROT = np.deg2rad(0.2)
SIGMA_T = 0.0005


def _streams(world: World, rate_hz: float = 30.0, duration_s: float = 40.0) -> tuple[np.ndarray, ...]:
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    return t, world.base_T_hand(t), world.target_T_eye(t)


@pytest.mark.parametrize("interpolated", [None, "hand", "eye"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_recovers_x(seed: int, interpolated: str | None) -> None:
    world = World.random(np.random.default_rng(seed))
    t, hands, eyes = _streams(world)
    sol = solve_handeye_screw(select_motion_pairs(hands, eyes, t), interpolated=interpolated)
    assert sol.converged
    assert se3.rotation_error_rad(sol.hand_T_eye, world.X) < 1e-8
    assert se3.translation_error(sol.hand_T_eye, world.X) < 1e-8
    assert np.max(sol.rotation_residual_rad) < 1e-8 and np.max(sol.translation_residual_m) < 1e-8
    base_T_target = estimate_base_T_target(hands, eyes, sol.hand_T_eye)
    assert se3.rotation_error_rad(base_T_target, world.target_pose) < 1e-8
    assert se3.translation_error(base_T_target, world.target_pose) < 1e-8


@pytest.mark.parametrize("interpolated", [None, "hand"])
def test_pose_noise_within_tolerance(interpolated: str | None) -> None:
    """0.2 deg / 0.5 mm on every eye and hand pose (eq. (17)).

    Each pose's noise enters about 8 pairs (5 spans, both ends); with ~1200 poses the estimate averages
    ~1000 independent errors, so errors of sigma / sqrt(1000) * (lever-arm factor ~3) are expected:
    ~3e-4 rad and ~5e-5 m. Tolerances are 3x that (measured: ~1e-4 rad, ~8e-5 m).
    """
    rng = np.random.default_rng(11)
    world = World.random(rng)
    t, hands, eyes = _streams(world)
    hands = perturb_poses(hands, SIGMA_ROT, SIGMA_T, rng)
    eyes = perturb_poses(eyes, SIGMA_ROT, SIGMA_T, rng)
    sol = solve_handeye_screw(select_motion_pairs(hands, eyes, t), interpolated=interpolated)
    assert sol.converged, sol.last_update
    rot_err = float(se3.rotation_error_rad(sol.hand_T_eye, world.X))
    t_err = float(se3.translation_error(sol.hand_T_eye, world.X))
    assert rot_err < 3 * SIGMA_ROT / np.sqrt(1000) * 3, rot_err
    assert t_err < 3 * 0.3 * SIGMA_T, t_err


def test_zero_weight_hides_corrupted_pairs() -> None:
    rng = np.random.default_rng(3)
    world = World.random(rng)
    t, hands, eyes = _streams(world, duration_s=20.0)
    pairs = select_motion_pairs(hands, eyes, t)
    bad = rng.choice(len(pairs), 20, replace=False)
    b = pairs.B.copy()
    b[bad] = b[bad] @ random_poses(rng, 1, trans=0.3)[0]
    w = np.ones(len(pairs))
    w[bad] = 0.0
    sol = solve_handeye_screw(MotionPairs.from_motions(pairs.A, b), weights=w)
    assert se3.rotation_error_rad(sol.hand_T_eye, world.X) < 1e-8
    assert se3.translation_error(sol.hand_T_eye, world.X) < 1e-8


def test_parallel_axes_are_insufficient_motion() -> None:
    rng = np.random.default_rng(5)
    x = random_poses(rng, 1, trans=0.3)[0]
    angles = np.linspace(0.1, 1.0, 12)
    a = se3.matrix_from_pos_rotvec(rng.uniform(-0.1, 0.1, (12, 3)), angles[:, None] * np.array([0.0, 0.0, 1.0]))
    b = se3.inv(x) @ a @ x
    with pytest.raises(InsufficientMotionError, match=r"rotation axes span only 0(\.\d+)? deg"):
        solve_handeye_screw(MotionPairs.from_motions(a, b))
    still = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(InsufficientMotionError, match="only 0 of 5 motion pairs rotate"):
        solve_handeye_screw(MotionPairs.from_motions(still, still))


def test_non_convergence_is_reported() -> None:
    rng = np.random.default_rng(8)
    world = World.random(rng)
    t, hands, eyes = _streams(world, duration_s=20.0)
    eyes = perturb_poses(eyes, SIGMA_ROT, SIGMA_T, rng)
    pairs = select_motion_pairs(hands, eyes, t)
    sol = solve_handeye_screw(pairs, max_iter=1, tol=1e-15)
    assert not sol.converged and sol.iterations == 1
    with pytest.raises(NotConvergedError, match="did not converge in 1 iterations"):
        solve_handeye_screw(pairs, max_iter=1, tol=1e-15, raise_on_nonconvergence=True)


def test_axis_spread_of_two_axes_is_their_angle() -> None:
    ang = np.deg2rad(30.0)
    rv = 0.5 * np.array(
        [[0.0, 0.0, 1.0], [np.sin(ang), 0.0, np.cos(ang)], [0.0, 0.0, -1.0], [-np.sin(ang), 0, -np.cos(ang)]]
    )
    assert axis_spread_deg(rv) == pytest.approx(30.0, abs=1e-10)
    # axes evenly over a plane: 90; one axis: 0; and the axis of a rotation much smaller than the others (the one
    # noise turns most) counts with its squared angle
    assert axis_spread_deg(0.3 * np.eye(3)[:2]) == pytest.approx(90.0, abs=1e-10)
    assert axis_spread_deg([[0.0, 0.0, 0.4], [0.0, 0.0, -0.1]]) == 0.0
    assert axis_spread_deg([[0.0, 0.0, 0.5], [0.005, 0.0, 0.0]]) == pytest.approx(2 * np.rad2deg(np.arctan(0.01)))
    # weights scale each rotation vector's share: twice the weight counts as twice the squared angle
    assert axis_spread_deg(rv[:2], weights=[1.0, 2.0]) == pytest.approx(axis_spread_deg(rv[[0, 1, 1]]), abs=1e-10)


@settings(max_examples=30, deadline=None)
@given(x=poses(max_angle=np.pi, max_trans=0.3), a=motion_batches(6))
def test_k_matrix_annihilates_the_true_quaternion(x: np.ndarray, a: np.ndarray) -> None:
    """Motions of non-parallel axes rotating 0.05 rad to pi - 1e-3 (:func:`motion_batches`: at pi the quaternion's
    sign is not fixed by the matrix, and K of eq. (13) compares signed quaternions)."""
    b = se3.inv(x) @ a @ x
    qa = Rotation.from_matrix(a[:, :3, :3]).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    qb = Rotation.from_matrix(b[:, :3, :3]).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    qx = Rotation.from_matrix(x[:3, :3]).as_quat()[[3, 0, 1, 2]]
    kk = _k_normal_matrix(qa, qb, np.ones(6))
    assert qx @ kk @ qx < 1e-13 * np.trace(kk)  # |K q|^2 at the round-off level of the 4x4 normal matrix
    assert np.linalg.eigvalsh(kk)[1] > 1e-6  # ... and only it (non-parallel axes)


@settings(max_examples=30, deadline=None)
@given(frames=pose_batches(4, max_angle=np.pi, max_trans=0.3), a=pose_batches(5, max_angle=np.pi, max_trans=0.3))
def test_residuals_are_invariant_to_a_change_of_hand_frame(frames: np.ndarray, a: np.ndarray) -> None:
    """With A -> Z A Z^-1 and X -> Z X the residuals of any (even wrong) X keep their size."""
    x_true, x_guess, z, y = frames
    b = se3.inv(x_true) @ a @ x_true
    r0, t0 = motion_residuals(MotionPairs.from_motions(a, b), x_guess)
    r1, t1 = motion_residuals(MotionPairs.from_motions(z @ a @ se3.inv(z), b), z @ x_guess)
    np.testing.assert_allclose(r1, r0, atol=1e-9)
    np.testing.assert_allclose(t1, t0, atol=1e-9)
    # eye-frame change: B -> Y^-1 B Y, X -> X Y keeps the rotation residual
    r2, _ = motion_residuals(MotionPairs.from_motions(a, se3.inv(y) @ b @ y), x_guess @ y)
    np.testing.assert_allclose(r2, r0, atol=1e-9)
    r_true, t_true = motion_residuals(MotionPairs.from_motions(a, b), x_true)
    assert np.max(r_true) < 1e-9 and np.max(t_true) < 1e-9
