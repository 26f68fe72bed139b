"""The CHESS pipeline end to end: ``calibrate(hand, eye, CalibrationOptions(...), setup=...) -> Calibration``.

Steps (paper section III and Algorithm 1, plus the project's joint refinement):

1. screw invariants of both streams and the time offset by cross-correlation (:mod:`calib.sync`);
2. synchronisation onto the hand stream's clock;
3. recovery of the slower stream at the faster stream's instants, screw-constrained (``chess``) or by SLERP +
   lerp (``chess-linear``) (:mod:`calib.recovery`);
4. motion-pair selection (:mod:`calib.pairs`) and the solver of [13] (:mod:`calib.handeye`);
5. ``refined`` (the default): CHESS as the starting point of a joint robust least-squares refinement of
   hand_T_eye, base_T_target and the time offset (:mod:`calib.refine`).

The classic OpenCV solvers (``tsai``, ``park``, ...) run on the same synchronised data for comparison.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.classic import CLASSIC_METHODS, solve_classic
from calib.convention import calibrate_in_conventions
from calib.crossval import CrossValidation, FoldCheck, check_fold_sigmas, cross_validate
from calib.crossval_relative import cross_validate_relative
from calib.drift import FixedFrameDrift, RelativeRefinement, detect_fixed_frame_drift, refine_relative
from calib.errors import CalibrationError
from calib.handeye import axis_spread_deg, estimate_base_T_target, solve_handeye_screw
from calib.observability import FixedComponent, Observability, analyse_observability, fixed_translation_map
from calib.options import DEFAULT_MAX_OFFSET_S, METHODS, CalibrationOptions
from calib.pairs import MotionPairs, PairSelectionStats, select_motion_pairs
from calib.problems import MIN_AXIS_SPREAD_DEG, SOLVABLE_AXIS_SPREAD_DEG, Code, Problem
from calib.recovery import RecoveredPoses
from calib.refine import RefinementResult, refine_jointly
from calib.result import (
    Calibration,
    Quality,
    Uncertainty,
    honour_observability,
    uncertainty_from_refinement,
    widen_to_folds,
)
from calib.setups import Setup, parse_setup, solver_streams
from calib.streams import PoseStream, slow_stream_name
from calib.sync import MAX_AMBIGUITY, MIN_PEAK, TimeOffsetEstimate, estimate_time_offset
from calib.synchronised import recover_slow_stream, synchronised_samples
from common.threads import blas_threads_limited
from common.timing import BRIDGE_PERIODS
from common.units import NS_PER_S

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: the time-offset estimate's refusal thresholds in strict mode: :func:`calib.sync.estimate_time_offset`'s defaults
STRICT_MIN_PEAK = MIN_PEAK
STRICT_MAX_AMBIGUITY = MAX_AMBIGUITY
#: ``refined`` runs CHESS on at most this many instants of the faster stream as its start
REFINED_MAX_RECOVERY_INSTANTS = 3_000
#: ``chess`` recovers the slower stream at most at this many instants of the faster one (evenly thinned beyond:
#: 20 s at 500 Hz; the motion pairs are capped at 10,000 anyway)
CHESS_MAX_RECOVERY_INSTANTS = 10_000
#: the hand's axis spread (:func:`rotation_axis_spread_deg`) is taken over at most this many of its relative motions
AXIS_SPREAD_MAX_MOTIONS = 100_000
#: a correlation peak below this is accepted (above STRICT_MIN_PEAK) but reported as weak
WEAK_PEAK = 0.5


def calibrate(
    hand: PoseStream,
    eye: PoseStream,
    options: CalibrationOptions | None = None,
    *,
    setup: Setup = Setup.EYE_IN_HAND,
) -> Calibration:
    """Calibrate X and the time offset from two free-running pose streams of a set-up.

    Parameters
    ----------
    hand : ``base_T_hand`` stream (robot flange/TCP in the base frame, or marker body in the tracker frame);
        ``base_T_flange`` for eye-to-hand.
    eye : ``target_T_eye`` stream (camera in the calibration target frame); ``camera_T_target`` for eye-to-hand.
    options : :class:`~calib.options.CalibrationOptions` (default: all defaults).
    setup : eye-to-hand inverts both streams into the pipeline's eye-in-hand form (:mod:`calib.setups`): the
        result's X and Y are ``base_T_camera`` and ``flange_T_target`` then, its ``setup`` says which, and its
        ``hand`` / ``eye`` streams are the solver's.
    """
    hand_s, eye_s = solver_streams(hand, eye, setup)
    return calibrate_solver_form(hand_s, eye_s, options, setup=setup)


def calibrate_solver_form(
    hand: PoseStream,
    eye: PoseStream,
    options: CalibrationOptions | None = None,
    *,
    setup: Setup = Setup.EYE_IN_HAND,
) -> Calibration:
    """:func:`calibrate` of streams already in the pipeline's eye-in-hand form of ``setup``
    (:func:`calib.setups.solver_streams`; a recording's board detections are, for both set-ups).

    The pose conventions (:mod:`calib.convention`): ``options.invert_hand`` / ``invert_eye`` invert the stream
    first; ``check_convention`` looks for another convention when no rigid X fits (or when the roles of X and
    base_T_target look swapped); what it finds is refused (:class:`ConventionError` when nothing could be
    calibrated, else a problem in ``quality.convention``) unless ``auto_convention``, which recalibrates with the
    convention found and warns. In the eye-to-hand form X is expected to be the longer transform, which turns the
    size test for swapped roles round.

    BLAS runs on one thread meanwhile unless the process set its thread count
    (:func:`common.threads.blas_threads_limited`).
    """
    options = CalibrationOptions() if options is None else options
    setup = parse_setup(setup)
    with blas_threads_limited():  # small matrices: one BLAS thread (common/threads.py)
        cal = calibrate_in_conventions(hand, eye, options, setup.long_hand_eye, _calibrate_streams)
    return cal if setup is Setup.EYE_IN_HAND else dataclasses.replace(cal, setup=setup)


def _calibrate_streams(
    hand: PoseStream,
    eye: PoseStream,
    options: CalibrationOptions,
    on_initial_solution: Callable[[FloatArray, FloatArray, FloatArray, FloatArray], None] | None = None,
) -> Calibration:
    """Calibrate hand_T_eye and the time offset from two free-running pose streams, in the conventions given
    (the pipeline's form: ``base_T_hand`` and ``target_T_eye``; :class:`~calib.options.CalibrationOptions`).

    ``on_initial_solution`` is called with the synchronised ``base_T_hands``, ``target_T_eyes`` and CHESS's X and
    base_T_target before the refinement (the convention check stops early from there).
    """
    method, time_offset_s, estimate_drift, fixed = (
        options.method,
        options.time_offset_s,
        options.estimate_drift,
        options.fixed,
    )
    _check_method(method, estimate_drift, fixed)
    run = _Run(hand, eye, int(hand.t_ns[0]), slow_stream_name(hand, eye))
    clock = time.perf_counter()
    offset_est: TimeOffsetEstimate | None = None
    if time_offset_s is None:
        offset_est = _estimate_offset(hand, eye, options.max_offset_s, options.strict, run)
        offset = float(offset_est.offset_s)
    else:
        offset = float(time_offset_s)
    run.timings["time_offset"] = time.perf_counter() - clock

    # Both streams on the hand clock; the eye stream shifted by the offset.
    eye_sync = eye.shifted(int(round(offset * NS_PER_S)))
    if method in CLASSIC_METHODS:
        solution = _solve_classic(run, eye_sync, offset, method)
    else:
        solution = _solve_chess(run, eye_sync, offset, method, options.min_rotation_deg, on_initial_solution)
        if method == "refined":
            refine = _RefineOptions(
                time_offset_s is None, estimate_drift, fixed, fixed_translation_map(fixed), options.folds
            )
            solution = _refine(run, solution, offset_est, refine)
    quality = _quality(run, solution, offset_est)
    if quality.fold_check is not None and quality.fold_check.notes():
        quality = dataclasses.replace(quality, warnings=(*quality.warnings, *quality.fold_check.notes()))
    return Calibration(
        hand_T_eye=solution.hand_T_eye,
        base_T_target=solution.base_T_target,
        time_offset_s=float(solution.time_offset_s),
        method=method,
        quality=quality,
        uncertainty=widen_to_folds(solution.uncertainty, quality.fold_check),
        clock_drift=float(solution.clock_drift),
        drift_ref_ns=solution.drift_ref_ns,
        offset_estimate=offset_est,
        recovered=solution.recovered,
        pairs=solution.pairs,
        refinement=solution.refinement,
        hand=hand,
        eye=eye,
    )


def _check_method(method: str, estimate_drift: bool, fixed: tuple[FixedComponent, ...]) -> None:
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if estimate_drift and method != "refined":
        raise CalibrationError("clock drift is estimated only by the 'refined' method")
    if fixed and method != "refined":
        raise CalibrationError("components of hand_T_eye are fixed (--fix) only by the 'refined' method")


@dataclass
class _Run:
    """One run of :func:`_calibrate_streams`: the streams on their own clocks, the hand clock's first sample (the
    origin of the seconds), the slower stream (:func:`calib.streams.slow_stream_name`), and what the steps report
    on the way (warnings, seconds per step)."""

    hand: PoseStream
    eye: PoseStream
    origin_ns: int
    slow_name: str
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    #: the warnings that are problems of their own (:mod:`calib.problems`), typed
    findings: list[Problem] = field(default_factory=list)


@dataclass(frozen=True)
class _Solution:
    """What the solver steps found: X, base_T_target and the offset, and the intermediate results behind them."""

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    time_offset_s: float
    motions_used: int
    motion_stats: dict[str, Any]
    clock_drift: float = 0.0
    drift_ref_ns: int | None = None
    recovered: RecoveredPoses | None = None
    pairs: MotionPairs | None = None
    refinement: RefinementResult | None = None
    uncertainty: Uncertainty | None = None
    cross_validation: CrossValidation | None = None
    observability: Observability | None = None
    frame_drift: FixedFrameDrift | None = None
    relative: RelativeRefinement | None = None


@dataclass(frozen=True)
class _RefineOptions:
    """The options of :func:`_calibrate_streams` the refinement steps take."""

    estimate_offset: bool
    estimate_drift: bool
    fixed: tuple[FixedComponent, ...]
    fixed_map: dict[int, float]
    folds: int


def _estimate_offset(
    hand: PoseStream, eye: PoseStream, max_offset_s: float | None, strict: bool, run: _Run
) -> TimeOffsetEstimate:
    """The cross-correlation's offset; refuses a weak or ambiguous peak when ``strict``, else warns about it
    (a warning and a typed problem in ``run``)."""

    def found(code: Code, message: str, **numbers: float) -> None:
        run.warnings.append(message)
        run.findings.append(Problem(code, message, numbers))

    if max_offset_s is None:
        max_offset_s = min(DEFAULT_MAX_OFFSET_S, 0.5 * min(hand.duration_s, eye.duration_s))
    if strict:
        offset_est = estimate_time_offset(
            hand, eye, max_offset_s=max_offset_s, min_peak=STRICT_MIN_PEAK, max_ambiguity=STRICT_MAX_AMBIGUITY
        )
    else:
        offset_est = estimate_time_offset(
            hand, eye, max_offset_s=max_offset_s, min_peak=0.0, max_ambiguity=float("inf")
        )
        peak, ambiguity = float(offset_est.peak), float(offset_est.ambiguity)
        if peak < STRICT_MIN_PEAK:  # below WEAK_PEAK too: one warning is enough
            message = f"correlation peak {peak:.2f} is below {STRICT_MIN_PEAK}: offset unreliable"
            found(Code.OFFSET_PEAK_LOW, message, peak=peak, limit=STRICT_MIN_PEAK)
        if ambiguity > STRICT_MAX_AMBIGUITY:
            message = (f"second correlation peak is {ambiguity:.2f} of the main peak "
                       f"(above {STRICT_MAX_AMBIGUITY}): offset ambiguous")  # fmt: skip
            found(Code.OFFSET_AMBIGUOUS, message, ambiguity=ambiguity, limit=STRICT_MAX_AMBIGUITY)
    for name in offset_est.bridged:
        stream = hand if name == "hand" else eye
        gaps, largest = len(stream.gaps(BRIDGE_PERIODS)), float(np.diff(stream.t_ns).max()) / NS_PER_S
        message = (f"the {name} stream has gaps throughout ({gaps} of more than {BRIDGE_PERIODS:g} periods, the "
                   f"largest {largest:.2f} s): the correlation bridged them by interpolation; the joint refinement, "
                   "on the recorded samples, decides the offset")  # fmt: skip
        run.warnings.append(message)  # a warning only: the result stands on the recorded samples
    if STRICT_MIN_PEAK <= offset_est.peak < WEAK_PEAK:
        message = (f"weak correlation peak {offset_est.peak:.2f} (below {WEAK_PEAK}): noisy streams; the joint "
                   "refinement decides the offset")  # fmt: skip
        found(Code.OFFSET_PEAK_WEAK, message, peak=float(offset_est.peak), limit=WEAK_PEAK)
    return offset_est


def _solve_classic(run: _Run, eye_sync: PoseStream, offset: float, method: str) -> _Solution:
    """An OpenCV solver on the faster stream interpolated at the slower stream's instants."""
    clock = time.perf_counter()
    hand_at, eye_at, _ = synchronised_samples(run.hand, eye_sync, run.origin_ns, run.slow_name)
    solution = solve_classic(hand_at, eye_at, method)
    run.timings["solve"] = time.perf_counter() - clock
    return _Solution(solution.hand_T_eye, solution.base_T_target, offset, len(hand_at), {"poses": len(hand_at)})


def _solve_chess(
    run: _Run,
    eye_sync: PoseStream,
    offset: float,
    method: str,
    min_rotation_deg: float,
    on_initial_solution: Callable[[FloatArray, FloatArray, FloatArray, FloatArray], None] | None,
) -> _Solution:
    """CHESS: the slower stream recovered at the faster one's instants, motion pairs, the solver of [13]."""
    clock = time.perf_counter()
    base_method = "chess-linear" if method == "chess-linear" else "chess"
    # CHESS only starts the refinement: on long recordings a thinned set of instants is plenty for that.
    cap = {"refined": REFINED_MAX_RECOVERY_INSTANTS, "chess": CHESS_MAX_RECOVERY_INSTANTS}.get(method)
    hand_q, eye_q, t_q, recovered = recover_slow_stream(
        run.hand, eye_sync, run.origin_ns, run.slow_name, base_method, cap
    )
    run.timings["recovery"] = time.perf_counter() - clock
    clock = time.perf_counter()
    pairs = select_motion_pairs(hand_q, eye_q, t_q, min_rotation_rad=np.deg2rad(min_rotation_deg))
    # The refinement's information matrix judges degenerate motion (calib.observability): let it start there.
    min_spread = 0.0 if method == "refined" else SOLVABLE_AXIS_SPREAD_DEG
    solution_13 = solve_handeye_screw(pairs, interpolated=run.slow_name, min_axis_spread_deg=min_spread)
    if not solution_13.converged:
        run.warnings.append(f"the [13] solver stopped after {solution_13.iterations} iterations without converging")
    x = solution_13.hand_T_eye
    y = estimate_base_T_target(hand_q, eye_q, x)
    if on_initial_solution is not None:
        on_initial_solution(hand_q, eye_q, x, y)
    run.timings["solve"] = time.perf_counter() - clock
    return _Solution(x, y, offset, len(pairs.A), _stats_dict(pairs.stats), recovered=recovered, pairs=pairs)


def _refine(run: _Run, start: _Solution, offset_est: TimeOffsetEstimate | None, options: _RefineOptions) -> _Solution:
    """CHESS's start refined jointly (:mod:`calib.refine`), cross-validated, its observability analysed, and
    tested for a drifting eye frame (then refined on relative motions, :mod:`calib.drift`)."""
    hand, eye = run.hand, run.eye
    clock = time.perf_counter()
    refinement = refine_jointly(
        hand, eye, start.hand_T_eye, start.base_T_target, start.time_offset_s,
        estimate_offset=options.estimate_offset, estimate_drift=options.estimate_drift,
        max_offset_change_s=_refinement_basin_s(offset_est, hand, eye), fixed_translation_m=options.fixed_map,
    )  # fmt: skip
    x, y, offset = refinement.hand_T_eye, refinement.base_T_target, refinement.time_offset_s
    uncertainty = uncertainty_from_refinement(refinement)
    run.timings["refinement"] = time.perf_counter() - clock
    cross_validation = None
    if options.folds >= 2:
        cross_validation = cross_validate(hand, eye, refinement, folds=options.folds,
                                          estimate_offset=options.estimate_offset)  # fmt: skip
        run.timings["cross_validation"] = time.perf_counter() - clock - run.timings["refinement"]
    observability = analyse_observability(
        refinement.spread.information, x, estimate_offset=options.estimate_offset, fixed=options.fixed
    )
    uncertainty = honour_observability(uncertainty, observability)
    clock = time.perf_counter()
    frame_drift, relative = _fixed_frame_drift(
        hand, eye, x, offset, run.origin_ns, run.slow_name, estimate_offset=options.estimate_offset,
        estimate_clock_drift=options.estimate_drift, fixed_map=options.fixed_map, warnings=run.warnings,
    )  # fmt: skip
    if relative is not None:
        if options.folds >= 2:  # the folds of the result: of its relative motions
            cross_validation = cross_validate_relative(
                hand, eye, relative, folds=options.folds, origin_ns=run.origin_ns, fixed_translation_m=options.fixed_map
            )
        # The drift's increments follow the motion's speed, as an offset error does: the offset is no
        # better known than the two models of the target (fixed, drifting) agree on it.
        sigma_offset = max(relative.sigma_offset_s, abs(relative.time_offset_s - offset))
        x, y, offset = relative.hand_T_eye, relative.base_T_target, relative.time_offset_s
        uncertainty = Uncertainty(
            sigma_offset if options.estimate_offset else 0.0, relative.sigma_rotation_rad,
            relative.sigma_translation_m, 0.0,
        )  # fmt: skip
    run.timings["fixed_frame_drift"] = time.perf_counter() - clock
    return dataclasses.replace(
        start, hand_T_eye=x, base_T_target=y, time_offset_s=offset, clock_drift=refinement.clock_drift,
        drift_ref_ns=refinement.drift_ref_ns if options.estimate_drift else None, refinement=refinement,
        uncertainty=uncertainty, cross_validation=cross_validation, observability=observability,
        frame_drift=frame_drift, relative=relative,
    )  # fmt: skip


def _fixed_frame_drift(
    hand: PoseStream,
    eye: PoseStream,
    x: FloatArray,
    offset: float,
    origin_ns: int,
    slow_name: str,
    *,
    estimate_offset: bool,
    estimate_clock_drift: bool,
    fixed_map: dict[int, float],
    warnings: list[str],
) -> tuple[FixedFrameDrift | None, RelativeRefinement | None]:
    """Test the refined result for an eye frame that drifts (:mod:`calib.drift`); when it does, refine on relative
    motions over bounded spans instead (not with a clock drift: then the absolute result stays, with a warning)."""
    hand_at, eye_at, t_s = synchronised_samples(hand, eye.shifted(int(round(offset * NS_PER_S))), origin_ns, slow_name)
    found = detect_fixed_frame_drift(hand_at, eye_at, t_s, x)
    if found is None or not found.detected:
        return found, None
    size = f"{found.translation_range_m * 1e3:.1f} mm, {np.rad2deg(found.rotation_range_rad):.2f} deg"
    if estimate_clock_drift:
        warnings.append(f"the eye stream's fixed frame drifts ({size}); with --drift the result assumes it fixed")
        return found, None
    try:
        relative = refine_relative(hand, eye, x, offset, estimate_offset=estimate_offset, fixed_translation_m=fixed_map)
    except CalibrationError as exc:
        warnings.append(
            f"the eye stream's fixed frame drifts ({size}) and the relative-motion refinement failed: {exc}"
        )
        return found, None
    warnings.append(
        f"the eye stream's fixed frame drifts ({size} over the recording, {found.percent_of_distance:.2f} % of the "
        f"distance travelled): hand_T_eye and the offset come from relative motions over spans up to "
        f"{relative.span_s:.1f} s; base_T_target is the mean of a drifting estimate"
    )
    return dataclasses.replace(found, method="relative-spans", span_s=relative.span_s), relative


def _refinement_basin_s(est: TimeOffsetEstimate | None, hand: PoseStream, eye: PoseStream) -> float:
    """How far the refinement may move the cross-correlation's offset: 50 ms, or 6 of its sigmas, or 6 periods
    of the slower stream, whichever is largest (at low rates and high noise the correlation is off by tens of ms,
    and the refinement, which uses every sample, finds the offset from there)."""
    sigma = 0.0 if est is None or not np.isfinite(est.sigma_s) else float(est.sigma_s)
    return max(0.05, 6.0 * sigma, 6.0 / min(hand.rate_hz, eye.rate_hz))


def _stats_dict(stats: PairSelectionStats | None) -> dict[str, Any]:
    if stats is None:
        return {}
    out = dataclasses.asdict(stats)
    out["summary"] = stats.summary()
    return out


def _quality(run: _Run, solution: _Solution, offset_est: TimeOffsetEstimate | None) -> Quality:
    """The result's residuals (of the relative motions it was fitted on, when it was), and what to be wary of."""
    if solution.relative is not None:
        relative = solution.relative
        rot_res, trans_res, res_t = (
            relative.rotation_residual_rad,
            relative.translation_residual_m,
            relative.residual_t_s,
        )
    elif solution.refinement is not None:
        refinement = solution.refinement
        rot_res, trans_res, res_t = (
            refinement.rotation_residual_rad,
            refinement.translation_residual_m,
            refinement.residual_t_s,
        )
    else:
        eye_sync = run.eye.shifted(int(round(solution.time_offset_s * NS_PER_S)))
        hand_at, eye_at, res_t = synchronised_samples(run.hand, eye_sync, run.origin_ns, run.slow_name)
        pred = se3.inv(solution.base_T_target) @ hand_at @ solution.hand_T_eye
        rot_res = se3.rotation_error_rad(eye_at, pred)
        trans_res = se3.translation_error(eye_at, pred)
    spread = rotation_axis_spread_deg(run.hand)
    if spread < MIN_AXIS_SPREAD_DEG:
        run.warnings.append(
            f"the hand's rotation axes span only {spread:.1f} deg: rotate about more different axes "
            "for a well-conditioned calibration"
        )
    return Quality(
        rotation_residual_rad=rot_res,
        translation_residual_m=trans_res,
        residual_t_s=res_t,
        motions_used=solution.motions_used,
        motion_stats=solution.motion_stats,
        offset_peak=None if offset_est is None else float(offset_est.peak),
        offset_ambiguity=None if offset_est is None else float(offset_est.ambiguity),
        rotation_axis_spread_deg=spread,
        warnings=tuple(run.warnings),
        findings=tuple(run.findings),
        elapsed_s=run.timings,
        cross_validation=solution.cross_validation,
        observability=solution.observability,
        fixed_frame_drift=solution.frame_drift,
        fold_check=_fold_check(solution),
    )


def _fold_check(solution: _Solution) -> FoldCheck | None:
    """The folds against the sigma reported (the folds are fits of what the result is fitted on: the absolute
    refinement's samples, or the relative motions under a drifting eye frame)."""
    if solution.uncertainty is None:
        return None
    u = solution.uncertainty
    return check_fold_sigmas(solution.cross_validation, u.rotation_rad, u.translation_m)


def rotation_axis_spread_deg(stream: PoseStream, span_s: float = 0.5) -> float:
    """How far the hand's rotation axes spread, deg: :func:`calib.handeye.axis_spread_deg` of the rotation vectors
    of its relative motions over ``span_s`` (at most :data:`AXIS_SPREAD_MAX_MOTIONS` of them, evenly spread;
    judged against :data:`calib.problems.MIN_AXIS_SPREAD_DEG`)."""
    k = max(1, int(round(span_s * stream.rate_hz)))
    if len(stream) <= k:
        return 0.0
    quat = stream.quat_xyzw
    start = np.arange(len(stream) - k)
    if len(start) > AXIS_SPREAD_MAX_MOTIONS:  # evenly spread: the scatter matrix of a sample of the motions
        start = np.linspace(0, len(stream) - k - 1, AXIS_SPREAD_MAX_MOTIONS).round().astype(np.intp)
    return axis_spread_deg(se3.rotvec_from_quat(se3.quat_conj_mul(quat[start], quat[start + k])))
