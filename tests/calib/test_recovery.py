"""Screw-constrained recovery (step 4, eqs. (8)-(12)) against linear interpolation on the simulated world."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calib import se3
from calib.errors import PoseDataError
from calib.handeye import solve_handeye_screw
from calib.pairs import select_motion_pairs
from calib.recovery import interpolate_linear, recover_screw_consistent, synchronised_instants
from calib.simulation import World, perturb_poses, simulate_streams
from tests.calib.strategies import perturbations, sorted_times, worlds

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


def _max_errors(poses: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.max(se3.rotation_error_rad(poses, truth))), float(np.max(se3.translation_error(poses, truth)))


@pytest.mark.parametrize("slow", ["eye", "hand"])
def test_noise_free_recovery_is_exact(slow: str) -> None:
    """Noise-free, on the world's motion (many screw axes, not a constant twist), eqs. (10)-(12) hold only at
    the true pose: the recovery reaches it to 1e-8 where linear interpolation errs by its bias."""
    c = _case(World.random(np.random.default_rng(4)))
    fast = "hand" if slow == "eye" else "eye"
    rec = recover_screw_consistent(c["slow_t"], c[f"{slow}_slow"], c[f"{fast}_slow"], c["query_t"], c[f"{fast}_query"])
    lin = interpolate_linear(c["slow_t"], c[f"{slow}_slow"], c["query_t"])
    assert rec.valid.all() and rec.method == "screw" and rec.sync_instants == len(c["slow_t"])
    rot, trans = _max_errors(rec.poses, c[f"{slow}_query"])
    assert rot < 1e-8 and trans < 1e-8, (rot, trans)
    lin_rot, lin_trans = _max_errors(lin.poses, c[f"{slow}_query"])
    assert lin_rot > 1e-5 and lin_trans > 1e-6, (lin_rot, lin_trans)  # the case is not trivial for linear
    assert np.max(rec.rotation_rms) < 1e-10 and np.max(rec.translation_rms_m) < 1e-10


def test_recovery_at_coincident_instants_is_the_measured_pose() -> None:
    """Where the slow stream has a sample, the recovery returns it, noise and all."""
    rng = np.random.default_rng(5)
    c = _case(World(), duration_s=4.0)
    noisy = perturb_poses(c["eye_slow"], np.deg2rad(0.5), 5e-4, rng)
    query_t = np.sort(np.concatenate([c["slow_t"][10:-10:3], c["query_t"][::7]]))
    fast_q = World().base_T_hand(query_t)
    rec = recover_screw_consistent(c["slow_t"], noisy, c["hand_slow"], query_t, fast_q)
    on = np.isin(query_t, c["slow_t"])
    assert np.count_nonzero(on) >= 10 and rec.valid[on].all()
    np.testing.assert_array_equal(rec.poses[on], noisy[np.searchsorted(c["slow_t"], query_t[on])])
    assert np.max(se3.rotation_error_rad(rec.poses[~on], fast_q[~on])) > 0  # the others are solved


def test_synchronised_instants_are_the_coincident_samples_on_a_common_grid() -> None:
    """The paper's grid: robot every 4th, camera every 3rd sample of 100 Hz; a third of the robot's samples
    coincide with a camera sample, and those are used as measured; free-running clocks fall back to
    interpolating the fast stream at every slow sample."""
    world = World()
    base = np.arange(0, 3000) / 100.0
    slow_t, fast_t = base[::4], base[::3]
    fast = world.target_T_eye(fast_t)
    sync = synchronised_instants(fast_t, fast, slow_t)
    assert sync.measured and np.count_nonzero(sync.use) == len(base[::12])
    np.testing.assert_array_equal(sync.use, sync.coincident)
    k = np.searchsorted(fast_t, slow_t[sync.use])
    np.testing.assert_array_equal(sync.fast_at_slow[sync.use], fast[k])
    jittered = slow_t + 0.0031  # never within 1 % of the 30 ms camera interval of a camera sample
    free = synchronised_instants(fast_t, fast, jittered)
    assert not free.measured and free.use[1:-1].all() and not free.coincident.any()


def test_fast_motion_screw_recovery_gives_a_better_x_than_linear() -> None:
    """The paper's claim where it applies: 10x the world's speed (interpolation bias comparable to the noise),
    0.1 deg / 0.1 mm on both streams, the paper's rates, the true time base. Measured 0.2 mm against 5 mm."""
    rng = np.random.default_rng(11)
    world = World.random(rng).with_speed(10.0)
    noise = (float(np.deg2rad(0.1)), 1e-4)
    hand, eye, truth = simulate_streams(
        world, rng, hand_rate_hz=25.0, eye_rate_hz=100 / 3, duration_s=30.0, hand_noise=noise, eye_noise=noise
    )
    th, te = hand.t_s(world.epoch_ns), eye.t_s(world.epoch_ns)
    query = (te > th[0] + 0.5) & (te < th[-1] - 0.5)
    sync = synchronised_instants(te, eye.poses, th)
    assert sync.measured
    screw = recover_screw_consistent(
        th, hand.poses, sync.fast_at_slow, te[query], eye.poses[query], synchronised=sync.use,
        coincidence_s=sync.tolerance_s,
    )  # fmt: skip
    linear = interpolate_linear(th, hand.poses, te[query])
    errors = []
    for rec in (screw, linear):
        ok = rec.valid
        pairs = select_motion_pairs(rec.poses[ok], eye.poses[query][ok], te[query][ok])
        x = solve_handeye_screw(pairs, interpolated="hand").hand_T_eye
        errors.append(float(se3.translation_error(x, truth.hand_T_eye)))
    assert errors[0] < 0.25 * errors[1], errors


