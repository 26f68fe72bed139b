"""The report's numbers: checks, headline tiles, and the tables of the result, inputs, truth and validation."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from calib import se3
from calib.pipeline import STRICT_MAX_AMBIGUITY, WEAK_PEAK
from calib.result import Calibration
from calib.setups import EYE_IN_HAND, frames
from calib.validation import PredictionValidation, ReprojectionValidation
from station.report.blocks import kv_table, table
from station.report.exports import rpy_from_matrix

#: Thresholds of the report's own checks (beyond the calibration's warnings). The time-offset correlation peak
#: is judged by the calibration's thresholds alone (calib.pipeline: STRICT_MIN_PEAK, WEAK_PEAK,
#: STRICT_MAX_AMBIGUITY), whose warnings head the checks.
MAX_REPROJECTION_PX = 2.0
MAX_INTRINSICS_RMS_PX = 1.0
MIN_DETECTION_RATE = 0.5
# --- numbers ------------------------------------------------------------------------------------------------------


def vec(values: Any, digits: int) -> str:
    return "[" + ", ".join(f"{float(v):.{digits}f}" for v in values) + "]"


def fmt_stats(stats: Mapping[str, float], unit: str, digits: int) -> str:
    return " / ".join(f"{stats[k]:.{digits}f}" for k in ("median", "rms", "p95")) + f" {unit}"


def truth_dict(truth: Any) -> dict[str, Any] | None:
    if truth is None:
        return None
    if dataclasses.is_dataclass(truth) and not isinstance(truth, type):
        return dataclasses.asdict(truth)
    return dict(truth)


def checks(
    cal: Calibration,
    detections: Mapping[str, Any] | None,
    intrinsics: Mapping[str, Any] | None,
    reprojection: ReprojectionValidation | None,
) -> list[str]:
    """The calibration's warnings plus the report's own threshold checks."""
    out = list(cal.quality.warnings) + [p.message for p in cal.quality.problems()]
    if reprojection is not None and np.isfinite(reprojection.overall_rms_px):
        if reprojection.overall_rms_px > MAX_REPROJECTION_PX:
            out.append(
                f"reprojection through the chain is {reprojection.overall_rms_px:.2f} px RMS "
                f"(want <= {MAX_REPROJECTION_PX} px)"
            )
        if reprojection.behind_camera.sum():
            out.append(f"{int(reprojection.behind_camera.sum())} board corners fall behind the camera")
    if intrinsics is not None and intrinsics.get("rms") is not None:
        if float(intrinsics["rms"]) > MAX_INTRINSICS_RMS_PX:
            out.append(f"intrinsics RMS {float(intrinsics['rms']):.2f} px (want <= {MAX_INTRINSICS_RMS_PX} px)")
    if detections is not None:
        total, ok = detections.get("frames_total"), detections.get("frames_ok")
        if total and ok is not None and ok / total < MIN_DETECTION_RATE:
            out.append(f"the board was detected in only {ok} of {total} frames ({100 * ok / total:.0f} %)")
    return out


def headline_tiles(
    cal: Calibration,
    prediction: PredictionValidation | None,
    reprojection: ReprojectionValidation | None,
    truth: Mapping[str, Any] | None,
) -> list[tuple[str, str, str]]:
    x, u = cal.hand_T_eye, cal.uncertainty
    out = [(
        "translation",
        f"{np.linalg.norm(x[:3, 3]) * 1e3:.2f} mm",
        "± " + vec(u.translation_m * 1e3, 3) + " mm" if u is not None else vec(x[:3, 3] * 1e3, 2),
    ), (
        "rotation",
        f"{np.rad2deg(se3.rotation_angle(x[:3, :3])):.3f} deg",
        "± " + vec(np.rad2deg(u.rotation_rad), 3) + " deg" if u is not None else "",
    )]  # fmt: skip
    sigma = u.time_offset_s if u is not None else (cal.offset_estimate.sigma_s if cal.offset_estimate else None)
    out.append(("time offset", f"{cal.time_offset_s * 1e3:+.2f} ms",
                f"± {sigma * 1e3:.3f} ms" if sigma else "given"))  # fmt: skip
    s = cal.quality.summary()
    out.append(("residual (median)", f"{s['residual_translation_mm']['median']:.2f} mm",
                f"{s['residual_rotation_deg']['median']:.3f} deg, {s['residual_samples']} samples"))  # fmt: skip
    if prediction is not None:
        mid = prediction.summary()[len(prediction.horizons) // 2]
        out.append((f"eq. (18) at {mid['horizon_s']:g} s", f"{mid['translation_mm']['median']:.2f} mm",
                    f"{mid['rotation_deg']['median']:.3f} deg median"))  # fmt: skip
    if reprojection is not None:
        out.append(
            (
                "reprojection",
                f"{reprojection.overall_rms_px:.2f} px",
                f"RMS over {int(reprojection.n_points.sum())} corners",
            )
        )
    if truth and truth.get("hand_T_eye") is not None:
        x_true = np.asarray(truth["hand_T_eye"], dtype=np.float64)
        err_mm = float(np.linalg.norm(x[:3, 3] - x_true[:3, 3])) * 1e3
        err_deg = float(np.rad2deg(se3.rotation_error_rad(x_true, x)))
        out.append(("error vs truth", f"{err_mm:.3f} mm", f"{err_deg:.4f} deg"))
    return out


def result_rows(cal: Calibration) -> list[tuple[str, str]]:
    """The result table: X (and Y), the time offset and drift, residuals, diagnostics, the solver's numbers."""
    return _transform_rows(cal) + _time_rows(cal) + _quality_rows(cal) + _solver_rows(cal)


