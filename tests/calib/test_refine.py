"""Joint refinement of X, base_T_target, time offset (and drift) on simulated ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.errors import InsufficientMotionError, NotConvergedError
from calib.refine import refine_jointly
from calib.simulation import World, simulate_streams
from calib.streams import PoseStream

PERTURB_X = np.array([0.004, -0.003, 0.005, 0.01, -0.015, 0.012])
PERTURB_Y = np.array([0.01, 0.008, -0.01, 0.01, 0.012, -0.005])


def _start(truth, dt: float = 0.004):  # type: ignore[no-untyped-def]
    return truth.hand_T_eye @ se3.exp(PERTURB_X), truth.base_T_target @ se3.exp(PERTURB_Y), truth.time_offset_s + dt


def test_recovers_offset_and_x_with_honest_uncertainty() -> None:
    hand, eye, truth = simulate_streams(
        World.random(np.random.default_rng(10)), np.random.default_rng(11), duration_s=30,
        time_offset_s=-0.4213, eye_jitter_s=0.0005,
    )  # fmt: skip
    r = refine_jointly(hand, eye, *_start(truth))
    err_offset = abs(r.time_offset_s - truth.time_offset_s)
    err_rot = se3.rotation_error_rad(r.hand_T_eye, truth.hand_T_eye)
    err_t = se3.translation_error(r.hand_T_eye, truth.hand_T_eye)
    assert err_offset < 2e-4
    assert err_offset < 5 * r.spread.sigma_offset_s
    assert err_rot < 5 * np.linalg.norm(r.spread.sigma_rotation_rad) and err_rot < np.deg2rad(0.05)
    assert err_t < 5 * np.linalg.norm(r.spread.sigma_translation_m) and err_t < 5e-4
    # The noise model (0.2 deg, 0.5 mm per axis) is found back from the residuals.
    assert r.noise_rotation_rad == pytest.approx(np.deg2rad(0.2), rel=0.15)
    assert r.noise_translation_m == pytest.approx(0.0005, rel=0.15)
    assert r.slow == "eye" and r.converged


def test_fixed_offset_mode_keeps_the_offset() -> None:
    hand, eye, truth = simulate_streams(World(), np.random.default_rng(3), duration_s=20, time_offset_s=0.1)
    r = refine_jointly(hand, eye, *_start(truth, 0.0), estimate_offset=False)
    assert r.time_offset_s == truth.time_offset_s and r.spread.sigma_offset_s == 0.0
    assert se3.rotation_error_rad(r.hand_T_eye, truth.hand_T_eye) < np.deg2rad(0.05)


def test_slow_hand_fast_eye() -> None:
    hand, eye, truth = simulate_streams(
        World(), np.random.default_rng(4), hand_rate_hz=20, eye_rate_hz=60, duration_s=40, time_offset_s=0.25,
        hand_noise=(np.deg2rad(0.05), 0.0002), eye_noise=(np.deg2rad(0.2), 0.0005),
    )  # fmt: skip
    r = refine_jointly(hand, eye, *_start(truth))
    assert r.slow == "hand"
    assert abs(r.time_offset_s - truth.time_offset_s) < 1e-3
    assert se3.rotation_error_rad(r.hand_T_eye, truth.hand_T_eye) < np.deg2rad(0.1)


def test_clock_drift_estimated() -> None:
    hand, eye, truth = simulate_streams(
        World(), np.random.default_rng(5), duration_s=60, time_offset_s=0.05, clock_drift=50e-6
    )
    r = refine_jointly(hand, eye, *_start(truth, 0.0), estimate_drift=True)
    assert r.clock_drift == pytest.approx(50e-6, abs=5 * r.spread.sigma_drift + 2e-6)
    # Offset is reported at the drift reference instant: compare with the truth there.
    s_ref = (r.drift_ref_ns - World().epoch_ns) / 1e9
    true_offset_at_ref = truth.time_offset_s + 50e-6 * s_ref
    assert abs(r.time_offset_s - true_offset_at_ref) < 3e-4


def test_refuses_streams_that_do_not_overlap() -> None:
    hand, eye, truth = simulate_streams(
        World(), np.random.default_rng(6), duration_s=20, hand_span_s=(0, 5), eye_span_s=(10, 20)
    )
    with pytest.raises(InsufficientMotionError, match="overlap"):
        refine_jointly(hand, eye, truth.hand_T_eye, truth.base_T_target, 0.0)


def test_offset_far_outside_basin_is_reported() -> None:
    hand, eye, truth = simulate_streams(World(), np.random.default_rng(7), duration_s=20, time_offset_s=0.0)
    with pytest.raises(NotConvergedError):
        refine_jointly(hand, eye, truth.hand_T_eye, truth.base_T_target, 0.3, max_offset_change_s=0.01)


def test_stream_noise_and_smoothing() -> None:
    world = World()
    t = np.arange(0, 10, 1 / 60)
    clean = world.target_T_eye(t)
    rng = np.random.default_rng(8)
    from calib.refine import SMOOTH_ABOVE_NOISE, smooth_poses, stream_noise
    from calib.simulation import perturb_poses

    noisy = perturb_poses(clean, np.deg2rad(0.2), 0.0005, rng)
    noise_r, noise_t = stream_noise(noisy)
    assert noise_r == pytest.approx(np.deg2rad(0.2), rel=0.2)
    assert noise_t == pytest.approx(0.0005, rel=0.2)
    assert stream_noise(clean)[0] < 0.5 * SMOOTH_ABOVE_NOISE[0]  # a clean stream is not mistaken for noisy
    smoothed = smooth_poses(t, noisy)
    before = np.median(se3.rotation_error_rad(noisy, clean))
    after = np.median(se3.rotation_error_rad(smoothed, clean))
    assert after < 0.6 * before
    # Smoothing leaves a clean trajectory unchanged to well below the noise it removes (3.5e-3 rad).
    assert np.max(se3.rotation_error_rad(smooth_poses(t, clean), clean)) < 1e-4


@pytest.mark.parametrize(("slow_hand", "drift"), [(False, False), (True, True)])
def test_analytic_jacobian_reaches_the_numeric_solution(slow_hand: bool, drift: bool) -> None:
    rates = {"hand_rate_hz": 20.0, "eye_rate_hz": 60.0} if slow_hand else {}
    hand, eye, truth = simulate_streams(
        World.random(np.random.default_rng(12)), np.random.default_rng(13), duration_s=15, time_offset_s=0.2, **rates
    )
    start = _start(truth)
    a = refine_jointly(hand, eye, *start, estimate_drift=drift)
    n = refine_jointly(hand, eye, *start, estimate_drift=drift, jacobian="numeric")
    assert abs(a.time_offset_s - n.time_offset_s) < 1e-6
    assert se3.rotation_error_rad(a.hand_T_eye, n.hand_T_eye) < 1e-6
    assert se3.translation_error(a.hand_T_eye, n.hand_T_eye) < 1e-6
    assert a.spread.sigma_offset_s == pytest.approx(n.spread.sigma_offset_s, rel=0.1)


def _tilted(eye: PoseStream, rng: np.random.Generator, point: np.ndarray, tilt_rad: float) -> PoseStream:
    """The eye stream with PnP-like errors: each pose tilted about a board point of the target frame (its
    camera-frame position kept), as a board's pose from PnP errs."""
    rv = rng.normal(0.0, tilt_rad, (len(eye), 3))
    tilt = se3.matrix_from_pos_rotvec(np.zeros((len(eye), 3)), rv)
    about = se3.matrix_from_pos_rotvec(point, np.zeros(3))
    return PoseStream(eye.t_ns, about @ tilt @ se3.inv(about) @ eye.poses, eye.name)


