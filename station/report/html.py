"""The calibration report: one self-contained HTML page (inline PNG figures, no external assets) plus the PNGs.

Sections (ids in the page): ``result`` (verdict, X with its uncertainty, offset, residuals, inputs, detections,
intrinsics, ground-truth errors), ``sync`` (screw signals before and after synchronisation, paper Figs. 3/11),
``correlation`` (the correlation peak), ``recovery`` (recovered vs linear poses, Fig. 12), ``residuals``,
``prediction`` (eq. (18)), ``coverage`` (rotation axes) and ``exports`` (copyable ROS/URDF/UR/matrix texts).
The data behind each figure is prepared here from the result dataclasses; drawing is in
:mod:`station.report.figures`.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from calib import se3
from calib.result import Calibration
from calib.setups import frames
from calib.validation import PredictionValidation, ReprojectionValidation
from common.atomic import write_atomic
from station.report.blocks import RenderedFigure, asset, figure_html, kv_table, section, tiles
from station.report.charts import render_figures
from station.report.exports import export_texts
from station.report.tables import (
    checks,
    detection_html,
    fmt_stats,
    headline_tiles,
    inputs_rows,
    intrinsics_rows,
    prediction_html,
    result_rows,
    truth_dict,
    truth_rows,
    vec,
)

log = logging.getLogger(__name__)

#: glob patterns of the files :func:`write_report` writes into its folder
REPORT_FILES = ("index.html", "fig_*.png")


SECTIONS = ("result", "sync", "correlation", "recovery", "residuals", "prediction", "coverage", "exports")
EXPORT_TITLES = {
    "ros2": "ROS 2 static transform",
    "ros1": "ROS 1 static transform",
    "urdf": "URDF fixed joint",
    "ur_tcp": "UR TCP offset (teach pendant / set_tcp)",
    "matrix": "4x4 matrix (numpy.loadtxt)",
}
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
    processes: int | None = None,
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
    processes : the figures are drawn on up to this many processes (None: one per core; 1: in this process).

    Returns
    -------
    Path of ``index.html``.
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    truth_d = truth_dict(truth)
    export_map = dict(exports) if exports is not None else export_texts(cal.hand_T_eye, setup=cal.setup)
    warnings = checks(cal, detections, intrinsics, reprojection)

    n_proc = (os.cpu_count() or 1) if processes is None else processes
    figures = render_figures(cal, prediction, reprojection, processes=n_proc)
    for f in figures:
        if f.png is not None:
            write_atomic(out / f"fig_{f.key}.png", f.png)

    page = _page(cal, title, warnings, figures, detections, intrinsics, prediction, reprojection, truth_d,
                 export_map)  # fmt: skip
    index = out / "index.html"
    write_atomic(index, page)
    log.info("calibration report written to %s (%d figures)", index, sum(f.png is not None for f in figures))
    return index


def _page(
    cal: Calibration,
    title: str,
    warnings: list[str],
    figures: list[RenderedFigure],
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
        f"X translation {vec(x_mm, 2)} mm · rotation "
        f"{np.rad2deg(se3.rotation_angle(cal.hand_T_eye[:3, :3])):.2f} deg · offset {cal.time_offset_s * 1e3:+.2f} ms"
    )
    stamp = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    nav = "".join(f'<a href="#{s}">{s}</a>' for s in SECTIONS)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title><style>{asset('report.css')}</style></head><body>",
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
        tiles(headline_tiles(cal, prediction, reprojection, truth)),
        f"<h3>{frames(cal.setup).x_name} — {html.escape(frames(cal.setup).x_meaning)}</h3>",
        kv_table(result_rows(cal)),
    ]
    if truth:
        result += ["<h3>Errors against the ground truth (simulation)</h3>", kv_table(truth_rows(cal, truth))]
    if reprojection is not None:
        s = reprojection.summary()
        result += ["<h3>Reprojection through the chain</h3>", kv_table([
            ("overall RMS", f"{s['overall_rms_px']:.3f} px over {s['points']} corners in {s['frames']} frames"),
            ("per frame (median / rms / p95)", fmt_stats(s["frame_rms_px"], "px", 3)),
        ])]  # fmt: skip
    if prediction is not None:
        result += ["<h3>Camera-pose prediction, eq. (18)</h3>", prediction_html(prediction)]
    inputs = inputs_rows(cal)
    if inputs:
        result += ["<h3>Input streams</h3>", kv_table(inputs)]
    if detections:
        result += ["<h3>Board detection</h3>", detection_html(detections)]
    if intrinsics:
        result += ["<h3>Camera intrinsics</h3>", kv_table(intrinsics_rows(intrinsics))]
    doc = json.dumps(cal.to_dict(), indent=2, default=float)
    result.append(f"<details><summary>calibration as JSON</summary><pre>{html.escape(doc)}</pre></details>")
    parts.append(section("result", "Result", "".join(result)))
    parts += [figure_html(f) for f in figures]
    blocks = []
    for key, text in exports.items():
        name = EXPORT_TITLES.get(key, key)
        blocks.append(
            f'<div class="export"><div class="export-head"><span>{html.escape(name)}</span>'
            f'<button type="button" class="copy">copy</button></div><pre>{html.escape(text)}</pre></div>'
        )
    parts.append(section("exports", "Exports — paste into your stack", "".join(blocks)))
    parts += ["</main>", f"<script>{asset('report.js')}</script>", "</body></html>"]
    return "\n".join(parts)
