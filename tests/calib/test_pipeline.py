"""calib.calibrate end to end on simulated streams with known ground truth."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from calib import se3
from calib.errors import CalibrationError, InsufficientMotionError, TimeOffsetError
from calib.options import CalibrationOptions
from calib.pipeline import METHODS, calibrate
from calib.problems import Code, Scope
from calib.simulation import World, perturb_poses, simulate_streams
from calib.streams import PoseStream

EYE_NOISE = (np.deg2rad(0.2), 0.0005)


def _errors(cal, truth):  # type: ignore[no-untyped-def]
    return (
        abs(cal.time_offset_s - truth.time_offset_s) * 1e3,
        float(np.rad2deg(se3.rotation_error_rad(cal.hand_T_eye, truth.hand_T_eye))),
        float(se3.translation_error(cal.hand_T_eye, truth.hand_T_eye) * 1e3),
    )


@pytest.mark.parametrize(
    ("seed", "kwargs", "max_offset_ms", "max_rot_deg", "max_trans_mm"),
    [
        (1, {"time_offset_s": -0.62}, 0.3, 0.05, 0.5),  # robot 500 Hz, camera 30 Hz
        (2, {"time_offset_s": 0.87}, 0.3, 0.05, 0.5),
        (3, {"time_offset_s": 0.3, "duration_s": 40, "hand_span_s": (0, 30), "eye_span_s": (6, 40)}, 0.5, 0.08, 0.8),
        (
            4,
            {"time_offset_s": 0.15, "hand_rate_hz": 20, "eye_rate_hz": 60, "hand_noise": (np.deg2rad(0.05), 2.5e-4)},
            1.0, 0.1, 1.0,
        ),
        (5, {"time_offset_s": -0.2, "hand_rate_hz": 30, "eye_rate_hz": 30}, 1.0, 0.1, 1.0),
    ],
)  # fmt: skip
def test_refined_recovers_offset_and_x(seed, kwargs, max_offset_ms, max_rot_deg, max_trans_mm) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    params = {"duration_s": 30.0, "eye_noise": EYE_NOISE, "eye_jitter_s": 0.0005, **kwargs}
    hand, eye, truth = simulate_streams(World.random(rng), rng, **params)
    cal = calibrate(hand, eye)
    off, rot, trans = _errors(cal, truth)
    assert cal.method == "refined"
    assert off < max_offset_ms and rot < max_rot_deg and trans < max_trans_mm, (off, rot, trans)
    assert cal.uncertainty is not None and cal.uncertainty.time_offset_s > 0
    assert se3.rotation_error_rad(cal.base_T_target, truth.base_T_target) < np.deg2rad(0.2)


def test_chess_methods_and_known_offset() -> None:
    rng = np.random.default_rng(6)
    hand, eye, truth = simulate_streams(World.random(rng), rng, duration_s=20, time_offset_s=0.41, eye_noise=EYE_NOISE)
    for method in ("chess", "chess-linear"):
        cal = calibrate(hand, eye, CalibrationOptions(method=method))
        off, rot, trans = _errors(cal, truth)
        assert off < 10 and rot < 0.5 and trans < 5, (method, off, rot, trans)
        assert cal.recovered is not None and cal.pairs is not None and cal.quality.motions_used >= 100
    fixed = calibrate(hand, eye, CalibrationOptions(time_offset_s=truth.time_offset_s))
    assert fixed.time_offset_s == truth.time_offset_s and fixed.offset_estimate is None


@pytest.mark.parametrize("method", [m for m in METHODS if m not in ("refined", "chess", "chess-linear")])
def test_classic_methods_behind_the_same_interface(method: str) -> None:
    rng = np.random.default_rng(7)
    hand, eye, truth = simulate_streams(World.random(rng), rng, duration_s=15, time_offset_s=-0.3, eye_noise=EYE_NOISE)
    cal = calibrate(hand, eye, CalibrationOptions(method=method))
    _, rot, _ = _errors(cal, truth)
    assert cal.method == method and rot < 0.5


def test_result_document() -> None:
    rng = np.random.default_rng(8)
    hand, eye, _ = simulate_streams(World.random(rng), rng, duration_s=12, time_offset_s=0.1)
    doc = json.loads(json.dumps(calibrate(hand, eye).to_dict()))
    assert np.array(doc["hand_T_eye"]).shape == (4, 4) and np.array(doc["base_T_target"]).shape == (4, 4)
    assert {"time_offset_s", "method", "quality"} <= doc.keys()
    q = doc["quality"]
    assert {"residual_rotation_deg", "residual_translation_mm", "motions_used", "warnings", "uncertainty"} <= q.keys()


def test_refusals() -> None:
    rng = np.random.default_rng(9)
    hand, eye, _ = simulate_streams(World(), rng, duration_s=12)
    with pytest.raises(CalibrationError, match="unknown method"):
        calibrate(hand, eye, CalibrationOptions(method="magic"))
    with pytest.raises(CalibrationError, match="drift"):
        calibrate(hand, eye, CalibrationOptions(method="chess", estimate_drift=True))
    still = PoseStream(hand.t_ns, np.repeat(hand.poses[:1], len(hand), axis=0), "still")
    still_eye = PoseStream(eye.t_ns, np.repeat(eye.poses[:1], len(eye), axis=0), "still-eye")
    with pytest.raises(InsufficientMotionError, match="barely move, the time offset is unobservable"):
        calibrate(still, still_eye)


def test_single_axis_rotation_is_warned_and_refused() -> None:
    """Rotation about one axis (z) only, with eq. (17) noise on the eye: the result warns about the axes and is
    refused (a problem) because the translation of X along z is not determined; the offset is known, so this is
    the motion check alone."""
    rng = np.random.default_rng(3)
    t = np.arange(0, 20, 1 / 200)
    angle = 0.6 * np.sin(2 * np.pi * 0.23 * t) + 0.3 * np.sin(2 * np.pi * 0.37 * t)
    world = World()
    rot = se3.matrix_from_pos_rotvec(np.column_stack([0.1 * np.sin(t), 0.05 * np.cos(0.7 * t), 0 * t]),
                                     np.column_stack([0 * t, 0 * t, angle]))  # fmt: skip
    hand = PoseStream.from_seconds(t, rot, "hand")
    eye_poses = perturb_poses(se3.inv(world.target_pose) @ rot[::7] @ world.X, *EYE_NOISE, rng)
    eye = PoseStream.from_seconds(t[::7] - 0.1, eye_poses, "eye")
    cal = calibrate(hand, eye, CalibrationOptions(time_offset_s=0.1))
    assert any("rotation axes span only 0.0 deg" in w for w in cal.quality.warnings), cal.quality.warnings
    (problem,) = (p.message for p in cal.quality.problems())
    along_z = r"translation of hand_T_eye along hand-frame \[[+-]0\.000, [+-]0\.000, \+1\.000\] is not determined"
    assert re.match(along_z, problem), problem
    assert "one-sigma unbounded" in problem


def test_ambiguous_offset_refused_unless_not_strict() -> None:
    # Motion that repeats every 4 s, searched over +-6 s: several equally good peaks.
    t = np.arange(0, 40, 1 / 100)
    w = 2 * np.pi / 4.0
    rv = np.column_stack([0.5 * np.sin(w * t), 0.4 * np.sin(2 * w * t + 1), 0.3 * np.cos(w * t)])
    pos = np.column_stack([0.1 * np.sin(w * t), 0.1 * np.cos(w * t), 0.05 * np.sin(2 * w * t)])
    world = World()
    hand_poses = se3.matrix_from_pos_rotvec(pos, rv)
    hand = PoseStream.from_seconds(t, hand_poses, "hand")
    eye = PoseStream.from_seconds(t[::3] - 0.05, se3.inv(world.target_pose) @ hand_poses[::3] @ world.X, "eye")
    with pytest.raises(TimeOffsetError, match="peak"):
        calibrate(hand, eye, CalibrationOptions(max_offset_s=6.0))
    cal = calibrate(hand, eye, CalibrationOptions(max_offset_s=6.0, strict=False))
    assert any("ambiguous" in w for w in cal.quality.warnings)
    # the same as a typed problem with its numbers: a recording's result is refused for it, a pose files' is not
    (found,) = [p for p in cal.quality.problems(Scope.RECORDING) if p.code is Code.OFFSET_AMBIGUOUS]
    assert found.message in cal.quality.warnings and found.numbers["ambiguity"] > found.numbers["limit"] == 0.9
    assert found.refuses(Scope.RECORDING) and not found.refuses(Scope.ANY)
    assert found not in cal.quality.problems()


def test_a_camera_that_dropped_frames_throughout_is_calibrated_with_a_warning() -> None:
    # a third of the frames, in runs of three kept or lost: the correlation bridges the gaps (calib.sync), the
    # refinement on the recorded frames finds the offset; warned about, not refused
    rng = np.random.default_rng(7)
    hand, eye, truth = simulate_streams(World.random(rng), rng, hand_rate_hz=500.0, eye_rate_hz=30.0,
                                        duration_s=30.0, time_offset_s=-0.008, eye_noise=EYE_NOISE)  # fmt: skip
    eye = eye.select(np.repeat(np.random.default_rng(3).random(len(eye) // 3 + 1) < 0.4, 3)[: len(eye)])
    cal = calibrate(hand, eye, CalibrationOptions(max_offset_s=1.0))
    assert cal.time_offset_s == pytest.approx(truth.time_offset_s, abs=5 * cal.uncertainty.time_offset_s)
    (warned,) = [w for w in cal.quality.warnings if w.startswith("the eye stream has gaps throughout")]
    assert int(re.search(r"\((\d+) of more than 2\.5 periods", warned)[1]) > 50, warned  # type: ignore[index]
    assert not cal.quality.problems(Scope.RECORDING)


def test_low_rates_and_heavy_noise_the_refinement_recovers_the_offset() -> None:
    """The paper's simulation at its noisiest: 25 Hz robot, 33 Hz camera, 1 mm / 1 deg on every pose of both.

    The correlation peak is weak and tens of ms off (documented: ``_refinement_basin_s``); the pipeline says so and
    leaves the offset to the refinement, which uses every sample: its offset is within 2 ms and within 3 of its
    reported sigmas."""
    rng = np.random.default_rng(1)
    noise = (np.deg2rad(1.0), 0.001)
    hand, eye, truth = simulate_streams(
        World.random(rng), rng, hand_rate_hz=25, eye_rate_hz=100 / 3, duration_s=30, time_offset_s=-0.3,
        hand_noise=noise, eye_noise=noise,
    )  # fmt: skip
    cal = calibrate(hand, eye, CalibrationOptions(max_offset_s=2.0))
    assert any("weak correlation peak" in w and "the joint refinement decides the offset" in w
               for w in cal.quality.warnings), cal.quality.warnings  # fmt: skip
    assert cal.method == "refined" and cal.uncertainty is not None
    error_s = abs(cal.time_offset_s - truth.time_offset_s)
    assert error_s < 2e-3
    assert error_s < 3 * cal.uncertainty.time_offset_s, (error_s, cal.uncertainty.time_offset_s)
