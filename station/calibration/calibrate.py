"""Calibrate from a recording: the service behind ``station calibrate``, ``station demo`` and the terminal UI.

Reads the file through :mod:`station.sources` (the station's MCAP, any MCAP, ROS 2 and ROS 1 bags), detects
the target in every frame (:mod:`calib.vision.detection`), takes the intrinsics from the recording, a file, or
calibrates them from the recording's own board views (:mod:`calib.vision.intrinsics`), runs the CHESS pipeline
(:func:`calib.pipeline.calibrate`) and validates the result (eq. (18) prediction and reprojection through the
chain, :mod:`calib.validation`). Reliability problems are collected with their numbers; the caller decides
whether to refuse.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.camera_timing import CameraTimingError
from calib.corner_pipeline import LineDelay, refine_on_corners
from calib.errors import CalibrationError
from calib.options import DEFAULT_RECORDING_REFINE, REFINE_LEVELS, CalibrationOptions
from calib.pipeline import calibrate_solver_form
from calib.problems import MIN_AXIS_SPREAD_DEG, Code, Problem, Scope, refusals
from calib.refine_corners import CornerObservations, CornerRefinement
from calib.result import Calibration
from calib.setups import Setup, parse_setup
from calib.stops import Stops, calibrate_stops, find_still_segments, stops_from_streams
from calib.streams import PoseStream
from calib.validation import (
    PredictionValidation,
    ReprojectionValidation,
    predict_from_streams,
    reprojection_through_chain,
)
from calib.vision.detection import DetectionSet
from calib.vision.exposure import RS_NEIGHBOUR_PERIODS, correct_rolling_shutter, leave_out_blurred, to_mid_exposure
from calib.vision.intrinsics import Intrinsics
from common.stopwatch import timed
from common.units import NS_PER_S
from station.calibration.ahead import Ahead
from station.calibration.options import RecordingOptions
from station.calibration.reading import ReadAhead, read_recording
from station.calibration.timing import CameraTimingOptions, ResolvedTiming, resolve_camera_timing
from station.recording.reader import Recording
from station.recording.truth import GroundTruthRecord

log = logging.getLogger(__name__)

#: reliability thresholds of a recording: below these a result is refused unless accepted (the rule that
#: refuses is calib.problems.REFUSES; the axis spread's limit is the pipeline's own, MIN_AXIS_SPREAD_DEG)
MIN_USABLE_FRAMES = 30
MIN_USABLE_FRACTION = 0.2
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
    #: the kind of file, which stamps were used, and what was chosen without being asked (station.sources)
    source_kind: str = ""
    stamps: str = "header"
    input_notes: tuple[str, ...] = ()
    #: per cross-validation fold: the reprojection (px) of the frames outside the fold through the fold's result
    heldout_reprojection: tuple[dict[str, Any], ...] = ()
    #: the camera timing used (stamps moved to mid-exposure) and the frames left out for motion blur
    camera: dict[str, Any] = field(default_factory=dict)
    #: the level of the final refinement (``"corners"`` or ``"poses"``) and the corner-level fit when it ran
    refine: str = "poses"
    corner_refinement: CornerRefinement | None = None
    line_delay_source: str = ""
    #: frames whose detection was read from the recording (made while recording), and why not when it has some
    detections_from_recording: int = 0
    recorded_detections_not_used: str = ""
    #: the hand stamps' clock mapping (``recording.hand_clock`` of the JSON, :meth:`RecordingInputs.hand_clock_doc`)
    hand_clock: dict[str, Any] = field(default_factory=dict)
    #: the held-out reprojection still to compute (``calibrate_recording(heldout_later=True)``): :meth:`with_heldout`
    heldout_pending: Callable[[], tuple[dict[str, Any], ...]] | None = field(default=None, repr=False, compare=False)

    def with_heldout(self) -> RecordingCalibration:
        """This result with its held-out reprojection computed, if it was left for later."""
        if self.heldout_pending is None:
            return self
        return dataclasses.replace(self, heldout_reprojection=self.heldout_pending(), heldout_pending=None)

    def to_dict(self) -> dict[str, Any]:
        """The result JSON: the fields of ``calibrate-poses`` plus intrinsics, detection and validation."""
        doc = self.calibration.to_dict()
        det = self.detections
        doc["recording"] = {"file": str(self.path), "hand_topic": self.hand_topic, "eye_topic": self.eye_topic}
        doc["recording"].update(kind=self.source_kind, stamps=self.stamps, notes=list(self.input_notes))
        if self.hand_clock:
            doc["recording"]["hand_clock"] = self.hand_clock
        doc["intrinsics"] = {"source": self.intrinsics_source, **self.intrinsics.to_dict()}
        doc["detection"] = {
            "frames_total": det.frames_total,
            "frames_used": len(det),
            "rejected": dict(det.reasons),
            "throughput_fps": round(det.frames_per_s, 2),
            "processes": det.processes,
            "frames_tracked": det.frames_tracked,
            "frames_from_recording": self.detections_from_recording,
        }
        if self.recorded_detections_not_used:
            doc["detection"]["recorded_not_used"] = self.recorded_detections_not_used
        if self.prediction is not None:
            doc["quality"]["prediction_eq18"] = self.prediction.summary()
        if self.reprojection is not None:
            doc["quality"]["reprojection_px"] = self.reprojection.summary()
        if self.heldout_reprojection and doc["quality"].get("cross_validation"):
            doc["quality"]["cross_validation"]["heldout_reprojection_px"] = list(self.heldout_reprojection)
        if self.camera:
            doc["camera"] = self.camera
        doc["refine"] = self.refine
        if self.corner_refinement is not None:
            doc["quality"]["corner_refinement"] = self.corner_refinement.summary()
            doc["line_delay"] = {
                "us": self.corner_refinement.line_delay_s * 1e6,
                "sigma_us": self.corner_refinement.sigma_line_delay_s * 1e6,
                "source": self.line_delay_source,
                "row_ref_px": self.corner_refinement.row_ref_px,
            }
        doc["quality"]["problems"] = list(self.problems)
        doc["quality"]["elapsed_s"].update({k: round(v, 4) for k, v in self.timings_s.items()})
        return doc

    def report_inputs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`station.report.html.write_report`."""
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