def _transform_rows(cal: Calibration) -> list[tuple[str, str]]:
    x = cal.hand_T_eye
    u = cal.uncertainty
    rows: list[tuple[str, str]] = []
    t_line = vec(x[:3, 3] * 1e3, 3) + " mm"
    if u is not None:
        t_line += "  ± " + vec(u.translation_m * 1e3, 3)
    names = frames(cal.setup)
    rows.append((f"translation ({names.x_parent} frame)", t_line + f"   |t| = {np.linalg.norm(x[:3, 3]) * 1e3:.3f} mm"))
    rot = Rotation.from_matrix(x[:3, :3])
    rv = rot.as_rotvec(degrees=True)
    angle = float(np.linalg.norm(rv))
    axis = rv / angle if angle > 0 else np.array([0.0, 0.0, 1.0])
    r_line = f"{angle:.4f} deg about {vec(axis, 5)}"
    if u is not None:
        r_line += "  ± " + vec(np.rad2deg(u.rotation_rad), 4) + " deg"
    rows.append(("rotation", r_line))
    rows.append(("quaternion [x y z w]", vec(rot.as_quat(canonical=True), 8)))
    rows.append(("URDF rpy (fixed-axis)", vec(np.rad2deg(rpy_from_matrix(x[:3, :3])), 4) + " deg"))
    if cal.setup != EYE_IN_HAND:  # eye-to-hand: Y is the board on the flange, a result of its own
        y = cal.base_T_target
        rows.append((f"{names.y_name} ({names.y_meaning})", vec(y[:3, 3] * 1e3, 3) + " mm, rotation vector "
                     + vec(np.rad2deg(se3.rotvec_from_matrix(y[:3, :3])), 4) + " deg"))  # fmt: skip
    return rows


def _time_rows(cal: Calibration) -> list[tuple[str, str]]:
    u = cal.uncertainty
    rows: list[tuple[str, str]] = []
    off = f"{cal.time_offset_s * 1e3:+.3f} ms"
    sigma = u.time_offset_s if u is not None else (cal.offset_estimate.sigma_s if cal.offset_estimate else None)
    if sigma:
        off += f" ± {sigma * 1e3:.3f} ms"
    if cal.offset_estimate is None:
        off += " (given, not estimated)"
    rows.append(("time offset", off + "  — an eye sample stamped t was taken at hand time t + offset"))
    est = cal.offset_estimate
    if est is not None:
        rows.append((
            "cross-correlation",
            f"{est.offset_s * 1e3:+.3f} ms ± {est.sigma_s * 1e3:.3f} ms, peak {est.peak:.3f} (weak below "
            f"{WEAK_PEAK}), ambiguity {est.ambiguity:.2f} (refused from {STRICT_MAX_AMBIGUITY}), overlap "
            f"{est.overlap_s:.1f} s",
        ))  # fmt: skip
    if cal.clock_drift or cal.drift_ref_ns is not None:
        sd = f" ± {u.clock_drift * 1e6:.2f}" if u is not None else ""
        rows.append(("clock drift", f"{cal.clock_drift * 1e6:+.3f}{sd} ppm (eye clock relative to the hand clock)"))
    return rows


