"""Encoding samples and metadata as the recording's messages.

Every message has ``log_time`` = host receive time and ``publish_time`` = the message's ``timestamp`` field = best
estimate on the host clock of when the sample was true, both int64 ns since the Unix epoch. Metadata values are
strings; numbers and arrays are JSON.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.message import DecodeError
from numpy.typing import NDArray

from common.units import NS_PER_S
from station.errors import RecordingFormatError
from station.recording.topics import CALIBRATION_SCHEMA, IMAGE_SCHEMA, POSE_SCHEMA, RAW_SCHEMA, STATS_SCHEMA

log = logging.getLogger(__name__)

#: the protobuf class of each Foxglove schema the recording uses
PROTO_CLASSES: dict[str, Any] = {
    POSE_SCHEMA: PoseInFrame,
    IMAGE_SCHEMA: CompressedImage,
    CALIBRATION_SCHEMA: CameraCalibration,
}

RAW_JSON_SCHEMA = {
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
STATS_JSON_SCHEMA = {
    "title": STATS_SCHEMA,
    "description": "Recorder statistics per stream (see docs/recording_format.md).",
    "type": "object",
    "properties": {"final": {"type": "boolean"}, "streams": {"type": "object"}},
}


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
        "extra": jsonable(extra),
    }
    return json.dumps(body, separators=(",", ":")).encode()


#: the start of a body written by :func:`encode_raw` (json.dumps keeps its key order, compact separators)
_RAW_CLOCK = re.compile(
    rb'\{"timestamp":\{"sec":-?\d+,"nsec":\d+\},"host_ns":-?\d+,"stamp_ns":(-?\d+),"device_ns":(-?\d+|null),'
)


def raw_clock(body: bytes) -> tuple[int, int | None]:
    """``(stamp_ns, device_ns)`` of a ``{ns}/raw`` message's JSON body (device_ns None when the device has no
    clock). A body as :func:`encode_raw` writes it is read from its first bytes (json.loads of the whole body cost
    0.4 s for a minute at 500 Hz, most of it the ``extra`` fields); any other is decoded whole."""
    m = _RAW_CLOCK.match(body)
    if m is not None:
        device = m.group(2)
        return int(m.group(1)), None if device == b"null" else int(device)
    try:
        doc = json.loads(body)
        device_ns = doc.get("device_ns")
        return int(doc["stamp_ns"]), None if device_ns is None else int(device_ns)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RecordingFormatError(f"a raw sample is not a station.RawSample ({exc})") from None


def jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def encode_metadata(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata values are strings: strings stay as they are, everything else becomes JSON."""
    return {str(k): v if isinstance(v, str) else json.dumps(jsonable(v)) for k, v in values.items()}


#: the bytes after a PoseInFrame's frame_id when every coordinate is present (proto3 leaves out zeros): field 3
#: (pose, 67 bytes) = position (27: x, y, z doubles) + orientation (36: x, y, z, w doubles)
_POSE_TAIL = 69
_POSE_TAGS = {0: 0x1A, 1: 0x43, 2: 0x0A, 3: 0x1B, 4: 0x09, 13: 0x11, 22: 0x19, 31: 0x12, 32: 0x24, 33: 0x09,
              42: 0x11, 51: 0x19, 60: 0x21}  # fmt: skip
_POSE_DOUBLES = (5, 14, 23, 34, 43, 52, 61)  # position x, y, z, orientation x, y, z, w


def _varints(
    buf: NDArray[np.uint8], at: NDArray[np.int64], max_bytes: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The unsigned varints starting at ``at`` in ``buf``: (values, lengths); length 0 where one is longer than
    ``max_bytes`` (or runs past the buffer)."""
    idx = np.minimum(at[:, None] + np.arange(max_bytes), len(buf) - 1)
    b = buf[idx].astype(np.int64)
    ends = (b & 0x80) == 0
    length = np.where(ends.any(axis=1), np.argmax(ends, axis=1) + 1, 0)
    used = np.arange(max_bytes)[None, :] < length[:, None]
    values = np.sum(np.where(used, (b & 0x7F) << (7 * np.arange(max_bytes))[None, :], 0), axis=1)
    return values, length


def decode_poses(bodies: Sequence[bytes]) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """``foxglove.PoseInFrame`` bodies as arrays: stamps ``(N,)`` ns, positions ``(N, 3)``, quaternions
    ``(N, 4)`` xyzw, what :data:`PROTO_CLASSES` decodes one by one (34 of 39 us per pose on 30,000 poses).

    Bodies in the layout :func:`encode_pose` writes with every field present are read as arrays; any other (a
    zero coordinate or nanosecond left out, another writer's field order, a damaged body) is parsed by protobuf.
    """
    n = len(bodies)
    lengths = np.fromiter((len(b) for b in bodies), dtype=np.int64, count=n)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    buf = np.frombuffer(b"".join(bodies) + bytes(16), dtype=np.uint8)
    ok = lengths >= _POSE_TAIL + 6
    tail = starts + lengths - _POSE_TAIL
    for offset, tag in _POSE_TAGS.items():
        ok &= buf[np.maximum(tail + offset, 0)] == tag
    # head: 0x0A len [0x08 seconds] [0x10 nanos] 0x12 len frame_id, ending where the tail starts
    ok &= buf[starts] == 0x0A
    ts_len = buf[starts + 1].astype(np.int64)
    ts_end = starts + 2 + ts_len
    ok &= buf[starts + 2] == 0x08
    secs, n_secs = _varints(buf, starts + 3, 9)
    nanos_at = starts + 3 + n_secs
    has_nanos = (nanos_at < ts_end) & (buf[np.minimum(nanos_at, len(buf) - 1)] == 0x10)
    nanos, n_nanos = _varints(buf, nanos_at + 1, 5)
    ok &= (n_secs > 0) & np.where(has_nanos, (n_nanos > 0) & (nanos_at + 1 + n_nanos == ts_end), nanos_at == ts_end)
    ok &= buf[np.minimum(ts_end, len(buf) - 1)] == 0x12
    ok &= ts_end + 2 + buf[np.minimum(ts_end + 1, len(buf) - 1)].astype(np.int64) == tail
    ok &= (nanos < NS_PER_S) & (secs < 9_000_000_000)  # int64 ns
    t_ns = secs * NS_PER_S + np.where(has_nanos, nanos, 0)
    values = np.empty((n, 7))
    for k, offset in enumerate(_POSE_DOUBLES):
        raw = buf[np.maximum(tail + offset, 0)[:, None] + np.arange(8)]
        values[:, k] = np.ascontiguousarray(raw).view("<f8")[:, 0]
    pos, quat = values[:, :3], values[:, 3:]
    for i in np.flatnonzero(~ok).tolist():  # the rest, one by one
        msg = PoseInFrame()
        try:
            msg.ParseFromString(bodies[i])
        except DecodeError as exc:
            raise RecordingFormatError(f"a pose message does not decode ({exc})") from None
        t_ns[i] = int(msg.timestamp.seconds) * NS_PER_S + int(msg.timestamp.nanos)
        p, o = msg.pose.position, msg.pose.orientation
        pos[i] = (p.x, p.y, p.z)
        quat[i] = (o.x, o.y, o.z, o.w)
    return t_ns, pos, quat
