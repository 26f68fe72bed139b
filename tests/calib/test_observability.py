"""Observability of hand_T_eye from the refinement's information matrix: degenerate motions are found (which
direction, in the hand frame, how badly), a known component can be fixed, and ordinary 3-D motion is not flagged."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.errors import CalibrationError
from calib.observability import MAX_TRANSLATION_SIGMA_M, FixSyntaxError, parse_fix
from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.simulation import World, simulate_streams


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two lines (sign-free), degrees."""
    c = abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.rad2deg(np.arccos(min(1.0, c))))


def _hand_axis(world: World) -> np.ndarray:
    """The hand's common rotation axis in the hand frame, from two of its poses."""
    h = world.base_T_hand([1.0, 3.0])
    rv = se3.rotvec_from_matrix(h[0, :3, :3].T @ h[1, :3, :3])
    return rv / np.linalg.norm(rv)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ordinary_3d_motion_is_not_flagged(seed: int) -> None:
    rng = np.random.default_rng(seed)
    hand, eye, _ = simulate_streams(World.random(rng), rng, duration_s=20, time_offset_s=0.03)
    obs = calibrate(hand, eye).quality.observability
    assert obs is not None
    assert obs.problems() == []
    assert obs.translation.ratio < 3.0 and obs.rotation.ratio < 3.0
    assert obs.translation.sigmas[0] < 0.2 * MAX_TRANSLATION_SIGMA_M


def test_planar_motion_flags_translation_along_the_common_axis_and_fix_resolves_it() -> None:
    rng = np.random.default_rng(3)
    world = World.random(rng, motion="planar")
    hand, eye, truth = simulate_streams(world, rng, duration_s=30, time_offset_s=0.05)
    cal = calibrate(hand, eye)
    obs = cal.quality.observability
    assert obs is not None
    assert obs.translation.unconstrained and not obs.rotation.unconstrained
    assert _angle_deg(obs.translation.directions[0], _hand_axis(world)) < 1.0
    (problem,) = (p.message for p in cal.quality.problems())
    assert "translation of hand_T_eye along hand-frame" in problem and "--fix hand_T_eye.z=" in problem
    assert cal.uncertainty is not None and not cal.uncertainty.translation_m[2] < 1.0  # no small sigma for it
    # The rotation and the in-plane translation are determined; the mounting height is not.
    assert se3.rotation_error_rad(cal.hand_T_eye, truth.hand_T_eye) < np.deg2rad(0.05)
    np.testing.assert_allclose(cal.hand_T_eye[:2, 3], truth.hand_T_eye[:2, 3], atol=3e-4)

    z = float(truth.hand_T_eye[2, 3])
    fixed = calibrate(hand, eye, CalibrationOptions(fixed=(parse_fix(f"hand_T_eye.z={z}"),)))
    assert fixed.quality.problems() == []
    assert fixed.hand_T_eye[2, 3] == pytest.approx(z, abs=1e-12)
    np.testing.assert_allclose(fixed.hand_T_eye[:3, 3], truth.hand_T_eye[:3, 3], atol=3e-4)
    assert fixed.uncertainty is not None and fixed.uncertainty.translation_m[2] == 0.0
    assert fixed.quality.summary()["observability"]["fixed"] == {"hand_T_eye.z": z}


def test_rotation_about_one_axis_flags_rotation_about_and_translation_along_it() -> None:
    rng = np.random.default_rng(4)
    world = World.random(rng, motion="single-axis")
    hand, eye, _ = simulate_streams(world, rng, duration_s=30, time_offset_s=-0.04)
    cal = calibrate(hand, eye)
    obs = cal.quality.observability
    assert obs is not None
    assert obs.translation.unconstrained and obs.rotation.unconstrained
    axis = _hand_axis(world)
    assert _angle_deg(obs.rotation.directions[0], axis) < 1.0
    # Turning X about the axis also moves its translation: two translation directions are free, the axis
    # among them; the third stays well determined, as do the rotation's other two.
    assert obs.translation.n_unconstrained == 2 and obs.rotation.n_unconstrained == 1
    free_plane_normal = np.cross(obs.translation.directions[0], obs.translation.directions[1])
    assert abs(90.0 - _angle_deg(free_plane_normal, axis)) < 1.0
    assert obs.translation.sigmas[2] < 1e-3 and obs.rotation.sigmas[1] < np.deg2rad(0.05)
    summary = cal.quality.summary()["observability"]
    assert summary["translation_mm"]["unconstrained_directions"] == 2
    assert len(summary["problems"]) == 3


def test_fix_syntax() -> None:
    assert parse_fix("hand_T_eye.z=0.05").axis == 2
    assert parse_fix(" hand_T_eye.x = -12.5mm ").value_m == pytest.approx(-0.0125)
    for bad in ("hand_T_eye.q=1", "z=0.05", "hand_T_eye.z=", "hand_T_eye.z=abc", "hand_T_eye.z=100"):
        with pytest.raises(FixSyntaxError):
            parse_fix(bad)
    rng = np.random.default_rng(5)
    hand, eye, _ = simulate_streams(World(), rng, duration_s=10)
    with pytest.raises(CalibrationError, match="refined"):
        calibrate(hand, eye, CalibrationOptions(method="chess", fixed=(parse_fix("hand_T_eye.z=0.05"),)))
