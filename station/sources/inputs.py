"""What ``station calibrate`` needs from a file, whatever its kind: the hand poses, the camera frames with their
stamps, the camera intrinsics when the file has them, the target, and the ground truth of a simulated recording.

Stamps: ``"header"`` (default) takes each message's own stamp (``header.stamp`` of ROS messages, ``timestamp``
of Foxglove's: when the sample was true); ``"log"`` takes the receive (log/bag) time instead, for files whose
drivers leave the header stamp empty or on another clock. With header stamps, a station recording's hand stream
whose device maps a clock is stamped from that clock fitted over the whole recording
(:mod:`station.recording.clock`; ``recorded_stamps`` keeps the recorded ones), and its ground truth is measured on
the same stamps.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.streams import PoseStream, time_order
from calib.vision.board import BoardSpec, BoardSpecError
from station.errors import ConfigError, RecordingFormatError
from station.recording.clock import RecordedClock
from station.recording.reader import CameraCalibrationRecord, Recording
from station.recording.truth import GroundTruthRecord
from station.sources.decode import PoseSample, camera_intrinsics, image_input, image_stamp_ns, pose_samples
from station.sources.discovery import choose_topics
from station.sources.readers import McapSource, MessageSource, open_source
from station.sources.schemas import STATIC_TF_TOPIC, TRANSFORM, kind_of
from station.sources.tf import TransformTree

log = logging.getLogger(__name__)

STAMPS = ("header", "log")
Frame = tuple[int, Any]


@dataclass(frozen=True)
class RecordingInputs:
    """The inputs of a calibration, read from one file.

    Attributes
    ----------
    hand : ``base_T_hand`` stream (sorted, repeated stamps dropped), named after its topic.
    camera : intrinsics from the file, or None (then ``--intrinsics`` or self-calibration).
    target : the board as a ``calibration_target`` record, or None when neither the file nor ``--target`` has it.
    stamps : ``"header"`` or ``"log"`` (module docstring).
    notes : what was chosen without being asked (topics, frames, stamps, target), one line each.
    """

    path: Path
    kind: str
    hand: PoseStream
    hand_topic: str
    eye_topic: str
    eye_count: int
    stamps: str
    camera: CameraCalibrationRecord | None
    camera_topic: str | None
    target: dict[str, Any] | None
    target_source: str | None
    truth: GroundTruthRecord | None
    hand_frames: tuple[str, str] | None
    notes: tuple[str, ...]
    setup: str | None  # the recording's set-up (station metadata), None when it does not say
    #: the open file (None once the inputs crossed to another process: :class:`station.calibration.reading.ReadAhead`)
    source: MessageSource | None = field(repr=False)
    #: the eye camera's timing as the recording says it (the ``camera`` record), None for other tools' files
    camera_meta: dict[str, Any] | None = None
    #: the whole-recording clock fit the hand stream was stamped from, None when it keeps the file's stamps
    hand_clock: RecordedClock | None = None
    #: why the hand keeps the file's stamps ("" when it was stamped from ``hand_clock``)
    hand_clock_not_used: str = ""

    def hand_clock_doc(self) -> dict[str, Any]:
        """The result JSON's ``recording.hand_clock``: the mapping used, or which stamps and why."""
        if self.hand_clock is not None:
            return self.hand_clock.to_dict()
        return {"stamps": "log" if self.stamps == "log" else "recorded", "why": self.hand_clock_not_used}

    def frames(self) -> Iterator[Frame]:
        """``(t_ns, image)`` of every eye frame in file order (re-reads the file): encoded bytes or a grey array."""
        if self.source is None:
            raise RecordingFormatError(f"{self.path}: its inputs were read in another process, without its frames")
        schema = self.source.topics[self.eye_topic].schema
        for topic, log_ns, msg in self.source.messages([self.eye_topic]):
            t_ns = log_ns if self.stamps == "log" else image_stamp_ns(schema, msg)
            yield t_ns, image_input(schema, msg, topic)

    def board(self) -> BoardSpec:
        """The target as a :class:`BoardSpec`; refuses when it is unknown."""
        if self.target is None:
            raise RecordingFormatError(
                f"{self.path}: no calibration_target metadata: which board was used is unknown; give --target "
                "TARGET.toml (a [target] table as in station/configs/sim.toml)"
            )
        return BoardSpec.from_metadata(self.target)


