"""Calibrate from a recording: the service behind ``station calibrate``, ``station demo`` and the terminal UI.

Reads the MCAP through :mod:`station.recording`, detects the target in every frame (:mod:`calib.detection`),
takes the intrinsics from the recording, a file, or calibrates them from the recording's own board views
(:mod:`calib.intrinsics`), runs the CHESS pipeline (:func:`calib.pipeline.calibrate`) and validates the result
(eq. 18 prediction and reprojection through the chain, :mod:`calib.validation`). Reliability problems are
collected with their numbers; the caller decides whether to refuse.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.board import BoardSpec
from calib.detection import DetectionSet, detect_stream
from calib.errors import CalibrationError
from calib.intrinsics import Intrinsics, calibrate_intrinsics, load_intrinsics
from calib.pipeline import Calibration, calibrate
from calib.streams import NS_PER_S, PoseStream, time_order
from calib.validation import (
    PredictionValidation,
    ReprojectionValidation,
    predict_from_streams,
    reprojection_through_chain,
)
from station.errors import RecordingFormatError
from station.recording import GroundTruthRecord, Recording, open_recording

log = logging.getLogger(__name__)

#: reliability thresholds: below these a result is refused unless forced
MIN_USABLE_FRAMES = 30
MIN_USABLE_FRACTION = 0.2
MIN_AXIS_SPREAD_DEG = 15.0
MIN_ROTATION_RANGE_DEG = 20.0


@dataclass(frozen=True)
class RecordingCalibration:
    """Everything ``station calibrate`` computed from one recording."""

    path: Path
    calibration: Calibration
    detections: DetectionSet
    intrinsics: Intrinsics
    intrinsics_source: str
    hand_topic: str
    eye_topic: str
    prediction: PredictionValidation | None
    reprojection: ReprojectionValidation | None
    truth: GroundTruthRecord | None
    problems: tuple[str, ...]
    timings_s: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The result JSON: the fields of ``calibrate-poses`` plus intrinsics, detection and validation."""
        doc = self.calibration.to_dict()
        det = self.detections
        doc["recording"] = {"file": str(self.path), "hand_topic": self.hand_topic, "eye_topic": self.eye_topic}
        doc["intrinsics"] = {"source": self.intrinsics_source, **self.intrinsics.to_dict()}
        doc["detection"] = {
            "frames_total": det.frames_total,
            "frames_used": len(det),
            "rejected": dict(det.reasons),
            "throughput_fps": round(det.frames_per_s, 2),
            "processes": det.processes,
        }
        if self.prediction is not None:
            doc["quality"]["prediction_eq18"] = self.prediction.summary()
        if self.reprojection is not None:
            doc["quality"]["reprojection_px"] = self.reprojection.summary()
        doc["quality"]["problems"] = list(self.problems)
        doc["quality"]["elapsed_s"].update({k: round(v, 4) for k, v in self.timings_s.items()})
        return doc

    def report_inputs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`station.report.write_report`."""
        det = self.detections
        truth = None
        if self.truth is not None:
            truth = {"hand_T_eye": self.truth.hand_T_eye, "time_offset_s": self.truth.time_offset_s}
        return {
            "detections": {
                "frames_total": det.frames_total,
                "frames_ok": len(det),
                "reasons": dict(det.reasons),
                "throughput_fps": det.frames_per_s,
            },
            "intrinsics": {
                "K": self.intrinsics.K,
                "D": self.intrinsics.D,
                "rms": self.intrinsics.rms_px,
                "source": self.intrinsics_source,
            },
            "prediction": self.prediction,
            "reprojection": self.reprojection,
            "truth": truth,
        }


def _clean_pose_stream(t_ns: NDArray[np.int64], poses: NDArray[np.float64], name: str) -> PoseStream:
    """A stream from recorded samples: sorted by time, duplicate stamps dropped (and said so)."""
    order, notes = time_order(t_ns)
    return PoseStream(t_ns[order], poses[order], name, tuple(notes))


def resolve_intrinsics(
    rec: Recording, eye_topic: str, intrinsics_path: Path | None, spec: BoardSpec, processes: int | None,
    progress: Callable[[int, int], None] | None,
) -> tuple[Intrinsics, str, DetectionSet | None]:  # fmt: skip
    """Intrinsics from the recording's ``/camera/calibration``, else ``intrinsics_path``, else calibrated from the
    recording's own board views (then the corner-only detections are returned too)."""
    from station.recording import CAMERA_CALIBRATION

    cam = rec.camera_intrinsics(CAMERA_CALIBRATION) if CAMERA_CALIBRATION in rec.topics else None
    if cam is not None:
        return Intrinsics.from_matrix(cam.K, cam.D, (cam.width, cam.height)), CAMERA_CALIBRATION, None
    if intrinsics_path is not None:
        return load_intrinsics(intrinsics_path), str(intrinsics_path), None
    corners = detect_stream(_frames(rec, eye_topic), spec, processes=processes, progress=progress)
    if corners.image_size is None:
        raise CalibrationError(f"no usable board views to calibrate the camera from: {corners.summary()}")
    intr = calibrate_intrinsics(corners.views(), corners.image_size)
    return intr, f"calibrated from {len(intr.views_used)} of the recording's board views", corners


