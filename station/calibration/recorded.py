"""The board in every frame of a recording: the detections made while recording (``{ns}/detections``,
:mod:`station.recording.detections`) where the recording has them, the others detected now.

A recording's detections are used when they were made with the calibration's own board, intrinsics and detector
settings (the ``board_detection`` record); otherwise, with ``redetect``, or for a file without them (older
recordings, other tools' files), every frame is detected as before (:func:`calib.vision.detection.detect_stream`).
Frames without a recorded detection (skipped by a busy recorder, or after a kill) are detected now, in order, so
the prediction along the stream (:mod:`calib.vision.tracking`) works within each run of such frames. When every
frame has one, the images are not read at all. A few such frames (up to :data:`IN_PROCESS_MAX_FRAMES`) are detected
in this process, in the detection pool's chunks (each tracked from its first frame, OpenCV on one thread, as in a
worker: the same detections): starting the pool's processes would cost more than detecting them.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from calib import se3
from calib.vision.board import BoardSpec, BoardSpecError
from calib.vision.detection import DetectionSet, assemble_detections, detect_frames
from calib.vision.intrinsics import Intrinsics
from calib.vision.target import Detection, DetectionConfig
from station.recording.detections import RecordedDetection, RecordedDetections, read_detections
from station.recording.reader import Recording
from station.sources.inputs import Frame, RecordingInputs

log = logging.getLogger(__name__)

#: at most this many frames left to detect are detected in the calling process rather than by a pool of worker
#: processes (whose start, about 1 s on 2 cores, costs as much as detecting some 100 frames from scratch here)
IN_PROCESS_MAX_FRAMES = 120
#: frames per chunk of the detection (calib.vision.detection.detect_frames' default): each tracked from its first
CHUNK_FRAMES = 30


@dataclass(frozen=True)
class FrameDetections:
    """The detections of a recording's frames and where they came from."""

    detections: DetectionSet
    #: frames whose detection was read from the recording (0: all detected now)
    from_recording: int
    #: why the recording's detections were not used, when it has some ("" otherwise)
    not_used: str = ""


def detection_settings(config: DetectionConfig) -> dict[str, Any]:
    """The detector's settings as the ``board_detection`` record keeps them (the recorder writes them, a
    calibration compares them with its own)."""
    return {"detector": "calib.vision.tracking.SequenceDetector", **asdict(config)}


def to_detection(r: RecordedDetection) -> Detection:
    """A recorded detection as the detector returned it (the camera pose is the inverse of the board pose)."""
    target_T_eye = None if r.eye_T_target is None or not r.ok else se3.inv(r.eye_T_target)
    return Detection(
        r.ok, r.reason, r.image_points, r.object_points, r.corner_ids, r.eye_T_target if r.ok else None,
        target_T_eye, r.rms_px, r.image_size, r.tracked,
    )  # fmt: skip


def _same_d(a: np.ndarray, b: np.ndarray) -> bool:
    n = max(a.size, b.size)
    return bool(np.array_equal(np.pad(a.ravel(), (0, n - a.size)), np.pad(b.ravel(), (0, n - b.size))))


def _why_not_usable(found: RecordedDetections, spec: BoardSpec, intr: Intrinsics) -> str:
    """Why the recording's detections cannot stand for detecting now ("" when they can)."""
    try:
        board = BoardSpec.from_metadata(found.record.get("target") or {})
    except (BoardSpecError, TypeError, ValueError):
        return "their board record does not read"
    if board != spec:
        return "they were made with another board"
    if not (np.array_equal(found.K, np.asarray(intr.K, np.float64)) and _same_d(found.D, np.asarray(intr.D))):
        return "they were made with other intrinsics"
    if found.record.get("settings") != detection_settings(DetectionConfig()):
        return "they were made with other detector settings"
    return ""


def recorded_detections(inputs: RecordingInputs, spec: BoardSpec, intr: Intrinsics) -> tuple[dict[int, Detection],
                                                                                             str]:  # fmt: skip
    """The recording's detections by frame time (the stamp ``inputs.stamps`` chooses), and why none are used."""
    rec = getattr(inputs.source, "recording", None)
    if not isinstance(rec, Recording):
        return {}, ""
    found = read_detections(rec, inputs.eye_topic)
    if found is None:
        return {}, ""
    why = _why_not_usable(found, spec, intr)
    if why:
        return {}, why
    by_time: dict[int, Detection] = {}
    for r in found.detections:
        key = r.frame_host_ns if inputs.stamps == "log" else r.frame_stamp_ns
        if key in by_time:
            return {}, f"two of them are of frames stamped {key} ns"
        by_time[key] = to_detection(r)
    return by_time, ""


def detect_recording(
    inputs: RecordingInputs,
    spec: BoardSpec,
    intr: Intrinsics,
    *,
    processes: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    redetect: bool = False,
) -> FrameDetections:
    """The board in every eye frame of ``inputs`` (module docstring); ``redetect`` ignores the recorded ones."""
    clock = time.perf_counter()
    stored, why = ({}, "") if redetect else recorded_detections(inputs, spec, intr)
    if why:
        log.info("%s: the detections made while recording are not used: %s", inputs.path.name, why)
    n_proc = (os.cpu_count() or 1) if processes is None else int(processes)
    times: list[int] = []
    slots: list[Detection | None] = []
    if stored and len(stored) == inputs.eye_count:  # every frame has one: the images are not read
        times = list(stored)
        slots = list(stored.values())
        new_times: list[int] = []
        new_dets: list[Detection] = []
        if progress is not None:
            progress(len(slots), len(slots))
    else:

        def missing() -> Iterator[Frame]:
            for t_ns, image in inputs.frames():
                times.append(int(t_ns))
                d = stored.get(int(t_ns))
                slots.append(d)
                if d is None:
                    yield t_ns, image

        if n_proc > 1 and inputs.eye_count - len(stored) <= IN_PROCESS_MAX_FRAMES:
            n_proc = 1
            new_times, new_dets = _detect_here(missing(), spec, intr, progress)
        else:
            new_times, new_dets = detect_frames(missing(), spec, intr.K, intr.D, processes=n_proc,
                                                progress=progress)  # fmt: skip
    fresh = iter(new_dets)
    dets = [d if d is not None else next(fresh) for d in slots]
    out = assemble_detections(times, dets, True, time.perf_counter() - clock, n_proc)
    used = len(dets) - len(new_dets)
    log.info("detection: %s in %.1f s (%d read from the recording, %d detected, %d processes)", out.summary(),
             out.elapsed_s, used, len(new_dets), n_proc)  # fmt: skip
    del new_times
    return FrameDetections(out, used, why)


def _detect_here(
    frames: Iterator[Frame], spec: BoardSpec, intr: Intrinsics, progress: Callable[[int, int], None] | None
) -> tuple[list[int], list[Detection]]:
    """:func:`detect_frames` of ``frames`` as its worker processes detect them, in this process: chunks of
    :data:`CHUNK_FRAMES`, each tracked from its first frame (a sequence of its own), OpenCV on one thread."""
    import cv2

    times: list[int] = []
    dets: list[Detection] = []
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        chunk: list[Frame] = []
        for frame in [*frames, None]:
            if frame is not None:
                chunk.append(frame)
            if chunk and (frame is None or len(chunk) == CHUNK_FRAMES):
                t, d = detect_frames(chunk, spec, intr.K, intr.D, processes=1, chunk_size=CHUNK_FRAMES)
                times += t
                dets += d
                chunk = []
                if progress is not None:
                    progress(len(dets), 0)
    finally:
        cv2.setNumThreads(threads)
    return times, dets
