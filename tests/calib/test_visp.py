"""Real data: ViSP's eye-in-hand set (a Franka Panda with a RealSense on its flange, 8 views of a chessboard).

Detection + PnP on the real images, then hand-eye with OpenCV's Park solver and with the screw solver of [13] on
every pose pair, compared with the reference hand_T_eye ViSP publishes for this data (see ../shared/data/README.md).
"""

from __future__ import annotations

import logging
import re
from itertools import combinations
from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.classic import solve_classic
from calib.handeye import solve_handeye_screw
from calib.pairs import MotionPairs
from calib.vision.board import BoardSpec
from calib.vision.intrinsics import load_intrinsics
from calib.vision.target import TargetDetector

logger = logging.getLogger(__name__)

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared"
VISP = SHARED / "data" / "visp_eye_in_hand"
N_VIEWS = 8
#: the reference end-effector -> camera transform published with the data
REF_T_M = np.array([0.05772, -0.03392, -0.04228])
REF_THETA_U = np.array([0.001784, 0.009174, 1.581782])
TOL_M = 2e-3
TOL_DEG = 0.2


def _pose_vector(path: Path) -> np.ndarray:
    """ViSP's ``vpPoseVector`` YAML: ``data:`` followed by six ``- [value]`` rows (t in m, theta-u in rad)."""
    text = path.read_text()
    body = text.split("data:", 1)[1]
    values = [float(v) for v in re.findall(r"\[\s*([-+0-9.eE]+)\s*\]", body)]
    if len(values) != 6:
        raise ValueError(f"{path}: expected 6 values, got {len(values)}")
    return np.array(values)


@pytest.fixture(scope="module")
def visp_views() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``base_T_hands (8, 4, 4)``, ``target_T_eyes (8, 4, 4)`` and the reprojection RMS per view (px)."""
    if not VISP.is_dir():
        pytest.skip("../shared/data/visp_eye_in_hand is not present")
    intr = load_intrinsics(VISP / "franka_camera.xml")
    detector = TargetDetector(BoardSpec.chessboard(9, 6, 0.0236), intr.K, intr.D)
    hands, eyes, rms = [], [], []
    for k in range(1, N_VIEWS + 1):
        det = detector.detect((VISP / f"franka_image-{k}.png").read_bytes())
        assert det.ok, f"view {k}: {det.reason}"
        assert det.image_size == intr.image_size
        vec = _pose_vector(VISP / f"franka_pose_rPe_{k}.yaml")
        hands.append(se3.matrix_from_pos_rotvec(vec[:3], vec[3:]))
        eyes.append(det.target_T_eye)
        rms.append(det.reprojection_rms_px)
    return np.array(hands), np.array(eyes), np.array(rms)


def _errors(hand_T_eye: np.ndarray) -> tuple[float, float]:
    ref = se3.matrix_from_pos_rotvec(REF_T_M, REF_THETA_U)
    return float(se3.translation_error(hand_T_eye, ref)), float(np.rad2deg(se3.rotation_error_rad(hand_T_eye, ref)))


def test_every_view_detected_with_subpixel_reprojection(visp_views: tuple[np.ndarray, ...]) -> None:
    _, _, rms = visp_views
    logger.info("ViSP reprojection RMS per view (px): %s", np.round(rms, 3))
    assert np.all(rms < 1.0)


def test_park_matches_the_reference(visp_views: tuple[np.ndarray, ...]) -> None:
    hands, eyes, _ = visp_views
    sol = solve_classic(hands, eyes, "park")
    err_m, err_deg = _errors(sol.hand_T_eye)
    logger.info("ViSP park: %.3f mm, %.4f deg from the reference", err_m * 1e3, err_deg)
    assert err_m < TOL_M and err_deg < TOL_DEG, (err_m, err_deg)


def test_screw_solver_on_all_pairs_matches_the_reference(visp_views: tuple[np.ndarray, ...]) -> None:
    hands, eyes, _ = visp_views
    i, j = np.array(list(combinations(range(N_VIEWS), 2))).T
    pairs = MotionPairs.from_motions(se3.relative(hands[i], hands[j]), se3.relative(eyes[i], eyes[j]))
    sol = solve_handeye_screw(pairs)
    err_m, err_deg = _errors(sol.hand_T_eye)
    logger.info("ViSP screw [13]: %.3f mm, %.4f deg from the reference", err_m * 1e3, err_deg)
    assert err_m < TOL_M and err_deg < TOL_DEG, (err_m, err_deg)
