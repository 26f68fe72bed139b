"""UR kinematics: forward against the published home pose, FK∘IK = identity, Jacobian against finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.errors import HandEyeError
from common.ur_kinematics import (
    UR_MODELS,
    UnreachablePoseError,
    forward,
    inverse,
    inverse_along,
    jacobian,
    manipulability,
    singularity_distances,
)


def _random_regular_q(rng: np.random.Generator, n: int, model: str = "UR5e") -> np.ndarray:
    """Joint vectors away from the three singularities (elbow bent, wrist tilted, wrist point off joint 1)."""
    q = rng.uniform(-np.pi, np.pi, size=(4 * n, 6))
    q[:, 2] = rng.choice([-1, 1], size=4 * n) * rng.uniform(0.4, 2.6, size=4 * n)
    q[:, 4] = rng.choice([-1, 1], size=4 * n) * rng.uniform(0.4, 2.6, size=4 * n)
    far = singularity_distances(model, q).shoulder_m > 0.1 * UR_MODELS[model].reach_m
    return q[far][:n]


def test_home_pose_of_the_ur5e_is_the_published_one() -> None:
    # all joints at 0: the arm stretched along -x; x = a2 + a3, y = -(d4 + d6), z = d1 - d5
    pose = forward("UR5e", np.zeros(6))
    np.testing.assert_allclose(pose[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-9)
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("model", sorted(UR_MODELS))
def test_inverse_of_forward_is_the_identity(model: str) -> None:
    rng = np.random.default_rng(3)
    q_true = _random_regular_q(rng, 40, model)
    poses = forward(model, q_true)
    seed = q_true + rng.normal(0.0, 0.05, size=q_true.shape)
    q = inverse(model, poses, seed)
    np.testing.assert_allclose(forward(model, q), poses, atol=1e-8)
    # the branch of the seed: the same joints, not another of the eight solutions
    np.testing.assert_allclose(q, q_true, atol=1e-6)


def test_batch_equals_loop() -> None:
    rng = np.random.default_rng(5)
    q = _random_regular_q(rng, 7)
    batch = forward("UR10e", q)
    for i in range(len(q)):
        np.testing.assert_array_equal(forward("UR10e", q[i]), batch[i])
    jac = jacobian("UR10e", q)
    for i in range(len(q)):
        np.testing.assert_allclose(jacobian("UR10e", q[i]), jac[i], atol=1e-15)


@pytest.mark.parametrize("model", ["UR3", "UR5e", "UR16e"])
def test_jacobian_matches_finite_differences(model: str) -> None:
    rng = np.random.default_rng(11)
    h = 1e-6
    for q in _random_regular_q(rng, 5, model):
        jac = jacobian(model, q)
        base = forward(model, q)
        for k in range(6):
            dq = np.zeros(6)
            dq[k] = h
            plus, minus = forward(model, q + dq), forward(model, q - dq)
            v = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
            # omega from the rotation change, in the base frame: R(q+h) R(q)^T = exp([omega h])
            omega = Rotation.from_matrix(plus[:3, :3] @ minus[:3, :3].T).as_rotvec() / (2 * h)
            np.testing.assert_allclose(jac[:3, k], v, atol=1e-7)
            np.testing.assert_allclose(jac[3:, k], omega, atol=1e-7)
        assert np.isfinite(base).all()


def test_singularity_distances_vanish_at_the_singularities() -> None:
    q = np.array([0.3, -1.2, 1.4, -1.0, 1.2, 0.5])
    regular = singularity_distances("UR5e", q)
    assert regular.wrist > 0.5 and regular.elbow > 0.5 and regular.shoulder_m > 0.05
    wrist = q.copy()
    wrist[4] = 0.0
    elbow = q.copy()
    elbow[2] = 0.0
    assert singularity_distances("UR5e", wrist).wrist == pytest.approx(0.0, abs=1e-12)
    assert singularity_distances("UR5e", elbow).elbow == pytest.approx(0.0, abs=1e-12)
    assert manipulability("UR5e", wrist) < 1e-9 < manipulability("UR5e", q)
    assert manipulability("UR5e", elbow) < 1e-9


def test_inverse_along_a_trajectory_stays_on_one_branch() -> None:
    q0 = np.array([0.2, -1.3, 1.5, -1.8, -1.5, 0.1])
    t = np.linspace(0.0, 4.0, 801)
    q_path = q0 + 0.2 * np.sin(np.outer(t, [1.0, 0.7, 1.3, 0.9, 1.1, 1.7]))
    poses = forward("UR5e", q_path)
    q = inverse_along("UR5e", poses, q0)
    np.testing.assert_allclose(q, q_path, atol=1e-7)


def test_an_unreachable_pose_is_one_clear_error() -> None:
    pose = np.eye(4)
    pose[:3, 3] = [3.0, 0.0, 0.5]  # 3 m away: beyond a UR5e's 0.85 m reach
    with pytest.raises(UnreachablePoseError, match="UR5e"):
        inverse("UR5e", pose, np.array([0.0, -1.5, 1.5, -1.5, -1.5, 0.0]))
    with pytest.raises(HandEyeError, match="unknown UR model"):
        forward("UR7", np.zeros(6))
    with pytest.raises(HandEyeError, match="shape"):
        forward("UR5e", np.zeros(5))


def test_the_inverses_rotation_error_is_the_rotation_vector_also_near_half_a_turn() -> None:
    from common.ur_kinematics import _rotvec_from_matrix

    rng = np.random.default_rng(4)
    rot = Rotation.random(2000, random_state=5)
    axes = rng.normal(size=(4, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    edge = Rotation.from_rotvec(axes * np.array([0.0, 1e-9, np.pi - 1e-7, np.pi])[:, None])
    for r in (rot, edge):
        got = Rotation.from_rotvec(_rotvec_from_matrix(r.as_matrix()))
        assert np.max((got.inv() * r).magnitude()) < 1e-12
    np.testing.assert_allclose(_rotvec_from_matrix(rot.as_matrix()), rot.as_rotvec(), atol=1e-12)
