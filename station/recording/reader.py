"""Reading a recording.

:func:`open_recording` scans the file once, record by record, checking CRCs. A file without its footer (the
recorder was killed) is refused unless ``recover=True``, which keeps every complete record before the damage and
says how much that was in :attr:`Recording.recovery`.
"""

from __future__ import annotations

import io
import json
import logging
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from numpy.typing import ArrayLike, NDArray

from calib import se3
from calib.streams import PoseStream
from calib.vision.intrinsics import Intrinsics, IntrinsicsError
from common.units import NS_PER_S
from station.errors import RecordingFormatError
from station.recording.encode import PROTO_CLASSES, decode_poses, raw_clock
from station.recording.topics import (
    CALIBRATION_SCHEMA,
    CAMERA_CALIBRATION,
    CAMERA_IMAGE,
    IMAGE_SCHEMA,
    META_CAMERA,
    META_STATION,
    META_STATS,
    META_TARGET,
    POSE_SCHEMA,
    ROBOT_POSE,
    STATS_TOPIC,
    raw_topic_of,
)

log = logging.getLogger(__name__)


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
class CameraCalibrationRecord:
    """A camera's calibration as recorded (``/camera/calibration``, or a ROS ``CameraInfo`` in a foreign file): the
    pinhole intrinsics, and the message's own names of its distortion model and optical frame."""

    intrinsics: Intrinsics
    distortion_model: str
    frame_id: str

    @classmethod
    def from_message(
        cls, topic: str, K: ArrayLike, D: ArrayLike, image_size: tuple[int, int], distortion_model: str, frame_id: str
    ) -> CameraCalibrationRecord:
        """Checked values of a calibration message on ``topic``; :class:`RecordingFormatError` if unusable."""
        try:
            intrinsics = Intrinsics.from_matrix(K, D, image_size)
        except IntrinsicsError as exc:
            raise RecordingFormatError(f"{topic}: {exc}") from None
        return cls(intrinsics, distortion_model, frame_id)


#: What reading a damaged or cut-off MCAP file raises (found by truncating and corrupting recordings of each
#: compression): the library's own errors (EndOfFile, RecordLengthLimitExceeded, ...), a failed CRC or text that is
#: not UTF-8 (ValueError), a short field (struct.error), a corrupt zstd frame (ZstdError) or lz4 frame (RuntimeError).
DAMAGE_ERRORS: tuple[type[Exception], ...] = (McapError, ValueError, struct.error, zstandard.ZstdError, RuntimeError)
#: What a decoder of another tool's messages (ROS 2 CDR, protobuf of other schemas) raises on bytes it cannot read.
DECODE_ERRORS: tuple[type[Exception], ...] = (McapError, DecodeError, ValueError, struct.error, IndexError)
DECODE_ERRORS += (RuntimeError,)  # mcap_ros2's reader on a buffer that ends early


#: what a decoding of :meth:`Recording.decoded` may raise on a message it cannot read
_DECODING_ERRORS: tuple[type[Exception], ...] = (RecordingFormatError, *DECODE_ERRORS)


def _timestamp_ns(msg: Any) -> int:
    return int(msg.timestamp.seconds) * NS_PER_S + int(msg.timestamp.nanos)


class _Skipped:
    """A record read past without parsing it (a message index)."""


_SKIPPED = _Skipped()


class _BoundedFile:
    """A file whose ``read(n)`` never asks for more than is left in it. A damaged length field (a chunk or a
    string claiming petabytes; the record length is checked by mcap, the lengths inside a record are not) then
    reads to the end of the file and fails as damage, instead of asking for the memory first (MemoryError)."""

    _CHECKED = 1 << 20  # reads up to this size go straight through (the many small field reads)

    def __init__(self, f: IO[bytes], size: int) -> None:
        self._f = f
        self._size = size

    def read(self, n: int = -1) -> bytes:
        if n < 0 or n > self._CHECKED:
            left = max(self._size - self._f.tell(), 0)
            n = left if n < 0 else min(n, left)
        return self._f.read(n)

    def __getattr__(self, name: str) -> Any:  # seek, tell, ...: the file's
        return getattr(self._f, name)


def _bounded(f: IO[bytes], size: int) -> IO[bytes]:
    return _BoundedFile(f, size)  # type: ignore[return-value]  # duck-typed: read, seek, tell