def calibrate_recording(
    path: str | Path,
    options: RecordingOptions | None = None,
    *,
    processes: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    read_ahead: ReadAhead | None = None,
    heldout_later: bool = False,
    scanned: Recording | None = None,
    ahead: Ahead | None = None,
) -> RecordingCalibration:
    """Calibrate X and the time offset from a recording (see the module docstring), as ``options`` say
    (:class:`~station.calibration.options.RecordingOptions`; default: all defaults).

    ``processes``: board detection's worker processes (None: all cores). ``progress(stage, done, total)`` is
    called during detection (stage ``"detect"``, and ``"intrinsics"`` when the camera is calibrated from the
    recording). The set-up is the options', else the recording's ``station`` metadata, else eye-in-hand; for
    eye-to-hand (the board on the flange, the camera fixed) the result is base_T_camera and flange_T_target.
    Each frame's stamp is moved to the middle of its exposure (of the middle row) and frames blurred beyond the
    limit are left out (:mod:`calib.vision.exposure`). ``refine="corners"`` refines the pose-level result on the
    detected corners (:mod:`calib.corner_pipeline`; the line delay: the rolling shutter's, default: the camera
    timing's when the recording or the options give it, else estimated). ``stops="auto"``: a stop-and-go recording
    calibrated from its still segments, each averaged (:func:`calib.stops.stops_from_streams`,
    :func:`calib.stops.calibrate_stops`; no time offset, no corner refinement, no eq. (18) prediction; the
    reprojection through the chain is of the frames in the stops). ``read_ahead``: the recording read by a
    :class:`~station.calibration.reading.ReadAhead` of the same path and options (read here if it failed).
    ``heldout_later``: the held-out folds' reprojection (only in the result JSON) is computed by
    :meth:`RecordingCalibration.with_heldout`, so that a result can be shown before it. ``scanned``: the MCAP
    recording at ``path`` already scanned (:func:`~station.recording.reader.open_recording` without ``recover``, or
    read while it was written: :mod:`station.recording.follow`), not scanned again; ``ahead``: what was solved of
    it while it was written (:mod:`station.calibration.ahead`; used where its inputs are the same).
    """
    o = RecordingOptions() if options is None else options
    calibration, camera, line_delay = o.calibration, o.camera, o.line_delay
    refine = _refine_level(o.refine, calibration.method, o.stops, calibration.estimate_drift)
    p = Path(path)
    read = None if read_ahead is None else read_ahead.result()
    if read is None:
        read = read_recording(p, o, processes, progress, scanned)
    inputs, intr, source, framed = read.inputs, read.intrinsics, read.intrinsics_source, read.framed
    timings: dict[str, float] = dict(read.timings_s)
    setup = _resolve_setup(o.setup, inputs.setup)
    hand = inputs.hand
    detections = framed.detections
    if camera is None:  # the corner-level line delay, when given, is the camera's
        given_us = None if line_delay is None or line_delay.estimate else line_delay.value_s * 1e6
        camera = CameraTimingOptions(line_delay_us=given_us)
    detections, camera_doc, resolved = _apply_camera_timing(
        inputs.camera_meta, camera, detections, intr, inputs.stamps, refine, processes,
        None if ahead is None else ahead.rolling_shutter,
    )  # fmt: skip
    found = _detection_problems(detections)
    problems = [p.message for p in found]
    if len(detections) < 10:
        raise CalibrationError(f"too few detections to calibrate: {detections.summary()}")
    # Detections are target_T_camera: the solver's eye stream in both set-ups (calib.setups).
    eye = detections.to_stream(inputs.eye_topic)
    flange = hand
    hand = setup.solver_hand(hand)
    try:
        with timed(timings, "calibration"):
            cal, still = _calibrate_streams_or_stops(hand, eye, calibration, bool(o.stops), setup)
    except CalibrationError as exc:
        if problems:  # the detection problem is the cause to report
            exc.within(f"{'; '.join(problems)}; the calibration failed")
        raise
    corner_fit, line_delay_source = None, ""
    if refine == "corners":
        with timed(timings, "corner_refinement"):
            given_delay = line_delay
            line_delay = _corner_line_delay(line_delay, resolved)
            cal, corner_fit = _refine_on_corners(cal, detections, intr, line_delay)
            line_delay_source = line_delay.source
            camera_doc["line_delay_used_us"] = corner_fit.line_delay_s * 1e6
            camera_doc["line_delay_sigma_us"] = corner_fit.sigma_line_delay_s * 1e6
            if line_delay.estimate or given_delay is not None or not camera_doc.get("line_delay_used_source"):
                camera_doc["line_delay_used_source"] = line_delay.source
            # else the camera timing's own line delay, named as the camera section names it (the recording, a flag)
    found += _motion_problems(cal, flange)
    found += cal.quality.problems(Scope.RECORDING)
    problems = [p.message for p in refusals(found, Scope.RECORDING)]
    heldout: tuple[dict[str, Any], ...] = ()
    pending: Callable[[], tuple[dict[str, Any], ...]] | None = None
    with timed(timings, "validation"):
        if still is not None:
            prediction, reprojection = None, _stops_reprojection(cal, hand, eye, detections, intr)
        else:
            prediction, reprojection = _validate(cal, hand, eye, detections, intr)
            if heldout_later:
                pending = functools.partial(_heldout_reprojection, cal, hand, detections, intr)
            else:
                heldout = _heldout_reprojection(cal, hand, detections, intr)
    return RecordingCalibration(
        path=p, calibration=cal, detections=detections, intrinsics=intr, intrinsics_source=source,
        hand_topic=inputs.hand_topic, eye_topic=inputs.eye_topic, prediction=prediction, reprojection=reprojection,
        truth=inputs.truth, problems=tuple(problems), timings_s=timings, source_kind=inputs.kind,
        stamps=inputs.stamps, input_notes=inputs.notes, heldout_reprojection=heldout, camera=camera_doc,
        refine=refine, corner_refinement=corner_fit, line_delay_source=line_delay_source,
        detections_from_recording=framed.from_recording, recorded_detections_not_used=framed.not_used,
        hand_clock=inputs.hand_clock_doc(), heldout_pending=pending,
    )  # fmt: skip


