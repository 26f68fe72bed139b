"""Motion-pair selection (step 6): spans, minimum rotation, rejection of screw-inconsistent pairs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import se3
from calib.errors import InsufficientMotionError, PoseDataError
from calib.handeye import solve_handeye_screw
from calib.pairs import select_motion_pairs
from calib.simulation import World, perturb_poses


def _streams(world: World, duration_s: float = 30.0, rate_hz: float = 30.0) -> tuple[np.ndarray, ...]:
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    return t, world.base_T_hand(t), world.target_T_eye(t)


def test_pairs_satisfy_the_hand_eye_equation_and_counts_add_up() -> None:
    world = World.random(np.random.default_rng(0))
    t, hands, eyes = _streams(world)
    spans = (0.2, 0.5, 1.0, 2.0, 4.0)
    pairs = select_motion_pairs(hands, eyes, t, spans_s=spans)
    s = pairs.stats
    assert s is not None
    assert s.candidates == s.below_min_rotation + s.rejected_inconsistent + s.dropped_for_cap + s.kept
    assert s.kept == len(pairs) and s.rejected_inconsistent == 0
    assert sum(n for _, n in s.per_span) == len(pairs)
    assert set(np.unique(pairs.span_s)) <= set(spans)
    np.testing.assert_allclose(t[pairs.j] - t[pairs.i], pairs.span_s, rtol=0.25)
    x = world.X
    np.testing.assert_allclose(pairs.A @ x, x @ pairs.B, atol=1e-12)
    theta_a, _, _ = se3.screw_parameters(pairs.A)
    theta_b, _, _ = se3.screw_parameters(pairs.B)
    assert np.min(np.minimum(theta_a, theta_b)) >= np.deg2rad(2.0)
    assert "pairs:" in s.summary() and "below 2 deg" in s.summary()


def test_small_rotations_are_dropped_and_counted() -> None:
    world = World()
    t, hands, eyes = _streams(world, duration_s=20.0)
    pairs = select_motion_pairs(hands, eyes, t, spans_s=(0.1, 1.0), min_rotation_rad=np.deg2rad(5.0))
    assert pairs.stats is not None
    theta, _, _ = se3.screw_parameters(se3.relative(hands[pairs.i], hands[pairs.j]))
    n_small = int(np.count_nonzero(theta < np.deg2rad(5.0)))
    assert n_small == 0
    # every 0.1 s pair of this slow (< 1 rad/s) motion rotates less than 5 deg
    assert pairs.stats.below_min_rotation >= len(t) - 5
    assert dict(pairs.stats.per_span)[0.1] == 0


def test_corrupted_poses_are_rejected_and_x_is_still_right() -> None:
    rng = np.random.default_rng(2)
    world = World.random(rng)
    t, hands, eyes = _streams(world)
    eyes = perturb_poses(eyes, np.deg2rad(0.05), 0.0001, rng)
    bad = rng.choice(len(t), 15, replace=False)
    eyes[bad] = eyes[bad] @ se3.matrix_from_pos_rotvec(
        rng.uniform(-0.05, 0.05, (15, 3)), Rotation.random(15, rng=rng).as_rotvec() * 0.3
    )
    pairs = select_motion_pairs(hands, eyes, t)
    assert pairs.stats is not None
    touched = np.isin(pairs.i, bad) | np.isin(pairs.j, bad)
    assert np.count_nonzero(touched) <= 0.02 * pairs.stats.rejected_inconsistent
    assert pairs.stats.rejected_inconsistent >= 100  # 15 poses x 5 spans x 2 ends, minus small rotations
    sol = solve_handeye_screw(pairs)
    assert se3.rotation_error_rad(sol.hand_T_eye, world.X) < 3e-4
    assert se3.translation_error(sol.hand_T_eye, world.X) < 3e-4


def test_cap_is_deterministic_and_spread_over_spans() -> None:
    world = World()
    t, hands, eyes = _streams(world, duration_s=30.0)
    a = select_motion_pairs(hands, eyes, t, max_pairs=500)
    b = select_motion_pairs(hands, eyes, t, max_pairs=500)
    assert len(a) == 500 and a.stats is not None and a.stats.dropped_for_cap > 0
    np.testing.assert_array_equal(a.i, b.i)
    counts = [n for _, n in a.stats.per_span]
    assert max(counts) - min(counts) <= 1


def test_insufficient_motion_messages_carry_numbers() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    still = np.tile(np.eye(4), (len(t), 1, 1))
    with pytest.raises(InsufficientMotionError, match=r"only 0 of \d+ motion pairs rotate more than 2 deg \(need 10\)"):
        select_motion_pairs(still, still, t)
    with pytest.raises(InsufficientMotionError, match="shorter than every span"):
        select_motion_pairs(still[:3], still[:3], t[:3], spans_s=(5.0,))
    with pytest.raises(PoseDataError):
        select_motion_pairs(still, still[:-1], t)
