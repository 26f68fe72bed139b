"""Offline synthetic recordings for the calibrate-from-recording tests (no devices, no real time).

Poses and rendered board images from the project's simulated world, written through the recording module with
the station's topics and metadata, so ``station calibrate`` reads them like a real recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib import se3
from calib.setups import frames
from calib.simulation import World, stop_and_go_time
from drivers.clock import ClockMapper
from drivers.sim.render import BoardRenderer, CharucoSpec, default_intrinsics, encode_jpeg
from station.recording.topics import (
    CAMERA_CALIBRATION,
    CAMERA_IMAGE,
    META_CAMERA,
    META_DETECTION,
    META_GROUND_TRUTH,
    META_STATION,
    META_TARGET,
    ROBOT_POSE,
    detections_topic_of,
    raw_topic_of,
)
from station.recording.writer import RecordingWriter

SPEC = CharucoSpec()  # 8 x 6 squares of 30 mm, 22 mm markers, DICT_5X5_100
WIDTH, HEIGHT = 640, 480
DETECTIONS = detections_topic_of(CAMERA_IMAGE)


RAW_POSE = raw_topic_of(ROBOT_POSE)
#: the robot's clock at the first hand sample of a recording with ``hand_delays_ns``
HAND_CLOCK_ORIGIN_NS = 3600 * 1_000_000_000

#: a frame stamped s shows the world at hand time s + this (s): stamped 30 ms after it was taken
DEFAULT_TIME_OFFSET_S = -0.03


def write_synthetic_recording(
    path: Path,
    world: World,
    *,
    duration_s: float = 8.0,
    hand_rate_hz: float = 100.0,
    fps: float = 15.0,
    time_offset_s: float = DEFAULT_TIME_OFFSET_S,
    visible_s: tuple[float, float] | None = None,
    with_calibration: bool = True,
    seed: int = 0,
    stop_and_go: tuple[float, float] | None = None,
    size: tuple[int, int] = (WIDTH, HEIGHT),
    camera: dict[str, object] | None = None,
    detected: float = 0.0,
    detected_K: np.ndarray | None = None,
    hand_delays_ns: np.ndarray | None = None,
) -> None:
    """Write a recording: robot poses at ``hand_rate_hz`` and camera frames at ``fps`` rendered from the world.

    Camera frames stamped ``s`` show the world at hand time ``s + time_offset_s`` (the calibration convention).
    Outside ``visible_s`` (start, stop seconds into the recording) the frames show no board (it was out of view).
    ``stop_and_go = (move_s, stop_s)``: the world traversed with stops (:func:`calib.simulation.stop_and_go_time`).
    ``size``: (width, height) of the frames. ``camera``: a ``camera`` metadata record to write (what the camera
    says of its timing; the frames are rendered as instants whatever it says).
    ``detected``: the fraction of the frames (the first ones) whose detection the file holds as if detected while
    recording (the ``/camera/detections`` topic), detected as ``station calibrate`` with one process detects
    them; ``detected_K``: the intrinsics they were detected with (default: the camera's).
    ``hand_delays_ns``: the robot has a clock (``/robot/raw`` with device times, :data:`HAND_CLOCK_ORIGIN_NS` at
    the first sample) and each hand sample reaches the host this long after it was true (one per sample, >= 0);
    the recorded stamps are those of the driver's online mapping (:class:`drivers.clock.ClockMapper`) and the
    ground truth says how device times map to the world's (``hand_true_minus_device_ns``).
    """
    rng = np.random.default_rng(seed)
    width, height = size
    K = default_intrinsics(width, height)
    renderer = BoardRenderer(SPEC, K, width, height, noise_sigma=1.0, rng=rng)
    t0 = world.epoch_ns + 5 * 1_000_000_000
    t_hand = t0 + np.arange(0, duration_s, 1 / hand_rate_hz) * 1e9
    t_cam = t0 + np.arange(0.2, duration_s - 0.2, 1 / fps) * 1e9
    hand_log, hand_stamps, hand_device = _hand_times(t_hand, t0, hand_delays_ns)
    writer = RecordingWriter(path, force=True, chunk_size=64 * 1024)
    writer.write_metadata(META_TARGET, SPEC.as_dict())
    station = {"name": "synthetic", "hand_topic": ROBOT_POSE, "eye_topic": CAMERA_IMAGE, "simulated": True}
    if world.setup != "eye-in-hand":  # eye-to-hand: the camera stands still, the board rides on the flange
        station["setup"] = world.setup
    if hand_device is not None:
        station["devices"] = [{"name": "robot", "role": "hand", "topic": ROBOT_POSE, "driver": "ur_rtde",
                               "clock_mapping": ClockMapper().mapping_record()}]  # fmt: skip
    writer.write_metadata(META_STATION, station)
    if camera is not None:
        writer.write_metadata(META_CAMERA, camera)
    names = frames(world.setup)
    truth = {names.x_name: world.X.tolist(), names.y_name: world.target_pose.tolist(), "time_offset_s": time_offset_s,
             "setup": world.setup}  # fmt: skip
    if hand_device is not None:  # the hand stamps' error is measured; the eye's makes the offset
        truth.update(hand_true_minus_device_ns=int(t0) - HAND_CLOCK_ORIGIN_NS, hand_stamp_error_s=0.0,
                     eye_stamp_error_s=-time_offset_s)  # fmt: skip
    writer.write_metadata(META_GROUND_TRUTH, truth)
    w_hand, w_cam = (t_hand - world.epoch_ns) / 1e9, (t_cam - world.epoch_ns) / 1e9 + time_offset_s
    if stop_and_go is not None:
        start_s = (t0 - world.epoch_ns) / 1e9
        w_hand, w_cam = (stop_and_go_time(w, *stop_and_go, start_s=start_s) for w in (w_hand, w_cam))
    hand_poses = world.base_T_flange(w_hand)
    pos, quat = se3.pos_quat_from_matrix(hand_poses)
    eye_poses = world.target_T_eye(w_cam)
    rel_s = (t_cam - t0) / 1e9
    blank = np.zeros(len(t_cam), bool) if visible_s is None else (rel_s < visible_s[0]) | (rel_s > visible_s[1])
    # in stamp order, as before; with a hand clock in receive order (the recorder's)
    hand_keys, cam_keys = (t_hand, t_cam) if hand_device is None else (hand_log, t_cam + 40_000_000)
    events = [(int(t), 0, k) for k, t in enumerate(hand_keys)] + [(int(t), 1, k) for k, t in enumerate(cam_keys)]
    jpegs: list[tuple[int, int, int, bytes]] = []
    for _, kind, k in sorted(events):
        if kind == 0:
            host, stamp = int(hand_log[k]), int(hand_stamps[k])
            writer.write_pose(ROBOT_POSE, host, stamp, k, "base", pos[k], quat[k])
            if hand_device is not None:
                writer.write_raw(RAW_POSE, host, stamp, int(hand_device[k]), k, {})
            continue
        stamp = int(t_cam[k])
        if k == 0 and with_calibration:
            writer.write_calibration(CAMERA_CALIBRATION, stamp, stamp, "camera", K, [0.0] * 5, width, height)
        image = renderer.render(se3.inv(eye_poses[k]))  # camera_T_target
        if blank[k]:
            image = np.full_like(image, 150)
        jpeg = encode_jpeg(image)
        writer.write_image(CAMERA_IMAGE, stamp + 40_000_000, stamp, k, "camera", "jpeg", jpeg)
        jpegs.append((stamp + 40_000_000, stamp, k, jpeg))
    if detected > 0:
        _write_detections(writer, jpegs, K if detected_K is None else detected_K, detected, jpegs[-1][0])
    writer.finish()


def _hand_times(
    t_hand: np.ndarray, t0: float, delays_ns: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Receive times, recorded stamps and device times (None without a hand clock) of the hand samples true at
    ``t_hand`` (ns): received 2 ms late and stamped true without a clock, else as ``write_synthetic_recording``'s
    ``hand_delays_ns`` says."""
    if delays_ns is None:
        return t_hand + 2_000_000, t_hand, None
    device = np.round(t_hand - t0).astype(np.int64) + HAND_CLOCK_ORIGIN_NS
    host = (device - HAND_CLOCK_ORIGIN_NS + int(t0) + np.asarray(delays_ns)).astype(np.int64)
    mapper = ClockMapper()
    stamps = np.array([mapper.update(int(d), int(h)) for d, h in zip(device, host, strict=True)], dtype=np.int64)
    return host, stamps, device


def _write_detections(
    writer: RecordingWriter, jpegs: list[tuple[int, int, int, bytes]], K: np.ndarray, fraction: float, after_ns: int
) -> None:
    """The first ``fraction`` of the frames' detections, as the recorder writes them (detected in one process)."""
    from calib.vision.board import BoardSpec
    from calib.vision.detection import detect_frames
    from calib.vision.target import DetectionConfig
    from station.calibration.recorded import detection_settings
    from station.capture.detect_worker import to_recorded
    from station.recording.detections import detection_record

    spec = BoardSpec.from_metadata(SPEC.as_dict())
    _, dets = detect_frames([(stamp, jpeg) for _, stamp, _, jpeg in jpegs], spec, K, np.zeros(5), processes=1)
    record = detection_record(CAMERA_IMAGE, DETECTIONS, SPEC.as_dict(), K, [0.0] * 5,
                              detection_settings(DetectionConfig()))  # fmt: skip
    writer.write_metadata(META_DETECTION, record)
    n = int(round(fraction * len(jpegs)))
    for i, ((host, stamp, k, _), det) in enumerate(zip(jpegs[:n], dets[:n], strict=True)):
        writer.write_detection(DETECTIONS, after_ns + 1 + i, to_recorded(host, stamp, k, det))
