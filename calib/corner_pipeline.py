"""``--refine corners``: the pose-level result of :func:`calib.pipeline.calibrate` refined on the board corners
(:mod:`calib.refine_corners`), cross-validated and checked for observability as the pose-level one is.

The pose-level refinement stays the start (and the result for pose files, which hold no corners); this step
replaces X, base_T_target, the offset, the uncertainty, the residuals, the cross-validation and the observability
of the :class:`calib.result.Calibration` with those of the corner-level fit.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

from numpy.typing import ArrayLike

from calib.crossval import check_fold_sigmas, cross_validate
from calib.errors import CalibrationError, NotConvergedError
from calib.observability import analyse_observability
from calib.options import DEFAULT_FOLDS
from calib.refine_corners import CornerObservations, CornerRefinement, CornerRefinementOptions, refine_corners
from calib.result import Calibration, honour_observability, uncertainty_from_refinement, widen_to_folds
from common.stopwatch import timed

log = logging.getLogger(__name__)

#: the corner-level fit may move the pose-level offset by at most this much (else it left its basin)
MAX_OFFSET_CHANGE_S = 0.05


@dataclass(frozen=True)
class LineDelay:
    """The rolling shutter's line delay for the corner-level refinement: ``value_s`` (the start when estimated),
    ``estimate``, and where it came from (``"estimated"``, ``"given"``, ``"metadata"``, ``"global shutter"``)."""

    value_s: float = 0.0
    estimate: bool = True
    source: str = "estimated"

    def __post_init__(self) -> None:
        if not (self.value_s >= 0.0):
            raise CalibrationError(f"a line delay cannot be negative or NaN: {self.value_s * 1e6} us")


def refine_on_corners(
    cal: Calibration,
    corners: CornerObservations,
    K: ArrayLike,
    D: ArrayLike | None,
    line_delay: LineDelay | None = None,
    *,
    estimate_intrinsics: bool = False,
    folds: int = DEFAULT_FOLDS,
) -> tuple[Calibration, CornerRefinement]:
    """The pose-level ``refined`` result ``cal`` refined on the corners (module docstring).

    ``corners`` are stamped as ``cal.eye`` is (the frame stamps the pose-level result's offset refers to);
    ``K``, ``D`` are the intrinsics they were detected with.
    """
    if cal.method != "refined" or cal.refinement is None or cal.hand is None or cal.eye is None:
        raise CalibrationError(f"--refine corners refines the 'refined' result (got method {cal.method})")
    if "clock_drift" in cal.refinement.parameters:
        raise CalibrationError("--refine corners does not estimate a clock drift; use --refine poses with --drift")
    elapsed: dict[str, float] = {}
    with timed(elapsed, "corner_refinement"):
        ld = line_delay or LineDelay()
        estimate_offset = "time_offset_s" in cal.refinement.parameters
        options = CornerRefinementOptions(
            estimate_offset=estimate_offset, line_delay_s=ld.value_s, estimate_line_delay=ld.estimate,
            estimate_intrinsics=estimate_intrinsics,
            fixed_translation_m=dict(cal.refinement.fixed_translation_m or {}),
        )  # fmt: skip
        res = refine_corners(cal.hand, corners, K, D, cal.hand_T_eye, cal.base_T_target, cal.time_offset_s, options,
                             eye=cal.eye)  # fmt: skip
        r = res.refinement
        if abs(r.time_offset_s - cal.time_offset_s) > MAX_OFFSET_CHANGE_S:
            raise NotConvergedError(
                f"the corner-level refinement moved the offset by {(r.time_offset_s - cal.time_offset_s) * 1e3:.1f}"
                f" ms (more than {MAX_OFFSET_CHANGE_S * 1e3:.0f} ms): the pose-level result was not in its basin"
            )
    with timed(elapsed, "corner_cross_validation"):
        cv = cross_validate(cal.hand, cal.eye, r, folds=folds, estimate_offset=estimate_offset) if folds >= 2 else None
    uncertainty = uncertainty_from_refinement(r)
    fixed = cal.quality.observability.fixed if cal.quality.observability is not None else ()
    observability = analyse_observability(r.spread.information, r.hand_T_eye, estimate_offset=estimate_offset,
                                          fixed=fixed)  # fmt: skip
    uncertainty = honour_observability(uncertainty, observability)
    # the time folds judged against this result's sigma, in place of the pose-level result's (its check and its note)
    fold_check = check_fold_sigmas(cv, uncertainty.rotation_rad, uncertainty.translation_m)
    uncertainty = widen_to_folds(uncertainty, fold_check) or uncertainty
    pose_notes = cal.quality.fold_check.notes() if cal.quality.fold_check is not None else []
    warnings = tuple(w for w in cal.quality.warnings if w not in pose_notes)
    warnings += tuple(fold_check.notes()) if fold_check is not None else ()
    quality = dataclasses.replace(
        cal.quality, rotation_residual_rad=r.rotation_residual_rad, translation_residual_m=r.translation_residual_m,
        residual_t_s=r.residual_t_s, cross_validation=cv, observability=observability, fold_check=fold_check,
        warnings=warnings, elapsed_s={**cal.quality.elapsed_s, **elapsed},
    )  # fmt: skip
    log.info("corner-level refinement: %d frames, %d corners, %.3f px noise, line delay %.2f us (%s)",
             res.frames, res.corners, res.noise_px, res.line_delay_s * 1e6, ld.source)  # fmt: skip
    out = dataclasses.replace(
        cal, hand_T_eye=r.hand_T_eye, base_T_target=r.base_T_target, time_offset_s=r.time_offset_s,
        uncertainty=uncertainty, refinement=r, quality=quality,
    )  # fmt: skip
    return out, res
