"""Intrinsic calibration from rendered and from projected views, its refusals, and the intrinsics file formats."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.errors import DetectionError, InsufficientMotionError
from calib.vision.detection import detect_stream
from calib.vision.intrinsics import Intrinsics, IntrinsicsError, calibrate_intrinsics, image_coverage, load_intrinsics
from calib.vision.target import TargetDetector
from tests.calib.rendering import CHARUCO, SIZE_720P, jpeg, look_at, pinhole, random_pose, render

K_TRUE = pinhole(SIZE_720P)
VISP_XML = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "visp_eye_in_hand" / "franka_camera.xml"


def _project(pose: np.ndarray, K: np.ndarray, D: np.ndarray | None = None) -> np.ndarray:
    uv, _ = cv2.projectPoints(CHARUCO.object_points(), cv2.Rodrigues(pose[:3, :3])[0], pose[:3, 3], K, D)
    return uv.reshape(-1, 2)


def _synthetic_views(
    poses: list[np.ndarray], rng: np.random.Generator, noise_px: float = 0.1, D: np.ndarray | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    views = []
    for pose in poses:
        uv = _project(pose, K_TRUE, D) + rng.normal(0.0, noise_px, (CHARUCO.n_corners, 2))
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < SIZE_720P[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < SIZE_720P[1])
        views.append((uv[inside], CHARUCO.object_points()[inside]))
    return views


def _spread_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [random_pose(CHARUCO, rng, max_tilt_deg=45.0) for _ in range(n)]


@pytest.fixture(scope="module")
def rendered_views() -> list[tuple[np.ndarray, np.ndarray]]:
    """Corners detected (without intrinsics) in 20 rendered 1280x720 JPEG frames."""
    rng = np.random.default_rng(5)
    frames = [(k, jpeg(render(CHARUCO, K_TRUE, SIZE_720P, p, rng))) for k, p in enumerate(_spread_poses(rng, 20))]
    found = detect_stream(frames, CHARUCO, processes=1)
    assert len(found) >= 18, found.summary()
    assert found.image_size == SIZE_720P
    return found.views()


def test_intrinsics_recovered_from_rendered_views(rendered_views: list[tuple[np.ndarray, np.ndarray]]) -> None:
    intr = calibrate_intrinsics(rendered_views, SIZE_720P)
    assert intr.rms_px < 0.3
    assert abs(intr.fx / K_TRUE[0, 0] - 1.0) < 0.005 and abs(intr.fy / K_TRUE[1, 1] - 1.0) < 0.005
    assert abs(intr.K[0, 2] - K_TRUE[0, 2]) < 3.0 and abs(intr.K[1, 2] - K_TRUE[1, 2]) < 3.0
    assert np.all(np.abs(intr.D[:2]) < 0.05)
    assert len(intr.views_used) == len(intr.per_view_rms) >= 18
    assert np.all(np.isfinite(intr.std_fx_fy_cx_cy)) and np.all(intr.std_fx_fy_cx_cy < 5.0)
    # a rendered frame, detected with the calibrated intrinsics, gives back its pose
    pose = look_at(CHARUCO, 0.45, np.deg2rad([15.0, 25.0, 0.0]))
    image = render(CHARUCO, K_TRUE, SIZE_720P, pose, np.random.default_rng(0))
    det = TargetDetector(CHARUCO, intr.K, intr.D).detect(image)
    assert det.ok and det.eye_T_target is not None
    assert np.linalg.norm(det.eye_T_target[:3, 3] - pose[:3, 3]) < 3e-3


def test_distortion_is_recovered_from_projected_views() -> None:
    rng = np.random.default_rng(6)
    D = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])
    poses = _spread_poses(rng, 30)
    # also views near the image borders, where distortion shows
    for x, y in [(-0.2, -0.12), (0.2, -0.12), (-0.2, 0.12), (0.2, 0.12)]:
        poses.append(look_at(CHARUCO, 0.45, np.deg2rad(rng.normal(0, 15, 3)), (x, y)))
    intr = calibrate_intrinsics(_synthetic_views(poses, rng, 0.1, D), SIZE_720P, flags=cv2.CALIB_FIX_K3)
    assert intr.rms_px < 0.2
    np.testing.assert_allclose(intr.D[:4], D[:4], atol=0.01)
    assert abs(intr.fx / K_TRUE[0, 0] - 1.0) < 0.005


def test_view_selection_is_deterministic_and_capped() -> None:
    rng = np.random.default_rng(7)
    views = _synthetic_views(_spread_poses(rng, 60), rng)
    a = calibrate_intrinsics(views, SIZE_720P, max_views=25)
    b = calibrate_intrinsics(views, SIZE_720P, max_views=25)
    assert len(a.views_used) <= 25
    np.testing.assert_array_equal(a.views_used, b.views_used)
    np.testing.assert_array_equal(a.K, b.K)
    assert abs(a.fx / K_TRUE[0, 0] - 1.0) < 0.005


def test_too_few_views_are_refused() -> None:
    rng = np.random.default_rng(8)
    views = _synthetic_views(_spread_poses(rng, 5), rng)
    with pytest.raises(InsufficientMotionError, match=r"only 5 of 5 views .*need 8"):
        calibrate_intrinsics(views, SIZE_720P)
    # views with a handful of corners do not count
    tiny = [(img[:4], obj[:4]) for img, obj in _synthetic_views(_spread_poses(rng, 12), rng)]
    with pytest.raises(InsufficientMotionError, match="only 0 of 12"):
        calibrate_intrinsics(tiny, SIZE_720P)


def test_fronto_parallel_views_are_refused() -> None:
    rng = np.random.default_rng(9)
    poses = []
    for _ in range(20):  # in-plane rotations and a jitter of about 0.2 deg: the board always faces the camera
        tilt = np.deg2rad([0.0, 0.0, rng.uniform(-90, 90)]) + rng.normal(0, 0.003, 3)
        offset = (rng.uniform(-0.15, 0.15), rng.uniform(-0.08, 0.08))
        poses.append(look_at(CHARUCO, rng.uniform(0.3, 0.6), tilt, offset))
    with pytest.raises(InsufficientMotionError, match=r"normals spread only \d+\.\d deg"):
        calibrate_intrinsics(_synthetic_views(poses, rng), SIZE_720P)


def test_poor_coverage_and_poor_fit_are_refused() -> None:
    rng = np.random.default_rng(10)
    far = [look_at(CHARUCO, 2.5, Rotation.random(random_state=k).as_rotvec() * 0.4) for k in range(12)]
    views = _synthetic_views(far, rng)
    assert image_coverage([v[0] for v in views], SIZE_720P) < 0.1
    with pytest.raises(InsufficientMotionError, match="covers only"):
        calibrate_intrinsics(views, SIZE_720P)
    noisy = _synthetic_views(_spread_poses(rng, 20), rng, noise_px=3.0)
    with pytest.raises(IntrinsicsError, match=r"RMS reprojection error \d+\.\d+ px"):
        calibrate_intrinsics(noisy, SIZE_720P)


def test_malformed_views_are_refused() -> None:
    obj = CHARUCO.object_points()
    with pytest.raises(DetectionError, match="view 0: 3 image points but 35"):
        calibrate_intrinsics([(np.zeros((3, 2)), obj)], SIZE_720P)
    with pytest.raises(DetectionError, match="plane z = 0"):
        calibrate_intrinsics([(np.zeros((35, 2)), obj + np.array([0.0, 0.0, 0.1]))], SIZE_720P)
    with pytest.raises(DetectionError, match="image size"):
        calibrate_intrinsics([], (0, 720))


# -- files ------------------------------------------------------------------------------------------------
def test_json_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    intr = calibrate_intrinsics(_synthetic_views(_spread_poses(rng, 15), rng), SIZE_720P)
    path = tmp_path / "camera.json"
    path.write_text(intr.to_json())
    doc = json.loads(path.read_text())
    assert doc["width"] == 1280 and doc["height"] == 720 and doc["views_used"] == len(intr.views_used)
    loaded = load_intrinsics(path)
    np.testing.assert_allclose(loaded.K, intr.K)
    np.testing.assert_allclose(loaded.D, intr.D)
    assert loaded.image_size == SIZE_720P and np.isnan(loaded.rms_px)


@pytest.mark.parametrize("suffix", [".yaml", ".xml"])
def test_opencv_file_storage(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"camera{suffix}"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", K_TRUE)
    fs.write("distortion_coefficients", np.array([[0.1, -0.2, 0.001, 0.002, 0.03]]))
    fs.release()
    intr = load_intrinsics(path)
    np.testing.assert_allclose(intr.K, K_TRUE)
    np.testing.assert_allclose(intr.D, [0.1, -0.2, 0.001, 0.002, 0.03])
    assert intr.image_size == (1280, 720)


VISP_TEXT = """<?xml version="1.0"?>
<root>
  <camera>
    <name>Camera</name>
    <image_width>640</image_width>
    <image_height>480</image_height>
    <model>
      <type>perspectiveProjWithoutDistortion</type>
      <px>600.0</px><py>601.0</py><u0>320.5</u0><v0>240.5</v0>
    </model>
    <model>
      <type>perspectiveProjWithDistortion</type>
      <px>607.5</px><py>607.25</py><u0>323.5</u0><v0>243.25</v0>
      <kud>-0.05</kud><kdu>0.05</kdu>
    </model>
  </camera>
