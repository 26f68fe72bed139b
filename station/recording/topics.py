"""Topic names, schema names and metadata keys of a recording: the one place that spells them.

A recording holds, per device, one main channel (``{ns}/pose`` as ``foxglove.PoseInFrame`` or ``{ns}/image`` as
``foxglove.CompressedImage``) and one raw channel ``{ns}/raw`` (JSON: device time, sequence number, host times
and the driver's extra fields such as joint angles). A camera with known intrinsics adds ``{ns}/calibration``
(``foxglove.CameraCalibration``) and, when the board is detected while recording, ``{ns}/detections`` (JSON).
``/station/stats`` carries the recorder's per-stream statistics (JSON, about once a second and once at the end).
Metadata records: ``calibration_target``, ``station``, ``ground_truth`` (simulated recordings only), ``camera``
(the eye camera's timing), ``recording_stats`` and, with detections, ``board_detection`` and
``board_detection_stats``.
docs/recording_format.md is the full description.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from station import __version__
from station.errors import ConfigError

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
LIBRARY = f"handeye-station/{__version__}"

# -- topics -------------------------------------------------------------------------------------------------
ROBOT_NS = "/robot"
TRACKER_NS = "/tracker"
CAMERA_NS = "/camera"
EYE_POSE_NS = "/eye"
ROBOT_POSE = ROBOT_NS + "/pose"
TRACKER_POSE = TRACKER_NS + "/pose"
CAMERA_IMAGE = CAMERA_NS + "/image"
CAMERA_CALIBRATION = CAMERA_NS + "/calibration"
STATS_TOPIC = "/station/stats"

#: drivers whose pose stream is an optical tracker's (recorded under ``/tracker``)
TRACKER_DRIVERS = frozenset({"ndi_serial"})
#: drivers that deliver images
IMAGE_DRIVERS = frozenset({"v4l2_camera", "sim_camera"})

# -- metadata record names ------------------------------------------------------------------------------------
META_TARGET = "calibration_target"
META_STATION = "station"
META_GROUND_TRUTH = "ground_truth"
META_STATS = "recording_stats"
#: what the eye camera says of its frames' timing (docs/recording_format.md, calib/camera_timing.py)
META_CAMERA = "camera"
#: how the frames were detected while recording (written at the start) and what the detection did (at the end)
META_DETECTION = "board_detection"
META_DETECTION_STATS = "board_detection_stats"
#: when the simulated controller played the plan of ``station record --motion`` on a KUKA station (written at the end;
#: the ``station`` record's ``motion`` says which plan)
META_MOTION_PLAYED = "motion_played"

# -- keys of the ``camera`` metadata record --------------------------------------------------------------------
CAMERA_EXPOSURE_MS = "exposure_ms"  # float, the exposure time of a row
CAMERA_EXPOSURE_MODE = "exposure_mode"  # "manual" | "auto" | "unknown"
CAMERA_SHUTTER = "shutter"  # "global" | "rolling"
CAMERA_LINE_DELAY_US = "line_delay_us"  # float, 0 for a global shutter
CAMERA_TIMESTAMP_SOURCE = "timestamp_source"  # "start_of_exposure" | "start_of_readout" | "end_of_frame" | "unknown"
CAMERA_TIMESTAMP_FLAG = "timestamp_flag"  # V4L2_BUF_FLAG_TSTAMP_SRC_*: "SOE" | "EOF" | "unknown"
CAMERA_TIMESTAMP_CLOCK = "timestamp_clock"  # V4L2_BUF_FLAG_TIMESTAMP_*: "monotonic" | "other"
CAMERA_FRAME_WIDTH = "frame_width"  # pixels
CAMERA_FRAME_HEIGHT = "frame_height"  # pixels
CAMERA_KEYS = (
    CAMERA_EXPOSURE_MS,
    CAMERA_EXPOSURE_MODE,
    CAMERA_SHUTTER,
    CAMERA_LINE_DELAY_US,
    CAMERA_TIMESTAMP_SOURCE,
    CAMERA_TIMESTAMP_FLAG,
    CAMERA_TIMESTAMP_CLOCK,
    CAMERA_FRAME_WIDTH,
    CAMERA_FRAME_HEIGHT,
)
EXPOSURE_MODES = ("manual", "auto", "unknown")
#: the key of a camera driver's ``describe()`` that holds the values above (the recorder copies them)
DRIVER_CAMERA_TIMING = "camera_timing"

POSE_SCHEMA = "foxglove.PoseInFrame"
IMAGE_SCHEMA = "foxglove.CompressedImage"
CALIBRATION_SCHEMA = "foxglove.CameraCalibration"
RAW_SCHEMA = "station.RawSample"
STATS_SCHEMA = "station.StreamStats"
#: the board found in one recorded camera frame, detected while recording (station.recording.detections)
DETECTION_SCHEMA = "station.BoardDetection"


def default_namespace(driver: str, role: str) -> str:
    """Topic namespace of a device: ``/robot`` or ``/tracker`` for the hand, ``/camera`` (or ``/eye``) for the eye."""
    if role == "hand":
        return TRACKER_NS if driver in TRACKER_DRIVERS else ROBOT_NS
    return CAMERA_NS if driver in IMAGE_DRIVERS else EYE_POSE_NS


def raw_topic_of(main_topic: str) -> str:
    """The raw channel beside a device's main topic: ``/robot/pose`` -> ``/robot/raw`` (:class:`StreamTopics`)."""
    return f"{main_topic.rsplit('/', 1)[0]}/raw"


@dataclass(frozen=True)
class StreamTopics:
    """The channels of one device: ``namespace`` (e.g. ``/robot``) and payload ``kind`` (``pose``/``image``)."""

    namespace: str
    kind: str

    def __post_init__(self) -> None:
        if not self.namespace.startswith("/") or self.namespace.endswith("/") or " " in self.namespace:
            raise ConfigError(f"topic namespace must look like '/robot', got {self.namespace!r}")
        if self.kind not in ("pose", "image"):
            raise ConfigError(f"stream kind must be 'pose' or 'image', got {self.kind!r}")

    @property
    def main(self) -> str:
        return f"{self.namespace}/{self.kind}"

    @property
    def raw(self) -> str:
        return f"{self.namespace}/raw"

    @property
    def calibration(self) -> str:
        return f"{self.namespace}/calibration"

    @property
    def detections(self) -> str:
        """The board detected in the recorded frames of an image stream (``station.BoardDetection``)."""
        return f"{self.namespace}/detections"


def detections_topic_of(image_topic: str) -> str:
    """The detections beside an image topic: ``/camera/image`` -> ``/camera/detections`` (:class:`StreamTopics`)."""
    return f"{image_topic.rsplit('/', 1)[0]}/detections"
