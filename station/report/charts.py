"""The report's figures: what each one shows, taken from the calibration's results (drawn by :mod:`.figures`)."""

from __future__ import annotations

import logging
import multiprocessing
import threading
from collections.abc import Callable

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from calib import se3
from calib.recovery import interpolate_linear
from calib.result import Calibration
from calib.screw import ScrewSignal, screw_invariants
from calib.streams import slow_stream_name
from calib.sync import default_span_s
from calib.validation import PredictionValidation, ReprojectionValidation
from common.units import NS_PER_S
from station.report import figures as figs
from station.report.blocks import RenderedFigure, render

FloatArray = NDArray[np.float64]
log = logging.getLogger(__name__)

RECOVERY_SEGMENT_S = 2.0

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


def sync_figure(cal: Calibration) -> Figure | str:
    sig = _screw_signals(cal)
    if isinstance(sig, str):
        return sig
    hand, eye, translation = sig
    return figs.screw_signal_figure(hand, eye, cal.time_offset_s, translation)


def correlation_figure(cal: Calibration) -> Figure | str:
    est = cal.offset_estimate
    if est is None:
        return (
            f"the time offset was given ({cal.time_offset_s * 1e3:+.3f} ms) and kept fixed, "
            "so no correlation was computed"
        )
    sigma = cal.uncertainty.time_offset_s if cal.uncertainty is not None else None
    return figs.correlation_figure(est, cal.time_offset_s, sigma)


def recovery_figure(cal: Calibration) -> Figure | str:
    rec = cal.recovered
    if rec is None:
        return f"the {cal.method!r} method does not recover the slower stream (it pairs samples directly)"
    if cal.hand is None or cal.eye is None:
        return "the calibration result does not carry the input streams"
    # the recovery ran on the offset known before refinement
    offset = cal.offset_estimate.offset_s if cal.offset_estimate is not None else cal.time_offset_s
    origin = int(cal.hand.t_ns[0])
    slow_name = slow_stream_name(cal.hand, cal.eye)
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


def residuals_figure(cal: Calibration, reprojection: ReprojectionValidation | None) -> Figure | str:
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


def cross_validation_figure(cal: Calibration) -> Figure | str:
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


def coverage_figure(cal: Calibration) -> Figure | str:
    axes, speed = rotation_axes(cal)
    if len(axes) == 0:
        return "the hand stream is not available or never rotates more than 0.5 deg in 0.5 s"
    name = cal.hand.name if cal.hand is not None else "hand"
    return figs.coverage_figure(axes, speed, cal.quality.rotation_axis_spread_deg, f"hand ({name})")


def render_figures(
    cal: Calibration,
    prediction: PredictionValidation | None,
    reprojection: ReprojectionValidation | None,
    *,
    processes: int = 1,
) -> list[RenderedFigure]:
    """Every figure of the report, drawn (or the reason it is not), in page order; on up to ``processes``
    processes (:func:`_draw_in_parallel`), else in this one."""
    specs = _figure_specs(cal, prediction, reprojection)
    if processes > 1:
        drawn = _draw_in_parallel(specs, processes)
        if drawn is not None:
            return drawn
    return [render(*spec) for spec in specs]


_FigureSpec = tuple[str, str, str, Callable[[], "Figure | str"]]
#: the figures being drawn by :func:`_draw_in_parallel` (its forked workers find them here)
_SPECS: list[_FigureSpec] = []


def _draw_one(index: int) -> RenderedFigure:
    return render(*_SPECS[index])


def _draw_in_parallel(specs: list[_FigureSpec], processes: int) -> list[RenderedFigure] | None:
    """The figures drawn by forked workers (matplotlib spends the report's seconds in one thread: laying out and
    rasterising the seven figures), or None where a fork is not safe (another thread runs in this process, or the
    platform has no fork) or fails; the caller draws them then."""
    global _SPECS
    if threading.active_count() > 1 or "fork" not in multiprocessing.get_all_start_methods():
        return None
    _SPECS = specs
    try:
        with multiprocessing.get_context("fork").Pool(min(processes, len(specs))) as pool:
            return pool.map(_draw_one, range(len(specs)), chunksize=1)
    except (OSError, multiprocessing.ProcessError) as exc:
        log.warning("report figures: drawing them in parallel failed (%s); drawing them here", exc)
        return None
    finally:
        _SPECS = []


def _figure_specs(
    cal: Calibration, prediction: PredictionValidation | None, reprojection: ReprojectionValidation | None
) -> list[_FigureSpec]:
    """What each figure is and how it is built, in page order."""
    return [
        ("sync", "Synchronisation of the screw signals",
            "Angular speed θ/Δt and the translational screw invariant of both streams (paper Figs. 3 and 11). "
            "Left: at their own time stamps; right: the eye shifted by the estimated offset. After "
            "synchronisation both curves should lie on top of each other.",
            lambda: sync_figure(cal)),
        ("correlation", "Time-offset correlation",
            "Normalised cross-correlation of the complex screw signals against the lag. The vertical line is "
            "the offset, the band its one-sigma; the right panel shows the whole search range (a second peak of "
            "similar height would make the offset ambiguous).",
            lambda: correlation_figure(cal)),
        ("recovery", "Recovered versus linearly interpolated poses",
            f"A {RECOVERY_SEGMENT_S:g} s segment of the slower stream at the faster stream's instants "
            "(paper Fig. 12): screw-constrained recovery (solid) and SLERP/linear interpolation (dashed) "
            "between the measured samples (circles); bottom: their difference.",
            lambda: recovery_figure(cal)),
        ("residuals", "Residuals over time",
            "Measured slow-stream pose against the pose predicted by the calibration, per sample. Spikes "
            "point at bad detections or dropped frames; a slow trend at clock drift.",
            lambda: residuals_figure(cal, reprojection)),
        ("prediction", "Camera-pose prediction, eq. (18)",
            "Each camera pose predicted from an earlier one and the hand motion in between, "
            "E(t') = E(t) inv(X) B X, for several horizons. Errors that grow with the horizon point at X or "
            "the offset; a flat floor is the camera's own pose noise.",
            (lambda: figs.prediction_figure(prediction)) if prediction is not None
            else (lambda: "not computed (pass prediction=predict_from_streams(...))")),
        ("cross_validation", "Cross-validation over time folds",
            "Each contiguous time fold calibrated alone: its estimate minus the full result, with its own "
            "one-sigma error bar (HAC). The band is the full result's one-sigma. Honest sigmas: the fold "
            "estimates scatter about zero by about their error bars; a fold far out marks a stretch of the "
            "recording that disagrees with the rest.",
            lambda: cross_validation_figure(cal)),
        ("coverage", "Motion coverage",
            "Rotation axes of the hand's relative motions over 0.5 s on both hemispheres (equal-area "
            "projection, hand frame). Axes bunched in one spot leave part of X unobservable; spread them by "
            "rotating about different axes.",
            lambda: coverage_figure(cal)),
    ]  # fmt: skip
