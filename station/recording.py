"""The recording format: MCAP with Foxglove's well-known protobuf schemas. This module alone spells topic names.

A recording holds, per device, one main channel (``{ns}/pose`` as ``foxglove.PoseInFrame`` or ``{ns}/image`` as
``foxglove.CompressedImage``) and one raw channel ``{ns}/raw`` (JSON: device time, sequence number, host times
and the driver's extra fields such as joint angles). A camera with known intrinsics adds ``{ns}/calibration``
(``foxglove.CameraCalibration``). ``/station/stats`` carries the recorder's per-stream statistics (JSON, about
once a second and once at the end). Every message has ``log_time`` = host receive time and ``publish_time`` =
the message's ``timestamp`` field = best estimate on the host clock of when the sample was true, both int64 ns
since the Unix epoch.

Metadata records (values are strings; numbers and arrays are JSON): ``calibration_target``, ``station``,
``ground_truth`` (simulated recordings only) and ``recording_stats`` (written when the recording is finalised).
docs/recording_format.md is the full description.

Reading: :func:`open_recording` scans the file once, record by record, checking CRCs. A file without its footer
(the recorder was killed) is refused unless ``recover=True``, which keeps every complete record before the damage
and says how much that was in :attr:`Recording.recovery`.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.message import DecodeError
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set
from numpy.typing import NDArray

from calib import se3
from calib.streams import NS_PER_S, PoseStream
from station import __version__
from station.errors import ConfigError, RecordingFormatError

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

POSE_SCHEMA = "foxglove.PoseInFrame"
IMAGE_SCHEMA = "foxglove.CompressedImage"
CALIBRATION_SCHEMA = "foxglove.CameraCalibration"
RAW_SCHEMA = "station.RawSample"
STATS_SCHEMA = "station.StreamStats"
_PROTO_CLASSES: dict[str, Any] = {POSE_SCHEMA: PoseInFrame, IMAGE_SCHEMA: CompressedImage}
_PROTO_CLASSES[CALIBRATION_SCHEMA] = CameraCalibration

_RAW_JSON_SCHEMA = {
    "title": RAW_SCHEMA,
    "description": "One device sample as the driver delivered it; times are int64 ns (host: Unix epoch).",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            "description": "stamp_ns as sec/nsec, for plotting",
        },
        "host_ns": {"type": "integer", "description": "host receive time"},
        "stamp_ns": {"type": "integer", "description": "when the sample was true, host clock"},
        "device_ns": {"type": ["integer", "null"], "description": "device clock, null when it has none"},
        "seq": {"type": "integer", "description": "device (or driver) sequence number"},
        "extra": {"type": "object", "description": "driver-specific fields (joints, frame counters, ...)"},
    },
}
_STATS_JSON_SCHEMA = {
    "title": STATS_SCHEMA,
    "description": "Recorder statistics per stream (see docs/recording_format.md).",
    "type": "object",
    "properties": {"final": {"type": "boolean"}, "streams": {"type": "object"}},
}


def default_namespace(driver: str, role: str) -> str:
    """Topic namespace of a device: ``/robot`` or ``/tracker`` for the hand, ``/camera`` (or ``/eye``) for the eye."""
    if role == "hand":
        return TRACKER_NS if driver in TRACKER_DRIVERS else ROBOT_NS
    return CAMERA_NS if driver in IMAGE_DRIVERS else EYE_POSE_NS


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


# -- encoding -------------------------------------------------------------------------------------------------
def _set_stamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(t_ns), NS_PER_S)


def encode_pose(stamp_ns: int, frame_id: str, position_m: Sequence[float], quat_xyzw: Sequence[float]) -> PoseInFrame:
    """``fixed_T_moving`` at host time ``stamp_ns`` as a ``foxglove.PoseInFrame`` in ``frame_id``."""
    pos = [float(v) for v in position_m]
    quat = [float(v) for v in quat_xyzw]
    norm = math.sqrt(sum(q * q for q in quat))
    if len(pos) != 3 or len(quat) != 4 or not all(map(math.isfinite, pos)) or not math.isfinite(norm) or norm < 1e-6:
        raise RecordingFormatError(
            f"pose needs a finite position (3,) and a non-zero quaternion (4,), got {pos}, {quat}"
        )
    msg = PoseInFrame(frame_id=frame_id)
    _set_stamp(msg, stamp_ns)
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = pos
    # the format stores unit quaternions (what Foxglove expects); drivers' rounding is normalised away
    o.x, o.y, o.z, o.w = (q / norm for q in quat)
    return msg


def encode_image(stamp_ns: int, frame_id: str, fmt: str, data: bytes) -> CompressedImage:
    """An encoded image (``fmt`` ``"jpeg"`` or ``"png"``) captured at host time ``stamp_ns``."""
    if fmt not in ("jpeg", "png"):
        raise RecordingFormatError(f"image format must be 'jpeg' or 'png', got {fmt!r}")
    msg = CompressedImage(frame_id=frame_id, format=fmt, data=data)
    _set_stamp(msg, stamp_ns)
    return msg


def encode_calibration(
    stamp_ns: int, frame_id: str, K: NDArray[np.float64], D: Sequence[float], width: int, height: int
) -> CameraCalibration:
    """Pinhole intrinsics ``K`` (3, 3) in pixels and plumb_bob ``D`` (k1, k2, p1, p2, k3); R = I, P = [K | 0]."""
    k = np.asarray(K, dtype=np.float64)
    d = np.asarray(D, dtype=np.float64).ravel()
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise RecordingFormatError(f"camera matrix K must be a finite (3, 3) with fx, fy > 0, got {k.tolist()}")
    if d.size not in (4, 5, 8) or not np.all(np.isfinite(d)):
        raise RecordingFormatError(f"plumb_bob distortion needs 5 finite coefficients, got {d.tolist()}")
    d = np.concatenate([d, np.zeros(max(0, 5 - d.size))])
    model = "plumb_bob" if d.size == 5 else "rational_polynomial"
    msg = CameraCalibration(frame_id=frame_id, width=int(width), height=int(height), distortion_model=model)
    _set_stamp(msg, stamp_ns)
    msg.K.extend(k.ravel().tolist())
    msg.D.extend(d.tolist())
    msg.R.extend(np.eye(3).ravel().tolist())
    msg.P.extend(np.hstack([k, np.zeros((3, 1))]).ravel().tolist())
    return msg


def encode_raw(host_ns: int, stamp_ns: int, device_ns: int | None, seq: int, extra: Mapping[str, Any]) -> bytes:
    """The JSON body of a ``{ns}/raw`` message."""
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    body = {
        "timestamp": {"sec": sec, "nsec": nsec},
        "host_ns": int(host_ns),
        "stamp_ns": int(stamp_ns),
        "device_ns": None if device_ns is None else int(device_ns),
        "seq": int(seq),
        "extra": _jsonable(extra),
    }
    return json.dumps(body, separators=(",", ":")).encode()


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def encode_metadata(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata values are strings: strings stay as they are, everything else becomes JSON."""
    return {str(k): v if isinstance(v, str) else json.dumps(_jsonable(v)) for k, v in values.items()}


