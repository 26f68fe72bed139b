"""The honest covariance: HAC sandwich on correlated residuals, white-noise diagnostic, simulated noise options."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.simulation import World, ar1_normal, simulate_streams
from calib.uncertainty import andrews_bandwidth, hand_frame_sigmas, observed_residuals, sandwich_covariance


def _mean_problem(noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Estimating a constant from K samples: Jacobian (K, 1, 1) of ones, residuals = noise - mean."""
    k = len(noise)
    return np.ones((k, 1, 1)), (noise - noise.mean()).reshape(k, 1)


def test_ar1_samples_have_the_asked_correlation() -> None:
    x = ar1_normal(20000, 2, 1 / 30, 0.5, np.random.default_rng(1))
    phi = np.exp(-1 / 15)
    assert x.std(axis=0) == pytest.approx([1.0, 1.0], rel=0.1)
    assert np.corrcoef(x[1:, 0], x[:-1, 0])[0, 1] == pytest.approx(phi, abs=0.02)
    assert np.array_equal(ar1_normal(5, 1, 0.1, 0.0, np.random.default_rng(2)),
                          np.random.default_rng(2).standard_normal((5, 1)))  # fmt: skip


def test_hac_covers_the_mean_of_correlated_noise_where_white_does_not() -> None:
    # the variance of the mean of an AR(1) series is (1 + phi) / (1 - phi) / K: here 29x the white value
    phi = np.exp(-1 / 15)
    true_sd = np.sqrt((1 + phi) / (1 - phi) / 3000)
    z_hac, z_white, ratio = [], [], []
    for seed in range(40):
        noise = ar1_normal(3000, 1, 1 / 30, 0.5, np.random.default_rng(seed))[:, 0]
        est = sandwich_covariance(*_mean_problem(noise), huber=1e9)
        z_hac.append(noise.mean() / np.sqrt(est.covariance[0, 0]))
        z_white.append(noise.mean() / np.sqrt(est.white_covariance[0, 0]))
        ratio.append(np.sqrt(est.covariance[0, 0]) / true_sd)
    assert 0.75 < np.median(ratio) < 1.35
    assert 0.6 < np.sqrt(np.mean(np.square(z_hac))) < 1.5
    assert np.sqrt(np.mean(np.square(z_white))) > 3.0


def test_white_noise_keeps_the_white_sigma() -> None:
    noise = np.random.default_rng(3).standard_normal(3000)
    est = sandwich_covariance(*_mean_problem(noise), huber=1e9)
    assert est.bandwidth_samples <= 5
    assert np.sqrt(est.covariance[0, 0]) == pytest.approx(np.sqrt(est.white_covariance[0, 0]), rel=0.3)
    assert est.effective_samples == pytest.approx(3000, rel=0.5)
    assert andrews_bandwidth(np.ones((3, 1)))[0] == 1  # degenerate input: the smallest bandwidth


def test_padding_rows_are_not_residuals() -> None:
    """The corner-level fit pads each frame's rows to the largest corner count with zeros (no residual, no
    Jacobian): the white covariance is that of the observed rows alone, however much padding there is."""
    rng = np.random.default_rng(4)
    jac = rng.standard_normal((300, 4, 2))
    res = 0.1 * rng.standard_normal((300, 4))
    padded_j = np.concatenate([jac, np.zeros((300, 2, 2))], axis=1)  # a third of the rows padding
    padded_r = np.concatenate([res, np.zeros((300, 2))], axis=1)
    plain = sandwich_covariance(jac, res, huber=50.0)
    padded = sandwich_covariance(padded_j, padded_r, huber=50.0)
    np.testing.assert_allclose(padded.white_covariance, plain.white_covariance, rtol=1e-12)
    np.testing.assert_allclose(padded.information, plain.information, rtol=1e-12)
    # a residual with a zero Jacobian row is still one (it says the noise is there)
    res[:, 0], jac[:, 0] = 0.5, 0.0
    assert observed_residuals(jac.reshape(-1, 2), res.ravel()) == 1200


def test_hand_frame_sigmas_rotate_the_eye_frame_twist() -> None:
    cov = np.diag([1.0, 4.0, 9.0, 0.01, 0.04, 0.09])
    r = se3.matrix_from_pos_rotvec(np.zeros(3), [0.0, 0.0, np.pi / 2])[:3, :3]  # eye x = hand y
    rot, trans = hand_frame_sigmas(cov, r)
    assert trans == pytest.approx([2.0, 1.0, 3.0]) and rot == pytest.approx([0.2, 0.1, 0.3])


def test_calibration_reports_the_hac_sigma_and_the_white_one() -> None:
    hand, eye, _ = simulate_streams(
        World.random(np.random.default_rng(4)), np.random.default_rng(5), duration_s=30, time_offset_s=0.12,
        eye_noise_correlation_s=0.5,
    )  # fmt: skip
    cal = calibrate(hand, eye, CalibrationOptions(folds=0))
    u, r = cal.uncertainty, cal.refinement
    assert u is not None and r is not None and u.white_rotation_rad is not None and u.white_translation_m is not None
    # correlated noise: the honest sigma is several times the white one, and the effective samples far fewer
    assert np.all(u.translation_m > 2.0 * u.white_translation_m)
    assert u.time_offset_s > 2.0 * u.white_time_offset_s
    assert u.effective_samples < 0.3 * len(r.residual_t_s)
    assert r.spread.information.shape == (13, 13) and r.parameters[12] == "time_offset_s"
    doc = cal.to_dict()["quality"]["uncertainty"]
    assert doc["method"] == "hac-sandwich" and "white_noise" in doc and len(doc["covariance"]["matrix"]) == 7


def test_drifting_eye_frame_moves_the_eye_stream_only() -> None:
    world = World.random(np.random.default_rng(6))
    kw = {"duration_s": 20, "eye_noise": (0.0, 0.0)}
    _, eye0, _ = simulate_streams(world, np.random.default_rng(7), **kw)  # type: ignore[arg-type]
    hand, eye1, _ = simulate_streams(world, np.random.default_rng(7), eye_frame_walk=(1e-3, 1e-3), **kw)  # type: ignore[arg-type]
    drift = se3.translation_error(eye0.poses, eye1.poses)
    assert drift[0] < 1e-3 and 1e-3 < drift[-1] < 0.05 and np.all(np.diff(hand.t_ns) > 0)
