"""Message sources: one interface over MCAP files (any tool's: Foxglove protobuf or ROS 2 cdr) and ROS bags.

- MCAP files go through :mod:`station.recording` (record-by-record scan with CRC checks, ``--recover`` for a file
  cut short); ROS 2 messages in them are decoded by mcap-ros2-support from the schemas the file carries.
- ROS 2 bag folders (``metadata.yaml`` with ``.db3`` or ``.mcap`` storage) and ROS 1 ``.bag`` files are read with
  rosbags, which needs no ROS installation; message definitions come from the bag, else from rosbags' own store.

What kind a path is follows from what it is (a folder with ``metadata.yaml``) and from its first bytes, not only
from its name.
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from station.errors import RecordingFormatError
from station.recording.clock import RecordedClock, fit_recorded_clock
from station.recording.reader import Recording, open_recording
from station.recording.topics import POSE_SCHEMA
from station.recording.truth import GroundTruthRecord, recorded_truth
from station.sources.schemas import normalise_schema

log = logging.getLogger(__name__)

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_ROS1_MAGIC = b"#ROSBAG V2.0"
_SQLITE_MAGIC = b"SQLite format 3\x00"


@dataclass(frozen=True)
class TopicMeta:
    """A topic as a reader sees it: normalised schema name, message encoding, message count."""

    topic: str
    schema: str
    encoding: str
    count: int


class MessageSource(Protocol):
    """What the input layer needs from a file: its topics and their decoded messages, in file order."""

    path: Path
    kind: str

    @property
    def topics(self) -> dict[str, TopicMeta]: ...

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        """``(topic, log_ns, message)``: ``log_ns`` is the receive (log) time, int64 ns."""
        ...

    def station_metadata(self, fitted: bool = True) -> StationMetadata:
        """What a station recording says about itself; the truth measured on the fitted hand stamps (``fitted``,
        :func:`station.recording.truth.recorded_truth`) or on the recorded ones."""
        ...

    def device_clock(self, topic: str) -> RecordedClock | None:
        """The whole-recording fit of the device clock of ``topic`` (:mod:`station.recording.clock`), or None."""
        ...


@dataclass(frozen=True)
class StationMetadata:
    """What a station recording says about itself (all None for files of other tools)."""

    hand_topic: str | None = None
    eye_topic: str | None = None
    target: dict[str, Any] | None = None
    truth: GroundTruthRecord | None = None
    setup: str | None = None  # eye-in-hand / eye-to-hand, as the station recorded it
    camera: dict[str, Any] | None = None  # the eye camera's timing (the ``camera`` record)


class McapSource:
    """Any MCAP file, through :class:`station.recording.reader.Recording`."""

    def __init__(self, path: Path, recover: bool, scanned: Recording | None = None) -> None:
        self.path = path
        self.recording: Recording = open_recording(path, recover=recover) if scanned is None else scanned
        self._clocks: dict[str, RecordedClock | None] = {}
        encodings = {t.message_encoding for t in self.recording.topics.values()}
        if self.recording.hand_topic is not None:
            self.kind = "station recording (MCAP)"
        elif "cdr" in encodings:
            self.kind = "ROS 2 MCAP (cdr)"
        else:
            self.kind = "MCAP"

    @property
    def topics(self) -> dict[str, TopicMeta]:
        return {
            name: TopicMeta(name, normalise_schema(t.schema), t.message_encoding, t.count)
            for name, t in self.recording.topics.items()
        }

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        for m in self.recording.iter_messages(list(topics)):
            yield m.topic, m.log_ns, m.message

    def pose_arrays(
        self, topic: str
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]] | None:
        """The poses of a protobuf ``foxglove.PoseInFrame`` topic as arrays, decoded all at once
        (:func:`station.recording.encode.decode_poses`): log times, header stamps (ns), positions (N, 3),
        quaternions (N, 4) xyzw; None for any other topic (then :meth:`messages` decodes it)."""
        info = self.recording.topics.get(topic)
        if info is None or info.schema != POSE_SCHEMA or info.message_encoding != "protobuf":
            return None
        return self.recording.pose_arrays(topic)

    def station_metadata(self, fitted: bool = True) -> StationMetadata:
        rec = self.recording
        clock = self.device_clock(rec.hand_topic) if fitted and rec.hand_topic else None
        truth = recorded_truth(rec, stamps="fitted" if fitted else "recorded", hand_clock=clock)
        return StationMetadata(
            rec.hand_topic, rec.eye_topic, rec.calibration_target(), truth, rec.setup, rec.camera_metadata()
        )

    def device_clock(self, topic: str) -> RecordedClock | None:
        if topic not in self._clocks:
            self._clocks[topic] = fit_recorded_clock(self.recording, topic)
        return self._clocks[topic]


def _rosbag_errors() -> tuple[type[Exception], ...]:
    """What rosbags raises on a damaged bag (found by truncating and corrupting bags of both kinds).

    ``AnyReaderError`` wraps its readers' errors while opening and its serde errors while decoding; while reading
    messages a ROS 1 reader raises its own ``ReaderError`` (a header that does not parse) or fails an ``assert`` on
    its index, a ROS 2 sqlite3 storage raises apsw's errors (a malformed database); text that is not UTF-8 raises
    ``UnicodeDecodeError`` (a ``ValueError``), a missing or unreadable file ``OSError`` or ``KeyError``. Its MCAP
    storage reads a record's claimed length in one call: a damaged length of petabytes is a ``MemoryError`` (the
    allocation refused, nothing held; found by fuzzing, tests/station/test_fuzz_files.py).
    """
    import apsw
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error

    return (AnyReaderError, Reader1Error, Reader2Error, apsw.Error, AssertionError, ValueError, KeyError, OSError,
            MemoryError)  # fmt: skip


class RosbagSource:
    """A ROS 1 ``.bag`` file or a ROS 2 bag folder, through rosbags' ``AnyReader``."""

    def __init__(self, path: Path, kind: str) -> None:
        self.path = path
        self.kind = kind
        self._topics: dict[str, TopicMeta] = {}
        reader = self._reader()
        try:
            for c in reader.connections:
                fmt = "ros1" if kind.startswith("ROS 1") else "cdr"
                prev = self._topics.get(c.topic)
                count = c.msgcount + (prev.count if prev else 0)
                self._topics[c.topic] = TopicMeta(c.topic, normalise_schema(c.msgtype), fmt, count)
        finally:
            reader.close()

    def _reader(self) -> Any:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.LATEST))
            reader.open()
        except _rosbag_errors() as exc:
            detail = f"{type(exc).__name__}: {exc}"
            raise RecordingFormatError(f"{self.path}: not a readable {self.kind} ({detail})") from None
        return reader

    @property
    def topics(self) -> dict[str, TopicMeta]:
        return dict(self._topics)

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        wanted = set(topics)
        errors = _rosbag_errors()
        reader = self._reader()
        try:
            connections = [c for c in reader.connections if c.topic in wanted]
            messages = reader.messages(connections=connections)
            while True:
                try:
                    c, log_ns, raw = next(messages)
                except StopIteration:
                    return
                except errors as exc:
                    detail = f"{type(exc).__name__}: {exc}".rstrip(": ")
                    raise RecordingFormatError(f"{self.path}: damaged while reading ({detail})") from None
                try:
                    msg = reader.deserialize(raw, c.msgtype)
                except errors as exc:
                    raise RecordingFormatError(
                        f"{self.path}: a {c.msgtype} message on {c.topic} at {log_ns} ns does not decode ({exc})"
                    ) from None
                yield c.topic, int(log_ns), msg
        finally:
            reader.close()

    def station_metadata(self, fitted: bool = True) -> StationMetadata:
        return StationMetadata()

    def device_clock(self, topic: str) -> RecordedClock | None:
        return None


