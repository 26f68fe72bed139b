"""Property tests of the SE(3) and screw math."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from calib import se3
from tests.calib.strategies import LOG_MAX_ANGLE_RAD, ScrewMotion, pose_batches, poses, random_poses, screw_motions


@settings(max_examples=200, deadline=None)
@given(poses())
def test_exp_of_log_is_identity(pose: np.ndarray) -> None:
    np.testing.assert_allclose(se3.exp(se3.log(pose)), pose, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(poses(), poses())
def test_inverse_and_relative(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(se3.inv(a) @ a, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(a @ se3.relative(a, b), b, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(poses(max_angle=np.pi), poses())
def test_rotation_angle_is_invariant_under_conjugation(motion: np.ndarray, frame: np.ndarray) -> None:
    """theta of eq. (4) over the whole range [0, pi], both singularities of the axis included."""
    theta, _, _ = se3.screw_parameters(motion)
    theta_c, _, _ = se3.screw_parameters(frame @ motion @ se3.inv(frame))
    np.testing.assert_allclose(theta_c, theta, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(poses(min_angle=1e-6), poses())
def test_screw_pitch_is_invariant_under_conjugation(motion: np.ndarray, frame: np.ndarray) -> None:
    """d = t . l is defined through the rotation axis l: the motion rotates by at least 1e-6 rad (below that l is
    round-off) and at most 0.999 pi (at pi the sign of l, hence of d, is not determined)."""
    _, d, _ = se3.screw_parameters(motion)
    _, d_c, _ = se3.screw_parameters(frame @ motion @ se3.inv(frame))
    np.testing.assert_allclose(d_c, d, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(screw_motions(min_angle=1e-6, max_angle=LOG_MAX_ANGLE_RAD))
def test_screw_parameters_of_a_known_screw(screw: ScrewMotion) -> None:
    """A rotation theta about a line through any point plus d along it gives back theta, d and the axis
    (away from theta = 0 and pi, where the axis, or its sign, is not determined)."""
    theta, d, axis = se3.screw_parameters(screw.pose)
    assert theta == pytest.approx(screw.theta, abs=1e-9)
    assert d == pytest.approx(screw.d, abs=1e-6)
    np.testing.assert_allclose(axis, screw.axis, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(pose_batches(7, max_angle=np.pi))
def test_batch_equals_loop(batch: np.ndarray) -> None:
    logs = se3.log(batch)
    theta, d, axis = se3.screw_parameters(batch)
    for k in range(len(batch)):
        np.testing.assert_allclose(logs[k], se3.log(batch[k]), atol=1e-12)
        tk, dk, ak = se3.screw_parameters(batch[k])
        assert np.isclose(tk, theta[k]) and np.isclose(dk, d[k])
        np.testing.assert_allclose(ak, axis[k])


def test_screw_parameters_of_known_motion() -> None:
    # 90 deg about z with 0.3 along z and 0.5 across: theta = pi/2, d = 0.3.
    pose = se3.matrix_from_pos_rotvec([0.5, 0.0, 0.3], [0.0, 0.0, np.pi / 2])
    theta, d, axis = se3.screw_parameters(pose)
    assert np.isclose(theta, np.pi / 2)
    assert np.isclose(d, 0.3)
    np.testing.assert_allclose(axis, [0, 0, 1])


def test_quaternion_round_trip_either_sign() -> None:
    rng = np.random.default_rng(3)
    p = random_poses(rng, 20)
    pos, quat = se3.pos_quat_from_matrix(p)
    assert np.all(quat[:, 3] >= 0)
    np.testing.assert_allclose(se3.matrix_from_pos_quat(pos, -quat), p, atol=1e-12)


def test_interpolate_poses_hits_samples_and_midpoints() -> None:
    a = se3.matrix_from_pos_rotvec([0, 0, 0], [0, 0, 0])
    b = se3.matrix_from_pos_rotvec([1, 2, 3], [0, 0, 1.0])
    out = se3.interpolate_poses([0.0, 1.0], np.stack([a, b]), [0.0, 0.5, 1.0])
    np.testing.assert_allclose(out[0], a, atol=1e-12)
    np.testing.assert_allclose(out[2], b, atol=1e-12)
    np.testing.assert_allclose(out[1][:3, 3], [0.5, 1.0, 1.5])
    assert np.isclose(se3.rotation_angle(out[1][:3, :3]), 0.5)


def test_mean_pose_of_identical_poses() -> None:
    p = random_poses(np.random.default_rng(5), 1)[0]
    np.testing.assert_allclose(se3.mean_pose(np.stack([p, p, p])), p, atol=1e-12)
