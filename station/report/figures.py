"""Figures of the calibration report (matplotlib, Agg, no pyplot state): each takes result data, returns a Figure.

The figures follow the paper where it has one: the screw signals before and after synchronisation (Figs. 3 and
11), the recovered versus linearly interpolated poses (Fig. 12); the others show the correlation peak, the
residuals over time, the eq. (18) prediction errors and the motion coverage. Nothing here computes a result.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")  # before anything draws; the report never opens a window

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from calib import se3
from calib.problems import MIN_AXIS_SPREAD_DEG

if TYPE_CHECKING:  # annotations only: calib.sync alone pulls in scipy.signal (seconds), which a plan page never needs
    from calib.screw import ScrewSignal
    from calib.sync import TimeOffsetEstimate
    from calib.validation import PredictionValidation, ReprojectionValidation

FloatArray = NDArray[np.float64]

HAND = "#1f5fa8"  # paper: theta_B (robot) blue
EYE = "#c8373a"  # paper: theta_A (camera) red
RECOVERED = "#1d8a5a"
LINEAR = "#3b7dd8"
MEASURED = "#222222"
ACCENT = "#e08a00"
GRID = "#e3e6ea"
XYZ = ("#c8373a", "#1d8a5a", "#1f5fa8")

STYLE: Any = {
    "font.family": "DejaVu Sans",
    "font.size": 9.5,
    "axes.titlesize": 10.5,
    "axes.titleweight": "bold",
    "axes.labelsize": 9.5,
    "axes.edgecolor": "#9aa3ad",
    "axes.linewidth": 0.8,
    "axes.grid": True,
    "grid.color": GRID,
    "grid.linewidth": 0.7,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.fontsize": 8.5,
    "legend.frameon": False,
    "xtick.color": "#444",
    "ytick.color": "#444",
    "figure.dpi": 100,
    "savefig.dpi": 110,
}


def _rc() -> AbstractContextManager[None]:
    """The report's matplotlib style for the block that builds or renders a figure."""
    return matplotlib.rc_context(STYLE)


def new_figure(width_in: float, height_in: float) -> Figure:
    """A figure with the report's style (``constrained`` layout), detached from pyplot."""
    with _rc():
        fig = Figure(figsize=(width_in, height_in), layout="constrained")
        FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure) -> bytes:
    """Render ``fig`` to PNG."""
    buf = io.BytesIO()
    with _rc():
        fig.savefig(buf, format="png", dpi=STYLE["savefig.dpi"], facecolor="white")
    return buf.getvalue()


def _styled(fig: Figure, rows: int, cols: int, **kw: Any) -> Any:
    with _rc():
        return fig.subplots(rows, cols, squeeze=False, **kw)


# --- (a) screw signals before and after synchronisation ------------------------------------------------------------


def _busiest_window(t: FloatArray, x: FloatArray, width_s: float) -> tuple[float, float]:
    """The ``width_s`` window of ``(t, x)`` where ``x`` varies most (its shape is easiest to match by eye)."""
    lo, hi = float(t[0]), float(t[-1])
    if hi - lo <= width_s:
        return lo, hi
    starts = np.linspace(lo, hi - width_s, 41)
    spread = []
    for s in starts:
        sel = (t >= s) & (t <= s + width_s)
        spread.append(float(np.std(x[sel])) if np.count_nonzero(sel) > 2 else 0.0)
    s = float(starts[int(np.argmax(spread))])
    return s, s + width_s


