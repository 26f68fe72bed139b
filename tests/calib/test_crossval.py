"""Cross-validation over contiguous time folds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib import crossval, drift, se3
from calib.crossval import FOLD_Z_LIMIT, check_fold_sigmas, cross_validate
from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.result import widen_to_folds
from calib.simulation import World, simulate_streams


@pytest.fixture(scope="module")
def cal():  # type: ignore[no-untyped-def]
    hand, eye, truth = simulate_streams(
        World.random(np.random.default_rng(30)), np.random.default_rng(31), duration_s=40, time_offset_s=-0.2,
        eye_jitter_s=0.0005,
    )  # fmt: skip
    return calibrate(hand, eye), truth


def test_every_result_carries_fold_estimates_that_agree_with_their_sigmas(cal) -> None:  # type: ignore[no-untyped-def]
    c, truth = cal
    cv = c.quality.cross_validation
    assert cv is not None and len(cv.folds) == 4 and not cv.failed
    starts = [f.t_start_s for f in cv.folds]
    assert starts == sorted(starts) and all(f.samples > 200 for f in cv.folds)
    for f in cv.folds:  # each fold alone is a worse but unbiased calibration
        assert abs(f.time_offset_s - truth.time_offset_s) < 5 * f.sigma_offset_s
        assert se3.translation_error(f.hand_T_eye, truth.hand_T_eye) < 5 * np.linalg.norm(f.sigma_translation_m)
        assert f.sigma_offset_s > c.uncertainty.time_offset_s
        # held out: the fold's result explains the other folds nearly as well as its own samples
        assert f.heldout_translation_rms_mm < 1.5 * f.fit_translation_rms_mm
        assert np.isfinite(f.heldout_prediction_rotation_deg)
    assert all(0.2 < z < 3.0 for z in cv.fold_z_rms.values())
    doc = c.to_dict()["quality"]["cross_validation"]
    assert doc["folds_calibrated"] == 4 and len(doc["per_fold"]) == 4 and "fold_implied_sigma" in doc


def test_linearised_folds_match_full_refits(cal) -> None:  # type: ignore[no-untyped-def]
    c, _ = cal
    fast = c.quality.cross_validation
    slow = cross_validate(c.hand, c.eye, c.refinement, refit=True)
    assert slow is not None
    # Two estimators on the same fold: one Gauss-Newton step from the full solution with the full noise levels
    # and Huber weights, and a refit that re-estimates them on the fold; they differ by well under a fold sigma
    # (up to 0.6 over 8 folds of two seeds), neither closer to the truth.
    for a, b in zip(fast.folds, slow.folds, strict=True):
        assert abs(a.time_offset_s - b.time_offset_s) < 0.75 * b.sigma_offset_s
        assert se3.translation_error(a.hand_T_eye, b.hand_T_eye) < 0.75 * np.linalg.norm(b.sigma_translation_m)


def test_heldout_statistics_on_a_thinned_heldout_set_match_all_of_it(cal, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    c, _ = cal
    full = c.quality.cross_validation
    monkeypatch.setattr(crossval, "HELDOUT_MAX_SAMPLES", 300)  # of ~900 held-out camera poses per fold
    thin = cross_validate(c.hand, c.eye, c.refinement)
    assert full is not None and thin is not None
    for a, b in zip(full.folds, thin.folds, strict=True):
        assert b.time_offset_s == a.time_offset_s and b.samples == a.samples  # the fits do not change
        for name in ("heldout_rotation_rms_deg", "heldout_translation_rms_mm",
                     "heldout_prediction_rotation_deg", "heldout_prediction_translation_mm"):  # fmt: skip
            assert getattr(b, name) != getattr(a, name)  # computed on fewer samples...
            assert getattr(b, name) == pytest.approx(getattr(a, name), rel=0.15)  # ...the same statistic


def test_no_folds_when_asked_or_too_short(cal) -> None:  # type: ignore[no-untyped-def]
    c, _ = cal
    assert calibrate(c.hand, c.eye, CalibrationOptions(folds=0)).quality.cross_validation is None
    many = cross_validate(c.hand, c.eye, c.refinement, folds=100)  # more than fit: as many as fit
    assert many is not None and len(many.folds) == len(c.refinement.residual_t_s) // 30
    short = calibrate(c.hand, c.eye.select(np.arange(50)))  # 50 samples: no two folds of 30
    assert short.quality.cross_validation is None


def test_the_fold_check_refuses_only_folds_that_disagree_with_the_sigma(cal) -> None:  # type: ignore[no-untyped-def]
    """Good data passes (its fold z rms is near 1); the same folds against a sigma 5 times too small are refused
    with both sigmas in the message."""
    c, _ = cal
    check = c.quality.fold_check
    assert check is not None and not check.problems() and "fold_check" in c.to_dict()["quality"]
    u = c.uncertainty
    cv = c.quality.cross_validation
    shrunk = check_fold_sigmas(cv, u.rotation_rad, u.translation_m)
    assert shrunk is not None and not shrunk.failing
    # folds that scatter 5x more than their own sigmas say (what a pose-dependent error does)
    wide = dataclasses.replace(cv, fold_z_rms={k: 5.0 * v for k, v in cv.fold_z_rms.items()})
    bad = check_fold_sigmas(wide, u.rotation_rad, u.translation_m)
    assert bad is not None and set(bad.failing) == {"rotation", "translation"}
    (message,) = bad.problems()
    assert "fold-implied sigma" in message and "reported" in message and f"{FOLD_Z_LIMIT:g}" in message


@pytest.fixture(scope="module")
def drifting():  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(1)
    hand, eye, _ = simulate_streams(World.random(rng), rng, duration_s=30, time_offset_s=0.03, eye_frame_drift=0.01)
    return calibrate(hand, eye)


def test_a_drifting_eye_frame_is_cross_validated_on_its_relative_motions(drifting) -> None:  # type: ignore[no-untyped-def]
    """Under a drifting eye frame the result comes from relative motions; its folds are fits of those, judged on
    the other folds' relative motions, and the fold check runs on them (the absolute folds would test a result
    that is not reported)."""
    c = drifting
    assert c.quality.fixed_frame_drift is not None and c.quality.fixed_frame_drift.method == "relative-spans"
    cv = c.quality.cross_validation
    assert cv is not None and cv.basis == "relative-spans" and len(cv.folds) == 4 and not cv.failed
    assert [f.t_start_s for f in cv.folds] == sorted(f.t_start_s for f in cv.folds)
    # Held out on relative motions: 1.1-1.9 x the in-fold rms here (a fold fits its own correlated drift
    # increments: 2.0-2.6 mm in-fold against 2.8-3.0 mm for the full fit there); the absolute poses of the other
    # folds would carry the drift.
    for f in cv.folds:
        assert f.heldout_translation_rms_mm < 2.5 * f.fit_translation_rms_mm
        assert f.heldout_rotation_rms_deg < 2.5 * f.fit_rotation_rms_deg
        # a fold knows less than the whole (than the model's sigma: the one shown may be the folds')
        assert np.all(f.sigma_translation_m > c.quality.fold_check.reported_sigma_translation_m)
    # honest sigmas: fold differences near 1 sigma (a fold sandwich at the fold's own optimum gives ~7 here)
    assert 0.4 < cv.fold_z_rms["rotation"] < 2.0 and 0.4 < cv.fold_z_rms["translation"] < 2.0, cv.fold_z_rms
    check = c.quality.fold_check
    assert check is not None and check.basis == "relative-spans" and not check.failing
    doc = c.to_dict()["quality"]
    assert doc["cross_validation"]["basis"] == "relative-spans" and doc["fold_check"]["basis"] == "relative-spans"


def test_folds_that_disagree_widen_the_sigma_shown_to_the_fold_implied_one(cal) -> None:  # type: ignore[no-untyped-def]
    """A refused result written anyway shows, per hand axis of the failing part, the larger of the model's and the
    fold-implied sigma; the model's stays in the fold check; nothing changes while the folds agree."""
    c, _ = cal
    u, cv = c.uncertainty, c.quality.cross_validation
    assert widen_to_folds(u, c.quality.fold_check) is u and not u.widened_to_folds
    wide = dataclasses.replace(cv, fold_z_rms={"rotation": 1.0, "translation": 4.0},
                               fold_sigma_translation_m=np.array([1e-3, 1e-9, 2e-2]))  # fmt: skip
    check = check_fold_sigmas(wide, u.rotation_rad, u.translation_m)
    assert check is not None and check.failing == ["translation"]
    shown = widen_to_folds(u, check)
    assert shown is not None and shown.widened_to_folds == ("translation",)
    np.testing.assert_allclose(shown.translation_m, np.maximum(u.translation_m, [1e-3, 1e-9, 2e-2]))
    np.testing.assert_array_equal(shown.rotation_rad, u.rotation_rad)  # rotation agreed: kept
    np.testing.assert_allclose(np.sqrt(np.diag(shown.covariance)[3:6]), shown.translation_m)
    np.testing.assert_array_equal(check.reported_sigma_translation_m, u.translation_m)
    assert shown.summary()["widened_to_fold_implied"] == ["translation"]


