"""Pose conventions: every combination of inverted streams is diagnosed with the flags that undo it, a correct
case is never flagged, and ``auto_convention`` recovers the true hand_T_eye."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.convention import flags_text, high_frequency_noise
from calib.errors import ConventionError
from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.result import Calibration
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


def test_streams_as_recorded_are_not_flagged(streams) -> None:  # type: ignore[no-untyped-def]
    hand, eye, _ = streams
    cal = calibrate(hand, eye)
    assert cal.quality.convention is not None and cal.quality.convention.suggested is None
    assert cal.quality.problems() == []


@pytest.mark.parametrize(("invert_hand", "flag"), [(True, "--invert-hand"), (False, "--invert-eye")])
def test_one_inverted_stream_is_refused_with_the_flag_that_undoes_it(streams, invert_hand: bool, flag: str) -> None:  # type: ignore[no-untyped-def]
    """No rigid X fits one inverted stream: nothing is calibrated, the error names the one flag."""
    hand, eye, _ = streams
    h, e = (_inverted(hand), eye) if invert_hand else (hand, _inverted(eye))
    with pytest.raises(ConventionError, match=rf"no rigid hand_T_eye fits .* rerun with {flag} \(or --auto-convention"):
        calibrate(h, e)


def test_both_inverted_is_a_problem_of_the_result(streams) -> None:  # type: ignore[no-untyped-def]
    """Both streams inverted fit as well with the roles of X and base_T_target swapped: a result is computed, and
    refused by the problem that names both flags."""
    hand, eye, _ = streams
    cal = calibrate(_inverted(hand), _inverted(eye))
    assert cal.quality.convention is not None and cal.quality.convention.suggested == (True, True)
    (problem,) = (p.message for p in cal.quality.problems())
    assert problem.startswith("pose convention: hand_T_eye comes out")
    assert "rerun with --invert-hand --invert-eye (or --auto-convention to use it)" in problem


def test_auto_convention_recovers_the_true_transform(streams) -> None:  # type: ignore[no-untyped-def]
    hand, eye, x_true = streams
    cal: Calibration = calibrate(hand, _inverted(eye), CalibrationOptions(auto_convention=True))
    check = cal.quality.convention
    assert check is not None and check.adopted and check.suggested == (False, True)
    assert any("used --invert-eye" in w for w in cal.quality.warnings)
    assert cal.quality.problems() == []
    assert se3.rotation_error_rad(cal.hand_T_eye, x_true) < np.deg2rad(0.1)
    assert np.linalg.norm(cal.hand_T_eye[:3, 3] - x_true[:3, 3]) < 1e-3
    assert cal.to_dict()["quality"]["convention"]["adopted"] is True
    # The flags themselves give the same answer without a warning.
    flagged = calibrate(_inverted(hand), eye, CalibrationOptions(invert_hand=True))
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
    cal = calibrate(hand, eye, CalibrationOptions(strict=False))
    check = cal.quality.convention
    assert check is not None and check.suggested is None and check.result is not None
    assert check.result.ratio < 3.0


def _world_streams(seed: int, drift: float, short_target: bool = False) -> tuple[PoseStream, PoseStream, np.ndarray]:
    """40 s of the simulated world; ``drift``: the eye frame drifts that fraction of the distance travelled
    (odometry against a tracker); ``short_target``: base_T_target within 7 cm (the size rule cannot tell the
    swapped roles apart)."""
    rng = np.random.default_rng(1000 + seed)
    over = {}
    if short_target:
        over["base_T_target"] = se3.matrix_from_pos_rotvec(rng.uniform(-0.04, 0.04, 3), rng.normal(size=3)).tolist()
    hand, eye, truth = simulate_streams(
        World.random(rng, **over), rng, duration_s=40, time_offset_s=0.02, eye_frame_drift=drift,
        eye_noise=(np.deg2rad(0.2), 0.0005),
    )  # fmt: skip
    return hand, eye, truth.hand_T_eye


def _diagnosis(
    hand: PoseStream, eye: PoseStream, **options: bool
) -> tuple[tuple[bool, bool] | None, Calibration | None]:
    """The flags the calibration asks for (None: none) whether it refused outright or computed a result."""
    try:
        cal = calibrate(hand, eye, CalibrationOptions(folds=0, **options))  # type: ignore[arg-type]
    except ConventionError as exc:
        return exc.suggested, None
    check = cal.quality.convention
    assert check is not None
    if check.suggested is not None:
        assert any(flags_text(*check.suggested) in p.message for p in cal.quality.problems())
    return check.suggested, cal


CONVENTIONS = [(False, False), (True, False), (False, True), (True, True)]


@pytest.mark.parametrize("drift", [0.0, 0.01])
@pytest.mark.parametrize("files", CONVENTIONS)
def test_every_convention_with_and_without_drift_is_diagnosed(files: tuple[bool, bool], drift: float) -> None:
    """The files hold ``files`` (invert_hand, invert_eye) of the documented convention: the calibration asks for
    exactly those flags (none for the right files); with them it is not flagged."""
    hand, eye, x_true = _world_streams(0, drift)
    h, e = (_inverted(hand) if files[0] else hand), (_inverted(eye) if files[1] else eye)
    suggested, _ = _diagnosis(h, e)
    assert suggested == (files if any(files) else None)
    if drift and files == (True, True):
        again, right = _diagnosis(h, e, invert_hand=True, invert_eye=True)
        assert again is None and right is not None
        assert se3.translation_error(right.hand_T_eye, x_true) < 3e-3


def test_both_inverted_under_drift_with_a_short_target_is_refused_with_both_flags() -> None:
    """base_T_target within 7 cm: the sizes say nothing, the halves of the recording do."""
    hand, eye, _ = _world_streams(0, 0.01, short_target=True)
    suggested, _ = _diagnosis(_inverted(hand), _inverted(eye))
    assert suggested == (True, True)
