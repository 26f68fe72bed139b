"""The ``{ns}/detections`` topic: the board found in each recorded camera frame, detected while recording.

One ``station.BoardDetection`` JSON message per detected frame (docs/recording_format.md): which frame (its
receive time, stamp and sequence number, as the image message has them), whether it is usable or why it was
rejected, the corners (ids, pixels, board points), the PnP pose and its reprojection RMS. The ``board_detection``
metadata record says which board, intrinsics and detector settings the frames were detected with; a calibration
uses the messages only when its own intrinsics and board are those. This module encodes and decodes; it knows
nothing of the detector (the recorder converts :class:`calib.vision.detection.Detection` to these fields, the
calibration converts them back).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from mcap.records import Message
from numpy.typing import NDArray

from common.units import NS_PER_S
from station.errors import RecordingFormatError
from station.recording.reader import Recording
from station.recording.topics import DETECTION_SCHEMA, META_DETECTION

#: the version of the message layout (in the ``board_detection`` record): a reader refuses another one
DETECTION_FORMAT_VERSION = 1

_REQUIRED = (
    "frame_host_ns",
    "frame_stamp_ns",
    "frame_seq",
    "ok",
    "reason",
    "corner_ids",
    "image_points_px",
    "object_points_m",
    "eye_T_target",
    "rms_px",
    "image_size",
)
DETECTION_JSON_SCHEMA = {
    "title": DETECTION_SCHEMA,
    "description": "The calibration board in one recorded camera frame, detected while recording; times are int64 ns "
    "on the host clock (see docs/recording_format.md).",
    "type": "object",
    "required": list(_REQUIRED),
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            "description": "the frame's stamp as sec/nsec, for plotting",
        },
        "frame_host_ns": {"type": "integer", "description": "log_time of the image message (host receive time)"},
        "frame_stamp_ns": {"type": "integer", "description": "publish_time / timestamp of the image message"},
        "frame_seq": {"type": "integer", "description": "sequence of the image message"},
        "ok": {"type": "boolean", "description": "the frame is usable"},
        "reason": {"type": ["string", "null"], "description": "why the frame was rejected; null when usable"},
        "tracked": {"type": "boolean", "description": "found where the previous frames predicted it"},
        "corner_ids": {"type": "array", "items": {"type": "integer"}, "description": "board corner ids"},
        "image_points_px": {
            "type": "array",
            "items": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
            "description": "corner pixels (u, v), OpenCV convention (integer pixel centres), one per id",
        },
        "object_points_m": {
            "type": "array",
            "items": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
            "description": "the same corners in the board frame, metres",
        },
        "eye_T_target": {
            "type": ["array", "null"],
            "items": {"type": "number"},
            "minItems": 16,
            "maxItems": 16,
            "description": "board pose in the camera frame, row-major 4x4 (metres); null without one",
        },
        "rms_px": {"type": ["number", "null"], "description": "reprojection RMS of the pose, pixels"},
        "image_size": {
            "type": ["array", "null"],
            "items": {"type": "integer"},
            "description": "(width, height) of the decoded frame; null when it did not decode",
        },
    },
}


@dataclass(frozen=True, eq=False)
class RecordedDetection:
    """One ``station.BoardDetection`` message (fields as in :data:`DETECTION_JSON_SCHEMA`)."""

    frame_host_ns: int
    frame_stamp_ns: int
    frame_seq: int
    ok: bool
    reason: str | None
    tracked: bool
    corner_ids: NDArray[np.int64]
    image_points: NDArray[np.float64]  # (N, 2) px
    object_points: NDArray[np.float64]  # (N, 3) m
    eye_T_target: NDArray[np.float64] | None  # (4, 4)
    rms_px: float
    image_size: tuple[int, int] | None


def encode_detection(d: RecordedDetection) -> bytes:
    """The JSON body of a ``{ns}/detections`` message (floats as Python writes them: they read back exactly)."""
    sec, nsec = divmod(int(d.frame_stamp_ns), NS_PER_S)
    body = {
        "timestamp": {"sec": sec, "nsec": nsec},
        "frame_host_ns": int(d.frame_host_ns),
        "frame_stamp_ns": int(d.frame_stamp_ns),
        "frame_seq": int(d.frame_seq),
        "ok": bool(d.ok),
        "reason": d.reason,
        "tracked": bool(d.tracked),
        "corner_ids": np.asarray(d.corner_ids, np.int64).reshape(-1).tolist(),
        "image_points_px": np.asarray(d.image_points, np.float64).reshape(-1, 2).tolist(),
        "object_points_m": np.asarray(d.object_points, np.float64).reshape(-1, 3).tolist(),
        "eye_T_target": None if d.eye_T_target is None else np.asarray(d.eye_T_target, np.float64).ravel().tolist(),
        "rms_px": float(d.rms_px) if math.isfinite(d.rms_px) else None,
        "image_size": None if d.image_size is None else [int(v) for v in d.image_size],
    }
    return json.dumps(body, separators=(",", ":")).encode()


def decode_detection(body: Mapping[str, Any], where: str = "detections") -> RecordedDetection:
    """A decoded ``station.BoardDetection`` JSON message; :class:`RecordingFormatError` when it is not one."""
    try:
        ids = np.asarray(body["corner_ids"], dtype=np.int64).reshape(-1)
        img = np.asarray(body["image_points_px"], dtype=np.float64).reshape(-1, 2)
        obj = np.asarray(body["object_points_m"], dtype=np.float64).reshape(-1, 3)
        pose = body["eye_T_target"]
        eye_T_target = None if pose is None else np.asarray(pose, dtype=np.float64).reshape(4, 4)
        rms = body["rms_px"]
        size = body["image_size"]
        reason = body["reason"]
        out = RecordedDetection(
            frame_host_ns=int(body["frame_host_ns"]),
            frame_stamp_ns=int(body["frame_stamp_ns"]),
            frame_seq=int(body["frame_seq"]),
            ok=bool(body["ok"]),
            reason=None if reason is None else str(reason),
            tracked=bool(body.get("tracked", False)),
            corner_ids=ids,
            image_points=img,
            object_points=obj,
            eye_T_target=eye_T_target,
            rms_px=float("nan") if rms is None else float(rms),
            image_size=None if size is None else (int(size[0]), int(size[1])),
        )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise RecordingFormatError(
            f"{where}: not a station.BoardDetection message ({type(exc).__name__}: {exc})"
        ) from None
    if not (len(ids) == len(img) == len(obj)):
        raise RecordingFormatError(f"{where}: {len(ids)} corner ids for {len(img)} pixels and {len(obj)} board points")
    if out.ok == (out.reason is not None):
        raise RecordingFormatError(f"{where}: a frame is usable or has a reason, got ok={out.ok}, {out.reason!r}")
    finite = np.all(np.isfinite(img)) and np.all(np.isfinite(obj))
    if not finite or (eye_T_target is not None and not np.all(np.isfinite(eye_T_target))):
        raise RecordingFormatError(f"{where}: a detection of frame {out.frame_seq} holds non-finite numbers")
    return out


def detection_record(
    image_topic: str,
    topic: str,
    target: Mapping[str, Any],
    K: NDArray[np.float64],
    D: Sequence[float] | NDArray[np.float64],
    settings: Mapping[str, Any],
) -> dict[str, Any]:
    """The ``board_detection`` metadata record: the frames of ``image_topic`` detected into ``topic`` with the
    board ``target`` (a ``calibration_target`` record), intrinsics ``K`` (3, 3) and ``D``, and the detector's
    ``settings``."""
    return {
        "format_version": DETECTION_FORMAT_VERSION,
        "image_topic": image_topic,
        "topic": topic,
        "target": dict(target),
        "K": np.asarray(K, np.float64).tolist(),
        "D": [float(v) for v in np.asarray(D, np.float64).ravel()],
        "settings": dict(settings),
    }


@dataclass(frozen=True)
class RecordedDetections:
    """What a recording holds of the board detected while recording: the ``board_detection`` record (numbers
    decoded) and the messages in file order."""

    record: dict[str, Any]
    detections: list[RecordedDetection]

    @property
    def K(self) -> NDArray[np.float64]:
        return np.asarray(self.record["K"], np.float64).reshape(3, 3)

    @property
    def D(self) -> NDArray[np.float64]:
        return np.asarray(self.record["D"], np.float64).ravel()


def read_detections(rec: Recording, image_topic: str) -> RecordedDetections | None:
    """The detections of ``image_topic``'s frames in ``rec``, or None when it has none (an older recording, a
    camera without intrinsics, or the detection off); :class:`RecordingFormatError` when they do not read."""
    record = rec.metadata_json(META_DETECTION) if META_DETECTION in rec.metadata else None
    if record is None or record.get("image_topic") != image_topic:
        return None
    version = record.get("format_version")
    if version != DETECTION_FORMAT_VERSION:
        raise RecordingFormatError(
            f"{rec.path}: board_detection format_version {version!r}, this station reads {DETECTION_FORMAT_VERSION}"
        )
    topic = str(record.get("topic", ""))
    info = rec.topics.get(topic)
    if info is None:
        return RecordedDetections(record, [])
    if info.schema != DETECTION_SCHEMA:
        raise RecordingFormatError(f"{topic} holds {info.schema or 'schemaless'} messages, expected {DETECTION_SCHEMA}")
    parts = rec.decoded(topic, detections_part)
    if parts is None:
        out = [decode_detection(m.message, f"{topic} at {m.log_ns} ns") for m in rec.iter_messages([topic])]
    else:
        out = [d for part in parts for d in part]
    return RecordedDetections(record, out)


def detections_part(topic: str, messages: list[Message]) -> list[RecordedDetection]:
    """The ``station.BoardDetection`` JSON ``messages`` of ``topic`` decoded (:func:`decode_detection`)."""
    out = []
    for m in messages:
        try:
            body = json.loads(m.data)
        except ValueError as exc:
            raise RecordingFormatError(f"{topic}: message at {m.log_time} ns is not JSON ({exc})") from None
        out.append(decode_detection(body, f"{topic} at {m.log_time} ns"))
    return out
