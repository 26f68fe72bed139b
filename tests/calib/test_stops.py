"""Static stops (calib.stops): a stop-and-go traversal of the simulated world, found, averaged and calibrated;
sigmas against repetition; bad stops refused with one clear error or the observability refusal."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib import se3
from calib.crossval import FOLD_Z_LIMIT, check_fold_sigmas
from calib.errors import InsufficientMotionError, PoseDataError
from calib.options import CalibrationOptions
from calib.simulation import World, perturb_poses, simulate_streams
from calib.stops import Stops, calibrate_stops, find_still_segments, stops_from_streams

EYE_NOISE = (np.deg2rad(0.2), 0.0005)


def world_stops(
    world: World, rng: np.random.Generator, n: int = 12, noise: tuple[float, float] = EYE_NOISE, span_s: float = 60.0
) -> Stops:
    """n stops at world times spread over ``span_s`` (one per n-th of it), eye poses with eq. (17) noise."""
    t = (np.arange(n) + rng.uniform(0.0, 0.5, n)) * span_s / n
    eyes = perturb_poses(world.target_T_eye(t), noise[0], noise[1], rng)
    return Stops.from_poses(world.base_T_hand(t), eyes)


def test_a_stop_and_go_recording_gives_its_stops_averaged_and_x_within_its_sigma() -> None:
    rng = np.random.default_rng(3)
    world = World.random(rng)
    # 40 s from 5 s on: stops of 1.5 s between moves of 2 s, 30 ms offset (the stops do not need it)
    hand, eye, truth = simulate_streams(world, rng, duration_s=40, stop_and_go=(2.0, 1.5), time_offset_s=0.03,
                                        eye_noise=EYE_NOISE)  # fmt: skip
    segments = find_still_segments(hand, eye)
    assert len(segments) == 12  # 40 / 3.5 periods, the last one cut short
    stops = stops_from_streams(hand, eye)
    assert stops.samples is not None and np.all(stops.samples[:, 1] >= 30)  # ~1.2 s of frames at 30 Hz each
    cal = calibrate_stops(stops)
    assert cal.stops == 12 and cal.quality.problems() == []
    assert cal.uncertainty is not None
    err_t = np.abs(cal.hand_T_eye[:3, 3] - truth.hand_T_eye[:3, 3])
    assert np.all(err_t < 4 * cal.uncertainty.translation_m), (err_t, cal.uncertainty.translation_m)
    assert se3.rotation_error_rad(cal.hand_T_eye, truth.hand_T_eye) < 4 * np.linalg.norm(cal.uncertainty.rotation_rad)
    assert cal.to_dict()["stops"] == 12


def test_stop_sigmas_cover_the_repetition_over_seeds() -> None:
    """z = error / sigma per axis over 20 worlds: rms near 1 (not a sigma too small or far too large)."""
    z_t, z_r = [], []
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        world = World.random(rng)
        cal = calibrate_stops(world_stops(world, rng), CalibrationOptions(check_convention=False))
        assert cal.uncertainty is not None
        z_t.append((cal.hand_T_eye[:3, 3] - world.X[:3, 3]) / cal.uncertainty.translation_m)
        rot = cal.hand_T_eye[:3, :3] @ world.X[:3, :3].T  # hand-frame rotation error
        z_r.append(se3.rotvec_from_matrix(rot) / cal.uncertainty.rotation_rad)
    rms_t, rms_r = float(np.sqrt(np.mean(np.square(z_t)))), float(np.sqrt(np.mean(np.square(z_r))))
    assert 0.6 < rms_t < 1.5 and 0.6 < rms_r < 1.5, (rms_t, rms_r)


def test_classic_solvers_and_the_screw_solver_run_on_stops() -> None:
    rng = np.random.default_rng(5)
    world = World.random(rng)
    stops = world_stops(world, rng)
    for method in ("park", "tsai", "daniilidis", "chess"):
        cal = calibrate_stops(stops, CalibrationOptions(method=method))
        assert se3.translation_error(cal.hand_T_eye, world.X) < 0.005, method
        assert cal.uncertainty is None and cal.method == method


def test_different_numbers_of_stops_are_one_clear_error() -> None:
    rng = np.random.default_rng(6)
    world = World.random(rng)
    s = world_stops(world, rng)
    with pytest.raises(PoseDataError, match="the hand has 12 stops and the eye 11"):
        Stops.from_poses(s.base_T_hands, s.target_T_eyes[:11])


def test_a_repeated_stop_is_one_clear_error() -> None:
    rng = np.random.default_rng(7)
    world = World.random(rng)
    s = world_stops(world, rng, n=8)
    h = np.concatenate([s.base_T_hands, s.base_T_hands[3:4]])
    e = np.concatenate([s.target_T_eyes, s.target_T_eyes[3:4]])
    with pytest.raises(InsufficientMotionError, match="stops 4 and 9 are the same hand pose"):
        calibrate_stops(Stops.from_poses(h, e))


def test_stops_rotating_about_one_axis_are_refused_by_observability() -> None:
    rng = np.random.default_rng(8)
    world = World.random(rng, motion="single-axis")
    t = np.linspace(0.0, 30.0, 300)
    hands = world.base_T_hand(t)
    keep = [0]  # stops at least 5 deg apart (the joint turns back and forth)
    for k in range(1, len(t)):
        if np.all(np.rad2deg(se3.rotation_error_rad(hands[keep], hands[k])) > 5.0):
            keep.append(k)
    assert len(keep) >= 5
    eyes = perturb_poses(world.target_T_eye(t[keep]), EYE_NOISE[0], EYE_NOISE[1], rng)
    cal = calibrate_stops(Stops.from_poses(hands[keep], eyes))
    problems = " ".join(p.message for p in cal.quality.problems())
    assert "not determined" in problems or "unconstrained" in problems, problems


def test_an_inverted_eye_file_is_refused_with_the_flag_and_used_under_auto_convention() -> None:
    rng = np.random.default_rng(9)
    world = World.random(rng)
    s = world_stops(world, rng)
    wrong = Stops.from_poses(s.base_T_hands, se3.inv(s.target_T_eyes))
    cal = calibrate_stops(wrong)
    assert any("--invert-eye" in p.message for p in cal.quality.problems())
    fixed = calibrate_stops(wrong, CalibrationOptions(auto_convention=True))
    assert fixed.quality.problems() == []
    assert se3.translation_error(fixed.hand_T_eye, world.X) < 0.003


def test_both_files_inverted_with_a_long_hand_eye_are_refused() -> None:
    rng = np.random.default_rng(10)
    world = World.random(rng)  # |X| < 0.17 m, |base_T_target| > 0.4 m
    s = world_stops(world, rng)
    both = Stops.from_poses(se3.inv(s.base_T_hands), se3.inv(s.target_T_eyes))
    cal = calibrate_stops(both)
    assert any("--invert-hand --invert-eye" in p.message for p in cal.quality.problems())


def test_the_leave_one_stop_out_check_finds_honest_sigmas_honest() -> None:
    """Fold z rms of the jackknife near 1 on good stops (8 stops, 6 worlds), none refused: the differences are
    judged in the nested covariances with the full fit's noise level (each refit's own re-estimated noise gave a
    median of 1.4-1.8 and refused 13 % of such sets at the limit)."""
    z = []
    for seed in range(6):
        rng = np.random.default_rng(9000 + seed)
        cal = calibrate_stops(world_stops(World.random(rng), rng, n=8), CalibrationOptions(check_convention=False))
        check = cal.quality.fold_check
        assert check is not None and check.basis == "stops" and not check.failing, check
        z += [check.fold_z_rms["rotation"], check.fold_z_rms["translation"]]
    assert 0.7 < float(np.median(z)) < 1.3 and max(z) < FOLD_Z_LIMIT, z


def test_stops_whose_refits_disagree_are_refused_with_both_sigmas() -> None:
    rng = np.random.default_rng(5)
    cal = calibrate_stops(world_stops(World.random(rng), rng, n=8), CalibrationOptions(check_convention=False))
    cv = cal.quality.cross_validation
    assert cv is not None and cal.uncertainty is not None
    wide = dataclasses.replace(cv, fold_z_rms={"rotation": 3.0, "translation": 0.5})
    check = check_fold_sigmas(wide, cal.uncertainty.rotation_rad, cal.uncertainty.translation_m)
    assert check is not None and check.failing == ["rotation"]
    (message,) = check.problems()
    assert "leaving one stop out" in message and "fold-implied sigma" in message