def screw_signal_figure(
    hand: ScrewSignal,
    eye: ScrewSignal,
    offset_s: float,
    translation: str = "klein",
    *,
    window_s: float | None = None,
) -> Figure:
    """Paper Figs. 3/11: angular speed and the translational invariant of both streams, raw vs synchronised.

    ``hand``/``eye`` share one time origin (on their own clocks); the eye is drawn at its stamps (left) and
    shifted by ``offset_s`` onto the hand clock (right). The top strip is the whole recording after
    synchronisation with the zoomed window shaded.
    """
    fig = new_figure(11.0, 7.2)
    with _rc():
        grid = fig.add_gridspec(3, 2, height_ratios=[0.8, 1.0, 1.0])
        overview = fig.add_subplot(grid[0, :])
        axes = [[fig.add_subplot(grid[r, c]) for c in range(2)] for r in (1, 2)]
    hv, ev = hand.valid, eye.valid
    th, te = hand.t_s[hv], eye.t_s[ev]
    unit, label = (
        (1e3, "d rate (mm/s)") if translation == "d" else (1e3, r"$\theta$ rate $\cdot$ d rate (mm rad/s$^2$)")
    )
    h_tr = hand.translation_rate(translation)[hv] * unit
    e_tr = eye.translation_rate(translation)[ev] * unit
    # a window where the shift is visible: about 30 offsets wide, between 0.6 s and 4 s
    width = window_s if window_s is not None else float(np.clip(30.0 * abs(offset_s), 0.6, 4.0))
    w0, w1 = _busiest_window(th, hand.theta_rate[hv], width)
    # the slower stream's samples as dots (its shape between samples is what the sync has to match)
    eye_marker = eye.rate_hz < 0.5 * hand.rate_hz
    hand_marker = hand.rate_hz < 0.5 * eye.rate_hz

    overview.plot(th, hand.theta_rate[hv], color=HAND, lw=0.8, label=f"hand ({hand.name}, {hand.rate_hz:.0f} Hz)")
    overview.plot(te + offset_s, eye.theta_rate[ev], color=EYE, lw=0.8, alpha=0.85,
                  label=f"eye ({eye.name}, {eye.rate_hz:.0f} Hz), shifted")  # fmt: skip
    overview.axvspan(w0, w1, color=ACCENT, alpha=0.12, lw=0)
    overview.set_title("Angular speed after synchronisation (shaded: zoomed below)", loc="left")
    overview.set_ylabel(r"$\theta$ rate (rad/s)")
    overview.set_xlim(min(th[0], te[0] + offset_s), max(th[-1], te[-1] + offset_s))
    overview.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=2)

    for col, shift in enumerate((0.0, offset_s)):
        for row, (h_y, e_y, ylabel) in enumerate(
            ((hand.theta_rate[hv], eye.theta_rate[ev], r"$\theta$ rate (rad/s)"), (h_tr, e_tr, label))
        ):
            ax = axes[row][col]
            sel_h = (th >= w0) & (th <= w1)
            sel_e = (te + shift >= w0) & (te + shift <= w1)
            ax.plot(th[sel_h], h_y[sel_h], color=HAND, lw=1.4, marker="o" if hand_marker else None, ms=3)
            ax.plot(te[sel_e] + shift, e_y[sel_e], color=EYE, lw=1.0, marker="o" if eye_marker else None, ms=3)
            ax.set_xlim(w0, w1)
            ax.set_ylabel(ylabel)
            if row == 0:
                ax.set_title("raw time stamps" if col == 0 else f"eye shifted by the offset ({offset_s * 1e3:+.2f} ms)")
            else:
                ax.set_xlabel("time on the hand clock (s)")
    return fig


# --- (b) correlation around its peak -----------------------------------------------------------------------------


