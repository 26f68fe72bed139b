"""The simulated world: closed kinematic loop, time-offset convention, eq. (17) noise."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.simulation import World, perturb_poses, simulate_streams


@pytest.mark.parametrize("motion", ["orbit", "planar", "single-axis"])
def test_loop_closes(motion: str) -> None:
    w = World.random(np.random.default_rng(0), motion=motion)
    t = np.linspace(0, 30, 50)
    lhs = w.base_T_hand(t) @ w.X
    rhs = w.target_pose @ w.target_T_eye(t)
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_world_round_trips_through_params() -> None:
    w = World.random(np.random.default_rng(1))
    w2 = World.from_params(w.to_params())
    np.testing.assert_allclose(w2.target_T_eye([1.0, 2.0]), w.target_T_eye([1.0, 2.0]))


def test_offset_convention() -> None:
    w = World()
    _, eye, truth = simulate_streams(
        w, np.random.default_rng(2), duration_s=5, time_offset_s=0.25, eye_noise=(0.0, 0.0)
    )
    # eye sample stamped s was taken at hand time s + offset: the loop closes there.
    s = eye.t_s(w.epoch_ns)[10]
    np.testing.assert_allclose(eye.poses[10], w.target_T_eye([s + 0.25])[0], atol=1e-6)
    assert truth.time_offset_s == 0.25


def test_pose_noise_statistics() -> None:
    """perturb_poses draws the noise of eq. (17): the rotation and translation spread it was given."""
    rng = np.random.default_rng(4)
    base = np.repeat(np.eye(4)[None], 20000, axis=0)
    noisy = perturb_poses(base, np.deg2rad(0.5), 0.001, rng)
    rv = se3.rotvec_from_matrix(noisy[:, :3, :3])
    np.testing.assert_allclose(rv.std(axis=0), np.deg2rad(0.5), rtol=0.03)
    np.testing.assert_allclose(noisy[:, :3, 3].std(axis=0), 0.001, rtol=0.03)


def test_camera_keeps_the_target_in_front() -> None:
    w = World()
    eye_T_target = se3.inv(w.target_T_eye(np.linspace(0, 120, 600)))
    centre = eye_T_target[:, :3, :3] @ np.asarray(w.target_center) + eye_T_target[:, :3, 3]
    assert np.all(centre[:, 2] > 0.3)  # in front of the camera
    assert np.all(np.hypot(centre[:, 0], centre[:, 1]) / centre[:, 2] < 0.2)  # near the optical axis


def test_degenerate_motions_rotate_about_one_axis_direction() -> None:
    for motion in ("planar", "single-axis"):
        w = World.random(np.random.default_rng(3), motion=motion)
        h = w.base_T_hand(np.linspace(0, 30, 300))
        rv = se3.rotvec_from_matrix(np.swapaxes(h[:-1, :3, :3], 1, 2) @ h[1:, :3, :3])
        eig = np.abs(np.linalg.eigvalsh(rv.T @ rv))
        assert eig[-1] > 0.1 and max(eig[0], eig[1]) < 1e-12 * eig[-1], motion  # one axis in the hand frame
    # Planar: the hand translates in the horizontal plane only; the single joint: on a circle about its line.
    planar = World(motion="planar").base_T_hand(np.linspace(0, 30, 300))
    assert np.ptp(planar[:, 2, 3]) < 1e-12 and np.ptp(planar[:, 0, 3]) > 0.2
    with pytest.raises(ValueError, match="motion"):
        World(motion="zigzag")
    assert World.from_params(World(motion="planar").to_params()).motion == "planar"