def _apply_camera_timing(
    meta: dict[str, Any] | None,
    options: CameraTimingOptions,
    det: DetectionSet,
    intr: Intrinsics,
    stamps: str,
    refine: str,
    processes: int | None = None,
    solved_before: dict[bytes, NDArray[np.float64]] | None = None,
) -> tuple[DetectionSet, dict[str, Any], ResolvedTiming]:
    """The detections stamped at mid-exposure and without the blurred frames, what was done (the JSON's
    ``camera``) and the timing used. Receive-time stamps (``--stamp log``) are not buffer timestamps: they are not
    moved. ``processes`` bounds the rolling-shutter correction's threads (None: one per core); ``solved_before``:
    its poses solved ahead (:func:`~calib.vision.exposure.correct_rolling_shutter`)."""
    resolved: ResolvedTiming = resolve_camera_timing(meta, options, intr.image_size[1])
    timing = resolved.timing
    if len(det) >= 2:
        period_s = float(np.median(np.diff(det.t_ns))) / NS_PER_S
        where = ", ".join(f"{k} from {v}" for k, v in resolved.sources.items())
        timing.check_period(period_s, f"camera ({where})")
    if resolved.estimate_line_delay and refine != "corners":
        raise CameraTimingError(
            "--line-delay-us auto is estimated by the corner-level refinement: add --refine corners, or give the "
            "line delay in microseconds (datasheet: row time = line length / pixel clock)"
        )
    doc = resolved.to_dict()
    # the line delay used; the corner-level refinement replaces these with its own (estimated: with its sigma)
    doc["line_delay_used_us"] = timing.line_delay_s * 1e6
    doc["line_delay_sigma_us"] = 0.0
    doc["line_delay_used_source"] = resolved.sources.get("line_delay", "")
    if stamps == "log":
        doc["stamps"] = "receive times (--stamp log): not moved"
    else:
        det = to_mid_exposure(det, timing)
    det, blur = leave_out_blurred(det, intr.K, timing.exposure_s, options.blur_limit_px)
    doc["blur"] = blur.to_dict()
    if stamps == "log":
        return det, doc, resolved
    if timing.line_delay_s > 0:
        before = len(det)
        det, n = correct_rolling_shutter(det, timing, intr.K, intr.D, threads=processes, solved_before=solved_before)
        doc["rolling_shutter"] = {
            "frames_corrected": n,
            "frames_left_out": before - len(det),
            "method": "each corner moved to the middle row's instant along its image velocity (neighbouring "
            f"frames within {RS_NEIGHBOUR_PERIODS:g} frame periods), pose solved again; frames without such a "
            "neighbour left out",
        }
    return det, doc, resolved