def _quality_rows(cal: Calibration) -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    summary = cal.quality.summary()
    rows.append((
        "residuals (median / rms / p95)",
        fmt_stats(summary["residual_rotation_deg"], "deg", 4) + ";  "
        + fmt_stats(summary["residual_translation_mm"], "mm", 3)
        + f"  over {summary['residual_samples']} samples",
    ))  # fmt: skip
    detail = cal.quality.motion_stats.get("summary")
    rows.append(("motions used", f"{cal.quality.motions_used}" + (f" ({detail})" if detail else "")))
    rows.append(("rotation axis spread", f"{cal.quality.rotation_axis_spread_deg:.1f} deg"))
    if cal.quality.observability is not None:
        rows.append(("observability (one-sigma)", "; ".join(cal.quality.observability.items())))
    if cal.quality.convention is not None:
        rows.append(("pose convention", "; ".join(cal.quality.convention.items())))
    if cal.quality.fixed_frame_drift is not None:
        rows.append(("eye fixed frame", "; ".join(cal.quality.fixed_frame_drift.items())))
    return rows


def _solver_rows(cal: Calibration) -> list[tuple[str, str]]:
    """Refinement, uncertainty model, cross-validation and compute time."""
    u = cal.uncertainty
    rows: list[tuple[str, str]] = []
    if cal.refinement is not None:
        r = cal.refinement
        rows.append((
            "refinement",
            f"{r.iterations} iterations, {'converged' if r.converged else 'NOT converged'}, "
            f"{int(np.count_nonzero(r.inliers))}/{len(r.inliers)} inliers, "
            f"noise {np.rad2deg(r.noise_rotation_rad):.3f} deg / {r.noise_translation_m * 1e3:.3f} mm per axis "
            f"({r.slow} stream)",
        ))  # fmt: skip
    if u is not None and u.white_rotation_rad is not None and u.white_translation_m is not None:
        rows.append((
            "uncertainty",
            f"robust HAC sandwich over the samples in time order (serially correlated, heavy-tailed residuals): "
            f"worth {u.effective_samples:.0f} independent samples; the white-noise sigma would be "
            f"{u.white_time_offset_s * 1e3:.3f} ms, {vec(u.white_translation_m * 1e3, 3)} mm, "
            f"{vec(np.rad2deg(u.white_rotation_rad), 4)} deg",
        ))  # fmt: skip
    cv = cal.quality.cross_validation
    if cv is not None and len(cv.folds) >= 2:
        held = np.median([f.heldout_rotation_rms_deg for f in cv.folds])
        held_t = np.median([f.heldout_translation_rms_mm for f in cv.folds])
        rows.append((
            "cross-validation",
            f"{len(cv.folds)} time folds; fold-implied sigma {cv.fold_sigma_offset_s * 1e3:.3f} ms, "
            f"{vec(cv.fold_sigma_translation_m * 1e3, 3)} mm, {vec(np.rad2deg(cv.fold_sigma_rotation_rad), 4)} deg;"
            f" fold differences in their sigmas (rms) "
            + ", ".join(f"{k} {v:.2f}" for k, v in cv.fold_z_rms.items())
            + f"; held-out residual rms {held:.4f} deg / {held_t:.3f} mm",
        ))  # fmt: skip
    if cal.quality.elapsed_s:
        rows.append(("compute time", ", ".join(f"{k} {v:.2f} s" for k, v in cal.quality.elapsed_s.items())))
    return rows


def inputs_rows(cal: Calibration) -> list[tuple[str, str]]:
    rows = []
    for role, s in (("hand", cal.hand), ("eye", cal.eye)):
        if s is not None:
            notes = "; ".join(s.notes)
            rows.append((role, f"{s.name}: {len(s)} poses, {s.rate_hz:.2f} Hz, {s.duration_s:.1f} s"
                         + (f" — {notes}" if notes else "")))  # fmt: skip
    return rows