def test_a_constant_twist_leaves_the_pose_undetermined() -> None:
    """One screw axis: the translation across it is not constrained by any synchronised instant (for every
    method); the recovery says so (invalid) instead of returning its starting guess as if solved."""
    twist = np.array([0.01, -0.02, 0.03, 0.3, 0.1, -0.2])
    slow_t = np.arange(0.0, 5.0, 1 / 30)
    query_t = np.arange(0.5, 4.5, 1 / 200)
    x = se3.matrix_from_pos_rotvec([0.03, 0.01, 0.08], [0.2, -0.4, 1.1])
    eye = se3.exp(slow_t[:, None] * twist)
    rec = recover_screw_consistent(
        slow_t, eye, eye @ se3.inv(x), query_t, se3.exp(query_t[:, None] * twist) @ se3.inv(x)
    )
    on_sample = np.min(np.abs(query_t[:, None] - slow_t[None, :]), axis=1) < 1e-9
    assert np.count_nonzero(~on_sample) > 500 and not rec.valid[~on_sample].any()
    assert rec.valid[on_sample].all()  # the measured samples themselves are known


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
@given(
    world=worlds(),
    query_t=sorted_times(6, 0.0, 59 / 30),
    noise=perturbations(60, np.deg2rad(0.35), 3.5e-4),
    window=st.sampled_from([None, 0.5, 1.0]),
)
def test_batch_equals_loop(world: World, query_t: np.ndarray, noise: np.ndarray, window: float | None) -> None:
    """Noise uniform within 0.35 deg / 0.35 mm per axis on the slow stream (0.2 deg / 0.2 mm rms per axis)."""
    slow_t = np.arange(0.0, 2.0, 1 / 30)
    eye = world.target_T_eye(slow_t) @ noise
    args = (slow_t, eye, world.base_T_hand(slow_t))
    fast_q = world.base_T_hand(query_t)
    batch = recover_screw_consistent(*args, query_t, fast_q, window_s=window)
    assert batch.converged is not None
    for k in range(len(query_t)):
        one = recover_screw_consistent(*args, query_t[k : k + 1], fast_q[k : k + 1], window_s=window)
        assert one.valid[0] == batch.valid[k]
        assert one.converged is not None
        if batch.converged[k] and one.converged[0]:
            # Equal up to floating point: a batch sums its instants in other matrix shapes (other rounding), which
            # can end a query's iterations one step earlier or later. Where its translation is weakly determined
            # (a query within the first frame interval: its relative motions to the synchronised instants are
            # small) Gauss-Newton converges slowly, and a last step below the stopping rule's 1e-10 leaves the
            # iterate up to 3.5e-8 m from its limit (measured: queries at 0.022 and 0.031 s, in one of the
            # suite's memory layouts; the same runs alone agree to 3e-10), or leaves one of the two still moving
            # at the iteration cap (not compared: `converged` says so; test_unconverged_queries_are_flagged).
            # Queries mixed up by the batch would differ by the noise's 3.5e-4.
            np.testing.assert_allclose(one.poses[0], batch.poses[k], atol=1e-7)


