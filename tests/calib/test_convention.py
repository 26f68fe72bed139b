"""Pose conventions: every combination of inverted streams is diagnosed with the flags that undo it, a correct
case is never flagged, and ``auto_convention`` recovers the true hand_T_eye."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.convention import high_frequency_noise
from calib.errors import ConventionError
from calib.pipeline import Calibration, calibrate
from calib.simulation import World, perturb_poses, simulate_streams
from calib.streams import PoseStream

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def _inverted(stream: PoseStream) -> PoseStream:
    return PoseStream(stream.t_ns, se3.inv(stream.poses), stream.name)


@pytest.fixture(scope="module")
def streams() -> tuple[PoseStream, PoseStream, np.ndarray]:
    rng = np.random.default_rng(5)
    hand, eye, truth = simulate_streams(World.random(rng), rng, duration_s=15, time_offset_s=0.03)
    return hand, eye, truth.hand_T_eye


def _diagnosis(hand: PoseStream, eye: PoseStream) -> tuple[bool, bool] | None:
    """The flags the calibration asks for (None: the files are right)."""
    try:
        cal = calibrate(hand, eye)
    except ConventionError as exc:
        assert "rerun with" in str(exc)
        flags = (("--invert-hand" in str(exc)), ("--invert-eye" in str(exc)))
        return flags
    check = cal.quality.convention
    assert check is not None
    if check.suggested is not None:
        (problem,) = [p for p in cal.quality.problems() if p.startswith("pose convention")]
        assert "rerun with" in problem
    return check.suggested


@pytest.mark.parametrize(("invert_hand", "invert_eye"), [(False, False), (True, False), (False, True), (True, True)])
def test_each_combination_is_diagnosed(streams, invert_hand: bool, invert_eye: bool) -> None:  # type: ignore[no-untyped-def]
    hand, eye, _ = streams
    h = _inverted(hand) if invert_hand else hand
    e = _inverted(eye) if invert_eye else eye
    expected = None if not (invert_hand or invert_eye) else (invert_hand, invert_eye)
    assert _diagnosis(h, e) == expected


def test_auto_convention_recovers_the_true_transform(streams) -> None:  # type: ignore[no-untyped-def]
    hand, eye, x_true = streams
    cal: Calibration = calibrate(hand, _inverted(eye), auto_convention=True)
    check = cal.quality.convention
    assert check is not None and check.adopted and check.suggested == (False, True)
    assert any("used --invert-eye" in w for w in cal.quality.warnings)
    assert cal.quality.problems() == []
    assert se3.rotation_error_rad(cal.hand_T_eye, x_true) < np.deg2rad(0.1)
    assert np.linalg.norm(cal.hand_T_eye[:3, 3] - x_true[:3, 3]) < 1e-3
    assert cal.to_dict()["quality"]["convention"]["adopted"] is True
    # The flags themselves give the same answer without a warning.
    flagged = calibrate(_inverted(hand), eye, invert_hand=True)
    assert flagged.quality.convention is not None and flagged.quality.convention.suggested is None
    assert any("inverted (--invert-hand)" in n for n in flagged.hand.notes)  # type: ignore[union-attr]


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_correct_cases_are_never_flagged(seed: int) -> None:
    rng = np.random.default_rng(seed)
    hand, eye, _ = simulate_streams(
        World.random(rng), rng, duration_s=12, time_offset_s=-0.02, hand_noise=(np.deg2rad(0.02), 5e-5)
    )
    cal = calibrate(hand, eye)
    assert cal.quality.convention is not None and cal.quality.convention.suggested is None
    assert cal.quality.problems() == []


def test_high_frequency_noise_matches_the_simulated_noise() -> None:
    world = World()
    t = np.arange(0, 30, 1 / 30)
    poses = perturb_poses(world.target_T_eye(t), np.deg2rad(0.2), 5e-4, np.random.default_rng(3))
    rot, trans = high_frequency_noise(poses)
    assert rot == pytest.approx(np.deg2rad(0.2), rel=0.1)
    assert trans == pytest.approx(5e-4, rel=0.1)


@pytest.mark.skipif(not (DATA / "ethz_prime_sense_1").is_dir(), reason="shared data not present")
def test_real_recording_in_the_right_convention_is_not_flagged() -> None:
    from calib.posefile import read_pose_file

    folder = DATA / "ethz_prime_sense_1"
    hand = read_pose_file(next(folder.glob("*vicon*.csv"))).stream
    eye = read_pose_file(next(folder.glob("*camera*.csv"))).stream
    cal = calibrate(hand, eye, strict=False)
    check = cal.quality.convention
    assert check is not None and check.suggested is None and check.result is not None
    assert check.result.ratio < 3.0