def test_a_relative_sigma_the_folds_call_too_small_is_shown_as_the_fold_implied_one(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The relative refinement's sandwich made blind to the pairs' shared samples (time blocks of 1 ms) reports a
    sigma about 10 x too small; the folds of relative motions, judged against it, differ by ~10 of it: the sigma
    shown is the fold-implied one, with a warning that gives the model's (not refused: the folds agree with their
    own sigmas)."""
    monkeypatch.setattr(drift, "BLOCK_S", 1e-3)
    rng = np.random.default_rng(1)
    hand, eye, truth = simulate_streams(World.random(rng), rng, duration_s=30, time_offset_s=0.03, eye_frame_drift=0.01)
    c = calibrate(hand, eye)
    check, cv, u = c.quality.fold_check, c.quality.cross_validation, c.uncertainty
    assert check is not None and cv is not None and u is not None and check.basis == "relative-spans"
    assert min(check.fold_z_rms_reported.values()) > 2 * FOLD_Z_LIMIT, check.fold_z_rms_reported
    assert not check.failing and c.quality.problems() == []
    assert set(u.widened_to_folds) == {"rotation", "translation"}
    np.testing.assert_allclose(u.translation_m, np.maximum(check.reported_sigma_translation_m,
                                                           cv.fold_sigma_translation_m))  # fmt: skip
    assert any("fold-implied" in w for w in c.quality.warnings)
    err = c.hand_T_eye[:3, 3] - truth.hand_T_eye[:3, 3]
    assert np.all(np.abs(err) < 4 * u.translation_m) and not np.all(
        np.abs(err) < 4 * check.reported_sigma_translation_m
    )