def test_unconverged_queries_are_flagged() -> None:
    """Iterations too few to converge leave `converged` False, and the pose then depends on the cap."""
    world = World()
    slow_t = np.arange(0.0, 2.0, 1 / 30)
    query_t = np.array([0.51, 1.02])
    args = (slow_t, world.target_T_eye(slow_t), world.base_T_hand(slow_t), query_t, world.base_T_hand(query_t))
    one_step = recover_screw_consistent(*args, iterations=1)
    full = recover_screw_consistent(*args)
    assert one_step.converged is not None and not one_step.converged.any()
    assert full.converged is not None and full.converged.all()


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
    with pytest.raises(PoseDataError, match="synchronised"):
        recover_screw_consistent(t, poses, poses, t, poses, synchronised=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="window_s"):
        recover_screw_consistent(t, poses, poses, t, poses, window_s=0.0)
    with pytest.raises(PoseDataError, match="increase strictly"):
        synchronised_instants(t[::-1], poses, t)


@pytest.mark.parametrize("slow", ["eye", "hand"])
def test_moments_give_the_sums_over_every_instant(slow: str) -> None:
    """Without a window the recovery sums eqs. (10)-(12) through moments of the slow dual quaternions; a window
    wider than the recording sums the same equations instant by instant. Both reach the same poses, residuals and
    verdicts on noisy data."""
    rng = np.random.default_rng(11)
    c = _case(World.random(np.random.default_rng(8)), duration_s=6.0)
    fast = "hand" if slow == "eye" else "eye"
    noisy = perturb_poses(c[f"{slow}_slow"], np.deg2rad(0.2), 3e-4, rng)
    args = (c["slow_t"], noisy, c[f"{fast}_slow"], c["query_t"][::5], c[f"{fast}_query"][::5])
    moments = recover_screw_consistent(*args)
    direct = recover_screw_consistent(*args, window_s=100.0)
    np.testing.assert_array_equal(moments.valid, direct.valid)
    assert moments.converged is not None and direct.converged is not None
    np.testing.assert_array_equal(moments.converged, direct.converged)
    np.testing.assert_allclose(moments.poses, direct.poses, atol=1e-10)
    assert moments.rotation_rms is not None and direct.rotation_rms is not None
    np.testing.assert_allclose(moments.rotation_rms, direct.rotation_rms, rtol=1e-6, atol=1e-12)
    assert moments.translation_rms_m is not None and direct.translation_rms_m is not None
    np.testing.assert_allclose(moments.translation_rms_m, direct.translation_rms_m, rtol=1e-6, atol=1e-12)


def test_the_residual_rms_is_computed_when_read_and_survives_pickling() -> None:
    """The moment-based recovery computes its residual RMS only when read; a pickled result gives the same."""
    c = _case(World.random(np.random.default_rng(8)), duration_s=6.0)
    noisy = perturb_poses(c["eye_slow"], np.deg2rad(0.2), 3e-4, np.random.default_rng(3))
    rec = recover_screw_consistent(c["slow_t"], noisy, c["hand_slow"], c["query_t"][::5], c["hand_query"][::5])
    copy = pickle.loads(pickle.dumps(rec))
    assert rec.rotation_rms is not None and rec.translation_rms_m is not None
    assert copy.rotation_rms is not None and copy.translation_rms_m is not None
    assert np.median(rec.rotation_rms[rec.valid]) > 0 and np.median(rec.translation_rms_m[rec.valid]) > 0
    np.testing.assert_array_equal(copy.rotation_rms, rec.rotation_rms)
    np.testing.assert_array_equal(copy.translation_rms_m, rec.translation_rms_m)