def open_inputs(
    path: str | Path,
    *,
    hand_topic: str | None = None,
    eye_topic: str | None = None,
    hand_frames: tuple[str, str] | None = None,
    stamps: str = "header",
    target_path: str | Path | None = None,
    recover: bool = False,
    recorded_stamps: bool = False,
    scanned: Recording | None = None,
) -> RecordingInputs:
    """Read the inputs of a calibration from an MCAP file, a ROS 2 bag or a ROS 1 bag (see the module docstrings).
    ``scanned``: the MCAP file at ``path`` already scanned (:func:`station.sources.readers.open_source`)."""
    if stamps not in STAMPS:
        raise ConfigError(f"--stamp must be one of {', '.join(STAMPS)}, got {stamps!r}")
    if recorded_stamps and stamps == "log":
        raise ConfigError("--recorded-stamps chooses among header stamps; it has no meaning with --stamp log")
    p = Path(path)
    source = open_source(p, recover=recover, scanned=scanned)
    fitted = stamps == "header" and not recorded_stamps
    meta = source.station_metadata(fitted=fitted)
    choice = choose_topics(source, meta, hand_topic, eye_topic, hand_frames)
    notes = list(choice.notes)
    clock = source.device_clock(choice.hand_topic) if fitted else None
    why = _why_recorded(source, choice.hand_topic, stamps, recorded_stamps) if clock is None else ""
    hand_poses = _hand_stream(source, choice.hand_topic, hand_frames, stamps, notes, clock)
    if clock is not None:
        notes.append(clock.summary())
    camera = None
    if choice.calibration_topic is not None:
        camera = _last_intrinsics(source, choice.calibration_topic)
        if camera is None:
            notes.append(f"{choice.calibration_topic} has no calibrated intrinsics (K = 0); not used")
    target, target_source = _resolve_target(meta.target, target_path, notes)
    what = "header stamps (when each sample was true)" if stamps == "header" else "receive (log) times"
    notes.append(f"stamps: {what}{'; --stamp log uses the receive times' if stamps == 'header' else ''}")
    for line in notes:
        log.info("%s: %s", p.name, line)
    return RecordingInputs(
        path=p, kind=source.kind, hand=hand_poses, hand_topic=choice.hand_topic, eye_topic=choice.eye_topic,
        eye_count=source.topics[choice.eye_topic].count, stamps=stamps, camera=camera,
        camera_topic=choice.calibration_topic if camera is not None else None, target=target,
        target_source=target_source, truth=meta.truth, hand_frames=hand_frames, notes=tuple(notes), setup=meta.setup,
        source=source, camera_meta=meta.camera, hand_clock=clock, hand_clock_not_used=why,
    )  # fmt: skip


def _why_recorded(source: MessageSource, topic: str, stamps: str, recorded_stamps: bool) -> str:
    """Why the hand stream keeps the file's stamps (no whole-recording clock fit)."""
    if stamps == "log":
        return "--stamp log: receive times"
    if recorded_stamps:
        return "--recorded-stamps"
    if source.device_clock(topic) is None:
        return f"{topic}'s device has no clock fit (no device times, or its driver does not map a device clock)"
    return ""  # pragma: no cover


def _hand_stream(
    source: MessageSource,
    topic: str,
    hand_frames: tuple[str, str] | None,
    stamps: str,
    notes: list[str],
    clock: RecordedClock | None = None,
) -> PoseStream:
    schema = source.topics[topic].schema
    if kind_of(schema) == TRANSFORM:
        return _tf_stream(source, topic, hand_frames, stamps, notes)
    arrays = source.pose_arrays(topic) if isinstance(source, McapSource) else None
    if arrays is not None:  # a station recording's poses: decoded as arrays
        log_t, t, positions, quats = arrays
        if stamps == "log":
            t = log_t.copy()
    else:
        log_t, t, positions, quats = _pose_lists(source, topic, schema, stamps)
    _check_stamps(t, topic, stamps)
    if clock is not None:
        t, missing = clock.restamp(log_t, t)
        if missing:
            notes.append(f"{missing} samples of {topic} have no raw device time: their recorded stamps are kept")
    good = np.isfinite(positions).all(axis=1) & np.isfinite(quats).all(axis=1)
    good &= np.linalg.norm(np.where(np.isfinite(quats), quats, 0.0), axis=1) > 1e-6
    stream_notes = []
    if not np.all(good):
        stream_notes.append(f"dropped {int(np.count_nonzero(~good))} poses with NaN values or a zero quaternion")
    if np.count_nonzero(good) < 2:
        raise RecordingFormatError(f"{topic}: only {int(np.count_nonzero(good))} usable poses")
    poses = se3.matrix_from_pos_quat(positions[good], quats[good])
    return _clean(t[good], poses, topic, stream_notes)