def _corner_line_delay(given: LineDelay | None, resolved: ResolvedTiming) -> LineDelay:
    """The line delay of the corner-level fit: the one given, else the camera timing's when the command line or
    the recording states it, else estimated (from the timing's value)."""
    if given is not None:
        return given
    where = resolved.sources.get("line_delay", "")
    value = resolved.timing.line_delay_s
    if resolved.estimate_line_delay or where.startswith("unknown"):
        return LineDelay(value, estimate=True, source="estimated")
    return LineDelay(value, estimate=False, source="given" if where.startswith("--") else "metadata")


def _refine_on_corners(
    cal: Calibration, det: DetectionSet, intr: Intrinsics, line_delay: LineDelay
) -> tuple[Calibration, CornerRefinement]:
    """The corner-level refinement of the pose-level result, the corners stamped as the eye stream it solved."""
    if cal.eye is None or len(cal.eye) != len(det):
        raise CalibrationError("--refine corners needs the eye stream of the detections (one pose per frame)")
    size = det.image_size or intr.image_size
    corners = CornerObservations.from_views(cal.eye.t_ns, det.image_points, det.object_points, size)
    return refine_on_corners(cal, corners, intr.K, intr.D, line_delay)


def _calibrate_streams_or_stops(
    hand: PoseStream, eye: PoseStream, options: CalibrationOptions, stops: bool, setup: Setup
) -> tuple[Calibration, Stops | None]:
    """The pose-level calibration of the recording (its streams in the solver's form of ``setup``): of its
    streams, or (``stops``) of its still segments."""
    if stops:
        still = stops_from_streams(hand, eye)
        return calibrate_stops(still, options, setup=setup, hand=hand, eye=eye), still
    return calibrate_solver_form(hand, eye, options, setup=setup), None


def _refine_level(refine: str | None, method: str, stops: str | None, estimate_drift: bool) -> str:
    """The refinement level to use, after checking the options that choose it. ``None``: the default for
    recordings, pose-level with a clock drift (the corner level does not estimate one)."""
    if refine is None:
        refine = "poses" if estimate_drift else DEFAULT_RECORDING_REFINE
    if refine not in REFINE_LEVELS:
        raise CalibrationError(f"unknown refinement level {refine!r}; choose one of {', '.join(REFINE_LEVELS)}")
    if stops not in (None, "auto"):
        raise CalibrationError(f"--stops takes 'auto' for a recording, got {stops!r}")
    if stops and estimate_drift:
        raise CalibrationError("--drift has no meaning with --stops (static stops carry no clock)")
    # the other methods have no refinement to carry on; the stops' least squares is their own
    return refine if method == "refined" and not stops else "poses"