# -- writing --------------------------------------------------------------------------------------------------
class RecordingWriter:
    """Writes a recording through mcap's :class:`~mcap.writer.Writer` with this module's channels.

    Parameters
    ----------
    output : a path (created; an existing file is refused unless ``force``) or a binary file object.
    chunk_size : bytes after which a chunk is closed; :meth:`flush` closes one earlier.
    compression : ``"zstd"``, ``"lz4"`` or ``"none"``.
    force : overwrite an existing file.
    """

    def __init__(
        self,
        output: str | os.PathLike[str] | IO[bytes],
        *,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        force: bool = False,
    ) -> None:
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise ConfigError(f"compression must be one of {sorted(comp)}, got {compression!r}")
        if chunk_size < 1024:
            raise ConfigError(f"chunk_size must be at least 1024 bytes, got {chunk_size}")
        self.path: Path | None = None
        self._owns_stream = False
        if isinstance(output, (str, os.PathLike)):
            self.path = Path(output)
            try:
                stream: IO[bytes] = open(self.path, "wb" if force else "xb")
            except FileExistsError:
                raise ConfigError(f"output file {self.path} exists (use --force to overwrite)") from None
            except OSError as exc:
                raise ConfigError(f"cannot create output file {self.path}: {exc.strerror}") from None
            self._owns_stream = True
        else:
            stream = output
        self._stream = stream
        self._mcap = McapWriter(stream, chunk_size=chunk_size, compression=comp[compression])
        self._mcap.start(profile="", library=f"{LIBRARY} mcap-python")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._finished = False
        self.messages = 0

    # channels are registered on first use, so a recording has only the channels it uses
    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        sid = self._schemas.get(schema)
        if sid is None:
            if schema in _PROTO_CLASSES:
                fds = build_file_descriptor_set(_PROTO_CLASSES[schema])
                sid = self._mcap.register_schema(schema, "protobuf", fds.SerializeToString())
            else:
                body = _RAW_JSON_SCHEMA if schema == RAW_SCHEMA else _STATS_JSON_SCHEMA
                sid = self._mcap.register_schema(schema, "jsonschema", json.dumps(body).encode())
            self._schemas[schema] = sid
        encoding = "protobuf" if schema in _PROTO_CLASSES else "json"
        cid = self._mcap.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)
        self._channels[topic] = cid
        return cid

    def _add(self, topic: str, schema: str, log_ns: int, publish_ns: int, seq: int, data: bytes) -> None:
        cid = self._channel(topic, schema)
        self._mcap.add_message(
            channel_id=cid,
            log_time=int(log_ns),
            data=data,
            publish_time=int(publish_ns),
            sequence=int(seq) & 0xFFFFFFFF,
        )
        self.messages += 1

    def write_pose(
        self,
        topic: str,
        host_ns: int,
        stamp_ns: int,
        seq: int,
        frame_id: str,
        position_m: Sequence[float],
        quat_xyzw: Sequence[float],
    ) -> None:
        """One ``foxglove.PoseInFrame`` (log_time = ``host_ns``, publish_time = timestamp = ``stamp_ns``)."""
        msg = encode_pose(stamp_ns, frame_id, position_m, quat_xyzw)
        self._add(topic, POSE_SCHEMA, host_ns, stamp_ns, seq, msg.SerializeToString())

    def write_image(
        self, topic: str, host_ns: int, stamp_ns: int, seq: int, frame_id: str, fmt: str, data: bytes
    ) -> None:
        """One ``foxglove.CompressedImage`` (log_time = ``host_ns``, publish_time = timestamp = ``stamp_ns``)."""
        msg = encode_image(stamp_ns, frame_id, fmt, data)
        self._add(topic, IMAGE_SCHEMA, host_ns, stamp_ns, seq, msg.SerializeToString())

    def write_calibration(
        self,
        topic: str,
        host_ns: int,
        stamp_ns: int,
        frame_id: str,
        K: NDArray[np.float64],
        D: Sequence[float],
        width: int,
        height: int,
    ) -> None:
        """One ``foxglove.CameraCalibration`` message."""
        msg = encode_calibration(stamp_ns, frame_id, K, D, width, height)
        self._add(topic, CALIBRATION_SCHEMA, host_ns, stamp_ns, 0, msg.SerializeToString())

    def write_raw(
        self,
        topic: str,
        host_ns: int,
        stamp_ns: int,
        device_ns: int | None,
        seq: int,
        extra: Mapping[str, Any],
    ) -> None:
        """One ``station.RawSample`` JSON message."""
        self._add(topic, RAW_SCHEMA, host_ns, stamp_ns, seq, encode_raw(host_ns, stamp_ns, device_ns, seq, extra))

    def write_stats(self, host_ns: int, streams: Mapping[str, Any], *, final: bool, seq: int = 0) -> None:
        """One ``/station/stats`` JSON message: ``streams`` maps a main topic to its statistics dict."""
        body = json.dumps({"final": final, "streams": _jsonable(streams)}, separators=(",", ":")).encode()
        self._add(STATS_TOPIC, STATS_SCHEMA, host_ns, host_ns, seq, body)

    def write_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """A metadata record; non-string values are stored as JSON strings."""
        self._mcap.add_metadata(name, encode_metadata(values))

    def flush(self, *, fsync: bool = False) -> None:
        """Close the open chunk, push it to the OS and optionally ``os.fsync`` it to the disk."""
        self._mcap.flush()
        if fsync:
            try:
                os.fsync(self._stream.fileno())
            except (AttributeError, OSError, ValueError) as exc:  # not a real file (BytesIO...): nothing to sync
                if isinstance(exc, OSError) and exc.errno == 28:
                    raise
                log.debug("fsync skipped: %s", exc)

    def finish(self) -> None:
        """Write the summary (indexes, statistics) and the footer; close the file if this writer opened it."""
        if self._finished:
            return
        self._finished = True
        try:
            self._mcap.finish()
            self._stream.flush()
        finally:
            self.close()

    def close(self) -> None:
        """Close the file without a footer (used after a failure); harmless when already closed."""
        self._finished = True
        if self._owns_stream and not self._stream.closed:
            try:
                self._stream.close()
            except OSError as exc:  # e.g. ENOSPC while flushing the last buffered bytes
                log.warning("closing %s: %s", self.path, exc)