def open_source(path: str | Path, *, recover: bool = False, scanned: Recording | None = None) -> MessageSource:
    """The reader for ``path``: an MCAP file, a ROS 1 bag, or a ROS 2 bag (its folder, ``metadata.yaml`` or a
    ``.db3`` file in it). ``scanned``: the MCAP file at ``path`` already scanned as ``recover`` says (it is not
    read again; one of another path or scanned otherwise is not used)."""
    p = Path(path)
    if scanned is not None and scanned.path == p and scanned.recover == recover:
        return McapSource(p, recover, scanned)
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise RecordingFormatError(f"{p} is a folder without metadata.yaml: not a ROS 2 bag")
        return RosbagSource(p, "ROS 2 bag")
    if not p.is_file():
        raise RecordingFormatError(f"no recording at {p}")
    if p.name == "metadata.yaml":
        return RosbagSource(p.parent, "ROS 2 bag")
    with open(p, "rb") as f:
        head = f.read(16)
    if head.startswith(_ROS1_MAGIC):
        return RosbagSource(p, "ROS 1 bag")
    if head.startswith(_SQLITE_MAGIC):
        if not (p.parent / "metadata.yaml").is_file():
            raise RecordingFormatError(
                f"{p} is a ROS 2 .db3 file without the bag's metadata.yaml beside it; give the bag folder"
            )
        return RosbagSource(p.parent, "ROS 2 bag")
    if not head.startswith(_MCAP_MAGIC) and p.suffix == ".bag":
        raise RecordingFormatError(f"{p} is not a ROS 1 bag (it does not start with '#ROSBAG V2.0')")
    return McapSource(p, recover)