def _stops_reprojection(
    cal: Calibration, hand: PoseStream, eye: PoseStream, det: DetectionSet, intr: Intrinsics
) -> ReprojectionValidation | None:
    """Reprojection through the chain of the frames inside the still segments (stamps as recorded)."""
    in_stops = np.zeros(len(det), bool)
    for seg in find_still_segments(hand, eye):
        in_stops[seg.eye_index] = True
    t_rel = (det.t_ns - int(hand.t_ns[0])) / NS_PER_S
    return _chain_reprojection(hand, det, intr, cal.hand_T_eye, cal.base_T_target, t_rel, in_stops)


def _resolve_setup(given: Setup | None, recorded: str | None) -> Setup:
    """The command line's set-up, else the recording's, else eye-in-hand (a disagreement is logged; an unknown
    one refused)."""
    if given is not None and recorded is not None and given != recorded:
        log.warning("the recording says setup %s; calibrating as %s (given)", recorded, given)
    return parse_setup(given or recorded or Setup.EYE_IN_HAND)


def _detection_problems(det: DetectionSet) -> list[Problem]:
    out = []
    if len(det) < MIN_USABLE_FRAMES or len(det) < MIN_USABLE_FRACTION * det.frames_total:
        message = (f"too few detections: {det.summary()} (need at least {MIN_USABLE_FRAMES} and "
                   f"{MIN_USABLE_FRACTION:.0%} of the frames)")  # fmt: skip
        out.append(Problem(Code.DETECTIONS_FEW, message, {"frames_used": len(det), "frames_total": det.frames_total}))
    return out


def _motion_problems(cal: Calibration, hand: PoseStream) -> list[Problem]:
    out = []
    spread = cal.quality.rotation_axis_spread_deg
    if spread < MIN_AXIS_SPREAD_DEG:
        message = (f"parallel rotation axes: the hand's rotation axes spread only {spread:.1f} deg "
                   f"(need {MIN_AXIS_SPREAD_DEG:.0f}); rotate about more different axes")  # fmt: skip
        out.append(Problem(Code.AXES_PARALLEL, message, {"spread_deg": spread, "limit_deg": MIN_AXIS_SPREAD_DEG}))
    mean = se3.mean_pose(hand.poses[:: max(1, len(hand) // 2000)])
    angles = np.rad2deg(se3.rotation_error_rad(mean, hand.poses[:: max(1, len(hand) // 2000)]))
    if float(np.max(angles)) < MIN_ROTATION_RANGE_DEG / 2:
        message = (f"too little rotation: the hand turns at most {np.max(angles):.1f} deg away from its mean "
                   f"orientation (need {MIN_ROTATION_RANGE_DEG / 2:.0f})")  # fmt: skip
        numbers = {"rotation_deg": float(np.max(angles)), "limit_deg": MIN_ROTATION_RANGE_DEG / 2}
        out.append(Problem(Code.ROTATION_SMALL, message, numbers))
    return out


def _chain_reprojection(
    hand: PoseStream,
    det: DetectionSet,
    intr: Intrinsics,
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    t_rel: NDArray[np.float64],
    use: NDArray[np.bool_],
) -> ReprojectionValidation | None:
    """Reprojection through the chain of the frames ``use`` (hand-clock times ``t_rel``) with X and Y."""
    origin = int(hand.t_ns[0])
    hand_t = hand.t_s(origin)
    inside = use & (t_rel >= hand_t[0]) & (t_rel <= hand_t[-1])
    if np.count_nonzero(inside) < 2:
        return None
    hands = se3.interpolate_poses(hand_t, hand.poses, t_rel[inside])
    idx = np.flatnonzero(inside)
    return reprojection_through_chain(
        hands, x, y, intr.K, intr.D,
        [det.object_points[i] for i in idx], [det.image_points[i] for i in idx], t_s=t_rel[inside],
    )  # fmt: skip


def _heldout_reprojection(
    cal: Calibration, hand: PoseStream, det: DetectionSet, intr: Intrinsics
) -> tuple[dict[str, Any], ...]:
    """Each cross-validation fold's X, base_T_target and offset, reprojecting the frames outside the fold."""
    cv = cal.quality.cross_validation
    if cv is None:
        return ()
    origin = int(hand.t_ns[0])
    out = []
    for f in cv.folds:
        t_rel = (det.t_ns - origin) / NS_PER_S + f.time_offset_s
        outside = (t_rel < f.t_start_s) | (t_rel >= f.t_stop_s)
        r = _chain_reprojection(hand, det, intr, f.hand_T_eye, f.base_T_target, t_rel, outside)
        if r is not None:
            out.append({"fold": f.index, "frames": len(r.per_frame_rms_px), "overall_rms_px": r.overall_rms_px})
    return tuple(out)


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