# -- reading --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicInfo:
    """A channel as read: schema, message count and log_time span (ns)."""

    topic: str
    schema: str
    message_encoding: str
    count: int
    first_log_ns: int | None
    last_log_ns: int | None


@dataclass(frozen=True)
class RecoveryReport:
    """How much of a damaged file was read: everything before ``good_bytes`` was complete."""

    complete: bool
    stopped_by: str | None
    good_bytes: int
    file_bytes: int
    messages: int
    last_log_ns: int | None


@dataclass(frozen=True)
class RecordedMessage:
    """A message as stored: times in ns; ``message`` is a protobuf object or, for JSON channels, a dict."""

    topic: str
    log_ns: int
    publish_ns: int
    sequence: int
    message: Any


@dataclass(frozen=True)
class PoseStreamData:
    """A recorded pose channel.

    Attributes
    ----------
    t_ns : (N,) int64, the messages' timestamps (host clock, when each pose was true).
    poses : (N, 4, 4) float64, ``frame_T_moving`` (e.g. ``base_T_hand``).
    frame_id : the fixed frame.
    log_ns : (N,) int64 host receive times.
    seq : (N,) int64 sequence numbers.
    """

    topic: str
    t_ns: NDArray[np.int64]
    poses: NDArray[np.float64]
    frame_id: str
    log_ns: NDArray[np.int64]
    seq: NDArray[np.int64]

    def to_pose_stream(self) -> PoseStream:
        """A validated :class:`calib.streams.PoseStream` (raises when times do not increase strictly)."""
        return PoseStream(self.t_ns, self.poses, self.topic)


