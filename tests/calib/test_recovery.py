"""Screw-constrained recovery (step 4, eqs. 7-12) against linear interpolation on the simulated world."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calib import se3
from calib.errors import PoseDataError
from calib.recovery import interpolate_linear, recover_screw_consistent
from calib.simulation import World, perturb_poses

SLOW_HZ = 30.0
FAST_HZ = 500.0


def _case(world: World, duration_s: float = 10.0) -> dict[str, np.ndarray]:
    slow_t = np.arange(0.0, duration_s, 1.0 / SLOW_HZ)
    query_t = np.arange(0.3, duration_s - 0.3, 1.0 / FAST_HZ)
    return {
        "slow_t": slow_t,
        "query_t": query_t,
        "eye_slow": world.target_T_eye(slow_t),
        "hand_slow": world.base_T_hand(slow_t),
        "eye_query": world.target_T_eye(query_t),
        "hand_query": world.base_T_hand(query_t),
    }


def _rms(rec_poses: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    rot = float(np.sqrt(np.mean(se3.rotation_error_rad(rec_poses, truth) ** 2)))
    trans = float(np.sqrt(np.mean(se3.translation_error(rec_poses, truth) ** 2)))
    return rot, trans


def test_noise_free_screw_recovery_beats_linear_interpolation() -> None:
    """The paper's Fig. 4 point: with exact slow samples the screw constraints recover the in-between poses."""
    c = _case(World())
    lin = interpolate_linear(c["slow_t"], c["eye_slow"], c["query_t"])
    rec = recover_screw_consistent(c["slow_t"], c["eye_slow"], c["hand_slow"], c["query_t"], c["hand_query"])
    assert rec.valid.all() and lin.valid.all()
    lin_rot, lin_t = _rms(lin.poses, c["eye_query"])
    rec_rot, rec_t = _rms(rec.poses, c["eye_query"])
    # measured: linear 4.5e-5 rad / 2.0e-5 m, screw 6e-6 rad / 9.5e-6 m
    assert rec_rot < 0.3 * lin_rot, f"screw {rec_rot:.3g} rad vs linear {lin_rot:.3g} rad"
    assert rec_t < 0.7 * lin_t, f"screw {rec_t:.3g} m vs linear {lin_t:.3g} m"
    # the recovered motions satisfy the screw constraints they were built from
    assert np.max(rec.rotation_rms) < 1e-6


def test_recovery_of_the_hand_when_the_hand_is_the_slow_stream() -> None:
    c = _case(World.random(np.random.default_rng(4)))
    lin = interpolate_linear(c["slow_t"], c["hand_slow"], c["query_t"])
    rec = recover_screw_consistent(c["slow_t"], c["hand_slow"], c["eye_slow"], c["query_t"], c["eye_query"])
    lin_rot, lin_t = _rms(lin.poses, c["hand_query"])
    rec_rot, rec_t = _rms(rec.poses, c["hand_query"])
    assert rec_rot < 0.5 * lin_rot, f"screw {rec_rot:.3g} rad vs linear {lin_rot:.3g} rad"
    assert rec_t < lin_t, f"screw {rec_t:.3g} m vs linear {lin_t:.3g} m"


def test_with_eq17_noise_screw_recovery_stays_near_linear() -> None:
    """Honest bound under noise: measured rotation ~0.8x linear, translation ~1.5x linear (0.2 deg, 0.5 mm)."""
    rng = np.random.default_rng(7)
    c = _case(World())
    noisy = perturb_poses(c["eye_slow"], np.deg2rad(0.2), 0.0005, rng)
    lin = interpolate_linear(c["slow_t"], noisy, c["query_t"])
    rec = recover_screw_consistent(c["slow_t"], noisy, c["hand_slow"], c["query_t"], c["hand_query"])
    lin_rot, lin_t = _rms(lin.poses, c["eye_query"])
    rec_rot, rec_t = _rms(rec.poses, c["eye_query"])
    assert rec_rot < 1.0 * lin_rot, f"screw {rec_rot:.3g} rad vs linear {lin_rot:.3g} rad"
    assert rec_t < 2.0 * lin_t, f"screw {rec_t:.3g} m vs linear {lin_t:.3g} m"


def test_queries_on_slow_samples_return_the_samples() -> None:
    c = _case(World(), duration_s=3.0)
    q = c["slow_t"][5:-5]
    rec = recover_screw_consistent(c["slow_t"], c["eye_slow"], c["hand_slow"], q, c["hand_slow"][5:-5])
    assert np.max(se3.rotation_error_rad(rec.poses, c["eye_slow"][5:-5])) < 1e-9
    assert np.max(se3.translation_error(rec.poses, c["eye_slow"][5:-5])) < 1e-9


def test_validity_outside_coverage_and_across_gaps() -> None:
    world = World()
    slow_t = np.concatenate([np.arange(0.0, 1.0, 1 / 30), np.arange(2.0, 3.0, 1 / 30)])
    query_t = np.array([-0.1, 0.5, 1.5, 2.5, 3.5])
    rec = recover_screw_consistent(
        slow_t, world.target_T_eye(slow_t), world.base_T_hand(slow_t), query_t, world.base_T_hand(query_t)
    )
    np.testing.assert_array_equal(rec.valid, [False, True, False, True, False])
    lin = interpolate_linear(slow_t, world.target_T_eye(slow_t), query_t, gap_s=2.0)
    np.testing.assert_array_equal(lin.valid, [False, True, True, True, False])
    assert rec.method == "screw" and lin.method == "linear"


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), neighbours=st.integers(1, 4))
def test_batch_equals_loop(seed: int, neighbours: int) -> None:
    rng = np.random.default_rng(seed)
    world = World.random(rng)
    slow_t = np.arange(0.0, 2.0, 1 / 30)
    query_t = np.sort(rng.uniform(0.0, slow_t[-1], 6))
    args = (slow_t, world.target_T_eye(slow_t), world.base_T_hand(slow_t))
    fast_q = world.base_T_hand(query_t)
    batch = recover_screw_consistent(*args, query_t, fast_q, neighbours=neighbours, prior_weight=1e-3)
    for k in range(len(query_t)):
        one = recover_screw_consistent(
            *args, query_t[k : k + 1], fast_q[k : k + 1], neighbours=neighbours, prior_weight=1e-3
        )
        np.testing.assert_allclose(one.poses[0], batch.poses[k], atol=1e-12)


def test_invalid_input_is_rejected() -> None:
    t = np.arange(5.0)
    poses = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(PoseDataError, match="increase strictly"):
        interpolate_linear(t[::-1], poses, t)
    with pytest.raises(PoseDataError, match="fast_at_query"):
        recover_screw_consistent(t, poses, poses, t, poses[:3])
    bad = poses.copy()
    bad[2, 0, 3] = np.nan
    with pytest.raises(PoseDataError, match="non-finite"):
        recover_screw_consistent(t, bad, poses, t, poses)
    with pytest.raises(ValueError, match="prior_weight"):
        recover_screw_consistent(t, poses, poses, t, poses, prior_weight=-1.0)