def correlation_figure(
    est: TimeOffsetEstimate, final_offset_s: float | None = None, final_sigma_s: float | None = None
) -> Figure:
    """Left: the normalised cross-correlation close around its peak, the estimate, its one-sigma and the
    refined offset; right: the whole search range with the main and the highest secondary peak."""
    fig = new_figure(11.0, 4.0)
    ax, full = _styled(fig, 1, 2, width_ratios=[1.9, 1.0])[0]
    lags, rho = est.lags_s, est.correlation
    ok = np.isfinite(rho)
    sigma = est.sigma_s if np.isfinite(est.sigma_s) else 0.0
    shift = abs(final_offset_s - est.offset_s) if final_offset_s is not None else 0.0
    half = max(10.0 * sigma, 8.0 / est.grid_rate_hz, 2.5 * shift, 0.005)
    sel = ok & (np.abs(lags - est.offset_s) <= half)
    ms = 1e3
    ax.plot(lags[sel] * ms, rho[sel], color=HAND, lw=1.4, marker="o", ms=3, label="normalised correlation")
    ax.axvspan((est.offset_s - sigma) * ms, (est.offset_s + sigma) * ms, color=EYE, alpha=0.13, lw=0,
               label=f"±1σ = {sigma * ms:.3f} ms")  # fmt: skip
    ax.axvline(est.offset_s * ms, color=EYE, lw=1.6, label=f"cross-correlation {est.offset_s * ms:+.3f} ms")
    if final_offset_s is not None and shift > 1e-9:
        lab = f"refined {final_offset_s * ms:+.3f} ms"
        if final_sigma_s:
            lab += f" ± {final_sigma_s * ms:.3f}"
        ax.axvline(final_offset_s * ms, color=RECOVERED, lw=1.6, ls="--", label=lab)
    ax.set_xlabel("time offset (ms): an eye stamp t was taken at hand time t + offset")
    ax.set_ylabel("correlation coefficient")
    ax.set_title(f"Around the peak: {est.peak:.3f} (grid {est.grid_rate_hz:.0f} Hz, overlap {est.overlap_s:.1f} s)")
    ax.legend(loc="lower center", ncols=2)
    lo, hi = float(np.min(rho[sel])), float(np.max(rho[sel]))
    ax.set_ylim(lo - 0.9 * (hi - lo) - 1e-6, hi + 0.1 * (hi - lo) + 1e-6)  # room for the legend below

    full.plot(lags[ok], rho[ok], color=HAND, lw=1.0)
    full.axvline(est.offset_s, color=EYE, lw=1.0)
    full.plot([est.offset_s], [est.peak], "o", color=EYE, ms=5, label="main peak")
    if np.isfinite(est.secondary_lag_s):
        j = int(np.argmin(np.abs(lags - est.secondary_lag_s)))
        full.plot([lags[j]], [rho[j]], "v", color=ACCENT, ms=7,
                  label=f"2nd peak {lags[j]:+.2f} s ({est.ambiguity:.2f} of main)")  # fmt: skip
    full.set_title("whole search range")
    full.set_xlabel("time offset (s)")
    full.set_ylim(min(float(np.nanmin(rho)), 0.0) - 0.05, 1.25)
    full.legend(loc="upper left", ncols=1)
    return fig


# --- (c) recovered vs linear -------------------------------------------------------------------------------------


def recovery_figure(
    t_s: FloatArray,
    recovered: FloatArray,
    linear: FloatArray,
    slow_t_s: FloatArray,
    slow_poses: FloatArray,
    slow_name: str,
    recovered_label: str = "screw-constrained (CHESS)",
) -> Figure:
    """Paper Fig. 12: the slower stream's position and rotation on a short segment, recovered vs linear.

    ``t_s`` (Q,) instants with ``recovered``/``linear`` (Q, 4, 4) poses; ``slow_t_s``/``slow_poses`` the
    measured slow samples in the same segment. Rotations are drawn as rotation vectors relative to the first
    measured pose of the segment (deg); the bottom row is recovered minus linear.
    """
    fig = new_figure(11.0, 6.4)
    axes = _styled(fig, 2, 2, sharex=True)
    ref = slow_poses[0] if len(slow_poses) else recovered[0]
    ref_rot_t = ref[:3, :3].T

    def rot_deg(poses: FloatArray) -> FloatArray:
        if len(poses) == 0:
            return np.zeros((0, 3))
        return np.rad2deg(se3.rotvec_from_matrix(ref_rot_t @ poses[:, :3, :3]))

    pos_r, pos_l, pos_s = recovered[:, :3, 3] * 1e3, linear[:, :3, 3] * 1e3, slow_poses[:, :3, 3] * 1e3
    rot_r, rot_l, rot_s = rot_deg(recovered), rot_deg(linear), rot_deg(slow_poses)
    for i in range(3):
        c = XYZ[i]
        p0 = pos_s[0, i] if len(pos_s) else pos_r[0, i]
        axes[0, 0].plot(t_s, pos_r[:, i] - p0, color=c, lw=1.4)
        axes[0, 0].plot(t_s, pos_l[:, i] - p0, color=c, lw=1.0, ls="--")
        axes[0, 1].plot(t_s, rot_r[:, i], color=c, lw=1.4)
        axes[0, 1].plot(t_s, rot_l[:, i], color=c, lw=1.0, ls="--")
        if len(pos_s):
            axes[0, 0].plot(slow_t_s, pos_s[:, i] - p0, "o", color=c, ms=3.5, mfc="white")
            axes[0, 1].plot(slow_t_s, rot_s[:, i], "o", color=c, ms=3.5, mfc="white")
        axes[1, 0].plot(t_s, pos_r[:, i] - pos_l[:, i], color=c, lw=1.1)
        axes[1, 1].plot(t_s, rot_r[:, i] - rot_l[:, i], color=c, lw=1.1)
    axes[0, 0].set_title(f"{slow_name} position relative to the first sample (mm)")
    axes[0, 1].set_title(f"{slow_name} rotation vector relative to the first sample (deg)")
    axes[1, 0].set_title("recovered − linear: position (mm)")
    axes[1, 1].set_title("recovered − linear: rotation (deg)")
    with _rc():
        handles = [
            Line2D([], [], color=MEASURED, lw=1.4, label=f"recovered: {recovered_label}"),
            Line2D([], [], color=MEASURED, lw=1.0, ls="--", label="linear"),
            Line2D([], [], color=MEASURED, ls="none", marker="o", mfc="white", ms=4, label="measured samples"),
            *[Line2D([], [], color=XYZ[i], lw=2.5, label=n) for i, n in enumerate("xyz")],
        ]
        fig.legend(handles=handles, loc="outside upper center", ncols=6)
    for ax in axes[1]:
        ax.set_xlabel("time on the hand clock (s)")
    return fig


