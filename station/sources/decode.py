"""Decoded messages (protobuf, ROS 1 or ROS 2 objects alike) to stamps, poses, images and intrinsics.

The readers hand over message objects whose fields are attributes, whatever the encoding: Foxglove's protobuf
schemas (``timestamp.seconds``/``nanos``) and ROS messages (``header.stamp.sec``/``nanosec``, also what rosbags
gives for ROS 1 time). Frame names lose a leading ``/`` as tf2 does (ROS 1 bags often have ``/base_link``).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.streams import NS_PER_S
from station.errors import RecordingFormatError
from station.recording.reader import CameraCalibrationRecord

#: (t_ns from the message, parent frame, child frame or None, position (3,) m, quaternion xyzw (4,))
PoseSample = tuple[int, str, str | None, tuple[float, float, float], tuple[float, float, float, float]]

RAW_ENCODINGS = ("mono8", "8UC1", "mono16", "16UC1", "rgb8", "bgr8", "rgba8", "bgra8", "8UC3")


def stamp_ns(t: Any) -> int:
    """A ``google.protobuf.Timestamp`` (seconds, nanos) or a ROS time (sec, nanosec) as int64 ns."""
    if hasattr(t, "nanosec"):
        return int(t.sec) * NS_PER_S + int(t.nanosec)
    return int(t.seconds) * NS_PER_S + int(t.nanos)


def frame_name(name: str) -> str:
    return str(name).lstrip("/")


def _vec(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _quat(q: Any) -> tuple[float, float, float, float]:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def _ros_transform(ts: Any) -> PoseSample:
    tr = ts.transform
    h = ts.header
    return (stamp_ns(h.stamp), frame_name(h.frame_id), frame_name(ts.child_frame_id), _vec(tr.translation),
            _quat(tr.rotation))  # fmt: skip


def _fox_transform(ft: Any) -> PoseSample:
    return (stamp_ns(ft.timestamp), frame_name(ft.parent_frame_id), frame_name(ft.child_frame_id),
            _vec(ft.translation), _quat(ft.rotation))  # fmt: skip


def pose_samples(schema: str, msg: Any, topic: str) -> list[PoseSample]:
    """The poses or transforms of one message of a pose-like ``schema`` (normalised name)."""
    if schema == "foxglove.PoseInFrame":
        return [(stamp_ns(msg.timestamp), frame_name(msg.frame_id), None, _vec(msg.pose.position),
                 _quat(msg.pose.orientation))]  # fmt: skip
    if schema == "foxglove.PosesInFrame":
        if len(msg.poses) != 1:
            raise RecordingFormatError(
                f"{topic}: a foxglove.PosesInFrame message holds {len(msg.poses)} poses; only one pose per message "
                "can be a hand pose"
            )
        p = msg.poses[0]
        return [(stamp_ns(msg.timestamp), frame_name(msg.frame_id), None, _vec(p.position), _quat(p.orientation))]
    if schema == "foxglove.FrameTransform":
        return [_fox_transform(msg)]
    if schema == "foxglove.FrameTransforms":
        return [_fox_transform(t) for t in msg.transforms]
    if schema == "tf2_msgs/msg/TFMessage":
        return [_ros_transform(t) for t in msg.transforms]
    if schema == "geometry_msgs/msg/TransformStamped":
        return [_ros_transform(msg)]
    h = msg.header
    if schema == "geometry_msgs/msg/PoseStamped":
        pose = msg.pose
    elif schema in ("geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"):
        pose = msg.pose.pose
    else:
        raise RecordingFormatError(f"{topic}: {schema} is not a pose message")
    child = frame_name(msg.child_frame_id) if schema == "nav_msgs/msg/Odometry" else None
    return [(stamp_ns(h.stamp), frame_name(h.frame_id), child, _vec(pose.position), _quat(pose.orientation))]


def image_stamp_ns(schema: str, msg: Any) -> int:
    return stamp_ns(msg.timestamp if schema.startswith("foxglove.") else msg.header.stamp)


def image_input(schema: str, msg: Any, topic: str) -> bytes | NDArray[np.uint8]:
    """What the detector takes: encoded bytes of a compressed image, a grey uint8 array of a raw one.

    Raw images: mono8, rgb8, bgr8 (and their alpha variants) as they are; 16-bit mono scaled by its own range to
    8 bits (cameras fill 10-12 of the 16 bits, and the board's contrast is all the detector needs).
    """
    if schema in ("foxglove.CompressedImage", "sensor_msgs/msg/CompressedImage"):
        return bytes(msg.data)
    enc = str(msg.encoding)
    width, height, step = int(msg.width), int(msg.height), int(msg.step)
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    channels = {"mono8": 1, "8UC1": 1, "mono16": 2, "16UC1": 2, "rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4,
                "bgra8": 4}.get(enc)  # fmt: skip
    if channels is None:
        raise RecordingFormatError(
            f"{topic}: image encoding {enc!r} is not supported (supported: {', '.join(RAW_ENCODINGS)})"
        )
    row = width * channels
    if step < row or data.size < step * height or width <= 0 or height <= 0:
        raise RecordingFormatError(
            f"{topic}: a {width} x {height} {enc} image needs {row} bytes a row, got step {step} and {data.size} bytes"
        )
    rows = data[: step * height].reshape(height, step)[:, :row]
    if channels == 2:
        big = bool(getattr(msg, "is_bigendian", 0))
        img16 = rows.copy().view(">u2" if big else "<u2").reshape(height, width).astype(np.uint16)
        return np.asarray(cv2.normalize(img16, None, 0, 255, cv2.NORM_MINMAX, dtype=cv2.CV_8U), dtype=np.uint8)
    if channels == 1:
        return np.ascontiguousarray(rows)
    img = np.ascontiguousarray(rows).reshape(height, width, channels)
    code = {("rgb8", 3): cv2.COLOR_RGB2GRAY, ("rgba8", 4): cv2.COLOR_RGBA2GRAY, ("bgra8", 4): cv2.COLOR_BGRA2GRAY}
    return np.asarray(cv2.cvtColor(img, code.get((enc, channels), cv2.COLOR_BGR2GRAY)), dtype=np.uint8)


def camera_intrinsics(schema: str, msg: Any, topic: str) -> CameraCalibrationRecord | None:
    """Intrinsics of a ``sensor_msgs/CameraInfo`` (ROS 1 ``K``/``D``, ROS 2 ``k``/``d``) or a
    ``foxglove.CameraCalibration``.

    None for an uncalibrated camera (ROS drivers publish K = 0 then).
    """
    k = getattr(msg, "K", None)
    k = getattr(msg, "k", None) if k is None else k
    d = getattr(msg, "D", None)
    d = getattr(msg, "d", None) if d is None else d
    frame = msg.frame_id if schema.startswith("foxglove.") else msg.header.frame_id
    K = np.asarray(list(k if k is not None else []), dtype=np.float64)
    if K.size != 9:
        raise RecordingFormatError(f"{topic}: K has {K.size} values, expected 9")
    K = K.reshape(3, 3)
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
        return None
    model = str(msg.distortion_model)
    if model in ("equidistant", "fisheye", "kannala_brandt"):
        raise RecordingFormatError(
            f"{topic}: the {model} (fisheye) distortion model is not supported; give pinhole intrinsics "
            "with --intrinsics"
        )
    D = np.asarray(list(d if d is not None else []), dtype=np.float64)
    if D.size == 0:
        D = np.zeros(5)
    return CameraCalibrationRecord.from_message(
        topic, K, D, (int(msg.width), int(msg.height)), model, frame_name(frame)
    )