def _frames(rec: Recording, topic: str) -> Any:
    return ((img.t_ns, img.data) for img in rec.iter_images(topic))


def calibrate_recording(
    path: str | Path,
    *,
    method: str = "refined",
    hand_topic: str | None = None,
    eye_topic: str | None = None,
    intrinsics_path: str | Path | None = None,
    max_offset_s: float | None = None,
    estimate_drift: bool = False,
    strict: bool = True,
    recover: bool = False,
    processes: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    **calibrate_options: Any,
) -> RecordingCalibration:
    """Calibrate hand_T_eye and the time offset from a station recording (see the module docstring).

    ``progress(stage, done, total)`` is called during detection (stage ``"detect"``, and ``"intrinsics"`` when
    the camera is calibrated from the recording). ``calibrate_options`` go to :func:`calib.pipeline.calibrate`
    (``fixed`` components, pose conventions).
    """
    timings: dict[str, float] = {}
    p = Path(path)
    rec = open_recording(p, recover=recover)
    hand_topic = hand_topic or rec.hand_topic
    eye_topic = eye_topic or rec.eye_topic
    if hand_topic is None or hand_topic not in rec.topics:
        raise RecordingFormatError(
            f"{p}: no hand pose topic {'(' + hand_topic + ')' if hand_topic else ''} "
            f"(topics: {', '.join(sorted(rec.topics))}); give --hand-topic"
        )
    if eye_topic is None or eye_topic not in rec.topics:
        raise RecordingFormatError(
            f"{p}: no camera image topic (topics: {', '.join(sorted(rec.topics))}); give --eye-topic"
        )
    target = rec.calibration_target()
    if target is None:
        raise RecordingFormatError(f"{p}: no calibration_target metadata: which board was used is unknown")
    spec = BoardSpec.from_metadata(target)
    hand_data = rec.read_pose_stream(hand_topic)
    hand = _clean_pose_stream(hand_data.t_ns, hand_data.poses, hand_topic)

    def stage(name: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda done, total: progress(name, done, total))

    clock = time.perf_counter()
    intr, source, _ = resolve_intrinsics(
        rec, eye_topic, Path(intrinsics_path) if intrinsics_path else None, spec, processes, stage("intrinsics")
    )
    timings["intrinsics"] = time.perf_counter() - clock
    clock = time.perf_counter()
    detections = detect_stream(_frames(rec, eye_topic), spec, intr.K, intr.D, processes=processes,
                               progress=stage("detect"))  # fmt: skip
    timings["detection"] = time.perf_counter() - clock
    problems = _detection_problems(detections)
    if len(detections) < 10:
        raise CalibrationError(f"too few detections to calibrate: {detections.summary()}")
    eye = detections.to_stream(eye_topic)
    clock = time.perf_counter()
    try:
        cal = calibrate(
            hand, eye, method, max_offset_s=max_offset_s, estimate_drift=estimate_drift, strict=strict,
            **calibrate_options,
        )  # fmt: skip
    except CalibrationError as exc:
        if problems:  # the detection problem is the cause to report
            raise CalibrationError(f"{'; '.join(problems)}; the calibration failed: {exc}") from exc
        raise
    timings["calibration"] = time.perf_counter() - clock
    problems += _motion_problems(cal, hand)
    problems += [w for w in cal.quality.warnings if "correlation" in w]
    problems += cal.quality.problems()
    clock = time.perf_counter()
    prediction, reprojection = _validate(cal, hand, eye, detections, intr)
    timings["validation"] = time.perf_counter() - clock
    return RecordingCalibration(
        path=p, calibration=cal, detections=detections, intrinsics=intr, intrinsics_source=source,
        hand_topic=hand_topic, eye_topic=eye_topic, prediction=prediction, reprojection=reprojection,
        truth=rec.ground_truth(), problems=tuple(problems), timings_s=timings,
    )  # fmt: skip


