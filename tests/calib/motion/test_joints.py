"""The planner's joints: a seeded vectorised solve gives the continuation's joints, and falls back to it."""

from __future__ import annotations

import numpy as np

from calib.motion.joints import joints_along, joints_through_scales, seed_between
from common.ur_kinematics import forward, inverse_along

Q0 = np.array([0.2, -1.3, 1.5, -1.8, -1.5, 0.1])
SPEEDS = np.array([1.0, 0.7, 1.3, 0.9, 1.1, 1.7])


def _path(scale: float, t: np.ndarray) -> np.ndarray:
    return Q0 + scale * 0.3 * np.sin(np.outer(t, SPEEDS))


def test_a_scaled_motion_seeded_between_solved_scales_is_the_continuations() -> None:
    t = np.linspace(0.0, 6.0, 301)
    solved = {0.0: np.broadcast_to(Q0, (len(t), 6)), 1.0: inverse_along("UR5e", forward("UR5e", _path(1.0, t)), Q0)}
    poses = forward("UR5e", _path(0.37, t))
    seed = seed_between(solved, 0.37)
    assert seed is not None
    q = joints_along("UR5e", poses, Q0, seed)
    np.testing.assert_allclose(q, _path(0.37, t), atol=1e-7)
    np.testing.assert_allclose(q, inverse_along("UR5e", poses, Q0), atol=1e-7)


def test_a_seed_on_another_branch_falls_back_to_the_continuation() -> None:
    t = np.linspace(0.0, 6.0, 301)
    poses = forward("UR5e", _path(1.0, t))
    other = _path(1.0, t)
    other[:, 5] += 2 * np.pi  # the same poses, a turn of the last joint away from the start's branch
    q = joints_along("UR5e", poses, Q0, other)
    np.testing.assert_allclose(q, _path(1.0, t), atol=1e-7)


def test_seeds_between_solved_scales_or_beyond_the_last_two() -> None:
    assert seed_between({0.0: np.zeros((3, 6))}, 0.5) is None
    assert seed_between({}, 0.5) is None
    beyond = seed_between({0.0: np.zeros((3, 6)), 0.25: np.ones((3, 6))}, 0.5)
    assert beyond is not None
    np.testing.assert_allclose(beyond, 2.0)
    mid = seed_between({0.0: np.zeros((3, 6)), 0.5: np.ones((3, 6))}, 0.25)
    assert mid is not None
    np.testing.assert_allclose(mid, 0.5)


def test_the_unscaled_motion_is_reached_through_growing_scales() -> None:
    t = np.linspace(0.0, 6.0, 301)
    solved = joints_through_scales("UR5e", lambda f: forward("UR5e", _path(f, t)), Q0, (0.25, 0.5, 0.75, 1.0))
    assert sorted(solved) == [0.0, 0.25, 0.5, 0.75, 1.0]
    np.testing.assert_allclose(solved[1.0], _path(1.0, t), atol=1e-7)


def test_scales_beyond_the_reach_stop_the_homotopy() -> None:
    t = np.linspace(0.0, 6.0, 301)

    def flanges(f: float) -> np.ndarray:
        poses = forward("UR5e", _path(min(f, 0.5), t))
        if f > 0.5:  # out of a UR5e's reach: 3 m from the base
            poses[150:, :3, 3] = [3.0, 0.0, 0.5]
        return poses

    solved = joints_through_scales("UR5e", flanges, Q0, (0.25, 0.5, 0.75, 1.0))
    assert sorted(solved) == [0.0, 0.25, 0.5]
