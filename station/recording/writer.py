"""Writing a recording: mcap's writer with the recording's channels, chunked and synced so a killed recorder loses
at most about the last second.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set
from numpy.typing import NDArray

from station.errors import ConfigError
from station.recording.detections import DETECTION_JSON_SCHEMA, RecordedDetection, encode_detection
from station.recording.encode import (
    PROTO_CLASSES,
    RAW_JSON_SCHEMA,
    STATS_JSON_SCHEMA,
    encode_calibration,
    encode_image,
    encode_metadata,
    encode_pose,
    encode_raw,
    jsonable,
)
from station.recording.topics import (
    CALIBRATION_SCHEMA,
    DETECTION_SCHEMA,
    IMAGE_SCHEMA,
    LIBRARY,
    POSE_SCHEMA,
    RAW_SCHEMA,
    STATS_SCHEMA,
    STATS_TOPIC,
)

log = logging.getLogger(__name__)

#: the JSON schema of each of the station's own JSON channels
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    RAW_SCHEMA: RAW_JSON_SCHEMA,
    STATS_SCHEMA: STATS_JSON_SCHEMA,
    DETECTION_SCHEMA: DETECTION_JSON_SCHEMA,
}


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
                raise ConfigError(f"output file {self.path} exists (add --overwrite to replace it)") from None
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
            if schema in PROTO_CLASSES:
                fds = build_file_descriptor_set(PROTO_CLASSES[schema])
                sid = self._mcap.register_schema(schema, "protobuf", fds.SerializeToString())
            else:
                body = JSON_SCHEMAS[schema]
                sid = self._mcap.register_schema(schema, "jsonschema", json.dumps(body).encode())
            self._schemas[schema] = sid
        encoding = "protobuf" if schema in PROTO_CLASSES else "json"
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
        body = json.dumps({"final": final, "streams": jsonable(streams)}, separators=(",", ":")).encode()
        self._add(STATS_TOPIC, STATS_SCHEMA, host_ns, host_ns, seq, body)

    def write_detection(self, topic: str, log_ns: int, detection: RecordedDetection) -> None:
        """One ``station.BoardDetection`` JSON message (``log_time`` = ``log_ns``, when it was written; publish_time
        and sequence = the frame's stamp and sequence)."""
        body = encode_detection(detection)
        self._add(topic, DETECTION_SCHEMA, log_ns, detection.frame_stamp_ns, detection.frame_seq, body)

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