# --- (d) residuals over time ---------------------------------------------------------------------------------------


def residuals_figure(
    t_s: FloatArray,
    rotation_deg: FloatArray,
    translation_mm: FloatArray,
    *,
    outliers: NDArray[np.bool_] | None = None,
    reprojection: ReprojectionValidation | None = None,
) -> Figure:
    """Per-sample residuals (measured vs predicted pose) over time with histograms; reprojection when given."""
    rows = 3 if reprojection is not None and reprojection.t_s is not None else 2
    fig = new_figure(11.0, 2.4 * rows + 0.4)
    with _rc():
        grid = fig.add_gridspec(rows, 2, width_ratios=[4.2, 1.0])
        series_axes = [fig.add_subplot(grid[r, 0]) for r in range(rows)]
        hist_axes = [fig.add_subplot(grid[r, 1]) for r in range(rows)]
    out = np.zeros(len(t_s), bool) if outliers is None else outliers
    data: list[tuple[FloatArray, FloatArray, str, str, NDArray[np.bool_]]] = [
        (t_s, rotation_deg, "rotation residual (deg)", HAND, out),
        (t_s, translation_mm, "translation residual (mm)", EYE, out),
    ]
    if rows == 3 and reprojection is not None and reprojection.t_s is not None:
        rp = reprojection.per_frame_rms_px
        data.append((reprojection.t_s, rp, "reprojection RMS per frame (px)", RECOVERED, np.zeros(len(rp), bool)))
    for ax, hax, (t, y, label, color, bad) in zip(series_axes, hist_axes, data, strict=True):
        ok = np.isfinite(y)
        ax.plot(t[ok & ~bad], y[ok & ~bad], ".", color=color, ms=2.5, alpha=0.7)
        if np.any(bad & ok):
            ax.plot(t[bad & ok], y[bad & ok], "x", color=ACCENT, ms=4, label=f"outliers ({int(np.sum(bad & ok))})")
            ax.legend(loc="upper right")
        if np.any(ok):
            med = float(np.median(y[ok]))
            p95 = float(np.percentile(y[ok], 95))
            ax.axhline(med, color=MEASURED, lw=1.0, label="median")
            ax.axhline(p95, color=MEASURED, lw=0.8, ls=":")
            ax.set_title(f"{label}: median {med:.3g}, p95 {p95:.3g}")
            hi = float(np.percentile(y[ok], 99.5)) * 1.15 or 1.0
            ax.set_ylim(0, hi)
            hax.hist(np.clip(y[ok], 0, hi), bins=40, range=(0, hi), color=color, alpha=0.8, orientation="horizontal")
            hax.set_ylim(0, hi)
        hax.set_xlabel("count")
        ax.set_ylabel(label.split(" (")[-1].rstrip(")"))
    series_axes[-1].set_xlabel("time on the hand clock (s)")
    return fig


