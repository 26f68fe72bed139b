"""The result of a calibration, apart from the algorithms that fill it: :class:`Calibration` (X, Y, the time
offset, the set-up), its :class:`Quality` (residuals, what to be wary of, the reasons to refuse) and its
:class:`Uncertainty` (one-sigma, from the joint refinement's covariance).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from calib.problems import Code, Problem, Scope, refusals
from calib.setups import Setup, frames
from calib.stats import summary_stats
from calib.uncertainty import HAND_FRAME_ORDER, hand_frame_covariance
from common.units import NS_PER_S

if TYPE_CHECKING:
    from calib.convention import ConventionCheck
    from calib.crossval import CrossValidation, FoldCheck
    from calib.drift import FixedFrameDrift
    from calib.observability import Observability
    from calib.pairs import MotionPairs
    from calib.recovery import RecoveredPoses
    from calib.refine import RefinementResult
    from calib.streams import PoseStream
    from calib.sync import TimeOffsetEstimate

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Uncertainty:
    """One-sigma uncertainties (from the joint refinement's covariance)."""

    time_offset_s: float
    rotation_rad: FloatArray  # (3,) about the hand frame's axes
    translation_m: FloatArray  # (3,) along the hand frame's axes
    clock_drift: float = 0.0
    #: how: "hac-sandwich" (robust, serial correlation; calib.uncertainty), the white-noise ones as a diagnostic
    method: str = "hac-sandwich"
    white_time_offset_s: float = 0.0
    white_rotation_rad: FloatArray | None = None
    white_translation_m: FloatArray | None = None
    effective_samples: float = float("nan")
    hac_bandwidth_samples: int = 0
    #: (7, 7) covariance of X (rotation, translation along the hand axes; rad, m) and the offset (s)
    covariance: FloatArray | None = None
    #: the parts (``rotation``, ``translation``) widened to the fold-implied sigma (:func:`widen_to_folds`)
    widened_to_folds: tuple[str, ...] = ()

    def summary(self) -> dict[str, Any]:
        """JSON-ready digest (``quality.uncertainty``)."""
        out: dict[str, Any] = {
            "time_offset_s": self.time_offset_s,
            "rotation_deg": np.rad2deg(self.rotation_rad).round(6).tolist(),
            "translation_mm": (self.translation_m * 1e3).round(6).tolist(),
            "clock_drift": self.clock_drift,
            "method": self.method,
            "effective_samples": None if not np.isfinite(self.effective_samples) else round(self.effective_samples, 1),
            "hac_bandwidth_samples": self.hac_bandwidth_samples,
        }
        if self.covariance is not None:
            out["covariance"] = {"order": list(HAND_FRAME_ORDER), "matrix": self.covariance.tolist()}
        if self.widened_to_folds:
            out["widened_to_fold_implied"] = list(self.widened_to_folds)
        if self.white_rotation_rad is not None and self.white_translation_m is not None:
            out["white_noise"] = {
                "time_offset_s": self.white_time_offset_s,
                "rotation_deg": np.rad2deg(self.white_rotation_rad).round(6).tolist(),
                "translation_mm": (self.white_translation_m * 1e3).round(6).tolist(),
            }
        return out


@dataclass(frozen=True)
class Quality:
    """How well the result explains the data, and what to be wary of."""

    rotation_residual_rad: FloatArray  # (K,) per slow-stream sample: measured vs predicted pose
    translation_residual_m: FloatArray  # (K,)
    residual_t_s: FloatArray  # (K,) seconds since the hand stream's first sample
    motions_used: int
    motion_stats: dict[str, Any]
    offset_peak: float | None
    offset_ambiguity: float | None
    rotation_axis_spread_deg: float
    warnings: tuple[str, ...]
    elapsed_s: dict[str, float] = field(default_factory=dict)
    cross_validation: CrossValidation | None = None
    observability: Observability | None = None
    convention: ConventionCheck | None = None
    fixed_frame_drift: FixedFrameDrift | None = None
    #: the time folds against the reported sigma (None: no folds, or the result is not the folds' fit)
    fold_check: FoldCheck | None = None
    #: the warnings that are problems of their own, typed (the time offset's; :mod:`calib.problems`)
    findings: tuple[Problem, ...] = ()

    def problems(self, scope: Scope = Scope.ANY) -> list[Problem]:
        """The reasons to refuse the result judged in ``scope`` (exit 3 in the CLI unless accepted), typed, each
        message with its numbers: of the findings, then the convention check's, the observability's and the time
        folds' problems, those :data:`calib.problems.REFUSES` refuses in ``scope`` (a library result, or
        ``calibrate-poses``: :attr:`~calib.problems.Scope.ANY`; a recording's: ``RECORDING``, held to every rule)."""
        out = list(self.findings)
        checks = ((Code.CONVENTION, self.convention), (Code.UNOBSERVABLE, self.observability),
                  (Code.FOLDS, self.fold_check))  # fmt: skip
        for code, check in checks:
            out += [] if check is None else [Problem(code, message) for message in check.problems()]
        return refusals(out, scope)

    def summary(self) -> dict[str, Any]:
        """JSON-ready digest."""
        rot_deg = np.rad2deg(self.rotation_residual_rad)
        trans_mm = self.translation_residual_m * 1e3
        return {
            "residual_rotation_deg": summary_stats(rot_deg, 6),
            "residual_translation_mm": summary_stats(trans_mm, 6),
            "residual_samples": int(len(rot_deg)),
            "motions_used": self.motions_used,
            "motion_pairs": self.motion_stats,
            "offset_correlation_peak": self.offset_peak,
            "offset_ambiguity": self.offset_ambiguity,
            "rotation_axis_spread_deg": self.rotation_axis_spread_deg,
            "warnings": list(self.warnings),
            "elapsed_s": {k: round(v, 4) for k, v in self.elapsed_s.items()},
            "cross_validation": None if self.cross_validation is None else self.cross_validation.summary(),
            **({} if self.observability is None else {"observability": self.observability.summary()}),
            **({} if self.convention is None else {"convention": self.convention.summary()}),
            **({} if self.fixed_frame_drift is None else {"fixed_frame_drift": self.fixed_frame_drift.summary()}),
            **({} if self.fold_check is None else {"fold_check": self.fold_check.summary()}),
        }


@dataclass(frozen=True)
class Calibration:
    """The result of :func:`calibrate`.

    Attributes
    ----------
    hand_T_eye : (4, 4) pose of the eye frame in the hand frame (``p_hand = hand_T_eye @ p_eye``).
    base_T_target : (4, 4) pose of the target in the hand stream's fixed frame.
    base_T_camera, flange_T_target : an eye-to-hand result's X and Y by their own names (the fields above hold
        them too, in the solver's names: renaming the fields would ripple through every reader of a result).
    time_offset_s : an eye sample stamped t was taken at hand-stream time ``t + time_offset_s``.
    clock_drift : relative eye-clock rate error (0 unless estimated), holding around ``drift_ref_ns``.
    setup : :class:`~calib.setups.Setup`; eye-to-hand where X is ``base_T_camera`` and Y ``flange_T_target`` (the
        pipeline's form of that set-up, :mod:`calib.setups`); ``hand`` / ``eye`` are the streams solved.
    """

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    time_offset_s: float
    method: str
    quality: Quality
    uncertainty: Uncertainty | None = None
    clock_drift: float = 0.0
    drift_ref_ns: int | None = None
    offset_estimate: TimeOffsetEstimate | None = None
    recovered: RecoveredPoses | None = None
    pairs: MotionPairs | None = None
    refinement: RefinementResult | None = None
    hand: PoseStream | None = None
    eye: PoseStream | None = None
    setup: Setup = Setup.EYE_IN_HAND
    #: static stops the result was calibrated from (:mod:`calib.stops`; no time offset then), 0 for streams
    stops: int = 0

    @property
    def base_T_camera(self) -> FloatArray:
        """Eye-to-hand: the fixed camera in the robot base frame (the solver's X, held in ``hand_T_eye``)."""
        return self._named(Setup.EYE_TO_HAND, "base_T_camera", self.hand_T_eye)

    @property
    def flange_T_target(self) -> FloatArray:
        """Eye-to-hand: the board in the flange frame (the solver's Y, held in ``base_T_target``)."""
        return self._named(Setup.EYE_TO_HAND, "flange_T_target", self.base_T_target)

    def _named(self, setup: Setup, name: str, value: FloatArray) -> FloatArray:
        if self.setup != setup:
            names = frames(self.setup)
            raise AttributeError(f"an {self.setup} result has no {name}: its X is {names.x_name}, Y {names.y_name}")
        return value

    def to_dict(self) -> dict[str, Any]:
        """The JSON document ``calibrate-poses --out`` writes."""
        names = frames(self.setup)
        out: dict[str, Any] = {
            names.x_name: np.round(self.hand_T_eye, 12).tolist(),
            names.y_name: np.round(self.base_T_target, 12).tolist(),
            "setup": self.setup,
            "time_offset_s": self.time_offset_s,
            "time_offset_convention": "an eye sample stamped t was taken at hand-stream time t + time_offset_s",
            "method": self.method,
            "quality": self.quality.summary(),
        }
        if self.stops:
            out["stops"] = self.stops
            out["time_offset_convention"] = "not used: calibrated from static stops"
        if self.clock_drift or self.drift_ref_ns is not None:
            out["clock_drift"] = self.clock_drift
            out["clock_drift_reference_s"] = None if self.drift_ref_ns is None else self.drift_ref_ns / NS_PER_S
        if self.uncertainty is not None:
            out["quality"]["uncertainty"] = {**self.uncertainty.summary(), "axes": f"{names.x_parent} frame"}
        if self.hand is not None and self.eye is not None:
            out["inputs"] = {
                name: {"name": s.name, "poses": len(s), "rate_hz": round(s.rate_hz, 4), "notes": list(s.notes)}
                for name, s in (("hand", self.hand), ("eye", self.eye))
            }
        return out


def uncertainty_from_refinement(r: RefinementResult) -> Uncertainty:
    """The sigmas of a joint refinement (:mod:`calib.refine`), its covariance along the hand frame's axes."""
    s = r.spread
    return Uncertainty(
        s.sigma_offset_s, s.sigma_rotation_rad, s.sigma_translation_m, s.sigma_drift,
        white_time_offset_s=s.white_sigma_offset_s, white_rotation_rad=s.white_sigma_rotation_rad,
        white_translation_m=s.white_sigma_translation_m, effective_samples=s.effective_samples,
        hac_bandwidth_samples=s.hac_bandwidth_samples,
        covariance=hand_frame_covariance(
            s.covariance, r.hand_T_eye[:3, :3], 12 if "time_offset_s" in r.parameters else None),
    )  # fmt: skip


def honour_observability(u: Uncertainty, obs: Observability) -> Uncertainty:
    """Never report a sigma below what the information matrix allows along each hand axis (a direction the
    motion does not determine shows as a huge sigma, not a small one); fixed components have none."""
    trans = np.maximum(u.translation_m, obs.marginal_sigma_translation_m())
    for f in obs.fixed:
        trans[f.axis] = 0.0
    rot = np.maximum(u.rotation_rad, obs.marginal_sigma_rotation_rad())
    return dataclasses.replace(u, translation_m=trans, rotation_rad=rot)


def widen_to_folds(u: Uncertainty | None, check: FoldCheck | None) -> Uncertainty | None:
    """The sigma shown when the folds disagree with it beyond chance (``check.widened``): per hand axis the larger
    of the reported and the fold-implied one, in those parts only (the covariance scaled alike, its correlations
    kept); ``u`` unchanged otherwise. A failing part is refused all the same (:class:`FoldCheck`); the model's
    sigma stays in ``check.reported_sigma_*``."""
    if u is None or check is None or not check.widened:
        return u
    rot, trans = u.rotation_rad.copy(), u.translation_m.copy()
    if "rotation" in check.widened:
        rot = np.fmax(rot, check.fold_sigma_rotation_rad)
    if "translation" in check.widened:
        trans = np.fmax(trans, check.fold_sigma_translation_m)
    cov = u.covariance
    if cov is not None:
        old = np.concatenate([u.rotation_rad, u.translation_m])
        scale = np.ones(len(cov))
        usable = np.isfinite(old) & (old > 0)  # an undetermined direction (inf) or a fixed one (0) stays
        scale[:6] = np.where(usable, np.concatenate([rot, trans]) / np.where(usable, old, 1.0), 1.0)
        cov = cov * np.outer(scale, scale)
    return dataclasses.replace(u, rotation_rad=rot, translation_m=trans, covariance=cov,
                               widened_to_folds=tuple(check.widened))  # fmt: skip
