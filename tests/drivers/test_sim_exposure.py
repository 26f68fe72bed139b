"""The simulated camera's exposure: sub-frame plans, motion blur and a rolling shutter rendered, checked against
the corners OpenCV detects in them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.errors import DriverError
from drivers.sim.exposure import SensorTiming, plan_exposure
from drivers.sim.render import BoardRenderer, CharucoSpec, default_intrinsics
from drivers.sim.synthetic_camera import SyntheticCameraDriver

SPEC = CharucoSpec()
WIDTH, HEIGHT = 1280, 720
K = default_intrinsics(WIDTH, HEIGHT)
SPEED_M_S = 0.2  # the board slides sideways at 0.5 m: 0.2 m/s is about 370 px/s


def sliding_pose(t_s: np.ndarray) -> np.ndarray:
    """eye_T_target (N, 4, 4): the board 0.5 m ahead, sliding along the camera's x axis (t = 0: centred)."""
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, 3] = np.column_stack([-0.12 + SPEED_M_S * t, np.full_like(t, -0.09), np.full_like(t, 0.5)])
    return poses


def detect(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners found (M, 2) pixels and their board points (M, 3)."""
    board = SPEC.make_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(image)
    assert ids is not None and len(ids) >= 20, "board not detected"
    return corners.reshape(-1, 2), board.getChessboardCorners()[ids.ravel()]


def project(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    cam = points @ pose[:3, :3].T + pose[:3, 3]
    uv = cam @ K.T
    return np.asarray(uv[:, :2] / uv[:, 2:3])


def render(timing: SensorTiming, renderer: BoardRenderer) -> np.ndarray:
    """The frame stamped at t = 0 (buffer timestamp) under ``timing``."""
    plan = plan_exposure(timing, SPEED_M_S / 0.5 * K[0, 0])
    poses = sliding_pose(plan.offsets_s.ravel()).reshape(plan.n_sub, plan.n_bands, 4, 4)
    return renderer.render_exposure(poses, plan.band_rows)


def test_the_ideal_camera_renders_one_instant() -> None:
    plan = plan_exposure(SensorTiming(), 5000.0)
    assert (plan.n_sub, plan.n_bands) == (1, 1)
    np.testing.assert_array_equal(plan.offsets_s, [[0.0]])


def test_plans_follow_the_motion() -> None:
    blur = SensorTiming(8e-3)
    assert plan_exposure(blur, 0.0).n_sub == 1  # a board at rest needs no sub-frames
    assert plan_exposure(blur, 500.0).n_sub == 4  # 4 px smear, one sub-frame per pixel
    rolling = SensorTiming(0.0, "rolling", 30e-6, "start_of_exposure", HEIGHT)
    slow, fast = plan_exposure(rolling, 100.0), plan_exposure(rolling, 1000.0)
    assert 2 <= slow.n_bands < fast.n_bands
    rows_per_band = np.diff(fast.band_rows, axis=1)
    assert fast.band_rows[0, 0] == 0 and fast.band_rows[-1, 1] == HEIGHT and np.all(rows_per_band >= 1)
    # each band is posed at its middle row's own instant
    np.testing.assert_allclose(fast.offsets_s[0], fast.band_mid_rows * 30e-6)


@pytest.mark.parametrize("source", ["start_of_exposure", "start_of_readout", "end_of_frame"])
def test_the_stamp_convention_places_the_exposure(source: str) -> None:
    timing = SensorTiming(6e-3, "rolling", 25e-6, source, HEIGHT)
    readout = (HEIGHT - 1) * 25e-6
    mid = {"start_of_exposure": 0.5 * readout + 3e-3, "start_of_readout": 0.5 * readout - 3e-3,
           "end_of_frame": -0.5 * readout - 3e-3}[source]  # fmt: skip
    assert timing.mid_exposure_after_stamp_s() == pytest.approx(mid)
    plan = plan_exposure(timing, 300.0)
    assert float(plan.offsets_s.mean()) == pytest.approx(mid, abs=0.5 * readout / plan.n_bands + 1e-9)


def test_a_board_at_rest_renders_the_same_whatever_the_shutter() -> None:
    renderer = BoardRenderer(SPEC, K, WIDTH, HEIGHT)
    still = np.tile(sliding_pose(np.zeros(1))[0], (1, 12, 1, 1))
    rows = np.column_stack([np.arange(12) * 60, np.arange(1, 13) * 60])
    rolled = renderer.render_exposure(still, rows).astype(int)
    single = renderer.render(still[0, 0]).astype(int)
    assert np.abs(rolled - single).max() <= 2 and np.abs(rolled - single).mean() < 0.05


def test_rolling_shutter_rows_are_exposed_at_their_own_instants() -> None:
    """Each detected corner sits where the board was when its row was exposed, not at one instant."""
    renderer = BoardRenderer(SPEC, K, WIDTH, HEIGHT)
    line_delay = 40e-6
    timing = SensorTiming(0.0, "rolling", line_delay, "start_of_exposure", HEIGHT)
    found, points = detect(render(timing, renderer))
    t_row = found[:, 1] * line_delay  # the row's exposure instant after the stamp
    at_own_row = np.array([project(sliding_pose(t)[0], p[None])[0] for t, p in zip(t_row, points, strict=True)])
    at_one_instant = project(sliding_pose(np.array([float(t_row.mean())]))[0], points)
    own = np.linalg.norm(found - at_own_row, axis=1)
    single = np.linalg.norm(found - at_one_instant, axis=1)
    still_found, still_points = detect(renderer.render(sliding_pose(np.zeros(1))[0]))
    floor = np.linalg.norm(still_found - project(sliding_pose(np.zeros(1))[0], still_points), axis=1)
    # as close as the detector gets on a board at rest (~0.1 px), and without a bias along the motion
    assert np.median(own) < 1.2 * np.median(floor) + 0.02 and own.max() < 2 * floor.max() + 0.05
    assert abs(float(np.mean(found[:, 0] - at_own_row[:, 0]))) < 0.02
    assert single.max() > 1.5  # the skew a global model misses: ~370 px/s over ~300 rows of 40 us


def test_motion_blur_is_centred_on_the_middle_of_the_exposure() -> None:
    renderer = BoardRenderer(SPEC, K, WIDTH, HEIGHT)
    timing = SensorTiming(10e-3, "global", 0.0, "start_of_exposure", HEIGHT)  # ~3.7 px smear
    image = render(timing, renderer)
    found, points = detect(image)
    err = np.linalg.norm(found - project(sliding_pose(np.array([5e-3]))[0], points), axis=1)
    assert np.median(err) < 0.15
    sharp = renderer.render(sliding_pose(np.array([5e-3]))[0])
    # a smeared edge: fewer strong horizontal gradients than the sharp frame at the same instant
    grad = [np.percentile(np.abs(np.diff(im.astype(int), axis=1)), 99.5) for im in (image, sharp)]
    assert grad[0] < 0.6 * grad[1]


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"exposure_ms": -1.0}, "exposure_ms must be finite and >= 0"),
        ({"exposure_ms": 40.0}, "exposure 40 ms is longer than the frame period 33.333 ms"),
        ({"shutter": "rolling", "line_delay_us": -5.0}, "line_delay_us must be finite and >= 0"),
        ({"shutter": "rolling", "line_delay_us": 50.0}, "readout 35.950 ms"),
        ({"line_delay_us": 30.0}, "a global shutter has no line delay"),
        ({"shutter": "curtain"}, "shutter must be one of global, rolling"),
        ({"timestamp": "middle"}, "timestamp must be one of"),
    ],
)
def test_impossible_camera_timings_are_refused(options: dict[str, object], words: str) -> None:
    with pytest.raises(DriverError, match=words.replace(".", r"\.")):
        SyntheticCameraDriver(pose_at=sliding_pose, **options)


def test_the_camera_says_its_timing() -> None:
    cam = SyntheticCameraDriver(
        pose_at=sliding_pose, exposure_ms=5.0, shutter="rolling", line_delay_us=30.0, timestamp="start_of_readout"
    )
    assert cam.describe()["camera_timing"] == {
        "exposure_ms": 5.0, "exposure_mode": "manual", "shutter": "rolling", "line_delay_us": 30.0,
        "timestamp_source": "start_of_readout", "frame_width": 1280, "frame_height": 720,
    }  # fmt: skip


def _tumbling_pose(t_s: np.ndarray) -> np.ndarray:
    """eye_T_target (N, 4, 4): the board 0.45 m ahead, sliding and turning (its fastest outer corner ~196 px/s
    at 640x480: ~1.6 px of smear in an 8 ms exposure, below the planner's 2 px limit)."""
    t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    for pose, ti in zip(poses, t, strict=True):
        pose[:3, :3] = cv2.Rodrigues(axis * (0.25 + 0.9 * ti))[0] @ cv2.Rodrigues(np.array([0.0, 0.0, 0.3]))[0]
        pose[:3, 3] = np.array([-0.06 + 0.13 * ti, 0.01, 0.45]) - pose[:3, :3] @ np.array([0.12, 0.09, 0.0])
    return poses


def _corners(image: np.ndarray) -> dict[int, np.ndarray]:
    corners, ids, _, _ = cv2.aruco.CharucoDetector(SPEC.make_board()).detectBoard(image)
    assert ids is not None and len(ids) >= 20, "board not detected"
    return {int(i): c for i, c in zip(ids.ravel(), corners.reshape(-1, 2), strict=True)}


def test_the_planned_exposure_renders_what_a_brute_force_exposure_renders(monkeypatch: pytest.MonkeyPatch) -> None:
    """A rolling-shutter frame (8 ms, 30 us rows) of a board sliding and turning, rendered from its exposure plan
    (sub-frames <= SUBFRAME_STEP_PX apart, the homography interpolated between bands) against brute force: every
    2-row band drawn at its own 16 instants across its own exposure, no interpolation. They agree to a few grey
    levels and the corners detected in them to hundredths of a pixel (up to a tenth where two sub-frames a pixel
    apart are a double edge to the corner detector; on the default station's plan at the 2 px limit, measured up
    to ~0.3 px, and below 0.06 px with sub-frames 0.25 px apart); one instant for all rows is several times
    further off."""
    width, height = 640, 480
    k = default_intrinsics(width, height)
    renderer = BoardRenderer(SPEC, k, width, height)
    timing = SensorTiming(8e-3, "rolling", 30e-6, "start_of_readout", height)
    stamp_s = 0.3
    plan = plan_exposure(timing, 190.0)
    assert plan.n_sub == 2 and plan.n_bands >= 3
    poses = _tumbling_pose(stamp_s + plan.offsets_s.ravel()).reshape(plan.n_sub, plan.n_bands, 4, 4)
    planned = renderer.render_exposure(poses, plan.band_rows)
    slices, band = 16, 2
    rows = np.column_stack([np.arange(0, height, band), np.arange(band, height + band, band)])
    mid = 0.5 * (rows[:, 0] + rows[:, 1] - 1)
    offsets = ((np.arange(slices) + 0.5) / slices * timing.exposure_s)[:, None] + mid[None, :] * 30e-6
    offsets -= timing.start_before_stamp_s()
    brute_poses = _tumbling_pose(stamp_s + offsets.ravel()).reshape(slices, len(rows), 4, 4)
    with monkeypatch.context() as m:  # each band at its own pose: the renderer's bands without interpolation
        m.setattr(BoardRenderer, "_accumulate_rolling", lambda *args: False)
        brute = renderer.render_exposure(brute_poses, rows)
    one_instant = renderer.render(_tumbling_pose(np.array([stamp_s + timing.mid_exposure_after_stamp_s()]))[0])
    diff = np.abs(planned.astype(int) - brute.astype(int))
    assert diff.mean() < 0.25 and diff.max() <= 32, (diff.mean(), diff.max())  # measured 0.14, 20
    truth = _corners(brute)
    got, naive = _corners(planned), _corners(one_instant)
    err = np.array([np.linalg.norm(got[i] - truth[i]) for i in truth if i in got])
    off = np.array([np.linalg.norm(naive[i] - truth[i]) for i in truth if i in naive])
    # measured: 0.019 px median, 0.12 px at most; one instant 0.14 and 0.42 px (the rolling shutter's skew)
    assert len(err) >= 30 and np.median(err) < 0.04 and err.max() < 0.2, (np.median(err), err.max())
    assert np.median(off) > 3 * np.median(err) and off.max() > 0.3, (np.median(off), off.max())