# --- eq. (18) prediction -----------------------------------------------------------------------------------------


def prediction_figure(pred: PredictionValidation) -> Figure:
    """eq. (18) camera-pose prediction errors per horizon (box: quartiles, whiskers: 5-95 %)."""
    fig = new_figure(11.0, 3.6)
    axes = _styled(fig, 1, 2)[0]
    horizons = [h for h in pred.horizons if len(h)]
    labels = [f"{h.horizon_s:g} s\n(n={len(h)})" for h in horizons]
    for ax, attr, title, color in (
        (axes[0], "rotation_error_deg", "rotation error (deg)", HAND),
        (axes[1], "translation_error_mm", "translation error (mm)", EYE),
    ):
        values = [getattr(h, attr) for h in horizons]
        if values:
            box = ax.boxplot(
                values,
                whis=(5, 95),
                showfliers=False,
                patch_artist=True,
                widths=0.5,
                medianprops={"color": MEASURED, "lw": 1.5},
            )
            ax.set_xticks(range(1, len(values) + 1), labels)
            for patch in box["boxes"]:
                patch.set_facecolor(color)
                patch.set_alpha(0.35)
            for i, v in enumerate(values, start=1):
                ax.annotate(f"{np.median(v):.3g}", (i + 0.28, float(np.median(v))), fontsize=8, va="center")
        ax.set_title(f"predicted vs measured camera pose: {title}")
        ax.set_xlabel("prediction horizon")
        ax.set_ylim(bottom=0)
    return fig


# --- (e) motion coverage -----------------------------------------------------------------------------------------


def _lambert(axes_xyz: FloatArray) -> FloatArray:
    """Lambert azimuthal equal-area projection of unit vectors of one hemisphere (about +-z) onto the unit disc."""
    z = np.abs(axes_xyz[:, 2])
    r = np.sqrt(np.maximum(0.0, 1.0 - z))  # radius 1 at the equator
    horiz = np.linalg.norm(axes_xyz[:, :2], axis=1)
    scale = np.where(horiz > 1e-12, r / np.maximum(horiz, 1e-12), 0.0)
    return axes_xyz[:, :2] * scale[:, None]


def coverage_figure(
    axes_xyz: FloatArray, angular_speed_deg_s: FloatArray, spread_deg: float, frame_name: str = "hand"
) -> Figure:
    """Rotation axes of the hand's relative motions on two hemispheres (equal-area), coloured by angular speed."""
    fig = new_figure(11.0, 4.6)
    axs: Sequence[Axes] = _styled(fig, 1, 3, width_ratios=[1, 1, 0.75])[0]
    vmax = float(np.percentile(angular_speed_deg_s, 98)) if len(angular_speed_deg_s) else 1.0
    sc = None
    for ax, upper, title in ((axs[0], True, "+z hemisphere, from above"), (axs[1], False, "−z hemisphere, from below")):
        sel = axes_xyz[:, 2] >= 0 if upper else axes_xyz[:, 2] < 0
        xy = _lambert(axes_xyz[sel])
        if not upper:
            xy = xy * [1.0, -1.0]  # looking from below mirrors y
        theta = np.linspace(0, 2 * np.pi, 200)
        ax.plot(np.cos(theta), np.sin(theta), color="#9aa3ad", lw=1.0)
        for r in (np.sqrt(1 - np.cos(np.deg2rad(30))), np.sqrt(1 - np.cos(np.deg2rad(60)))):
            ax.plot(r * np.cos(theta), r * np.sin(theta), color=GRID, lw=0.8)
        ax.axhline(0, color=GRID, lw=0.8)
        ax.axvline(0, color=GRID, lw=0.8)
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=angular_speed_deg_s[sel], s=5, cmap="viridis", vmin=0, vmax=vmax,
                        alpha=0.8, linewidths=0)  # fmt: skip
        ax.set_aspect("equal")
        ax.set_xlim(-1.08, 1.08)
        ax.set_ylim(-1.08, 1.08)
        ax.grid(False)
        ax.set_xticks([])
        ax.set_yticks([])
        for side in ("left", "bottom"):
            ax.spines[side].set_visible(False)
        ax.text(1.03, 0.03, "x", ha="left", va="bottom", fontsize=9)
        ax.text(0.03, 1.0 if upper else -1.0, "y", ha="left", va="bottom" if upper else "top", fontsize=9)
        ax.set_title(f"{title}\n{int(np.count_nonzero(sel))} motions", fontsize=9.5)
    if sc is not None:
        fig.colorbar(sc, ax=list(axs[:2]), shrink=0.75, label="angular speed (deg/s)")
    # spread of the axes as their scatter ellipse: eigen decomposition shown as bars
    ax = axs[2]
    if len(axes_xyz):
        w = angular_speed_deg_s / max(float(np.max(angular_speed_deg_s)), 1e-12)
        scatter = (axes_xyz * w[:, None]).T @ (axes_xyz * w[:, None])
        eig = np.sort(np.linalg.eigvalsh(scatter))[::-1]
        eig = eig / max(float(eig.sum()), 1e-12)
        ax.bar([0, 1, 2], eig, color=[HAND, EYE, RECOVERED], alpha=0.8)
        ax.set_xticks([0, 1, 2], ["1st", "2nd", "3rd"])
        for i, v in enumerate(eig):
            ax.text(i, v + 0.01, f"{v:.2f}", ha="center", fontsize=8.5)
    ax.set_ylim(0, 1.05)
    want = f"want > {MIN_AXIS_SPREAD_DEG:.0f}"
    ax.set_title(f"axis spread {spread_deg:.1f} deg ({want})\n= 2 atan(sqrt(λ2 / λ1))", fontsize=9.5)
    ax.set_ylabel("eigenvalue share of the rotation vectors' scatter")
    ax.set_xlabel("principal direction")
    fig.suptitle(f"Motion coverage: rotation axes of the relative motions, {frame_name} frame",
                 fontweight="bold", fontsize=11)  # fmt: skip
    return fig


