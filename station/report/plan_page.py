"""The HTML page of a motion plan (``station plan``): predicted sigmas, binding limits, figures and exports.

The same building blocks and style as the calibration report (:mod:`station.report.blocks`, ``report.css``):
the flange path, the rotation-axis coverage, the predicted sigmas against the scripted orbit's, and the board's
margin inside the image (with the blur and the standoff) over time.
"""

from __future__ import annotations

import html
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # matplotlib (through the figures and blocks) is imported only when the page is drawn
    from matplotlib.figure import Figure

    from calib.motion.information import PredictedSigmas
    from calib.motion.planner import PlanOutcome

log = logging.getLogger(__name__)

#: the files :func:`write_plan_report` writes into its folder
PLAN_PAGE_FILES = ("index.html",)


def _path_figure(outcome: PlanOutcome) -> Figure:
    from station.report import figures as figs

    plan = outcome.plan
    step = max(1, len(plan) // 3000)
    t = plan.t_s[::step]
    pos = (plan.base_T_flanges[::step, :3, 3] - plan.base_T_flanges[0, :3, 3]) * 1e3
    fig = figs.new_figure(11.0, 4.2)
    axs = figs._styled(fig, 1, 2, width_ratios=[1.6, 1])[0]
    for k, name in enumerate("xyz"):
        axs[0].plot(t, pos[:, k], color=figs.XYZ[k], lw=1.2, label=f"{name}")
    for a, b in plan.stops:
        axs[0].axvspan(a, b, color=figs.GRID, alpha=0.8, lw=0)
    axs[0].set_xlabel("time (s)")
    axs[0].set_ylabel("flange position from the start (mm, base frame)")
    axs[0].legend(loc="upper right", fontsize=8)
    axs[1].plot(pos[:, 0], pos[:, 1], color=figs.HAND, lw=1.0)
    axs[1].plot([0], [0], "o", color=figs.ACCENT)
    axs[1].set_aspect("equal", adjustable="datalim")
    axs[1].set_xlabel("x (mm)")
    axs[1].set_ylabel("y (mm)")
    axs[1].set_title("seen from above (start: dot)", fontsize=9.5)
    fig.suptitle(f"Flange path ({plan.kind}, {plan.duration_s:.0f} s)", fontweight="bold", fontsize=11)
    return fig


def _margin_figure(outcome: PlanOutcome, limits: Mapping[str, Any]) -> Figure:
    from station.report import figures as figs

    tl = outcome.timeline
    t = np.asarray(tl["t_s"])
    fig = figs.new_figure(11.0, 5.2)
    axs = figs._styled(fig, 3, 1, sharex=True)[:, 0]
    axs[0].plot(t, tl["view_margin_px"], color=figs.HAND, lw=1.2)
    axs[0].axhline(float(limits["view_margin_px"]), color=figs.EYE, lw=1.0, ls="--")
    axs[0].set_ylabel("board inside\nimage (px)")
    axs[1].plot(t, tl["blur_px"], color=figs.RECOVERED, lw=1.2)
    axs[1].axhline(float(limits["blur_limit_px"]), color=figs.EYE, lw=1.0, ls="--")
    axs[1].set_ylabel("blur in one\nexposure (px)")
    axs[2].plot(t, tl["standoff_m"], color=figs.ACCENT, lw=1.2)
    for key in ("min_standoff_m", "max_standoff_m"):
        axs[2].axhline(float(limits[key]), color=figs.EYE, lw=1.0, ls="--")
    axs[2].set_ylabel("standoff (m)")
    axs[2].set_xlabel("time (s)")
    for a, b in outcome.plan.stops:
        for ax in axs:
            ax.axvspan(a, b, color=figs.GRID, alpha=0.8, lw=0)
    fig.suptitle("Board in view: margins over time (dashed: the limits)", fontweight="bold", fontsize=11)
    return fig


def _coverage(outcome: PlanOutcome) -> Figure | str:
    from calib.handeye import axis_spread_deg
    from station.report import figures as figs

    axes = outcome.rotation_axes
    if len(axes) < 3:
        return "the plan barely turns: no rotation axes to show"
    return figs.coverage_figure(axes, np.full(len(axes), 1.0), axis_spread_deg(axes), "flange (body)")


def _sigma_rows(name: str, p: PredictedSigmas) -> list[str]:
    return [
        name,
        ", ".join(f"{s * 1e3:.4f}" for s in p.translation_m),
        ", ".join(f"{np.degrees(s):.5f}" for s in p.rotation_rad),
        "not estimated (still pairs)" if p.offset_s is None else f"{p.offset_s * 1e3:.4f}",
    ]


def write_plan_report(
    out: Path,
    outcome: PlanOutcome,
    *,
    source: str,
    compare: Sequence[tuple[str, PredictedSigmas]] = (),
    exports: Mapping[str, str] = (),  # type: ignore[assignment]
) -> Path:
    """Write ``out/index.html`` for ``outcome``; ``compare`` adds other motions' predicted sigmas (the orbit)."""
    from station.report.blocks import asset, figure_html, kv_table, render, section, table, tiles

    out.mkdir(parents=True, exist_ok=True)
    plan, pred = outcome.plan, outcome.predicted
    limits = plan.info["limits"]
    figures = [
        render("path", "Flange path", "Position of the flange from its start, base frame; grey: stops.",
               lambda: _path_figure(outcome)),
        render("coverage", "Rotation-axis coverage", "Body rotation axes of the flange where it turns.",
               lambda: _coverage(outcome)),
        render("margins", "Board in view", "Board margin inside the image, blur in one exposure and standoff.",
               lambda: _margin_figure(outcome, limits)),
    ]  # fmt: skip
    weakest = (
        f"{pred.translation_m[0] * 1e3:.4f} mm",
        f"{np.degrees(pred.rotation_rad[0]):.5f} deg",
        "—" if pred.offset_s is None else f"{pred.offset_s * 1e3:.4f} ms",
    )
    head = tiles([
        ("weakest translation σ", weakest[0], "X, predicted"),
        ("weakest rotation σ", weakest[1], "X, predicted"),
        ("offset σ", weakest[2], "predicted"),
        ("binding", ", ".join(outcome.binding[:2]) or "none", f"scale {outcome.scale:.2f}"),
    ])  # fmt: skip
    rows = [_sigma_rows("this plan", pred), *(_sigma_rows(n, p) for n, p in compare)]
    facts = kv_table([
        ("plan id", plan.plan_id),
        ("kind", f"{plan.kind}, {plan.duration_s:.1f} s at {plan.rate_hz:g} Hz, {len(plan.stops)} stops"),
        ("rough rig from", source),
        ("robot model", plan.robot_model or "none (no joint limits checked)"),
        ("binding limits", ", ".join(outcome.binding) or "none within 5 %"),
        ("planning time",
         f"{outcome.plan_time_s:.2f} s wall, {outcome.plan_cpu_s:.2f} s CPU ({outcome.iterations} iterations)"),
    ])  # fmt: skip
    margins = table(["limit", "worst normalised margin (>= 0 holds)"],
                    [[k, f"{v:+.3f}"] for k, v in sorted(outcome.margins.items(), key=lambda kv: kv[1])])  # fmt: skip
    blocks = "".join(
        f'<div class="export"><div class="export-head"><span>{html.escape(k)}</span>'
        f'<button type="button" class="copy">copy</button></div><pre>{html.escape(v[:4000])}'
        f"{'…' if len(v) > 4000 else ''}</pre></div>"
        for k, v in dict(exports).items()
    )
    doc = json.dumps(plan.info, indent=2, default=float)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>Motion plan {html.escape(plan.plan_id)}</title><style>{asset('report.css')}</style></head><body>",
        '<header class="ok"><div class="wrap"><div class="verdict">plan</div>',
        f"<div><h1>Motion plan {html.escape(plan.plan_id)}</h1>",
        f'<p class="sub">{html.escape(plan.kind)} · {plan.duration_s:.0f} s · binding: '
        f"{html.escape(', '.join(outcome.binding) or 'none')}</p></div></div></header>",
        '<main class="wrap">',
        section("result", "Predicted", head + "<h3>Predicted one-sigma (principal directions, weakest first)</h3>"
                + table(["motion", "X translation (mm)", "X rotation (deg)", "offset (ms)"], rows)
                + facts + "<h3>Limits</h3>" + margins
                + f"<details><summary>plan info as JSON</summary><pre>{html.escape(doc)}</pre></details>"),
        *(figure_html(f) for f in figures),
        section("exports", "Exports (first lines)", blocks),
        "</main>", f"<script>{asset('report.js')}</script>", "</body></html>",
    ]  # fmt: skip
    index = out / "index.html"
    index.write_text("".join(parts), encoding="utf-8")
    log.info("plan report written to %s", index)
    return index
