"""The ``station-detect`` process of :mod:`.live_detection`: lowers its own priority first, then loads the detector.

This module imports nothing heavy at its top: a spawned child imports it to find its target, and that import runs
at the parent's priority; OpenCV, numpy and the detector load only once the process runs ``SCHED_IDLE`` at its
niceness (a 2-second recording on a loaded machine lost camera frames to a worker importing OpenCV at normal
priority).
"""

from __future__ import annotations

import logging
import os
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from calib.vision.target import Detection
    from station.recording.detections import RecordedDetection

log = logging.getLogger(__name__)


def idle_scheduling() -> bool:
    """Run the calling process under ``SCHED_IDLE`` (Linux; no privilege needed): any other process that wakes up
    takes the core from it at once, where a niced process may run on for a scheduler slice first (a simulated
    camera's renderer waiting behind it misses its frame). False where the policy is not available."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError) as exc:
        log.debug("SCHED_IDLE unavailable: %s", exc)
        return False
    return True


def to_recorded(host_ns: int, stamp_ns: int, seq: int, d: Detection) -> RecordedDetection:
    """A detection of the frame received at ``host_ns``, stamped ``stamp_ns``, as the recording holds it."""
    from station.recording.detections import RecordedDetection

    return RecordedDetection(
        frame_host_ns=int(host_ns),
        frame_stamp_ns=int(stamp_ns),
        frame_seq=int(seq),
        ok=d.ok,
        reason=d.reason,
        tracked=d.tracked,
        corner_ids=d.corner_ids,
        image_points=d.image_points,
        object_points=d.object_points,
        eye_T_target=d.eye_T_target,
        rms_px=d.reprojection_rms_px,
        image_size=d.image_size,
    )


def run_worker(
    frames: Any,
    results: Any,
    target: dict[str, Any],
    K: list[list[float]],
    D: list[float],
    parent_pid: int,
    nice: int,
) -> None:
    """Detect each frame ``(host_ns, stamp_ns, seq, jpeg)`` received on ``frames``, send ``(RecordedDetection,
    cpu_s)`` on ``results``; ``None`` ends it (answered by ``None``). The first message is ``("ready", policy)``."""
    from drivers.process import die_with_parent

    die_with_parent(parent_pid)
    try:
        os.nice(nice)
    except OSError as exc:
        log.warning("detection worker: cannot lower its priority: %s", exc)
    idle = idle_scheduling()
    from station.capture.device_process import set_process_name

    set_process_name("station-detect")
    import cv2
    import numpy as np

    from calib.vision.board import BoardSpec
    from calib.vision.target import DetectionConfig, TargetDetector
    from calib.vision.tracking import SequenceDetector

    cv2.setNumThreads(1)
    detector = TargetDetector(BoardSpec.from_metadata(target), np.array(K), np.array(D), DetectionConfig())
    sequence = SequenceDetector(detector)
    results.send(("ready", "SCHED_IDLE" if idle else "SCHED_OTHER"))
    try:
        while True:
            item = frames.recv()
            if item is None:
                break
            host_ns, stamp_ns, seq, data = item
            t0 = time.thread_time()
            det = sequence.detect(stamp_ns, data)
            results.send((to_recorded(host_ns, stamp_ns, seq, det), time.thread_time() - t0))
        results.send(None)
        results.close()
    except (EOFError, OSError):  # the recorder went away
        return
