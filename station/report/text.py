"""Human-readable summaries of a calibration result for the terminal."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from calib.crossval import CrossValidation
from calib.result import Calibration
from calib.setups import Setup, frames
from calib.streams import PoseStream

if TYPE_CHECKING:
    from station.calibration.calibrate import RecordingCalibration

METHOD_TITLES = {
    "refined": "CHESS + joint refinement (default)",
    "chess": "CHESS as published (GCC, screw-constrained recovery, solver [13])",
    "chess-linear": "CHESS with linear interpolation (paper's baseline)",
}


STOP_METHOD_TITLES = {
    "refined": "solver [13] on every pair of stops + least squares of the absolute loop (default)",
    "chess": "solver [13] on every pair of stops",
    "chess-linear": "solver [13] on every pair of stops",
}


def describe_stream(role: str, stream: PoseStream) -> list[str]:
    lines = [
        f"{role:<5} {stream.name}: {len(stream)} poses, {stream.rate_hz:.2f} Hz, {stream.duration_s:.1f} s",
    ]
    lines += [f"      - {note}" for note in stream.notes]
    return lines


def format_calibration(cal: Calibration) -> str:
    """A readable multi-line summary: X as translation (mm) and rotation, offset (ms), uncertainties, residuals."""
    lines: list[str] = []
    if cal.hand is not None and cal.eye is not None:
        lines += describe_stream("hand", cal.hand) + describe_stream("eye", cal.eye)
    title = METHOD_TITLES.get(cal.method, "OpenCV " + cal.method)
    if cal.stops:
        title = STOP_METHOD_TITLES.get(cal.method, title) + f", on {cal.stops} static stops"
    lines.append(f"method  {cal.method}: {title}")
    lines += _time_lines(cal) + _transform_lines(cal) + _uncertainty_lines(cal) + _quality_lines(cal)
    return "\n".join(lines)


def _time_lines(cal: Calibration) -> list[str]:
    q, u = cal.quality, cal.uncertainty
    lines: list[str] = []
    if cal.stops:
        return [f"time offset  not used: {cal.stops} static stops"]
    off = f"{cal.time_offset_s * 1e3:+.3f} ms"
    if u is not None and u.time_offset_s:
        off += f" ± {u.time_offset_s * 1e3:.3f} ms"
    if q.offset_peak is not None:
        off += f"   (correlation peak {q.offset_peak:.2f}, ambiguity {q.offset_ambiguity:.2f})"
    lines.append(f"time offset  {off}")
    lines.append("             an eye sample stamped t was taken at hand-stream time t + offset")
    if cal.clock_drift:
        sd = f" ± {u.clock_drift * 1e6:.2f}" if u is not None else ""
        lines.append(f"clock drift  {cal.clock_drift * 1e6:+.2f}{sd} ppm (eye clock relative to hand clock)")
    return lines


def _transform_lines(cal: Calibration) -> list[str]:
    """X (and Y for an eye-to-hand result) as translation, rotation, quaternion and rpy."""
    u = cal.uncertainty
    lines: list[str] = []
    x = cal.hand_T_eye
    t_mm = x[:3, 3] * 1e3
    rot = Rotation.from_matrix(x[:3, :3])
    names = frames(cal.setup)
    lines.append(f"{names.x_name} ({names.x_meaning}; uncertainties along the {names.x_parent} frame's axes)")
    t_line = "  translation  [" + ", ".join(f"{v:9.3f}" for v in t_mm) + "] mm"
    if u is not None:
        t_line += "  ± [" + ", ".join(f"{v:.3f}" for v in u.translation_m * 1e3) + "]"
    lines.append(t_line)
    rv = rot.as_rotvec(degrees=True)
    angle = float(np.linalg.norm(rv))
    axis = rv / angle if angle > 0 else np.array([0.0, 0.0, 1.0])
    r_line = f"  rotation     {angle:.4f} deg about [" + ", ".join(f"{v:.5f}" for v in axis) + "]"
    if u is not None:
        r_line += "  ± [" + ", ".join(f"{v:.4f}" for v in np.rad2deg(u.rotation_rad)) + "] deg"
    lines.append(r_line)
    lines.append("  quaternion   [x y z w] = [" + ", ".join(f"{v:.8f}" for v in rot.as_quat(canonical=True)) + "]")
    lines.append("  rpy (xyz)    [" + ", ".join(f"{v:.4f}" for v in rot.as_euler("xyz", degrees=True)) + "] deg")
    if cal.setup != Setup.EYE_IN_HAND:  # Y is a second result worth reading here (the board on the flange)
        y = cal.base_T_target
        y_rv = Rotation.from_matrix(y[:3, :3]).as_rotvec(degrees=True)
        lines.append(f"{names.y_name} ({names.y_meaning})")
        lines.append("  translation  [" + ", ".join(f"{v:9.3f}" for v in y[:3, 3] * 1e3) + "] mm")
        lines.append("  rotation vec [" + ", ".join(f"{v:.4f}" for v in y_rv) + "] deg")
    return lines


def _uncertainty_lines(cal: Calibration) -> list[str]:
    u = cal.uncertainty
    lines: list[str] = []
    if u is not None and cal.stops:
        lines.append(f"uncertainty  Gauss-Newton over {cal.stops} independent stops, noise from their residuals")
    elif u is not None and u.white_rotation_rad is not None and u.white_translation_m is not None:
        eff = f"{u.effective_samples:.0f}" if np.isfinite(u.effective_samples) else "?"
        lines.append(
            f"uncertainty  robust HAC sandwich (serially correlated, heavy-tailed residuals): worth {eff} "
            f"independent samples; white-noise sigma would be {u.white_time_offset_s * 1e3:.3f} ms, "
            f"[{', '.join(f'{v:.3f}' for v in u.white_translation_m * 1e3)}] mm, "
            f"[{', '.join(f'{v:.4f}' for v in np.rad2deg(u.white_rotation_rad))}] deg"
        )
    check = cal.quality.fold_check
    if u is not None and u.widened_to_folds and check is not None:
        lines.append(
            f"uncertainty  {' and '.join(u.widened_to_folds)} widened to the fold-implied sigma (the folds disagree "
            f"with the model's: [{', '.join(f'{v:.3f}' for v in check.reported_sigma_translation_m * 1e3)}] mm, "
            f"[{', '.join(f'{v:.4f}' for v in np.rad2deg(check.reported_sigma_rotation_rad))}] deg)"
        )
    return lines


def _quality_lines(cal: Calibration) -> list[str]:
    """Cross-validation, residuals, motion, observability, convention and drift diagnostics, warnings."""
    q = cal.quality
    lines: list[str] = []
    lines += format_cross_validation(q.cross_validation, "stops" if cal.stops else "time")
    summary = q.summary()
    rr, tr = summary["residual_rotation_deg"], summary["residual_translation_mm"]
    lines.append(
        f"residuals    rotation median {rr['median']:.4f} / rms {rr['rms']:.4f} deg, "
        f"translation median {tr['median']:.3f} / rms {tr['rms']:.3f} mm over {summary['residual_samples']} samples"
    )
    detail = q.motion_stats.get("summary")
    lines.append(f"motions used {q.motions_used}" + (f"  ({detail})" if detail else ""))
    lines.append(f"rotation axes spread {q.rotation_axis_spread_deg:.1f} deg")
    if q.observability is not None:
        lines += q.observability.describe()
    if q.convention is not None:
        lines += q.convention.describe()
    if q.fixed_frame_drift is not None:
        lines += q.fixed_frame_drift.describe()
    for w in q.warnings:
        lines.append(f"warning: {w}")
    return lines


def format_cross_validation(cv: CrossValidation | None, kind: str = "time") -> list[str]:
    """Console lines of the cross-validation (``kind``: ``"time"`` folds, or leave-one-out ``"stops"``): fold
    spread beside the sigma, held-out errors."""
    if cv is None:
        return []
    n = len(cv.folds) + len(cv.failed)
    folds = "contiguous time folds" if kind == "time" else "stops left out in turn (jackknife)"
    if len(cv.folds) < 2:
        return [f"cross-validation  {len(cv.folds)} of {n} {folds} could be calibrated: no fold spread"]
    held_r = np.median([f.heldout_rotation_rms_deg for f in cv.folds])
    held_t = np.median([f.heldout_translation_rms_mm for f in cv.folds])
    fit_r = np.median([f.fit_rotation_rms_deg for f in cv.folds])
    fit_t = np.median([f.fit_translation_rms_mm for f in cv.folds])
    z = ", ".join(f"{k} {v:.2f}" for k, v in cv.fold_z_rms.items())
    offset = "" if kind == "stops" else f"{cv.fold_sigma_offset_s * 1e3:.3f} ms, "
    return [
        f"cross-validation  {len(cv.folds)} of {n} {folds}; fold-implied sigma of the result: {offset}"
        f"[{', '.join(f'{v:.3f}' for v in cv.fold_sigma_translation_m * 1e3)}] mm, "
        f"[{', '.join(f'{v:.4f}' for v in np.rad2deg(cv.fold_sigma_rotation_rad))}] deg",
        f"             fold differences in their sigmas (rms, about 1 if honest): {z}",
        f"             held-out residual rms {held_r:.4f} deg / {held_t:.3f} mm (in-fold {fit_r:.4f} deg / "
        f"{fit_t:.3f} mm)",
    ]


def format_camera_timing(doc: dict[str, Any]) -> str:
    """One line of the camera timing a calibration used (its JSON ``camera``): shutter, exposure, the stamps'
    shift to mid-exposure and the frames left out for motion blur."""
    src = doc.get("sources", {})
    shutter = f"rolling {doc['line_delay_us']:g} us/row" if doc.get("line_delay_us") else "global shutter"
    text = f"camera     {shutter} ({src.get('line_delay', '?')}), exposure {doc['exposure_ms']:g} ms"
    text += f" ({src.get('exposure', '?')}), stamps {doc['timestamp_source']}"
    if str(doc.get("stamps", "")).startswith("receive times"):
        text += " not moved (receive times)"
    else:
        text += f" moved {doc['stamp_to_mid_exposure_ms']:+.3f} ms to mid-exposure"
    blur = doc.get("blur")
    if blur and blur.get("exposure_ms"):
        text += f"; {blur['frames_left_out']} frames left out for blur > {blur['limit_px']:g} px"
        text += f" (p95 {blur['p95_px']:.2f} px)"
    rs = doc.get("rolling_shutter")
    if rs:
        text += f"; {rs['frames_corrected']} poses re-solved for the rolling shutter"
        if rs.get("frames_left_out"):
            text += f", {rs['frames_left_out']} frames left out (no neighbour close enough)"
    return text


def format_recording_calibration(
    result: RecordingCalibration, hand_frame: str | None = None, eye_frame: str = "camera_optical_frame"
) -> str:
    """The terminal summary of a recording's calibration: inputs, detection, intrinsics, result, validation, exports
    (``hand_frame`` default: the result's own parent frame) and, for a simulated recording, the ground truth."""
    from station.report.exports import export_texts
    from station.report.scoring import format_comparison

    cal = result.calibration
    names = frames(cal.setup)
    det = result.detections
    kind = f"{result.source_kind}: " if result.source_kind else ""
    lines = [f"recording  {result.path}  ({kind}{result.hand_topic}, {result.eye_topic}, {cal.setup})"]
    lines += [f"  {note}" for note in result.input_notes]
    lines.append(f"detection  {det.summary()}, {det.frames_per_s:.1f} frames/s on {det.processes} processes")
    if result.camera:
        lines.append(format_camera_timing(result.camera))
    intr = result.intrinsics
    rms = f", RMS {intr.rms_px:.3f} px" if intr.rms_px == intr.rms_px else ""
    lines.append(f"intrinsics {result.intrinsics_source}: fx {intr.fx:.1f} fy {intr.fy:.1f} px{rms}")
    lines.append(format_calibration(cal))
    cf = result.corner_refinement
    if cf is not None:
        delay = f"{cf.line_delay_s * 1e6:.2f} us/row ({result.line_delay_source}"
        delay += f", sigma {cf.sigma_line_delay_s * 1e6:.2f})" if cf.sigma_line_delay_s > 0 else ")"
        views = f"{cf.frames} frames"
        if cf.still is not None and cf.still.merged:
            views = f"{cf.frames} views ({cf.still.frames} frames, each still stretch counted once)"
        lines.append(
            f"refined on corners: {cf.corners} corners in {views}, noise {cf.noise_px:.3f} px, "
            f"rms {cf.rms_px:.3f} px, line delay {delay}"
        )
    if result.prediction is not None:
        lines += [
            f"eq. (18)   {h['horizon_s']:.1f} s ahead: rotation median {h['rotation_deg']['median']:.3f} deg, "
            f"translation median {h['translation_mm']['median']:.2f} mm ({h['pairs']} predictions)"
            for h in result.prediction.summary()
        ]
    if result.reprojection is not None:
        r = result.reprojection.summary()
        lines.append(
            f"reprojection through the chain: overall rms {r['overall_rms_px']:.2f} px, "
            f"per-frame median {r['frame_rms_px']['median']:.2f} px over {r['frames']} frames"
        )
    if result.heldout_reprojection:
        held = ", ".join(f"{h['overall_rms_px']:.2f}" for h in result.heldout_reprojection)
        lines.append(f"held-out reprojection (each fold's result on the other folds' frames): rms {held} px")
    texts = export_texts(cal.hand_T_eye, hand_frame or names.x_parent_frame, eye_frame, cal.setup)
    lines.append("exports")
    lines += [f"  {texts[name]}" for name in ("ros2", "ur_tcp") if name in texts]
    if result.truth is not None:
        lines.append("\nagainst the recording's ground truth:")
        lines.append(format_comparison(cal.hand_T_eye, cal.time_offset_s, result.truth.hand_T_eye,
                                       result.truth.time_offset_s, names.x_name))  # fmt: skip
    return "\n".join(lines)
