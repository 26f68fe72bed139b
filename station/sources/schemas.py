"""Which message schemas the readers understand, and what each one is to the calibration.

Schema names are normalised first: ROS 1 ``pkg/Type`` and ROS 2 ``pkg/msg/Type`` are the same thing here, and the
ROS 2 flavour of Foxglove's schemas (``foxglove_msgs/msg/PoseInFrame``) is the protobuf one (``foxglove.PoseInFrame``).
"""

from __future__ import annotations

#: one pose per message, of a moving frame in the message's fixed frame
POSE = "pose"
#: parent -> child transforms, one or several per message (a TF tree); needs frames when there are several
TRANSFORM = "transform"
IMAGE = "image"
CALIBRATION = "calibration"

KINDS: dict[str, str] = {
    "foxglove.PoseInFrame": POSE,
    "foxglove.PosesInFrame": POSE,
    "geometry_msgs/msg/PoseStamped": POSE,
    "geometry_msgs/msg/PoseWithCovarianceStamped": POSE,
    "nav_msgs/msg/Odometry": POSE,
    "foxglove.FrameTransform": TRANSFORM,
    "foxglove.FrameTransforms": TRANSFORM,
    "geometry_msgs/msg/TransformStamped": TRANSFORM,
    "tf2_msgs/msg/TFMessage": TRANSFORM,
    "foxglove.CompressedImage": IMAGE,
    "foxglove.RawImage": IMAGE,
    "sensor_msgs/msg/CompressedImage": IMAGE,
    "sensor_msgs/msg/Image": IMAGE,
    "foxglove.CameraCalibration": CALIBRATION,
    "sensor_msgs/msg/CameraInfo": CALIBRATION,
}

#: message encodings the readers decode (MCAP through mcap-protobuf-support / mcap-ros2-support, bags through rosbags)
DECODABLE_ENCODINGS = frozenset({"protobuf", "cdr", "ros1"})

#: the ROS convention for transforms that never change
STATIC_TF_TOPIC = "/tf_static"


def normalise_schema(name: str) -> str:
    """``sensor_msgs/Image`` -> ``sensor_msgs/msg/Image``; ``foxglove_msgs/msg/X`` -> ``foxglove.X``."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) == 3 and parts[0] == "foxglove_msgs" and parts[1] == "msg":
        return f"foxglove.{parts[2]}"
    return "/".join(parts)


def kind_of(schema: str) -> str | None:
    """:data:`POSE`, :data:`TRANSFORM`, :data:`IMAGE`, :data:`CALIBRATION` or None for a (normalised) schema name."""
    return KINDS.get(normalise_schema(schema))
