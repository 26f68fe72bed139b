"""The calibration report: one self-contained HTML page (inline PNG figures, no external assets) plus the PNGs.

Sections (ids in the page): ``result`` (verdict, X with its uncertainty, offset, residuals, inputs, detections,
intrinsics, ground-truth errors), ``sync`` (screw signals before and after synchronisation, paper Figs. 3/11),
``correlation`` (the correlation peak), ``recovery`` (recovered vs linear poses, Fig. 12), ``residuals``,
``prediction`` (eq. 18), ``coverage`` (rotation axes) and ``exports`` (copyable ROS/URDF/UR/matrix texts).
The data behind each figure is prepared here from the result dataclasses; drawing is in
:mod:`station.report.figures`.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime as _dt
import html
import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calib import se3
from calib.pipeline import Calibration
from calib.recovery import interpolate_linear
from calib.screw import ScrewSignal, screw_invariants
from calib.setups import EYE_IN_HAND, frames
from calib.streams import NS_PER_S
from calib.sync import default_span_s
from calib.validation import PredictionValidation, ReprojectionValidation
from station.report import figures as figs
from station.report.exports import export_texts, rpy_from_matrix

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

SECTIONS = ("result", "sync", "correlation", "recovery", "residuals", "prediction", "coverage", "exports")
EXPORT_TITLES = {
    "ros2": "ROS 2 static transform",
    "ros1": "ROS 1 static transform",
    "urdf": "URDF fixed joint",
    "ur_tcp": "UR TCP offset (teach pendant / set_tcp)",
    "matrix": "4x4 matrix (numpy.loadtxt)",
}
#: Thresholds of the report's own checks (beyond the calibration's warnings).
MIN_PEAK = 0.8
MAX_AMBIGUITY = 0.6
MAX_REPROJECTION_PX = 2.0
MAX_INTRINSICS_RMS_PX = 1.0
MIN_DETECTION_RATE = 0.5
RECOVERY_SEGMENT_S = 2.0


# --- HTML building blocks ------------------------------------------------------------------------------------------

CSS = """
:root { --ink:#1d2430; --muted:#5b6673; --line:#e3e6ea; --card:#ffffff; --bg:#f4f6f8; --ok:#1d8a5a;
        --warn:#c77700; --accent:#1f5fa8; }
* { box-sizing: border-box; }
body { margin:0; background:var(--bg); color:var(--ink); line-height:1.5;
       font:15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; }
.wrap { max-width:1180px; margin:0 auto; padding:0 24px; }
header { color:#fff; padding:22px 0 0; }
header.ok { background:linear-gradient(120deg,#15603f,#1d8a5a); }
header.warn { background:linear-gradient(120deg,#8a4f00,#c77700); }
header .wrap { display:flex; gap:22px; align-items:center; }
header h1 { margin:0; font-size:24px; font-weight:650; letter-spacing:.2px; }
header .sub { margin:4px 0 0; font-size:16px; opacity:.95; font-variant-numeric:tabular-nums; }
header .meta { margin:2px 0 0; font-size:13px; opacity:.8; }
.verdict { font-size:22px; font-weight:750; padding:12px 20px; border-radius:12px; white-space:nowrap;
           background:rgba(255,255,255,.16); border:2px solid rgba(255,255,255,.55); }
nav { display:flex; flex-wrap:wrap; gap:4px; padding:14px 24px 10px !important; }
nav a { color:#fff; text-decoration:none; font-size:13px; padding:3px 10px; border-radius:14px;
        background:rgba(255,255,255,.14); }
nav a:hover { background:rgba(255,255,255,.3); }
main.wrap { padding:24px 24px 60px; }
section { background:var(--card); border:1px solid var(--line); border-radius:12px; padding:18px 22px;
          margin:0 0 20px; box-shadow:0 1px 2px rgba(20,30,40,.04); }
section > h2 { margin:0 0 12px; font-size:19px; font-weight:650; }
h3 { font-size:15px; margin:18px 0 6px; color:var(--accent); }
.warnings { background:#fff7e8; border:1px solid #f0c776; border-left:6px solid var(--warn);
            border-radius:10px; padding:10px 20px; margin:0 0 20px; }
.warnings h2 { margin:4px 0; font-size:17px; color:#8a4f00; }
.warnings li { margin:3px 0; }
table { border-collapse:collapse; width:100%; font-size:14px; margin:4px 0 8px;
        font-variant-numeric:tabular-nums; }
th, td { text-align:left; padding:5px 10px; border-bottom:1px solid var(--line); vertical-align:top; }
th { color:var(--muted); font-weight:600; background:#fafbfc; }
table.kv td:first-child { color:var(--muted); width:230px; white-space:nowrap; }
figure { margin:0; }
figure img { width:100%; height:auto; border:1px solid var(--line); border-radius:8px; }
figcaption { color:var(--muted); font-size:13.5px; margin-top:6px; }
.note { color:var(--muted); font-style:italic; margin:0; }
pre { background:#0f1720; color:#e6edf3; padding:12px 14px; border-radius:8px; overflow-x:auto;
      font:12.5px/1.45 ui-monospace, "SFMono-Regular", Menlo, Consolas, "DejaVu Sans Mono", monospace;
      margin:0; white-space:pre-wrap; overflow-wrap:anywhere; }
.tiles { display:grid; grid-template-columns:repeat(auto-fit, minmax(135px, 1fr)); gap:12px; margin:0 0 8px; }
.tile { border:1px solid var(--line); border-radius:10px; padding:10px 14px; background:#fafbfc; }
.tile .label { color:var(--muted); font-size:12.5px; text-transform:uppercase; letter-spacing:.4px; }
.tile .value { font-size:19px; font-weight:650; font-variant-numeric:tabular-nums; margin-top:2px; }
.tile .extra { color:var(--muted); font-size:12.5px; font-variant-numeric:tabular-nums; }
details pre { max-height:420px; }
details summary { cursor:pointer; color:var(--accent); margin-top:12px; }
.export { margin:0 0 14px; }
.export-head { display:flex; justify-content:space-between; align-items:center; margin:0 0 4px;
               font-weight:600; font-size:14px; }
button.copy { font:inherit; font-size:12px; padding:2px 12px; border-radius:6px; cursor:pointer;
              border:1px solid var(--line); background:#fff; color:var(--accent); }
button.copy:hover { background:#eef3fa; }
@media print { header, section { box-shadow:none; } nav, button.copy { display:none; } }
"""

SCRIPT = """
document.querySelectorAll('button.copy').forEach(function (b) {
  b.addEventListener('click', function () {
    var text = b.parentElement.nextElementSibling.textContent;
    var done = function () { b.textContent = 'copied'; setTimeout(function () { b.textContent = 'copy'; }, 1200); };
    if (navigator.clipboard) { navigator.clipboard.writeText(text).then(done); }
    else { var r = document.createRange(); r.selectNodeContents(b.parentElement.nextElementSibling);
           var s = window.getSelection(); s.removeAllRanges(); s.addRange(r); document.execCommand('copy'); done(); }
  });
});
"""


def section(key: str, title: str, body: str) -> str:
    return f'<section id="{html.escape(key)}"><h2>{html.escape(title)}</h2>{body}</section>'


def kv_table(rows: list[tuple[str, str]]) -> str:
    cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f'<table class="kv">{cells}</table>'


def tiles(items: list[tuple[str, str, str]]) -> str:
    """Big-number tiles: (label, value, small print)."""
    cells = "".join(
        f'<div class="tile"><div class="label">{html.escape(a)}</div><div class="value">{html.escape(b)}</div>'
        f'<div class="extra">{html.escape(c)}</div></div>'
        for a, b, c in items
    )
    return f'<div class="tiles">{cells}</div>'


def table(head: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


@dataclass
class _Figure:
    key: str
    title: str
    caption: str
    png: bytes | None = None
    note: str | None = None


def _render(key: str, title: str, caption: str, build: Any) -> _Figure:
    """Run ``build() -> Figure | str`` (a string explains why there is no figure); never lets plotting sink the
    report: an exception becomes a note (and a log entry with the traceback)."""
    try:
        fig = build()
    except Exception as exc:  # a broken figure must not lose the rest of the report
        log.exception("report figure %r failed", key)
        return _Figure(key, title, caption, note=f"figure not drawn: {type(exc).__name__}: {exc}")
    if isinstance(fig, str):
        return _Figure(key, title, caption, note=fig)
    png = figs.png_bytes(fig)
    fig.clear()
    return _Figure(key, title, caption, png=png)


# --- data for the figures -----------------------------------------------------------------------------------------


def _screw_signals(cal: Calibration) -> tuple[ScrewSignal, ScrewSignal, str] | str:
    est = cal.offset_estimate
    if est is not None:
        return est.hand_signal, est.eye_signal, est.resampled.translation
    if cal.hand is None or cal.eye is None:
        return "the calibration result carries neither the offset estimate nor the input streams"
    origin = int(min(cal.hand.t_ns[0], cal.eye.t_ns[0]))
    span = default_span_s(cal.hand, cal.eye)
    return screw_invariants(cal.hand, origin, span), screw_invariants(cal.eye, origin, span), "klein"


def _sync_figure(cal: Calibration) -> Figure | str:
    sig = _screw_signals(cal)
    if isinstance(sig, str):
        return sig
    hand, eye, translation = sig
    return figs.screw_signal_figure(hand, eye, cal.time_offset_s, translation)


def _correlation_figure(cal: Calibration) -> Figure | str:
    est = cal.offset_estimate
    if est is None:
        return (
            f"the time offset was given ({cal.time_offset_s * 1e3:+.3f} ms) and kept fixed, "
            "so no correlation was computed"
        )
    sigma = cal.uncertainty.time_offset_s if cal.uncertainty is not None else None
    return figs.correlation_figure(est, cal.time_offset_s, sigma)


def _recovery_figure(cal: Calibration) -> Figure | str:
    rec = cal.recovered
    if rec is None:
        return f"the {cal.method!r} method does not recover the slower stream (it pairs samples directly)"
    if cal.hand is None or cal.eye is None:
        return "the calibration result does not carry the input streams"
    # the recovery ran on the offset known before refinement
    offset = cal.offset_estimate.offset_s if cal.offset_estimate is not None else cal.time_offset_s
    origin = int(cal.hand.t_ns[0])
    slow_name = "hand" if cal.hand.rate_hz < cal.eye.rate_hz * 0.99 else "eye"  # as calib.pipeline decides
    slow = cal.eye.shifted(int(round(offset * NS_PER_S))) if slow_name == "eye" else cal.hand
    slow_t = slow.t_s(origin)
    t_valid = rec.t_s[rec.valid]
    if len(t_valid) < 4:
        return "fewer than 4 recovered poses"
    centre = float(np.median(t_valid))
    lo, hi = centre - RECOVERY_SEGMENT_S / 2, centre + RECOVERY_SEGMENT_S / 2
    sel = rec.valid & (rec.t_s >= lo) & (rec.t_s <= hi)
    lin = interpolate_linear(slow_t, slow.poses, rec.t_s[sel])
    in_seg = (slow_t >= lo) & (slow_t <= hi)
    label = "screw-constrained (CHESS)" if rec.method == "screw" else "linear (method chess-linear)"
    return figs.recovery_figure(
        rec.t_s[sel], rec.poses[sel], lin.poses, slow_t[in_seg], slow.poses[in_seg], slow_name, label
    )


def _residuals_figure(cal: Calibration, reprojection: ReprojectionValidation | None) -> Figure | str:
    q = cal.quality
    if len(q.residual_t_s) == 0:
        return "no residuals"
    outliers = None
    if cal.refinement is not None and len(cal.refinement.inliers) == len(q.residual_t_s):
        outliers = ~cal.refinement.inliers
    return figs.residuals_figure(
        q.residual_t_s,
        np.rad2deg(q.rotation_residual_rad),
        q.translation_residual_m * 1e3,
        outliers=outliers,
        reprojection=reprojection,
    )


def _cross_validation_figure(cal: Calibration) -> Figure | str:
    cv = cal.quality.cross_validation
    if cv is None or len(cv.folds) < 2 or cal.uncertainty is None:
        return "no cross-validation (method without refinement, or too few samples for the folds)"
    u = cal.uncertainty
    folds = cv.folds
    t = np.array([0.5 * (f.t_start_s + f.t_stop_s) for f in folds])
    return figs.cross_validation_figure(
        t,
        np.array([(f.time_offset_s - cal.time_offset_s) * 1e3 for f in folds]),
        np.array([f.sigma_offset_s * 1e3 for f in folds]),
        np.array([f.translation_delta_m * 1e3 for f in folds]),
        np.array([f.sigma_translation_m * 1e3 for f in folds]),
        np.rad2deg(np.array([f.rotation_delta_rad for f in folds])),
        np.rad2deg(np.array([f.sigma_rotation_rad for f in folds])),
        (u.time_offset_s * 1e3, u.translation_m * 1e3, np.rad2deg(u.rotation_rad)),
    )


def rotation_axes(cal: Calibration, span_s: float = 0.5, max_points: int = 4000) -> tuple[FloatArray, FloatArray]:
    """Unit rotation axes (hand frame) and angular speeds (deg/s) of the hand's relative motions over ``span_s``.

    Motions rotating less than 0.5 deg are left out (their axis is noise). At most ``max_points``, evenly spaced.
    """
    if cal.hand is None:
        return np.zeros((0, 3)), np.zeros(0)
    hand = cal.hand
    k = max(1, int(round(span_s * hand.rate_hz)))
    if len(hand) <= k:
        return np.zeros((0, 3)), np.zeros(0)
    starts = np.unique(np.linspace(0, len(hand) - k - 1, min(max_points, len(hand) - k)).astype(np.int64))
    rel = se3.relative(hand.poses[starts], hand.poses[starts + k])
    rv = se3.rotvec_from_matrix(rel[:, :3, :3])
    angle = np.linalg.norm(rv, axis=1)
    keep = angle > np.deg2rad(0.5)
    span = (hand.t_ns[starts + k] - hand.t_ns[starts]).astype(np.float64) / NS_PER_S
    return rv[keep] / angle[keep, None], np.rad2deg(angle[keep]) / span[keep]


def _coverage_figure(cal: Calibration) -> Figure | str:
    axes, speed = rotation_axes(cal)
    if len(axes) == 0:
        return "the hand stream is not available or never rotates more than 0.5 deg in 0.5 s"
    name = cal.hand.name if cal.hand is not None else "hand"
    return figs.coverage_figure(axes, speed, cal.quality.rotation_axis_spread_deg, f"hand ({name})")


# --- numbers ------------------------------------------------------------------------------------------------------


def _vec(values: Any, digits: int) -> str:
    return "[" + ", ".join(f"{float(v):.{digits}f}" for v in values) + "]"


def _fmt_stats(stats: Mapping[str, float], unit: str, digits: int) -> str:
    return " / ".join(f"{stats[k]:.{digits}f}" for k in ("median", "rms", "p95")) + f" {unit}"


def _truth_dict(truth: Any) -> dict[str, Any] | None:
    if truth is None:
        return None
    if dataclasses.is_dataclass(truth) and not isinstance(truth, type):
        return dataclasses.asdict(truth)
    return dict(truth)


def _checks(
    cal: Calibration,
    detections: Mapping[str, Any] | None,
    intrinsics: Mapping[str, Any] | None,
    reprojection: ReprojectionValidation | None,
) -> list[str]:
    """The calibration's warnings plus the report's own threshold checks."""
    out = list(cal.quality.warnings) + cal.quality.problems()
    est = cal.offset_estimate
    if est is not None and est.peak < MIN_PEAK:
        out.append(f"the time-offset correlation peak is only {est.peak:.2f} (want >= {MIN_PEAK}): check the offset")
    if est is not None and est.ambiguity > MAX_AMBIGUITY:
        out.append(
            f"a second correlation peak at {est.secondary_lag_s * 1e3:+.1f} ms reaches {est.ambiguity:.2f} of the "
            f"main one (want <= {MAX_AMBIGUITY}): the motion is repetitive"
        )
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


def _tiles(
    cal: Calibration,
    prediction: PredictionValidation | None,
    reprojection: ReprojectionValidation | None,
    truth: Mapping[str, Any] | None,
) -> list[tuple[str, str, str]]:
    x, u = cal.hand_T_eye, cal.uncertainty
    out = [(
        "translation",
        f"{np.linalg.norm(x[:3, 3]) * 1e3:.2f} mm",
        "± " + _vec(u.translation_m * 1e3, 3) + " mm" if u is not None else _vec(x[:3, 3] * 1e3, 2),
    ), (
        "rotation",
        f"{np.rad2deg(se3.rotation_angle(x[:3, :3])):.3f} deg",
        "± " + _vec(np.rad2deg(u.rotation_rad), 3) + " deg" if u is not None else "",
    )]  # fmt: skip
    sigma = u.time_offset_s if u is not None else (cal.offset_estimate.sigma_s if cal.offset_estimate else None)
    out.append(("time offset", f"{cal.time_offset_s * 1e3:+.2f} ms",
                f"± {sigma * 1e3:.3f} ms" if sigma else "given"))  # fmt: skip
    s = cal.quality.summary()
    out.append(("residual (median)", f"{s['residual_translation_mm']['median']:.2f} mm",
                f"{s['residual_rotation_deg']['median']:.3f} deg, {s['residual_samples']} samples"))  # fmt: skip
    if prediction is not None:
        mid = prediction.summary()[len(prediction.horizons) // 2]
        out.append((f"eq. 18 at {mid['horizon_s']:g} s", f"{mid['translation_mm']['median']:.2f} mm",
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


def _result_rows(cal: Calibration) -> list[tuple[str, str]]:
    x = cal.hand_T_eye
    u = cal.uncertainty
    rows: list[tuple[str, str]] = []
    t_line = _vec(x[:3, 3] * 1e3, 3) + " mm"
    if u is not None:
        t_line += "  ± " + _vec(u.translation_m * 1e3, 3)
    names = frames(cal.setup)
    rows.append((f"translation ({names.x_parent} frame)", t_line + f"   |t| = {np.linalg.norm(x[:3, 3]) * 1e3:.3f} mm"))
    rot = Rotation.from_matrix(x[:3, :3])
    rv = rot.as_rotvec(degrees=True)
    angle = float(np.linalg.norm(rv))
    axis = rv / angle if angle > 0 else np.array([0.0, 0.0, 1.0])
    r_line = f"{angle:.4f} deg about {_vec(axis, 5)}"
    if u is not None:
        r_line += "  ± " + _vec(np.rad2deg(u.rotation_rad), 4) + " deg"
    rows.append(("rotation", r_line))
    rows.append(("quaternion [x y z w]", _vec(rot.as_quat(canonical=True), 8)))
    rows.append(("URDF rpy (fixed-axis)", _vec(np.rad2deg(rpy_from_matrix(x[:3, :3])), 4) + " deg"))
    if cal.setup != EYE_IN_HAND:  # eye-to-hand: Y is the board on the flange, a result of its own
        y = cal.base_T_target
        rows.append((f"{names.y_name} ({names.y_meaning})", _vec(y[:3, 3] * 1e3, 3) + " mm, rotation vector "
                     + _vec(np.rad2deg(se3.rotvec_from_matrix(y[:3, :3])), 4) + " deg"))  # fmt: skip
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
            f"{est.offset_s * 1e3:+.3f} ms ± {est.sigma_s * 1e3:.3f} ms, peak {est.peak:.3f}, "
            f"ambiguity {est.ambiguity:.2f}, overlap {est.overlap_s:.1f} s",
        ))  # fmt: skip
    if cal.clock_drift or cal.drift_ref_ns is not None:
        sd = f" ± {u.clock_drift * 1e6:.2f}" if u is not None else ""
        rows.append(("clock drift", f"{cal.clock_drift * 1e6:+.3f}{sd} ppm (eye clock relative to the hand clock)"))
    summary = cal.quality.summary()
    rows.append((
        "residuals (median / rms / p95)",
        _fmt_stats(summary["residual_rotation_deg"], "deg", 4) + ";  "
        + _fmt_stats(summary["residual_translation_mm"], "mm", 3)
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
            f"{u.white_time_offset_s * 1e3:.3f} ms, {_vec(u.white_translation_m * 1e3, 3)} mm, "
            f"{_vec(np.rad2deg(u.white_rotation_rad), 4)} deg",
        ))  # fmt: skip
    cv = cal.quality.cross_validation
    if cv is not None and len(cv.folds) >= 2:
        held = np.median([f.heldout_rotation_rms_deg for f in cv.folds])
        held_t = np.median([f.heldout_translation_rms_mm for f in cv.folds])
        rows.append((
            "cross-validation",
            f"{len(cv.folds)} time folds; fold-implied sigma {cv.fold_sigma_offset_s * 1e3:.3f} ms, "
            f"{_vec(cv.fold_sigma_translation_m * 1e3, 3)} mm, {_vec(np.rad2deg(cv.fold_sigma_rotation_rad), 4)} deg;"
            f" fold differences in their sigmas (rms) "
            + ", ".join(f"{k} {v:.2f}" for k, v in cv.fold_z_rms.items())
            + f"; held-out residual rms {held:.4f} deg / {held_t:.3f} mm",
        ))  # fmt: skip
    if cal.quality.elapsed_s:
        rows.append(("compute time", ", ".join(f"{k} {v:.2f} s" for k, v in cal.quality.elapsed_s.items())))
    return rows


def _inputs_rows(cal: Calibration) -> list[tuple[str, str]]:
    rows = []
    for role, s in (("hand", cal.hand), ("eye", cal.eye)):
        if s is not None:
            notes = "; ".join(s.notes)
            rows.append((role, f"{s.name}: {len(s)} poses, {s.rate_hz:.2f} Hz, {s.duration_s:.1f} s"
                         + (f" — {notes}" if notes else "")))  # fmt: skip
    return rows


def _truth_rows(cal: Calibration, truth: Mapping[str, Any]) -> list[tuple[str, str]]:
    rows = []
    u = cal.uncertainty
    if truth.get("hand_T_eye") is not None:
        x_true = np.asarray(truth["hand_T_eye"], dtype=np.float64)
        rot_err = float(np.rad2deg(se3.rotation_error_rad(x_true, cal.hand_T_eye)))
        d = (cal.hand_T_eye[:3, 3] - x_true[:3, 3]) * 1e3
        line = f"{np.linalg.norm(d):.3f} mm, per axis {_vec(d, 3)} mm"
        if u is not None and np.all(u.translation_m > 0):
            line += f" = {_vec(d / (u.translation_m * 1e3), 1)} σ"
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


def _detection_html(detections: Mapping[str, Any]) -> str:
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


def _intrinsics_rows(intr: Mapping[str, Any]) -> list[tuple[str, str]]:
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
        rows.append(("distortion", _vec(np.ravel(intr["D"]), 5)))
    rows += [(str(k), str(v)) for k, v in intr.items() if k not in ("rms", "K", "D")]
    return rows


def _prediction_html(pred: PredictionValidation) -> str:
    body = []
    for s in pred.summary():
        body.append([
            f"{s['horizon_s']:g} s",
            str(s["pairs"]),
            _fmt_stats(s["rotation_deg"], "deg", 4),
            _fmt_stats(s["translation_mm"], "mm", 3),
            f"{s['motion_rotation_deg_median']:.2f} deg / {s['motion_translation_mm_median']:.1f} mm",
        ])  # fmt: skip
    return table(["horizon", "pairs", "rotation (median / rms / p95)", "translation (median / rms / p95)",
                  "median camera motion"], body)  # fmt: skip


# --- the page -----------------------------------------------------------------------------------------------------


def write_report(
    folder: Path | str,
    cal: Calibration,
    *,
    detections: Mapping[str, Any] | None = None,
    intrinsics: Mapping[str, Any] | None = None,
    prediction: PredictionValidation | None = None,
    reprojection: ReprojectionValidation | None = None,
    truth: Mapping[str, Any] | None = None,
    exports: Mapping[str, str] | None = None,
    title: str = "Hand-eye calibration report",
) -> Path:
    """Write ``folder/index.html`` (self-contained) and every figure as ``folder/fig_<section>.png``.

    Parameters
    ----------
    cal : the calibration result (any method; sections without data say why).
    detections : board detection statistics: ``frames_total``, ``frames_ok``, ``reasons`` (reason -> count of
        rejected frames), ``throughput_fps``; other keys are listed as they are.
    intrinsics : ``K`` (3, 3), ``D``, ``rms`` (px) of the camera calibration.
    prediction : eq. (18) validation (:func:`calib.validation.predict_from_streams`).
    reprojection : reprojection through the chain (:func:`calib.validation.reprojection_through_chain`); with
        ``t_s`` set it is also drawn over time.
    truth : ground truth of a simulated run: ``hand_T_eye``, ``time_offset_s`` (optionally ``clock_drift``);
        a :class:`calib.simulation.GroundTruth` works too.
    exports : export name -> text (:func:`station.report.exports.export_texts`); default: computed from ``cal`` with
        the frames ``tool0`` -> ``camera_optical_frame``.

    Returns
    -------
    Path of ``index.html``.
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    truth_d = _truth_dict(truth)
    export_map = dict(exports) if exports is not None else export_texts(cal.hand_T_eye, setup=cal.setup)
    warnings = _checks(cal, detections, intrinsics, reprojection)

    figures = [
        _render("sync", "Synchronisation of the screw signals",
                "Angular speed θ/Δt and the translational screw invariant of both streams (paper Figs. 3 and 11). "
                "Left: at their own time stamps; right: the eye shifted by the estimated offset. After "
                "synchronisation both curves should lie on top of each other.",
                lambda: _sync_figure(cal)),
        _render("correlation", "Time-offset correlation",
                "Normalised cross-correlation of the complex screw signals against the lag. The vertical line is "
                "the offset, the band its one-sigma; the right panel shows the whole search range (a second peak of "
                "similar height would make the offset ambiguous).",
                lambda: _correlation_figure(cal)),
        _render("recovery", "Recovered versus linearly interpolated poses",
                f"A {RECOVERY_SEGMENT_S:g} s segment of the slower stream at the faster stream's instants "
                "(paper Fig. 12): screw-constrained recovery (solid) and SLERP/linear interpolation (dashed) "
                "between the measured samples (circles); bottom: their difference.",
                lambda: _recovery_figure(cal)),
        _render("residuals", "Residuals over time",
                "Measured slow-stream pose against the pose predicted by the calibration, per sample. Spikes "
                "point at bad detections or dropped frames; a slow trend at clock drift.",
                lambda: _residuals_figure(cal, reprojection)),
        _render("prediction", "Camera-pose prediction (eq. 18)",
                "Each camera pose predicted from an earlier one and the hand motion in between, "
                "E(t') = E(t) inv(X) B X, for several horizons. Errors that grow with the horizon point at X or "
                "the offset; a flat floor is the camera's own pose noise.",
                (lambda: figs.prediction_figure(prediction)) if prediction is not None
                else (lambda: "not computed (pass prediction=predict_from_streams(...))")),
        _render("cross_validation", "Cross-validation over time folds",
                "Each contiguous time fold calibrated alone: its estimate minus the full result, with its own "
                "one-sigma error bar (HAC). The band is the full result's one-sigma. Honest sigmas: the fold "
                "estimates scatter about zero by about their error bars; a fold far out marks a stretch of the "
                "recording that disagrees with the rest.",
                lambda: _cross_validation_figure(cal)),
        _render("coverage", "Motion coverage",
                "Rotation axes of the hand's relative motions over 0.5 s on both hemispheres (equal-area "
                "projection, hand frame). Axes bunched in one spot leave part of X unobservable; spread them by "
                "rotating about different axes.",
                lambda: _coverage_figure(cal)),
    ]  # fmt: skip
    for f in figures:
        if f.png is not None:
            (out / f"fig_{f.key}.png").write_bytes(f.png)

    page = _page(cal, title, warnings, figures, detections, intrinsics, prediction, reprojection, truth_d,
                 export_map)  # fmt: skip
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    log.info("calibration report written to %s (%d figures)", index, sum(f.png is not None for f in figures))
    return index


def _figure_html(f: _Figure) -> str:
    if f.png is None:
        body = f'<p class="note">{html.escape(f.note or "no data")}</p>'
    else:
        data = base64.b64encode(f.png).decode("ascii")
        body = (
            f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(f.title)}" '
            f'data-file="fig_{f.key}.png"><figcaption>{html.escape(f.caption)}</figcaption></figure>'
        )
    return section(f.key, f.title, body)


def _page(
    cal: Calibration,
    title: str,
    warnings: list[str],
    figures: list[_Figure],
    detections: Mapping[str, Any] | None,
    intrinsics: Mapping[str, Any] | None,
    prediction: PredictionValidation | None,
    reprojection: ReprojectionValidation | None,
    truth: Mapping[str, Any] | None,
    exports: Mapping[str, str],
) -> str:
    ok = not warnings
    verdict = "OK" if ok else f"{len(warnings)} warning{'s' if len(warnings) > 1 else ''}"
    x_mm = cal.hand_T_eye[:3, 3] * 1e3
    headline = (
        f"X translation {_vec(x_mm, 2)} mm · rotation "
        f"{np.rad2deg(se3.rotation_angle(cal.hand_T_eye[:3, :3])):.2f} deg · offset {cal.time_offset_s * 1e3:+.2f} ms"
    )
    stamp = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    nav = "".join(f'<a href="#{s}">{s}</a>' for s in SECTIONS)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>",
        f'<header class="{"ok" if ok else "warn"}"><div class="wrap">',
        f'<div class="verdict">{html.escape(verdict)}</div>',
        f"<div><h1>{html.escape(title)}</h1>",
        f'<p class="sub">{html.escape(headline)}</p>',
        f'<p class="meta">method <b>{html.escape(cal.method)}</b> · generated {html.escape(stamp)}</p></div>',
        f"</div><nav class='wrap'>{nav}</nav></header>",
        '<main class="wrap">',
    ]
    if warnings:
        items = "".join(f"<li>{html.escape(w)}</li>" for w in warnings)
        parts.append(f'<div class="warnings"><h2>Warnings</h2><ul>{items}</ul></div>')
    result = [
        tiles(_tiles(cal, prediction, reprojection, truth)),
        f"<h3>{frames(cal.setup).x_name} — {html.escape(frames(cal.setup).x_meaning)}</h3>",
        kv_table(_result_rows(cal)),
    ]
    if truth:
        result += ["<h3>Errors against the ground truth (simulation)</h3>", kv_table(_truth_rows(cal, truth))]
    if reprojection is not None:
        s = reprojection.summary()
        result += ["<h3>Reprojection through the chain</h3>", kv_table([
            ("overall RMS", f"{s['overall_rms_px']:.3f} px over {s['points']} corners in {s['frames']} frames"),
            ("per frame (median / rms / p95)", _fmt_stats(s["frame_rms_px"], "px", 3)),
        ])]  # fmt: skip
    if prediction is not None:
        result += ["<h3>Camera-pose prediction (eq. 18)</h3>", _prediction_html(prediction)]
    inputs = _inputs_rows(cal)
    if inputs:
        result += ["<h3>Input streams</h3>", kv_table(inputs)]
    if detections:
        result += ["<h3>Board detection</h3>", _detection_html(detections)]
    if intrinsics:
        result += ["<h3>Camera intrinsics</h3>", kv_table(_intrinsics_rows(intrinsics))]
    doc = json.dumps(cal.to_dict(), indent=2, default=float)
    result.append(f"<details><summary>calibration as JSON</summary><pre>{html.escape(doc)}</pre></details>")
    parts.append(section("result", "Result", "".join(result)))
    parts += [_figure_html(f) for f in figures]
    blocks = []
    for key, text in exports.items():
        name = EXPORT_TITLES.get(key, key)
        blocks.append(
            f'<div class="export"><div class="export-head"><span>{html.escape(name)}</span>'
            f'<button type="button" class="copy">copy</button></div><pre>{html.escape(text)}</pre></div>'
        )
    parts.append(section("exports", "Exports — paste into your stack", "".join(blocks)))
    parts += ["</main>", f"<script>{SCRIPT}</script>", "</body></html>"]
    return "\n".join(parts)
