"""Generator of the committed golden recording ``golden_small.mcap`` (deterministic: no clock, no randomness).

Regenerate it after an intended format change with ``python -m tests.station.golden.generate_golden`` from the
project root; ``tests/station/test_recording.py`` compares a fresh copy with the committed one by decoded content.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from calib import se3
from calib.simulation import DEFAULT_EPOCH_NS, World
from station.recording.topics import (
    CAMERA_CALIBRATION,
    CAMERA_IMAGE,
    META_GROUND_TRUTH,
    META_STATION,
    META_TARGET,
    ROBOT_POSE,
    StreamTopics,
)
from station.recording.writer import RecordingWriter

GOLDEN = Path(__file__).with_name("golden_small.mcap")
ROBOT = StreamTopics("/robot", "pose")
CAMERA = StreamTopics("/camera", "image")
N_POSES = 20
POSE_PERIOD_NS = 2_000_000  # 500 Hz
POSE_LATENCY_NS = 1_000_000
DEVICE_ORIGIN_NS = 3600 * 1_000_000_000
N_IMAGES = 3
IMAGE_PERIOD_NS = 33_333_333
IMAGE_LATENCY_NS = 45_000_000
WIDTH, HEIGHT = 32, 24
K = np.array([[40.0, 0.0, 15.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])
D = [0.01, -0.02, 0.0, 0.0, 0.003]
TARGET = {
    "type": "charuco",
    "squares_x": 8,
    "squares_y": 6,
    "square_length_m": 0.03,
    "marker_length_m": 0.022,
    "dictionary": "DICT_5X5_100",
}
TIME_OFFSET_S = -0.008


def world() -> World:
    return World()


def pose_times_ns() -> np.ndarray:
    return DEFAULT_EPOCH_NS + np.arange(N_POSES, dtype=np.int64) * POSE_PERIOD_NS


def image_times_ns() -> np.ndarray:
    return DEFAULT_EPOCH_NS + 5_000_000 + np.arange(N_IMAGES, dtype=np.int64) * IMAGE_PERIOD_NS


def image_pixels(k: int) -> np.ndarray:
    """A grey test pattern (HEIGHT, WIDTH) uint8 that differs per frame."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    return ((x * 7 + y * 5 + 40 * k) % 256).astype(np.uint8)


def image_format(k: int) -> str:
    return "png" if k == 1 else "jpeg"


def write_golden(path: Path) -> None:
    """Write the golden recording to ``path`` (overwriting)."""
    w = world()
    t_pose = pose_times_ns()
    base_T_hands = w.base_T_hand((t_pose - DEFAULT_EPOCH_NS) / 1e9)
    pos, quat = se3.pos_quat_from_matrix(base_T_hands)
    writer = RecordingWriter(path, force=True, chunk_size=4096)
    writer.write_metadata(META_TARGET, TARGET)
    writer.write_metadata(
        META_STATION, {"name": "golden", "hand_topic": ROBOT_POSE, "eye_topic": CAMERA_IMAGE, "simulated": True}
    )
    writer.write_metadata(
        META_GROUND_TRUTH,
        {"hand_T_eye": w.X.tolist(), "base_T_target": w.target_pose.tolist(), "time_offset_s": TIME_OFFSET_S},
    )
    t_img = image_times_ns()
    events = [(int(t) + POSE_LATENCY_NS, 0, k) for k, t in enumerate(t_pose)]
    events += [(int(t) + IMAGE_LATENCY_NS, 1, k) for k, t in enumerate(t_img)]
    for host_ns, kind, k in sorted(events):
        if kind == 0:
            stamp = int(t_pose[k])
            writer.write_pose(ROBOT.main, host_ns, stamp, k, "base", pos[k], quat[k])
            device_ns = DEVICE_ORIGIN_NS + k * POSE_PERIOD_NS
            writer.write_raw(ROBOT.raw, host_ns, stamp, device_ns, k, {"actual_q": [0.1 * k] * 6})
        else:
            stamp = int(t_img[k])
            if k == 0:
                writer.write_calibration(CAMERA_CALIBRATION, host_ns, stamp, "camera", K, D, WIDTH, HEIGHT)
            fmt = image_format(k)
            ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", image_pixels(k))
            if not ok:
                raise RuntimeError("OpenCV could not encode the golden image")
            writer.write_image(CAMERA.main, host_ns, stamp, k, "camera", fmt, buf.tobytes())
            writer.write_raw(CAMERA.raw, host_ns, stamp, None, k, {"format": fmt})
    last = max(e[0] for e in events) + 1
    writer.write_stats(last, {ROBOT.main: {"samples": N_POSES}, CAMERA.main: {"samples": N_IMAGES}}, final=True)
    writer.finish()


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else GOLDEN
    write_golden(target)
    print(f"wrote {target}")