def test_the_board_point_is_found_for_pnp_like_errors_and_not_for_eq17_noise() -> None:
    world = World.random(np.random.default_rng(40))
    hand, eye, truth = simulate_streams(world, np.random.default_rng(41), duration_s=20, time_offset_s=0.1)
    plain = refine_jointly(hand, eye, *_start(truth), board_point=True)
    assert plain.board_point_m is None  # eq. (17) noise: the camera-position residual is the smaller
    point = np.array([0.1, 0.15, 0.0])
    tilted = _tilted(eye, np.random.default_rng(42), point, np.deg2rad(0.5))
    off = refine_jointly(hand, tilted, *_start(truth))
    on = refine_jointly(hand, tilted, *_start(truth), board_point=True)
    assert off.board_point_m is None and on.board_point_m is not None
    # across the board within 2 cm; along the line of sight (here about the target's z) it is weakly determined
    assert np.linalg.norm(on.board_point_m[:2] - point[:2]) < 0.02 and np.linalg.norm(on.board_point_m - point) < 0.1
    assert np.median(on.translation_residual_m) < 0.5 * np.median(off.translation_residual_m)
    assert se3.translation_error(on.hand_T_eye, truth.hand_T_eye) < se3.translation_error(
        off.hand_T_eye, truth.hand_T_eye
    )
    numeric = refine_jointly(hand, tilted, *_start(truth), board_point=True, jacobian="numeric")
    assert se3.translation_error(on.hand_T_eye, numeric.hand_T_eye) < 1e-6


def test_a_long_streams_noise_from_blocks_matches_the_whole_streams(monkeypatch: pytest.MonkeyPatch) -> None:
    from calib import stats
    from calib.refine import stream_noise
    from calib.simulation import perturb_poses

    t = np.arange(0, 300, 1 / 500)  # 150,000 samples: more than stats.NOISE_SAMPLES
    noisy = perturb_poses(World().base_T_hand(t), 1e-4, 2e-5, np.random.default_rng(9))
    blocks = stream_noise(noisy)
    monkeypatch.setattr(stats, "NOISE_SAMPLES", len(t))
    whole = stream_noise(noisy)
    assert blocks != whole  # measured on fewer samples ...
    assert blocks == pytest.approx(whole, rel=0.01)  # ... to the same noise
    assert whole == pytest.approx((1e-4, 2e-5), rel=0.05)


def test_the_interpolators_segment_rotations_are_the_streams_steps_computed_when_first_needed() -> None:
    from calib.refine import _FastInterpolator, rotation_steps

    hand, _, _ = simulate_streams(World(), np.random.default_rng(10), duration_s=5, time_offset_s=0.0)
    t = hand.t_s(int(hand.t_ns[0]))
    interp = _FastInterpolator(t, hand.poses, 0.01, hand.quat_xyzw)
    steps = rotation_steps(hand.poses)
    idx = np.random.default_rng(11).integers(0, len(t) - 1, 300)
    np.testing.assert_array_equal(interp.delta(idx), steps[idx])
    np.testing.assert_array_equal(interp.delta(idx[::-1]), steps[idx[::-1]])  # the known ones again
    assert np.count_nonzero(interp._known) == len(np.unique(idx))
    omega = interp(t[:-1] + 0.3 * np.diff(t))[2]
    np.testing.assert_allclose(omega * np.diff(t)[:, None], steps, rtol=0, atol=1e-15)