def _pose_lists(
    source: MessageSource, topic: str, schema: str, stamps: str
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Log times, stamps (the log times with ``stamps == "log"``), positions (N, 3) and quaternions (N, 4) of a
    pose topic, message by message."""
    stamp_list: list[int] = []
    log_list: list[int] = []
    pos, quat = [], []
    for _, log_ns, msg in source.messages([topic]):
        for t_ns, _, _, p, q in pose_samples(schema, msg, topic):
            stamp_list.append(log_ns if stamps == "log" else t_ns)
            log_list.append(log_ns)
            pos.append(p)
            quat.append(q)
    positions = np.array(pos, dtype=np.float64).reshape(-1, 3)
    quats = np.array(quat, dtype=np.float64).reshape(-1, 4)
    return np.array(log_list, dtype=np.int64), np.array(stamp_list, dtype=np.int64), positions, quats


def _tf_stream(
    source: MessageSource, topic: str, hand_frames: tuple[str, str] | None, stamps: str, notes: list[str]
) -> PoseStream:
    topics = [topic]
    static_meta = source.topics.get(STATIC_TF_TOPIC)
    if topic != STATIC_TF_TOPIC and static_meta is not None and kind_of(static_meta.schema) == TRANSFORM:
        topics.append(STATIC_TF_TOPIC)

    def samples() -> Iterator[tuple[PoseSample, bool]]:
        for name, log_ns, msg in source.messages(topics):
            static = name == STATIC_TF_TOPIC
            for s in pose_samples(source.topics[name].schema, msg, name):
                yield ((log_ns, *s[1:]) if stamps == "log" else s), static

    tree = TransformTree(samples())
    if not tree.edges:
        raise RecordingFormatError(f"{topic} holds no transforms")
    if hand_frames is None:
        moving = tree.dynamic
        if len(moving) != 1:
            hint = tree.suggestion()
            example = f" (e.g. --hand-tf {hint[0]} {hint[1]})" if hint else ""
            raise ConfigError(
                f"{topic} holds {len(tree.edges)} transforms ({len(moving)} moving): {tree.describe()}; "
                f"say which pose is the hand with --hand-tf PARENT CHILD{example}"
            )
        hand_frames = moving[0]
        notes.append(f"hand frames: {moving[0][0]} -> {moving[0][1]}, the only moving transform on {topic}")
    chain = tree.chain(*hand_frames)
    _check_stamps(chain.t_ns, topic, stamps)
    notes.extend(chain.notes[:1])
    return _clean(chain.t_ns, chain.poses, topic, list(chain.notes[1:]))


def _check_stamps(t_ns: np.ndarray, topic: str, stamps: str) -> None:
    if stamps == "header" and len(t_ns) > 2 and len(np.unique(t_ns)) == 1:
        raise RecordingFormatError(
            f"{topic}: all {len(t_ns)} header stamps are {int(t_ns[0])} ns (not filled in); use --stamp log"
        )


def _clean(t_ns: np.ndarray, poses: np.ndarray, name: str, notes: list[str]) -> PoseStream:
    """Sorted by time, repeated stamps dropped (and said so in the stream's notes)."""
    order, more = time_order(t_ns)
    return PoseStream(t_ns[order], poses[order], name, (*notes, *more))


def _last_intrinsics(source: MessageSource, topic: str) -> CameraCalibrationRecord | None:
    schema = source.topics[topic].schema
    last = None
    for _, _, msg in source.messages([topic]):
        last = msg
    return None if last is None else camera_intrinsics(schema, last, topic)


def _resolve_target(
    recorded: dict[str, Any] | None, target_path: str | Path | None, notes: list[str]
) -> tuple[dict[str, Any] | None, str | None]:
    if target_path is None:
        return recorded, ("calibration_target metadata" if recorded is not None else None)
    from station.config import load_target

    given = BoardSpec.from_metadata(load_target(target_path).as_metadata())
    if recorded is not None:
        try:
            same = BoardSpec.from_metadata(recorded) == given
        except BoardSpecError:  # a damaged record in the file: the command line is used anyway
            same = False
        if not same:
            log.warning(
                "--target %s (%s) differs from the file's calibration_target (%s); using --target",
                target_path, given.describe(), recorded,
            )  # fmt: skip
            notes.append(f"target: {given.describe()} from {target_path}, not the file's calibration_target")
            return given.to_metadata(), str(target_path)
    notes.append(f"target: {given.describe()} from {target_path}")
    return given.to_metadata(), str(target_path)