class _IndexSkippingReader(StreamReader):
    """mcap's stream reader without parsing the message indexes after each chunk (a record is read per message
    there, and a linear read does not need them); CRCs are checked as before."""

    chunk_offset = -1  # file offset of the last chunk record read

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)  # a short read leaves padding to read, which raises EndOfFile
            return _SKIPPED
        if opcode == Opcode.CHUNK:
            self.chunk_offset = self._stream.count - _RECORD_HEAD.size
        return super()._read_record(opcode, length)


#: a channel's messages are kept in memory by the scan while they add up to no more than this (the poses of an
#: hour at 500 Hz are about 180 MB: those are read again from the file)
KEEP_CHANNEL_BYTES = 32 * 1024 * 1024

_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time: 22 bytes
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length


def _chunk_data(chunk: Chunk) -> bytes:
    """A chunk's records, decompressed and CRC checked."""
    if chunk.compression == "zstd":
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise UnsupportedCompressionError(chunk.compression)
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return bytes(data)


def _chunk_records(chunk: Chunk, channels: set[int] | None) -> list[Any]:
    """The records of a chunk (CRC checked), messages only on ``channels`` (None: all).

    What mcap's ``breakup_chunk`` does (all of a chunk or an error, never part of it), with the message records
    cut out of the decompressed bytes directly: mcap reads them field by field through a stream object, and
    that was most of the time of a pass over a recording.
    """
    data = _chunk_data(chunk)
    out: list[Any] = []
    end_all = len(data)
    pos = 0
    while pos < end_all:
        if pos + 9 > end_all:
            raise EndOfFile()
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        start, end = pos + 9, pos + 9 + length
        if end > end_all:
            raise EndOfFile()
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise EndOfFile()
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, start)
            if channels is None or channel_id in channels:
                out.append(Message(channel_id=channel_id, log_time=log_time, data=data[start + 22 : end],
                                   publish_time=publish_time, sequence=sequence))  # fmt: skip
        elif opcode == Opcode.CHANNEL:
            out.append(Channel.read(ReadDataStream(io.BytesIO(data[start:end]))))
        elif opcode == Opcode.SCHEMA:
            out.append(Schema.read(ReadDataStream(io.BytesIO(data[start:end]))))
        pos = end  # other records in a chunk are skipped, as mcap does
    return out


