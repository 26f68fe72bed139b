"""The simulated camera: rendering accuracy (detected and solved back with OpenCV), frame clock, stamps, drops."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from common.units import NS_PER_S
from drivers import registry
from drivers.base import Driver, Sample, host_time_ns
from drivers.errors import DriverError, DriverIOError, DriverTimeoutError
from drivers.sim.render import BoardRenderer, CharucoSpec, ExposureRamp, default_intrinsics, encode_jpeg
from drivers.sim.render_worker import RenderParams, RenderWorker
from drivers.sim.synthetic_camera import SyntheticCameraDriver
from tests.processes import child_dies_with_killed_parent
from tests.waiting import wait_until

MODES = pytest.mark.parametrize("render_process", [False, True], ids=["thread", "process"])

SPEC = CharucoSpec()
CENTER = np.array([0.12, 0.09, 0.0])  # middle of the default 240 x 180 mm board


def look_at_board(rotvec: np.ndarray, distance_m: float, shift_m: np.ndarray | None = None) -> np.ndarray:
    """eye_T_target (4, 4) of a camera ``distance_m`` in front of the board centre, board rotated by ``rotvec``."""
    pose = np.eye(4)
    pose[:3, :3] = cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64))[0]
    pose[:3, 3] = np.array([0.0, 0.0, distance_m]) - pose[:3, :3] @ CENTER
    if shift_m is not None:
        pose[:3, 3] += shift_m
    return pose


def random_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [
        look_at_board(rng.uniform(-0.55, 0.55, 3), rng.uniform(0.28, 0.6), rng.uniform(-0.03, 0.03, 3))
        for _ in range(n)
    ]


def solve_board_pose(image: np.ndarray, K: np.ndarray, D: np.ndarray | None) -> tuple[np.ndarray, int]:
    """Detect the ChArUco corners and solve the board pose with IPPE; (eye_T_target, corners used)."""
    board = SPEC.make_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(image)
    assert ids is not None and len(ids) >= 6, "board not detected"
    obj, img = board.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, D, flags=cv2.SOLVEPNP_IPPE)
    assert ok
    pose = np.eye(4)
    pose[:3, :3] = cv2.Rodrigues(rvec)[0]
    pose[:3, 3] = tvec.ravel()
    return pose, len(ids)


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in mm)."""
    rot = cv2.Rodrigues(estimate[:3, :3].T @ truth[:3, :3])[0]
    return float(np.degrees(np.linalg.norm(rot))), float(1000 * np.linalg.norm(estimate[:3, 3] - truth[:3, 3]))


# -- rendering ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("distorted", [False, True])
def test_rendered_board_solves_back_to_the_true_pose(distorted: bool) -> None:
    width, height = 1280, 720
    K = default_intrinsics(width, height)
    D = np.array([-0.21, 0.06, 4e-4, -3e-4, 0.0]) if distorted else None
    renderer = BoardRenderer(SPEC, K, width, height, D)
    rng = np.random.default_rng(11 + distorted)
    for truth in random_poses(rng, 5):
        image = renderer.render(truth)
        assert image.shape == (height, width) and image.dtype == np.uint8
        estimate, n = solve_board_pose(image, K, D)
        angle_deg, dist_mm = pose_error(estimate, truth)
        assert n >= 20
        assert angle_deg < 0.2 and dist_mm < 1.0, f"{angle_deg:.3f} deg, {dist_mm:.3f} mm"


def test_detected_corners_coincide_with_projected_corners() -> None:
    width, height = 1280, 720
    K = default_intrinsics(width, height)
    renderer = BoardRenderer(SPEC, K, width, height, blur_sigma_px=0.7, noise_sigma=2.0, rng=np.random.default_rng(3))
    truth = look_at_board(np.array([0.3, -0.2, 0.4]), 0.4)
    board = SPEC.make_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(renderer.render(truth))
    assert ids is not None and len(ids) == (SPEC.squares_x - 1) * (SPEC.squares_y - 1)
    expected, _ = cv2.projectPoints(board.getChessboardCorners()[ids.ravel()], truth[:3, :3], truth[:3, 3], K, None)
    residual = np.linalg.norm(corners.reshape(-1, 2) - expected.reshape(-1, 2), axis=1)
    assert residual.mean() < 0.15 and residual.max() < 0.5, residual