</root>
"""


def test_visp_xml(tmp_path: Path) -> None:
    path = tmp_path / "camera.xml"
    path.write_text(VISP_TEXT)
    intr = load_intrinsics(path)
    np.testing.assert_allclose(intr.K, [[607.5, 0, 323.5], [0, 607.25, 243.25], [0, 0, 1]])
    np.testing.assert_allclose(intr.D, [-0.05, 0, 0, 0, 0])
    assert intr.image_size == (640, 480)


def test_visp_file_from_the_shared_data() -> None:
    if not VISP_XML.is_file():
        pytest.skip("../shared/data/visp_eye_in_hand is not present")
    intr = load_intrinsics(VISP_XML)
    assert intr.image_size == (640, 480)
    np.testing.assert_allclose(intr.K[0, 0], 607.5931396484375)
    np.testing.assert_allclose(intr.K[:2, 2], [323.46282958984375, 243.25529479980469])
    assert not np.any(intr.D)


def test_bad_intrinsics_files(tmp_path: Path) -> None:
    with pytest.raises(IntrinsicsError, match="no such"):
        load_intrinsics(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "width": 640}')
    with pytest.raises(IntrinsicsError, match="lacks height"):
        load_intrinsics(bad)
    bad.write_text('{"K": [[-5, 0, 0], [0, 1, 0], [0, 0, 1]], "width": 640, "height": 480}')
    with pytest.raises(IntrinsicsError, match="positive focal"):
        load_intrinsics(bad)
    garbage = tmp_path / "camera.yaml"
    garbage.write_text("this is not: [an opencv file")
    with pytest.raises(IntrinsicsError):
        load_intrinsics(garbage)
    with pytest.raises(IntrinsicsError, match="4, 5, 8, 12 or 14"):
        Intrinsics.from_matrix(K_TRUE, [0.1, 0.2], SIZE_720P)