@dataclass(frozen=True)
class RecordedImage:
    """One recorded image: ``t_ns`` capture time (host clock), ``log_ns`` receive time, encoded ``data``."""

    t_ns: int
    log_ns: int
    seq: int
    frame_id: str
    format: str
    data: bytes

    def decode(self) -> NDArray[np.uint8]:
        """The image as an OpenCV array (BGR or grey); raises :class:`RecordingFormatError` when undecodable."""
        import cv2

        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise RecordingFormatError(f"image seq {self.seq} at {self.t_ns} ns ({self.format}) does not decode")
        return np.asarray(img, dtype=np.uint8)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics from ``/camera/calibration``: ``K`` (3, 3) pixels, distortion ``D``, image size."""

    K: NDArray[np.float64]
    D: NDArray[np.float64]
    width: int
    height: int
    distortion_model: str
    frame_id: str


@dataclass(frozen=True)
class GroundTruthRecord:
    """The ``ground_truth`` metadata of a simulated recording (see docs for the time-offset convention).

    ``hand_T_eye`` / ``base_T_target`` are the pipeline's X and Y: ``base_T_camera`` / ``flange_T_target`` of an
    eye-to-hand recording (``setup``).
    """

    hand_T_eye: NDArray[np.float64]
    base_T_target: NDArray[np.float64]
    time_offset_s: float
    values: dict[str, Any] = field(default_factory=dict)

    @property
    def setup(self) -> str:
        return str(self.values.get("setup", "eye-in-hand"))


def _timestamp_ns(msg: Any) -> int:
    return int(msg.timestamp.seconds) * NS_PER_S + int(msg.timestamp.nanos)


class Recording:
    """A scanned recording; use :func:`open_recording`. Iteration re-reads the file linearly."""

    def __init__(self, path: Path, recover: bool) -> None:
        self.path = path
        self.recover = recover
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, list[int]] = {}  # channel id -> [count, first_log, last_log]
        self.recovery = self._scan()

    # -- scanning ---------------------------------------------------------------------------------------------
    def _records(self, f: IO[bytes]) -> Iterator[Any]:
        """Every record, chunks broken up; stops at the first damaged record when recovering."""
        reader = StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True)
        for rec in reader.records:
            if isinstance(rec, Chunk):
                yield from breakup_chunk(rec, validate_crc=True)
            else:
                yield rec
            self._good = reader._stream.count  # bytes consumed by complete records (private, but stable)

    def _scan(self) -> RecoveryReport:
        size = self.path.stat().st_size
        footer = False
        error: str | None = None
        messages = 0
        self._good = 0
        last_log: int | None = None
        with open(self.path, "rb") as f:
            try:
                for rec in self._records(f):
                    if isinstance(rec, Message):
                        c = self._counts.get(rec.channel_id)
                        if c is None:
                            if rec.channel_id not in self._channels:
                                raise RecordingFormatError(f"message on unknown channel {rec.channel_id}")
                            self._counts[rec.channel_id] = [1, rec.log_time, rec.log_time]
                        else:
                            c[0] += 1
                            c[2] = rec.log_time
                        messages += 1
                        last_log = rec.log_time if last_log is None else max(last_log, rec.log_time)
                    elif isinstance(rec, Channel):
                        self._channels[rec.id] = rec
                    elif isinstance(rec, Schema):
                        self._schemas[rec.id] = rec
                    elif isinstance(rec, Metadata):
                        self.metadata[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Header):
                        self.library = rec.library
                    elif isinstance(rec, Footer):
                        footer = True
            except RecordingFormatError:
                raise
            except Exception as exc:  # EndOfFile, struct.error, CRC or zstd errors on a cut-off chunk, ...
                error = f"{type(exc).__name__}: {exc}".rstrip(": ")
        if self.library == "" and self._good == 0:
            raise RecordingFormatError(f"{self.path} is not an MCAP file ({error or 'no header'})")
        complete = footer and error is None
        report = RecoveryReport(complete, error, int(self._good), size, messages, last_log)
        if not complete:
            detail = f"stopped at byte {self._good} of {size}: {error or 'no footer'}"
            if not self.recover:
                raise RecordingFormatError(f"{self.path} is incomplete ({detail}); read it with --recover")
            log.info("%s: recovered %d messages (%s)", self.path, messages, detail)
        return report

    # -- what is in it ------------------------------------------------------------------------------------------
    @property
    def complete(self) -> bool:
        return self.recovery.complete

    @property
    def topics(self) -> dict[str, TopicInfo]:
        out = {}
        for cid, ch in sorted(self._channels.items()):
            schema = self._schemas.get(ch.schema_id)
            c = self._counts.get(cid)
            n, first, last = (c[0], c[1], c[2]) if c else (0, None, None)
            out[ch.topic] = TopicInfo(ch.topic, schema.name if schema else "", ch.message_encoding, n, first, last)
        return out

    def metadata_json(self, name: str) -> dict[str, Any]:
        """A metadata record with every JSON value decoded (strings that are not JSON stay strings)."""
        out: dict[str, Any] = {}
        for k, v in self.metadata.get(name, {}).items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out

    @property
    def hand_topic(self) -> str | None:
        """Main topic of the hand device, as the ``station`` metadata names it."""
        return self.metadata.get(META_STATION, {}).get("hand_topic")

    @property
    def eye_topic(self) -> str | None:
        """Main topic of the eye device, as the ``station`` metadata names it."""
        return self.metadata.get(META_STATION, {}).get("eye_topic")

    @property
    def setup(self) -> str | None:
        """``eye-in-hand`` or ``eye-to-hand`` as the ``station`` metadata says (None when it does not)."""
        return self.metadata.get(META_STATION, {}).get("setup")

    def calibration_target(self) -> dict[str, Any] | None:
        """The ``calibration_target`` record, numbers decoded, or None when the recording has none."""
        if META_TARGET not in self.metadata:
            return None
        return self.metadata_json(META_TARGET)

    def ground_truth(self) -> GroundTruthRecord | None:
        """The ``ground_truth`` record of a simulated recording, or None."""
        if META_GROUND_TRUTH not in self.metadata:
            return None
        values = self.metadata_json(META_GROUND_TRUTH)
        try:
            eye_to_hand = values.get("setup") == "eye-to-hand"
            x = np.array(values["base_T_camera" if eye_to_hand else "hand_T_eye"], dtype=np.float64)
            target = np.array(values["flange_T_target" if eye_to_hand else "base_T_target"], dtype=np.float64)
            offset = float(values["time_offset_s"])
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingFormatError(f"{self.path}: ground_truth metadata is malformed ({exc})") from None
        if x.shape != (4, 4) or target.shape != (4, 4):
            raise RecordingFormatError(f"{self.path}: ground_truth poses must be 4x4, got {x.shape}, {target.shape}")
        measured = self._measured_hand_stamp_error_s(values)
        if measured is not None:
            # The configured e_h misses the driver's clock-mapping delay (about 0.1-0.2 ms on loopback).
            values["hand_stamp_error_nominal_s"] = values.get("hand_stamp_error_s")
            values["hand_stamp_error_s"] = measured
            offset = measured - float(values["eye_stamp_error_s"])
            values["time_offset_s"] = offset
        return GroundTruthRecord(x, target, offset, values)

    def _measured_hand_stamp_error_s(self, values: Mapping[str, Any]) -> float | None:
        """Median ``stamp - true time`` of the hand samples, when the twin recorded how device time maps to the
        world's time (``hand_true_minus_device_ns``) and the hand's raw topic has the device times."""
        if "hand_true_minus_device_ns" not in values or "eye_stamp_error_s" not in values or not self.hand_topic:
            return None
        raw_topic = self.hand_topic.rsplit("/", 1)[0] + "/raw"
        if raw_topic not in self.topics:
            return None
        true_minus_device = int(values["hand_true_minus_device_ns"])
        errors = [
            int(m.message["stamp_ns"]) - int(m.message["device_ns"]) - true_minus_device
            for m in self.iter_messages([raw_topic])
            if m.message.get("device_ns") is not None
        ]
        return float(np.median(errors)) / NS_PER_S if errors else None

    def stats(self) -> dict[str, Any] | None:
        """The recorder's final per-stream statistics (``recording_stats``), or the last ``/station/stats``."""
        if META_STATS in self.metadata:
            return self.metadata_json(META_STATS)
        last = None
        if STATS_TOPIC in self.topics:
            for m in self.iter_messages([STATS_TOPIC]):
                last = m.message
        return None if last is None else dict(last.get("streams", {}))

    # -- messages ---------------------------------------------------------------------------------------------
    def iter_messages(self, topics: Sequence[str] | None = None, *, decode: bool = True) -> Iterator[RecordedMessage]:
        """Messages in file order, optionally only on ``topics``; ``decode=False`` leaves ``message`` as bytes."""
        wanted = None if topics is None else set(topics)
        decoders: dict[int, Any] = {}
        with open(self.path, "rb") as f:
            try:
                for rec in self._records(f):
                    if not isinstance(rec, Message):
                        continue
                    ch = self._channels.get(rec.channel_id)
                    if ch is None or (wanted is not None and ch.topic not in wanted):
                        continue
                    body = self._decode(ch, rec, decoders) if decode else bytes(rec.data)
                    yield RecordedMessage(ch.topic, rec.log_time, rec.publish_time, rec.sequence, body)
            except (RecordingFormatError, GeneratorExit):
                raise
            except Exception as exc:
                if not self.recover:
                    raise RecordingFormatError(f"{self.path}: damaged while reading ({exc})") from exc
                # the scan already reported where the damage is

    def _decode(self, ch: Channel, rec: Message, decoders: dict[int, Any]) -> Any:
        if ch.message_encoding == "json":
            try:
                return json.loads(rec.data)
            except ValueError as exc:
                raise RecordingFormatError(f"{ch.topic}: message at {rec.log_time} ns is not JSON ({exc})") from None
        schema = self._schemas.get(ch.schema_id)
        name = schema.name if schema else ""
        cls = _PROTO_CLASSES.get(name)
        if cls is None:
            dec = decoders.get(ch.id)
            if dec is None:
                if ch.message_encoding == "cdr":  # ROS 2 messages (ros2msg / ros2idl schemas) written by other tools
                    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

                    dec = Ros2DecoderFactory().decoder_for(ch.message_encoding, schema)
                else:
                    from mcap_protobuf.decoder import DecoderFactory

                    dec = DecoderFactory().decoder_for(ch.message_encoding, schema)
                if dec is None:
                    raise RecordingFormatError(f"{ch.topic}: no decoder for {ch.message_encoding} / {name}")
                decoders[ch.id] = dec
            return dec(rec.data)
        msg = cls()
        try:
            msg.ParseFromString(rec.data)
        except DecodeError as exc:
            raise RecordingFormatError(f"{ch.topic}: message at {rec.log_time} ns does not decode ({exc})") from None
        return msg

    def _require(self, topic: str, schema: str) -> None:
        info = self.topics.get(topic)
        if info is None:
            raise RecordingFormatError(f"{self.path} has no topic {topic} (topics: {', '.join(self.topics)})")
        if info.schema != schema:
            raise RecordingFormatError(f"{topic} holds {info.schema or 'schemaless'} messages, expected {schema}")

    def read_pose_stream(self, topic: str = ROBOT_POSE) -> PoseStreamData:
        """All poses on ``topic`` as arrays, in recorded order."""
        self._require(topic, POSE_SCHEMA)
        t, lg, sq, pos, quat = [], [], [], [], []
        frame_id = ""
        for m in self.iter_messages([topic]):
            msg = m.message
            t.append(_timestamp_ns(msg))
            lg.append(m.log_ns)
            sq.append(m.sequence)
            p, o = msg.pose.position, msg.pose.orientation
            pos.append((p.x, p.y, p.z))
            quat.append((o.x, o.y, o.z, o.w))
            frame_id = frame_id or msg.frame_id
        quats = np.array(quat, dtype=np.float64).reshape(-1, 4)
        norms = np.linalg.norm(quats, axis=1)
        if np.any(norms < 1e-6):
            raise RecordingFormatError(f"{topic}: {int(np.sum(norms < 1e-6))} poses have a zero quaternion")
        positions = np.array(pos, dtype=np.float64).reshape(-1, 3)
        poses = se3.matrix_from_pos_quat(positions, quats) if len(t) else np.zeros((0, 4, 4))
        i64 = np.int64
        return PoseStreamData(topic, np.array(t, i64), poses, frame_id, np.array(lg, i64), np.array(sq, i64))

    def iter_images(self, topic: str = CAMERA_IMAGE) -> Iterator[RecordedImage]:
        """The images on ``topic`` in recorded order, still encoded (``RecordedImage.decode()`` decodes one)."""
        self._require(topic, IMAGE_SCHEMA)
        for m in self.iter_messages([topic]):
            msg = m.message
            yield RecordedImage(_timestamp_ns(msg), m.log_ns, m.sequence, msg.frame_id, msg.format, bytes(msg.data))

    def camera_intrinsics(self, topic: str = CAMERA_CALIBRATION) -> CameraIntrinsics | None:
        """The last calibration message on ``topic``, or None when the recording has none."""
        if topic not in self.topics:
            return None
        self._require(topic, CALIBRATION_SCHEMA)
        last = None
        for m in self.iter_messages([topic]):
            last = m.message
        if last is None:
            return None
        K = np.array(last.K, dtype=np.float64)
        if K.shape != (9,):
            raise RecordingFormatError(f"{topic}: K has {K.size} values, expected 9")
        return CameraIntrinsics(
            K.reshape(3, 3),
            np.array(last.D, dtype=np.float64),
            last.width,
            last.height,
            last.distortion_model,
            last.frame_id,
        )


def open_recording(path: str | os.PathLike[str], recover: bool = False) -> Recording:
    """Scan the recording at ``path``; a file without footer is refused unless ``recover``.

    Raises
    ------
    RecordingFormatError
        The file is missing, not MCAP, or damaged (and ``recover`` is False).
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingFormatError(f"no recording at {p}")
    return Recording(p, recover)
