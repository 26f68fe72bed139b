"""Classic OpenCV solvers (step 8) behind one interface."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.classic import CLASSIC_METHODS, select_diverse_poses, solve_classic
from calib.errors import InsufficientMotionError
from calib.simulation import World, perturb_poses


def _streams(world: World, duration_s: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration_s, 1.0 / 30.0)
    return world.base_T_hand(t), world.target_T_eye(t)


@pytest.mark.parametrize("method", CLASSIC_METHODS)
def test_noise_free_recovers_x_and_target(method: str) -> None:
    world = World.random(np.random.default_rng(21))
    hands, eyes = _streams(world)
    sol = solve_classic(hands, eyes, method, max_poses=40)
    assert sol.method == method and len(sol.used_indices) == 40
    assert se3.rotation_error_rad(sol.hand_T_eye, world.X) < 1e-8
    assert se3.translation_error(sol.hand_T_eye, world.X) < 1e-8
    assert se3.rotation_error_rad(sol.base_T_target, world.target_pose) < 1e-8
    assert se3.translation_error(sol.base_T_target, world.target_pose) < 1e-8


@pytest.mark.parametrize("method", CLASSIC_METHODS)
def test_pose_noise_gives_a_close_answer(method: str) -> None:
    """0.2 deg / 0.5 mm of eq. (17) noise on the eye poses, 80 diverse poses: errors of a few sigma / sqrt(80) expected.

    Andreff and Li solve rotation and translation in one unweighted linear system, where rotation noise
    leaks into the translation (measured ~13 mm here against < 2 mm for the others): looser bound for them.
    """
    rng = np.random.default_rng(5)
    world = World.random(rng)
    hands, eyes = _streams(world)
    eyes = perturb_poses(eyes, np.deg2rad(0.2), 0.0005, rng)
    sol = solve_classic(hands, eyes, method)
    assert se3.rotation_error_rad(sol.hand_T_eye, world.X) < np.deg2rad(0.2)
    assert se3.translation_error(sol.hand_T_eye, world.X) < (0.03 if method in ("andreff", "li") else 0.003)


def test_diverse_subset_is_deterministic_sorted_and_spread() -> None:
    hands, _ = _streams(World(), duration_s=60.0)
    idx = select_diverse_poses(hands, 50)
    np.testing.assert_array_equal(idx, select_diverse_poses(hands, 50))
    assert len(idx) == 50 and np.all(np.diff(idx) > 0)

    # farther apart than a regular subsample in time, in the worst case
    def min_gap(sel: np.ndarray) -> float:
        r = hands[sel]
        ang = se3.rotation_error_rad(r[:, None], r[None, :])
        return float(np.min(ang[~np.eye(len(sel), dtype=bool)]))

    regular = np.linspace(0, len(hands) - 1, 50).astype(int)
    assert min_gap(idx) > min_gap(regular)
    np.testing.assert_array_equal(select_diverse_poses(hands[:10], 50), np.arange(10))


def test_bad_requests() -> None:
    hands, eyes = _streams(World(), duration_s=1.0)
    with pytest.raises(ValueError, match="unknown classic method"):
        solve_classic(hands, eyes, "magic")
    with pytest.raises(InsufficientMotionError, match="at least 3"):
        solve_classic(hands[:2], eyes[:2], "tsai")