def test_board_behind_or_crossing_the_camera() -> None:
    K = default_intrinsics(320, 240)
    renderer = BoardRenderer(SPEC, K, 320, 240, background=90)
    behind = look_at_board(np.zeros(3), -0.4)
    assert np.all(renderer.render(behind) == 90)
    # Tilted 75 deg, 5 cm away, the sheet crosses the camera plane z = 0. Pixels whose ray meets the board
    # plane behind the camera must stay background (a bare homography would draw a mirrored board there).
    # Rolled 40 deg about the optical axis, so the horizon is diagonal and the bounding box alone does not help.
    roll = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(40)]))[0] @ cv2.Rodrigues(np.array([0.0, np.radians(75), 0]))[0]
    crossing = look_at_board(cv2.Rodrigues(roll)[0].ravel(), 0.05)
    image = renderer.render(crossing)
    rays = np.linalg.inv(K) @ np.vstack(
        [*np.meshgrid(np.arange(320.0), np.arange(240.0)), np.ones((240, 320))]
    ).reshape(3, -1)
    normal, origin = crossing[:3, 2], crossing[:3, 3]
    depth = (normal @ origin) / (normal @ rays)  # ray parameter where it meets the board plane
    behind_px = (depth < 0).reshape(240, 320)
    front_px = (depth > 0).reshape(240, 320)
    assert behind_px.sum() > 1000 and front_px.sum() > 1000
    core_behind = cv2.erode(behind_px.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert np.all(image[core_behind] == 90)
    assert np.any(image[front_px] != 90)


def test_gain_blur_noise_and_color() -> None:
    K = default_intrinsics(320, 240)
    pose = look_at_board(np.zeros(3), 0.4)
    plain = BoardRenderer(SPEC, K, 320, 240).render(pose)
    darker = BoardRenderer(SPEC, K, 320, 240).render(pose, gain=0.5)
    assert abs(darker.mean() - 0.5 * plain.mean()) < 1.0
    noisy_a = BoardRenderer(SPEC, K, 320, 240, noise_sigma=3.0, rng=np.random.default_rng(5)).render(pose)
    noisy_b = BoardRenderer(SPEC, K, 320, 240, noise_sigma=3.0, rng=np.random.default_rng(5)).render(pose)
    assert np.array_equal(noisy_a, noisy_b)  # seeded
    assert 2.0 < np.std(noisy_a.astype(float) - plain) < 4.0
    blurred = BoardRenderer(SPEC, K, 320, 240, blur_sigma_px=2.0).render(pose)
    assert np.abs(np.diff(blurred.astype(float), axis=1)).max() < np.abs(np.diff(plain.astype(float), axis=1)).max()
    color = BoardRenderer(SPEC, K, 320, 240, color=True).render(pose)
    assert color.shape == (240, 320, 3)
    ramp = ExposureRamp(0.5, 1.5, 4.0)
    assert ramp(0.0) == 0.5 and ramp(2.0) == 1.5 and ramp(1.0) == pytest.approx(1.0)


def test_invalid_board_and_camera_are_rejected() -> None:
    with pytest.raises(ValueError, match="has only 50"):
        CharucoSpec(squares_x=12, squares_y=10, dictionary="DICT_4X4_50")
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        CharucoSpec(dictionary="DICT_7X7_9")
    with pytest.raises(ValueError, match="marker_length_m"):
        CharucoSpec(marker_length_m=0.04)
    with pytest.raises(ValueError, match="camera matrix"):
        BoardRenderer(SPEC, np.eye(2), 320, 240)


# -- the driver --------------------------------------------------------------------------------------------
class RecordingPose:
    """pose_at for the twin (drivers.sim.world): a slow sway of the board, remembering every instant asked for."""

    def __init__(self) -> None:
        self.times_ns: list[int] = []
        self.lock = threading.Lock()

    def __call__(self, t_ns: np.ndarray) -> np.ndarray:
        with self.lock:
            self.times_ns.extend(int(t) for t in t_ns)
        return np.stack([self.at(int(t)) for t in t_ns])

    @staticmethod
    def at(t_ns: int) -> np.ndarray:
        """eye_T_target (4, 4) at host instant ``t_ns``."""
        phase = 2 * np.pi * 0.7 * ((t_ns % (1000 * NS_PER_S)) / NS_PER_S)
        return look_at_board(np.array([0.35 * np.sin(phase), 0.25 * np.cos(phase), 0.2]), 0.45)


def read_for(driver: Driver, duration_s: float) -> list[Sample]:
    samples = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        samples.append(driver.read(1.0))
    return samples


class AskedAhead(RecordingPose):
    """RecordingPose that also remembers how far ahead of the host clock each instant it is asked for lies."""

    def __init__(self) -> None:
        super().__init__()
        self.ahead_ns: list[int] = []

    def __call__(self, t_ns: np.ndarray) -> np.ndarray:
        ahead = int(np.max(t_ns)) - host_time_ns()
        with self.lock:
            self.ahead_ns.append(ahead)
        return super().__call__(t_ns)


@pytest.mark.realtime
@MODES
def test_a_frame_is_rendered_once_its_last_row_is_exposed(render_process: bool) -> None:
    """A rolling-shutter frame stamped at the start of its readout takes its rows' poses up to the end of the last
    row's exposure: the camera asks for them only once they have happened, as a sensor reads a row out only once
    it is exposed (the commanded twin's poses come from the robot's past: a pose asked for early was the
    newest one held, the lower rows frozen at it)."""
    pose_at = AskedAhead()
    options = {"exposure_ms": 8.0, "shutter": "rolling", "line_delay_us": 30.0, "timestamp": "start_of_readout"}
    with SyntheticCameraDriver(pose_at=pose_at, width=320, height=240, fps=30.0, latency_s=0.045,
                               render_process=render_process, **options) as driver:  # fmt: skip
        samples = [s for s in read_for(driver, 1.0) if s is not None]
    assert len(samples) >= 10
    with pose_at.lock:
        ahead_ms = np.array(pose_at.ahead_ns) / 1e6
    assert len(ahead_ms) >= 2 * len(samples) and ahead_ms.max() <= 0.0, f"asked {ahead_ms.max():.2f} ms ahead"
    # ... and a frame still arrives the latency after its stamp (the readout of 7.2 ms + 8 ms ends before that)
    latency_ms = np.array([(s.host_ns - s.stamp_ns) / 1e6 for s in samples])
    assert np.median(latency_ms) < 45.0 + 30.0


@pytest.mark.realtime
@MODES
def test_frames_at_the_set_rate_stamped_at_capture_and_delivered_after_the_latency(render_process: bool) -> None:
    pose_at = RecordingPose()
    driver = registry.create(
        "sim_camera", pose_at=pose_at, width=640, height=480, fps=30.0, latency_s=0.06, drift_ppm=200.0,
        render_process=render_process,
    )  # fmt: skip
    with driver:
        samples = read_for(driver, 1.5)
    assert not driver.is_open
    seqs = np.array([s.seq for s in samples])
    stamps = np.array([s.stamp_ns for s in samples])
    devices = np.array([s.device_ns for s in samples])
    assert len(samples) >= 30 and np.all(np.diff(seqs) >= 1)
    # Rate on the device clock and on the host clock, from the frame times (not from wall-clock timing).
    rate_device = (seqs[-1] - seqs[0]) * 1e9 / (devices[-1] - devices[0])
    rate_host = (seqs[-1] - seqs[0]) * 1e9 / (stamps[-1] - stamps[0])
    assert rate_device == pytest.approx(30.0, rel=1e-6)
    assert rate_host == pytest.approx(30.0 * (1 + 200e-6), rel=2e-6)  # the camera clock runs 200 ppm fast
    assert rate_host == pytest.approx(30.0, rel=0.05)
    # Frames delivered + dropped cover the wall time read (a loose check: the thread keeps to the clock).
    assert seqs[-1] + 1 >= 0.8 * 30 * 1.5
    # stamp_ns is the instant the frame was rendered for, and delivery is latency_s after it.
    asked = set(pose_at.times_ns)
    assert all(s.stamp_ns in asked for s in samples)
    latency = (np.array([s.host_ns for s in samples]) - stamps) / 1e9
    assert np.all(latency >= 0.06) and np.median(latency) < 0.06 + 0.03
    # JPEG bytes of the right size, carrying the board at the pose of stamp_ns (not a neighbouring frame).
    last = samples[-1]
    assert last.kind == "image" and last.payload.format == "jpeg" and last.payload.frame_id == "camera"
    image = cv2.imdecode(np.frombuffer(last.payload.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.shape == (480, 640)
    assert isinstance(driver, SyntheticCameraDriver)
    K, D, _, _ = driver.intrinsics()
    estimate, _ = solve_board_pose(image, K, D)
    frame_ns = round(NS_PER_S / 30)
    errors = {dt: pose_error(estimate, pose_at.at(last.stamp_ns + dt))[0] for dt in (-2 * frame_ns, 0, 2 * frame_ns)}
    assert errors[0] < 0.3 and errors[0] < min(errors[-2 * frame_ns], errors[2 * frame_ns])


@MODES
def test_slow_consumer_drops_the_oldest_frames_and_counts_them(render_process: bool) -> None:
    pose_at = RecordingPose()
    with SyntheticCameraDriver(pose_at=pose_at, width=320, height=240, fps=60.0, latency_s=0.0, queue_size=2,
                               render_process=render_process) as d:  # fmt: skip
        first = d.read(1.0)
        before = d.describe()
        # the consumer is slow: it reads again only once more frames came due than the queue holds
        wait_until(lambda: d.describe()["queue_dropped"] - before["queue_dropped"] >= 3, 10.0, "3 queue drops")
        after = d.read(1.0)
        dropped = d.stats.dropped
        info = d.describe()
    gap = after.seq - first.seq - 1
    assert gap > 2
    assert dropped == gap  # every lost frame is counted, when the next one is read
    # each lost frame has one cause: dropped from the full queue, or never rendered because rendering fell
    # behind (a busy host); the counters may already include a frame or two after ``after``
    lost = (info["queue_dropped"] - before["queue_dropped"]) + (info["render_dropped"] - before["render_dropped"])
    assert lost >= gap


def test_rendering_that_cannot_keep_up_drops_frames() -> None:
    def slow_pose(t_ns: np.ndarray) -> np.ndarray:
        time.sleep(0.08)  # 80 ms per frame at 30 fps
        return look_at_board(np.zeros(3), 0.4)[None]

    with SyntheticCameraDriver(pose_at=slow_pose, width=160, height=120, fps=30.0, latency_s=0.0) as driver:
        samples = [driver.read(1.0) for _ in range(5)]
        info = driver.describe()
    steps = np.diff([s.seq for s in samples])
    assert np.all(steps >= 2)  # the thread skips ahead to the newest frame instead of falling behind
    assert info["render_dropped"] >= np.sum(steps - 1)
    # a frame rendered late is delivered late, and says so: host_ns - stamp_ns covers the render time
    assert all(s.host_ns - s.stamp_ns >= 70_000_000 for s in samples)


def test_metadata_and_option_errors() -> None:
    K = default_intrinsics(640, 480, hfov_deg=60.0)
    driver = SyntheticCameraDriver(
        pose_at=RecordingPose(), K=K.tolist(), width=640, height=480, dictionary="DICT_6X6_250"
    )
    K_out, D_out, width, height = driver.intrinsics()
    assert np.array_equal(K_out, K) and D_out.shape == (5,) and (width, height) == (640, 480)
    assert driver.board_spec() == {
        "type": "charuco",
        "squares_x": 8,
        "squares_y": 6,
        "square_length_m": 0.03,
        "marker_length_m": 0.022,
        "dictionary": "DICT_6X6_250",
    }
    info = driver.describe()
    assert info["kind"] == "image" and info["board"]["dictionary"] == "DICT_6X6_250"
    with pytest.raises(DriverError, match="pose_at"):
        SyntheticCameraDriver(width=640)
    with pytest.raises(DriverError, match="unknown options"):
        SyntheticCameraDriver(pose_at=RecordingPose(), exposure_time=3)
    with pytest.raises(DriverError, match="has only 100"):
        SyntheticCameraDriver(pose_at=RecordingPose(), squares_x=20, squares_y=20)
    for size in ({"width": 1e300}, {"width": float("nan")}, {"height": 0}, {"width": 8193}):
        with pytest.raises(DriverError, match=r"width and height must be in \[16, 8192\] pixels"):
            SyntheticCameraDriver(pose_at=RecordingPose(), **size)


@MODES
def test_a_failing_pose_callable_surfaces_in_read(render_process: bool) -> None:
    def broken(t_ns: np.ndarray) -> np.ndarray:
        return np.eye(3)[None]

    with SyntheticCameraDriver(pose_at=broken, width=160, height=120, render_process=render_process) as driver:
        with pytest.raises(DriverIOError, match="eye_T_target must be a finite"):
            driver.read(1.0)


@MODES
def test_frames_lost_before_the_first_read_are_not_stream_drops(render_process: bool) -> None:
    with SyntheticCameraDriver(pose_at=RecordingPose(), width=160, height=120, fps=60.0, latency_s=0.0,
                               queue_size=3, render_process=render_process) as driver:  # fmt: skip
        # frames come due before anyone reads: the queue fills and then drops its oldest
        wait_until(lambda: driver.describe()["queue_dropped"] >= 5, 10.0, "5 frames dropped before the first read")
        first = driver.read(1.0)
        dropped_at_first = driver.stats.dropped
        info = driver.describe()
    assert first.seq >= 5  # the five dropped frames came first
    assert dropped_at_first == 0
    assert info["dropped_before_first_read"] == first.seq  # every older frame, and none counted twice


# -- rendering in a worker process -------------------------------------------------------------------------
def test_process_mode_renders_off_this_process_and_reports_the_worker() -> None:
    pose_at = RecordingPose()
    with SyntheticCameraDriver(pose_at=pose_at, width=320, height=240, fps=30.0, render_process=True) as driver:
        pid = driver.worker_pid
        assert pid is not None and pid != os.getpid()
        samples = [driver.read(1.0) for _ in range(6)]
    info = driver.describe()
    assert driver.worker_pid is None  # stopped with the driver
    assert info["render_process"] is True and info["worker_cpu_s"] > 0 and info["worker_render_ms_mean"] > 0
    # the pose of each frame is evaluated here, at its capture instant (pose_at never crosses the process)
    asked = set(pose_at.times_ns)
    assert all(s.stamp_ns in asked for s in samples)


def test_process_mode_counts_the_frames_a_slow_worker_cannot_take() -> None:
    # 1280 x 720 at 4x supersampling takes several 5 ms frame periods in the worker: with at most one frame
    # pending, the frames due meanwhile are dropped and counted, never queued up and delivered late.
    with SyntheticCameraDriver(pose_at=RecordingPose(), fps=200.0, supersample=4, latency_s=0.0, max_in_flight=1,
                               render_process=True) as driver:  # fmt: skip
        samples = [driver.read(2.0) for _ in range(8)]
        dropped = driver.stats.dropped
        info = driver.describe()
    steps = np.diff([s.seq for s in samples])
    assert np.all(steps >= 2)
    gaps = int(np.sum(steps - 1))
    assert dropped == gaps
    assert info["queue_dropped"] == 0 and info["render_dropped"] >= gaps  # and the frames after the last read
    assert all(s.host_ns >= s.stamp_ns for s in samples)
    image = cv2.imdecode(np.frombuffer(samples[-1].payload.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.shape == (720, 1280)


def test_a_killed_worker_surfaces_in_read_when_restarting_is_off() -> None:
    driver = SyntheticCameraDriver(pose_at=RecordingPose(), width=160, height=120, render_process=True,
                                   reopen_timeout_s=0)  # fmt: skip
    with driver:
        driver.read(1.0)
        assert driver.worker_pid is not None
        os.kill(driver.worker_pid, signal.SIGKILL)
        with pytest.raises(DriverIOError, match=r"render worker exited \(exit code -9\)"):
            for _ in range(20):
                driver.read(1.0)
    assert not driver.is_open


def _read_after(driver: SyntheticCameraDriver, seq: int, wall_s: float) -> Sample:
    """The first frame after ``seq`` within ``wall_s`` seconds of reads."""
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        try:
            sample = driver.read(0.2)
        except DriverTimeoutError:
            continue
        if sample.seq > seq:
            return sample
    raise AssertionError(f"no frame after {seq} within {wall_s} s")


def test_a_killed_worker_is_started_again_and_the_frames_go_on() -> None:
    driver = SyntheticCameraDriver(pose_at=RecordingPose(), width=160, height=120, render_process=True,
                                   reopen_timeout_s=60.0)  # fmt: skip  # a worker starts in seconds, more under load
    with driver:
        before = driver.read(5.0)
        first_pid = driver.worker_pid
        assert first_pid is not None
        os.kill(first_pid, signal.SIGKILL)
        wait_until(lambda: driver.stats.reconnects == 1, 60.0, "the worker started again")
        after = _read_after(driver, before.seq + 1, 60.0)  # a frame rendered by the new worker
        assert driver.worker_pid not in (None, first_pid)
        assert after.stamp_ns > before.stamp_ns and driver.is_open
    assert driver.stats.dropped > 0  # the frames of the outage are a gap, counted


def test_a_killed_worker_that_cannot_start_again_is_a_lost_camera(monkeypatch: pytest.MonkeyPatch) -> None:
    driver = SyntheticCameraDriver(pose_at=RecordingPose(), width=160, height=120, render_process=True,
                                   reopen_timeout_s=0.5)  # fmt: skip
    with driver:
        driver.read(5.0)
        assert driver.worker_pid is not None

        def refuse(self: RenderWorker, timeout_s: float = 20.0) -> RenderWorker:
            raise DriverError("sim_camera: render worker did not start: the device is gone")

        monkeypatch.setattr(RenderWorker, "start", refuse)
        os.kill(driver.worker_pid, signal.SIGKILL)
        with pytest.raises(DriverIOError, match=r"exited \(exit code -9\) and it did not start again within 0.5 s"):
            end = time.monotonic() + 30.0
            while time.monotonic() < end:
                try:
                    driver.read(0.2)
                except DriverTimeoutError:
                    pass
    assert driver.stats.reconnects == 0


def _params(**options: object) -> RenderParams:
    return RenderParams(SPEC, default_intrinsics(160, 120), np.zeros(5), 160, 120, options=dict(options))


def test_worker_errors_surface_as_driver_errors() -> None:
    with pytest.raises(DriverError, match=r"render worker did not start: ValueError: supersample must be in 1\.\.8"):
        RenderWorker(_params(supersample=9)).start()
    worker = RenderWorker(_params()).start()
    try:
        worker.submit(0, look_at_board(np.zeros(3), 0.4), 1.0)
        assert worker.poll(10.0)
        index, data, render_ns = worker.receive()
        assert index == 0 and data[:2] == b"\xff\xd8" and render_ns > 0
        bad = np.full((4, 4), np.nan)  # the driver checks poses first; the worker must still fail cleanly
        worker.submit(1, bad, 1.0)
        assert worker.poll(10.0)
        with pytest.raises(DriverIOError, match="render worker failed: ValueError: eye_T_target must be a finite"):
            worker.receive()
    finally:
        worker.stop()
        worker.stop()  # harmless twice


_ORPHAN = """
import sys, time
import numpy as np
from drivers.sim.synthetic_camera import SyntheticCameraDriver

def pose_at(t_ns):
    pose = np.eye(4)
    pose[:3, 3] = (-0.12, -0.09, 0.4)
    return np.broadcast_to(pose, (len(t_ns), 4, 4))

if __name__ == "__main__":
    driver = SyntheticCameraDriver(pose_at=pose_at, width=160, height=120, render_process=True)
    driver.open()
    print(driver.worker_pid, flush=True)
    time.sleep(60)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_the_worker_dies_with_a_killed_parent() -> None:
    assert child_dies_with_killed_parent(_ORPHAN)


def test_encode_jpeg_roundtrip() -> None:
    image = np.random.default_rng(0).integers(0, 256, (48, 64), dtype=np.uint8)
    data = encode_jpeg(image, 95)
    assert data[:2] == b"\xff\xd8"
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded is not None and decoded.shape == (48, 64)