def truth_rows(cal: Calibration, truth: Mapping[str, Any]) -> list[tuple[str, str]]:
    rows = []
    u = cal.uncertainty
    if truth.get("hand_T_eye") is not None:
        x_true = np.asarray(truth["hand_T_eye"], dtype=np.float64)
        rot_err = float(np.rad2deg(se3.rotation_error_rad(x_true, cal.hand_T_eye)))
        d = (cal.hand_T_eye[:3, 3] - x_true[:3, 3]) * 1e3
        line = f"{np.linalg.norm(d):.3f} mm, per axis {vec(d, 3)} mm"
        if u is not None and np.all(u.translation_m > 0):
            line += f" = {vec(d / (u.translation_m * 1e3), 1)} σ"
        rows.append(("translation error", line))
        rows.append(("rotation error", f"{rot_err:.4f} deg"))
    if truth.get("time_offset_s") is not None:
        err = (cal.time_offset_s - float(truth["time_offset_s"])) * 1e3
        line = f"{err:+.3f} ms (true {float(truth['time_offset_s']) * 1e3:+.3f} ms)"
        if u is not None and u.time_offset_s > 0:
            line += f" = {err / (u.time_offset_s * 1e3):+.1f} σ"
        rows.append(("time offset error", line))
    if truth.get("clock_drift"):
        rows.append(("clock drift error", f"{(cal.clock_drift - float(truth['clock_drift'])) * 1e6:+.3f} ppm"))
    return rows


def detection_html(detections: Mapping[str, Any]) -> str:
    rows: list[tuple[str, str]] = []
    total, ok = detections.get("frames_total"), detections.get("frames_ok")
    if total is not None:
        share = f" ({100.0 * ok / total:.1f} %)" if ok is not None and total else ""
        rows.append(("frames", f"{ok if ok is not None else '?'} of {total} with the board{share}"))
    if detections.get("throughput_fps") is not None:
        rows.append(("detector throughput", f"{float(detections['throughput_fps']):.1f} frames/s"))
    known = {"frames_total", "frames_ok", "throughput_fps", "reasons"}
    rows += [(str(k), str(v)) for k, v in detections.items() if k not in known]
    out = kv_table(rows)
    reasons = detections.get("reasons") or {}
    if reasons:
        out += table(["frames rejected because", "count"],
                     [[str(k), str(v)] for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])])  # fmt: skip
    return out


def intrinsics_rows(intr: Mapping[str, Any]) -> list[tuple[str, str]]:
    rows = []
    if intr.get("rms") is not None:
        rms = float(intr["rms"])  # NaN when the intrinsics came with the recording: nobody knows their RMS
        shown = f"{rms:.3f} px" if np.isfinite(rms) else "unknown (intrinsics from the recording)"
        rows.append(("calibration RMS", shown))
    if intr.get("K") is not None:
        k = np.asarray(intr["K"], dtype=np.float64)
        rows.append(
            ("focal / principal point", f"fx {k[0, 0]:.2f}, fy {k[1, 1]:.2f}, cx {k[0, 2]:.2f}, cy {k[1, 2]:.2f} px")
        )
    if intr.get("D") is not None:
        rows.append(("distortion", vec(np.ravel(intr["D"]), 5)))
    rows += [(str(k), str(v)) for k, v in intr.items() if k not in ("rms", "K", "D")]
    return rows


def prediction_html(pred: PredictionValidation) -> str:
    body = []
    for s in pred.summary():
        body.append([
            f"{s['horizon_s']:g} s",
            str(s["pairs"]),
            fmt_stats(s["rotation_deg"], "deg", 4),
            fmt_stats(s["translation_mm"], "mm", 3),
            f"{s['motion_rotation_deg_median']:.2f} deg / {s['motion_translation_mm_median']:.1f} mm",
        ])  # fmt: skip
    return table(["horizon", "pairs", "rotation (median / rms / p95)", "translation (median / rms / p95)",
                  "median camera motion"], body)  # fmt: skip
