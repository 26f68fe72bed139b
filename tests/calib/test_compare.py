"""Comparing calibrations of one rig: differences in combined sigmas, verdicts, weighted mean."""

from __future__ import annotations

import numpy as np
import pytest

from calib import se3
from calib.compare import ResultSummary, compare_pair, sigmas_from_mahalanobis, weighted_mean
from calib.errors import CalibrationError

X = se3.matrix_from_pos_rotvec([0.03, -0.05, 0.09], [0.2, -0.3, 1.4])
SIG_R = np.deg2rad([0.05, 0.05, 0.05])
SIG_T = np.array([0.001, 0.001, 0.001])


def _result(name: str, d_t=(0.0, 0.0, 0.0), d_r=(0.0, 0.0, 0.0), d_off=0.0, scale=1.0) -> ResultSummary:  # type: ignore[no-untyped-def]
    x = X.copy()
    x[:3, :3] = se3.matrix_from_pos_rotvec(np.zeros(3), np.asarray(d_r))[:3, :3] @ X[:3, :3]
    x[:3, 3] = X[:3, 3] + np.asarray(d_t)
    return ResultSummary(name, x, 0.01 + d_off, 1e-4 * scale, SIG_R * scale, SIG_T * scale)


def test_mahalanobis_to_sigmas_matches_the_gaussian_for_one_dof() -> None:
    assert sigmas_from_mahalanobis(4.0, 1) == pytest.approx(2.0, rel=1e-9)
    # 3 dof: the 95.4 % quantile of chi2(3) is 8.02, which is "2 sigma"
    assert sigmas_from_mahalanobis(8.025, 3) == pytest.approx(2.0, abs=0.01)


def test_differences_and_verdicts() -> None:
    a = _result("a")
    # 1 mm along x with 1 mm per result: combined sigma sqrt(2) mm, well within 2 sigma
    ok = compare_pair(a, _result("b", d_t=(0.001, 0.0, 0.0)))
    assert ok.translation_mm == pytest.approx(1.0, rel=1e-9)
    assert ok.translation_delta_mm == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)
    assert ok.z_translation < 1.0 and ok.consistent
    # 6 mm apart: far outside
    far = compare_pair(a, _result("b", d_t=(0.006, 0.0, 0.0)))
    assert far.z_translation > 3.0 and not far.consistent
    # a rotation of 0.3 deg about z against 0.07 deg combined
    rot = compare_pair(a, _result("b", d_r=(0.0, 0.0, np.deg2rad(0.3))))
    assert rot.rotation_deg == pytest.approx(0.3, rel=1e-6)
    assert rot.rotation_delta_deg == pytest.approx([0.0, 0.0, 0.3], abs=1e-6)
    assert not rot.consistent and rot.z_translation < 0.1
    # the offset alone decides: 0.5 ms against 0.14 ms combined
    off = compare_pair(a, _result("b", d_off=0.0005))
    assert off.offset_ms == pytest.approx(0.5) and off.z_offset == pytest.approx(0.5 / np.hypot(0.1, 0.1))
    assert not off.consistent
    # the same differences with ten times the sigmas are consistent
    assert compare_pair(_result("a", scale=10), _result("b", d_t=(0.006, 0, 0), d_off=0.0005, scale=10)).consistent


def test_weighted_mean_weights_by_inverse_variance() -> None:
    a = _result("a", d_t=(0.002, 0.0, 0.0))
    b = _result("b", d_t=(-0.001, 0.0, 0.0), d_off=0.001, scale=0.5)  # 4x the weight
    m = weighted_mean([a, b])
    assert m.hand_T_eye[0, 3] == pytest.approx(X[0, 3] + (0.002 * 1 + -0.001 * 4) / 5, abs=1e-12)
    assert m.sigma_translation_m == pytest.approx(1.0 / np.sqrt(1 / 1e-6 + 1 / 0.25e-6))
    assert m.time_offset_s == pytest.approx(0.01 + 0.001 * 4 / 5)
    assert np.allclose(m.hand_T_eye[:3, :3].T @ m.hand_T_eye[:3, :3], np.eye(3))


def test_from_json_reads_the_calibrate_poses_document_and_refuses_others() -> None:
    doc = {
        "hand_T_eye": X.tolist(),
        "time_offset_s": 0.02,
        "quality": {"uncertainty": {"time_offset_s": 1e-4, "rotation_deg": [0.05] * 3, "translation_mm": [1.0] * 3}},
    }
    s = ResultSummary.from_json(doc, "r.json")
    assert s.sigma_translation_m == pytest.approx([0.001] * 3) and s.time_offset_s == 0.02
    with pytest.raises(CalibrationError, match="uncertainties"):
        ResultSummary.from_json({"hand_T_eye": X.tolist(), "time_offset_s": 0.0, "quality": {}}, "bad.json")
    bad = dict(doc, hand_T_eye=(2 * X).tolist())
    with pytest.raises(CalibrationError, match="orthonormal"):
        ResultSummary.from_json(bad, "bad.json")