# --- cross-validation --------------------------------------------------------------------------------------------


def cross_validation_figure(
    fold_t_s: FloatArray,
    offset_ms: FloatArray,
    sigma_offset_ms: FloatArray,
    translation_mm: FloatArray,
    sigma_translation_mm: FloatArray,
    rotation_deg: FloatArray,
    sigma_rotation_deg: FloatArray,
    full_sigmas: tuple[float, FloatArray, FloatArray],
) -> Figure:
    """Fold estimates with their one-sigma error bars against the full result (line) and its sigma (band).

    ``fold_t_s`` : (k,) fold mid-times; offsets relative to the full offset (ms); translations (k, 3) in mm and
    rotation differences (k, 3) in deg relative to the full result (hand frame). ``full_sigmas`` = the full
    result's one-sigma: offset (ms), translation (3,) mm, rotation (3,) deg.
    """
    sig_off, sig_t, sig_r = full_sigmas
    fig = new_figure(11.0, 3.4)
    axes = _styled(fig, 1, 3)[0]
    width = 0.12 * (float(np.ptp(fold_t_s)) if len(fold_t_s) > 1 else 1.0) / 3
    ax = axes[0]
    ax.axhspan(-sig_off, sig_off, color=ACCENT, alpha=0.18, lw=0)
    ax.axhline(0.0, color=ACCENT, lw=1)
    ax.errorbar(fold_t_s, offset_ms, yerr=sigma_offset_ms, fmt="o", color=MEASURED, capsize=3)
    ax.set_title("time offset: fold - full (ms)")
    for ax, values, sigmas, full_sig, title in (
        (axes[1], translation_mm, sigma_translation_mm, sig_t, "X translation: fold - full (mm)"),
        (axes[2], rotation_deg, sigma_rotation_deg, sig_r, "X rotation: fold - full (deg)"),
    ):
        for i, name in enumerate("xyz"):
            dx = (i - 1) * width
            ax.errorbar(fold_t_s + dx, values[:, i], yerr=sigmas[:, i], fmt="o", color=XYZ[i], capsize=3,
                        label=f"{name} (full ± {full_sig[i]:.3g})")  # fmt: skip
        ax.axhline(0.0, color=ACCENT, lw=1)
        ax.set_title(title)
        ax.legend(loc="best")
    for ax in axes:
        ax.set_xlabel("fold mid-time (s)")
    return fig