def _detection_problems(det: DetectionSet) -> list[str]:
    out = []
    if len(det) < MIN_USABLE_FRAMES or len(det) < MIN_USABLE_FRACTION * det.frames_total:
        out.append(
            f"too few detections: {det.summary()} (need at least {MIN_USABLE_FRAMES} and "
            f"{MIN_USABLE_FRACTION:.0%} of the frames)"
        )
    return out


def _motion_problems(cal: Calibration, hand: PoseStream) -> list[str]:
    out = []
    spread = cal.quality.rotation_axis_spread_deg
    if spread < MIN_AXIS_SPREAD_DEG:
        out.append(
            f"parallel rotation axes: the hand's rotation axes spread only {spread:.1f} deg "
            f"(need {MIN_AXIS_SPREAD_DEG:.0f}); rotate about more different axes"
        )
    mean = se3.mean_pose(hand.poses[:: max(1, len(hand) // 2000)])
    angles = np.rad2deg(se3.rotation_error_rad(mean, hand.poses[:: max(1, len(hand) // 2000)]))
    if float(np.max(angles)) < MIN_ROTATION_RANGE_DEG / 2:
        out.append(
            f"too little rotation: the hand turns at most {np.max(angles):.1f} deg away from its mean orientation "
            f"(need {MIN_ROTATION_RANGE_DEG / 2:.0f})"
        )
    return out


def _validate(
    cal: Calibration, hand: PoseStream, eye: PoseStream, det: DetectionSet, intr: Intrinsics
) -> tuple[PredictionValidation | None, ReprojectionValidation | None]:
    try:
        prediction = predict_from_streams(
            hand, eye, cal.hand_T_eye, cal.time_offset_s, clock_drift=cal.clock_drift, drift_ref_ns=cal.drift_ref_ns
        )
    except CalibrationError as exc:
        log.warning("eq. (18) validation skipped: %s", exc)
        prediction = None
    # Hand poses at the image instants on the hand clock, for the corners seen in those images.
    origin = int(hand.t_ns[0])
    t_rel = (det.t_ns - origin) / NS_PER_S + cal.time_offset_s
    if cal.drift_ref_ns is not None:
        t_rel = t_rel + cal.clock_drift * (det.t_ns - cal.drift_ref_ns) / NS_PER_S
    hand_t = hand.t_s(origin)
    inside = (t_rel >= hand_t[0]) & (t_rel <= hand_t[-1])
    if np.count_nonzero(inside) < 2:
        return prediction, None
    hands = se3.interpolate_poses(hand_t, hand.poses, t_rel[inside])
    idx = np.flatnonzero(inside)
    reprojection = reprojection_through_chain(
        hands, cal.hand_T_eye, cal.base_T_target, intr.K, intr.D,
        [det.object_points[i] for i in idx], [det.image_points[i] for i in idx], t_s=t_rel[inside],
    )  # fmt: skip
    return prediction, reprojection