class Recording:
    """A scanned recording; use :func:`open_recording`. Iteration re-reads the file: all of it linearly, or for
    some topics only the chunks that hold them."""

    def __init__(self, path: Path, recover: bool, *, scan: bool = True) -> None:
        """``scan=False``: the state before the scan, which :class:`RecordScan` then fills (``recovery`` unset)."""
        self.path = path
        self.recover = recover
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, list[int]] = {}  # channel id -> [count, first_log, last_log]
        # the complete chunks the scan read: (file offset, channel ids of their messages); None when a message
        # stands outside a chunk (then a reading of some topics reads the whole file again)
        self._chunks: list[tuple[int, frozenset[int]]] | None = []
        # the messages of the channels that stay small (poses, calibration, statistics: not images), kept from
        # the scan in file order, so that reading them does not read the file again
        self._kept: list[Message] = []
        self._kept_of: dict[int, list[Message]] = {}  # channel id -> its kept messages (those of ``_kept``)
        # (channel id, decode) -> (messages decoded, parts): :meth:`decoded`
        self._decoded: dict[tuple[int, Callable[..., Any]], tuple[int, list[Any]]] = {}
        self._kept_bytes: dict[int, int] = {}  # channel id -> bytes kept
        self._dropped: set[int] = set()  # channels too big to keep
        self._clock_tables: dict[str, NDArray[np.int64]] = {}  # raw topic -> raw_clock_table(raw topic)
        self._good = 0  # bytes consumed by complete records
        if scan:
            self.recovery = self._scan()

    # -- scanning ---------------------------------------------------------------------------------------------
    def _records(self, f: IO[bytes], channels: set[int] | None = None, scan: bool = False) -> Iterator[Any]:
        """Every record, chunks broken up (their messages only on ``channels``, None: all); stops at the first
        damaged record when recovering. ``scan``: note where each chunk is and which channels it holds."""
        reader = _IndexSkippingReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True)
        for rec in reader.records:
            if isinstance(rec, Chunk):
                records = _chunk_records(rec, channels)
                if scan and self._chunks is not None:
                    ids = frozenset(r.channel_id for r in records if isinstance(r, Message))
                    self._chunks.append((reader.chunk_offset, ids))
                yield from records
            elif rec is _SKIPPED:
                pass
            elif not isinstance(rec, Message) or channels is None or rec.channel_id in channels:
                if scan and isinstance(rec, Message):
                    self._chunks = None
                yield rec
            self._good = reader._stream.count  # bytes consumed by complete records (private, but stable)

    def _chunk_records_of(self, f: IO[bytes], channels: set[int]) -> Iterator[Any]:
        """The records of the chunks that hold messages on ``channels`` (those messages only), in file order: the
        chunks the scan found complete, each CRC checked again, the others not read."""
        assert self._chunks is not None
        for offset, ids in self._chunks:
            if ids.isdisjoint(channels):
                continue
            f.seek(offset + _RECORD_HEAD.size)
            yield from _chunk_records(Chunk.read(ReadDataStream(f)), channels)

    def _keep(self, rec: Message) -> None:
        """Keep a message of the scan while its channel stays under :data:`KEEP_CHANNEL_BYTES`."""
        kept = self._kept_bytes.get(rec.channel_id, 0 if rec.channel_id not in self._dropped else -1)
        if kept < 0:
            return
        kept += len(rec.data)
        if kept > KEEP_CHANNEL_BYTES:
            self._dropped.add(rec.channel_id)
            self._kept_bytes.pop(rec.channel_id, None)
            self._kept = [m for m in self._kept if m.channel_id != rec.channel_id]
            self._kept_of.pop(rec.channel_id, None)
            for key in [k for k in self._decoded if k[0] == rec.channel_id]:
                del self._decoded[key]  # read from the file by whoever decodes it
            return
        self._kept_bytes[rec.channel_id] = kept
        self._kept.append(rec)
        self._kept_of.setdefault(rec.channel_id, []).append(rec)

    def _count(self, rec: Message) -> None:
        """Count a message on its channel: [count, first log_time, last log_time]."""
        c = self._counts.get(rec.channel_id)
        if c is None:
            if rec.channel_id not in self._channels:
                raise RecordingFormatError(f"message on unknown channel {rec.channel_id}")
            self._counts[rec.channel_id] = [1, rec.log_time, rec.log_time]
        else:
            c[0] += 1
            c[2] = rec.log_time

    def _take(self, rec: Any) -> bool:
        """Keep what a record other than a message says; True for the footer."""
        if isinstance(rec, Channel):
            self._channels[rec.id] = rec
        elif isinstance(rec, Schema):
            self._schemas[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Header):
            self.library = rec.library
        return isinstance(rec, Footer)

    def _scan(self) -> RecoveryReport:
        size = self.path.stat().st_size
        with open(self.path, "rb") as raw:
            scan = RecordScan(self, _bounded(raw, size))
            scan.run()
            return scan.report(size)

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

    def camera_metadata(self) -> dict[str, Any] | None:
        """The ``camera`` record (the eye camera's timing, keys ``CAMERA_*`` of :mod:`station.recording.topics`),
        numbers decoded, or None when the recording has none."""
        if META_CAMERA not in self.metadata:
            return None
        return self.metadata_json(META_CAMERA)

    def device_clock(self, topic: str) -> NDArray[np.int64] | None:
        """``(N, 2)`` (stamp_ns, device_ns) of the samples of the device on main ``topic`` that carry a device
        time, from its raw channel; None when the recording has no raw channel for it."""
        raw_topic = raw_topic_of(topic)
        if raw_topic not in self.topics:
            return None
        return self.raw_clock_table(raw_topic)[:, 2:4].copy()

    def raw_clock_table(self, raw_topic: str) -> NDArray[np.int64]:
        """``(N, 4)`` (log_ns, publish_ns, stamp_ns, device_ns) of the messages on ``raw_topic`` that carry a device
        time, in file order (:func:`station.recording.encode.raw_clock`); read once: the device clock's fit and the
        ground truth both use it."""
        table = self._clock_tables.get(raw_topic)
        if table is None:
            parts = self.decoded(raw_topic, raw_clock_rows)
            if parts is None:
                parts = [raw_clock_rows(raw_topic, self._messages_of(raw_topic))]
            table = np.array([row for part in parts for row in part], dtype=np.int64).reshape(-1, 4)
            self._clock_tables[raw_topic] = table
        return table

    def pose_arrays(
        self, topic: str
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Log times, header stamps (ns), positions (N, 3) and quaternions (N, 4) xyzw of the protobuf
        ``foxglove.PoseInFrame`` messages on ``topic``, decoded as arrays (:func:`pose_arrays_part`)."""
        parts = self.decoded(topic, pose_arrays_part)
        if not parts:
            parts = [pose_arrays_part(topic, list(self._messages_of(topic)))]
        log_ns, t_ns, pos, quat = (np.concatenate([p[k] for p in parts]) for k in range(4))
        return log_ns, t_ns, pos, quat

    def _messages_of(self, topic: str) -> Iterator[Message]:
        """The messages of ``topic`` in file order as records (what :meth:`decoded` decodes), read as they are."""
        for m in self.iter_messages([topic], decode=False):
            yield Message(channel_id=0, log_time=m.log_ns, data=m.message, publish_time=m.publish_ns,
                          sequence=m.sequence)  # fmt: skip

    def decoded(self, topic: str, decode: Callable[[str, list[Message]], Any]) -> list[Any] | None:
        """``decode(topic, messages)`` of the messages of ``topic`` the scan kept, in parts in file order: a later
        call decodes only those kept since (a recording read while it is written decodes as it goes:
        :mod:`station.recording.follow`). None when they are not kept (read from the file then), and when a
        decoding failed here (the caller decodes them its own way, and says what is wrong)."""
        ids = [cid for cid, ch in self._channels.items() if ch.topic == topic]
        if len(ids) != 1 or ids[0] in self._dropped:
            return None
        messages = self._kept_of.get(ids[0], [])
        done, parts = self._decoded.get((ids[0], decode), (0, []))
        if done < 0:
            return None
        if done < len(messages):
            try:
                parts.append(decode(topic, messages[done:]))
            except _DECODING_ERRORS:
                self._decoded[(ids[0], decode)] = (-1, [])
                return None
            self._decoded[(ids[0], decode)] = (len(messages), parts)
        return list(parts)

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
        ids = None if wanted is None else {cid for cid, ch in self._channels.items() if ch.topic in wanted}
        if ids is not None and ids.isdisjoint(self._dropped):  # kept by the scan: no reading
            for kept in self._kept:
                if kept.channel_id in ids:
                    channel = self._channels[kept.channel_id]
                    body = self._decode(channel, kept, decoders) if decode else bytes(kept.data)
                    yield RecordedMessage(channel.topic, kept.log_time, kept.publish_time, kept.sequence, body)
            return
        with open(self.path, "rb") as raw:
            f = _bounded(raw, os.fstat(raw.fileno()).st_size)
            # some topics: only the chunks that hold them (the images of a recording are most of its bytes)
            records = self._records(f, ids) if ids is None or self._chunks is None else self._chunk_records_of(f, ids)
            try:
                for rec in records:
                    if not isinstance(rec, Message):
                        continue
                    ch = self._channels.get(rec.channel_id)
                    if ch is None or (wanted is not None and ch.topic not in wanted):
                        continue
                    body = self._decode(ch, rec, decoders) if decode else bytes(rec.data)
                    yield RecordedMessage(ch.topic, rec.log_time, rec.publish_time, rec.sequence, body)
            except DAMAGE_ERRORS as exc:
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
        cls = PROTO_CLASSES.get(name)
        if cls is None:
            dec = decoders.get(ch.id)
            if dec is None:
                dec = self._decoder(ch, schema)
                decoders[ch.id] = dec
            try:
                return dec(rec.data)
            except DECODE_ERRORS as exc:
                raise RecordingFormatError(
                    f"{ch.topic}: a {name or ch.message_encoding} message at {rec.log_time} ns does not decode ({exc})"
                ) from None
        msg = cls()
        try:
            msg.ParseFromString(rec.data)
        except DecodeError as exc:
            raise RecordingFormatError(f"{ch.topic}: message at {rec.log_time} ns does not decode ({exc})") from None
        return msg

    def _decoder(self, ch: Channel, schema: Schema | None) -> Any:
        """The decoder of a channel of another tool's messages (ROS 2 CDR, or protobuf of a schema we do not know)."""
        from mcap_protobuf.decoder import DecoderFactory
        from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

        name = schema.name if schema else ""
        # ROS 2 messages (ros2msg / ros2idl schemas) written by other tools are CDR
        factory = Ros2DecoderFactory() if ch.message_encoding == "cdr" else DecoderFactory()
        try:
            dec = factory.decoder_for(ch.message_encoding, schema)
        except DECODE_ERRORS as exc:  # a schema text its library cannot parse
            raise RecordingFormatError(f"{ch.topic}: cannot decode {ch.message_encoding} / {name} ({exc})") from None
        if dec is None:
            raise RecordingFormatError(f"{ch.topic}: no decoder for {ch.message_encoding} / {name}")
        return dec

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

    def camera_calibration(self, topic: str = CAMERA_CALIBRATION) -> CameraCalibrationRecord | None:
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
        D = np.array(last.D, dtype=np.float64)
        size = (int(last.width), int(last.height))
        return CameraCalibrationRecord.from_message(
            topic, K.reshape(3, 3), D, size, last.distortion_model, last.frame_id
        )


def raw_clock_rows(topic: str, messages: Iterable[Message]) -> list[tuple[int, int, int, int]]:
    """``(log_ns, publish_ns, stamp_ns, device_ns)`` of the raw ``messages`` (of ``topic``) that carry a device
    time (:func:`station.recording.encode.raw_clock`): rows of :meth:`Recording.raw_clock_table`."""
    rows = []
    for m in messages:
        stamp_ns, device_ns = raw_clock(m.data)
        if device_ns is not None:
            rows.append((m.log_time, m.publish_time, stamp_ns, device_ns))
    return rows


def pose_arrays_part(
    topic: str, messages: list[Message]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Log times, header stamps (ns), positions (N, 3) and quaternions (N, 4) xyzw of ``foxglove.PoseInFrame``
    ``messages`` (of ``topic``), decoded all at once (:func:`station.recording.encode.decode_poses`)."""
    t_ns, pos, quat = decode_poses([bytes(m.data) for m in messages])
    return np.array([m.log_time for m in messages], dtype=np.int64), t_ns, pos, quat


class RecordScan:
    """The scan of a :class:`Recording`'s records, resumable: :meth:`run` takes records until the file ends or
    ``stop()`` says so, a later :meth:`run` goes on from there; :meth:`report` ends it as :func:`open_recording`
    does. ``f`` is the file, positioned at its start (:mod:`station.recording.follow` gives a file still being
    written)."""

    def __init__(self, rec: Recording, f: IO[bytes]) -> None:
        self.rec = rec
        self.footer = False
        self.error: str | None = None
        self.messages = 0
        self.last_log: int | None = None
        self._records = rec._records(f, scan=True)

    def run(self, stop: Callable[[], bool] | None = None) -> bool:
        """Take records until the file ends (True; damage ends it too, said in :meth:`report`) or ``stop()``,
        asked after each record, is true (False)."""
        rec = self.rec
        try:
            for r in self._records:  # a generator: a later loop goes on where this one stopped
                if isinstance(r, Message):
                    rec._count(r)
                    rec._keep(r)
                    self.messages += 1
                    self.last_log = r.log_time if self.last_log is None else max(self.last_log, r.log_time)
                else:
                    self.footer = rec._take(r) or self.footer
                if stop is not None and stop():
                    return False
        except DAMAGE_ERRORS as exc:
            self.error = f"{type(exc).__name__}: {exc}".rstrip(": ")
        return True

    def report(self, size: int) -> RecoveryReport:
        """The scan's end (of a file of ``size`` bytes): what :attr:`Recording.recovery` says; raises as
        :func:`open_recording` does for a file that is not MCAP, or incomplete without ``recover``."""
        rec = self.rec
        error = self.error
        if rec.library == "" and rec._good == 0:
            raise RecordingFormatError(f"{rec.path} is not an MCAP file ({error or 'no header'})")
        complete = self.footer and error is None
        report = RecoveryReport(complete, error, int(rec._good), size, self.messages, self.last_log)
        if not complete:
            detail = f"stopped at byte {rec._good} of {size}: {error or 'no footer'}"
            if not rec.recover:
                raise RecordingFormatError(f"{rec.path} is incomplete ({detail}); read it with --recover")
            log.info("%s: recovered %d messages (%s)", rec.path, self.messages, detail)
        return report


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
