"""Pose conventions of the input streams: each may be given as meant (``base_T_hand``, ``target_T_eye``) or
inverted (``hand_T_base``, ``eye_T_target``, as ``solvePnP`` returns and as many users' files hold).

Inverting a stream does not change its screw invariants (a screw and its inverse have the same angle and pitch),
so the time offset is found whatever the conventions; what breaks is the rigid loop. Two facts decide:

* **Fit.** With one stream inverted no rigid ``X`` explains the data: the residuals are far above the streams'
  own noise, measured from the streams themselves (the high-frequency part: third differences, which smooth motion
  does not reach). Only then (cheap: nothing runs on good data) the other conventions are fitted on the
  synchronised samples (OpenCV's Park on a well-spread subset, then the absolute residuals).
* **Which of a pair.** The four conventions form two pairs that fit *equally well*: inverting both streams turns
  ``inv(Y) H X = E`` into ``inv(X) inv(H) Y = inv(E)``, a perfect fit with the roles of ``hand_T_eye`` and
  ``base_T_target`` swapped (the drone flights whose "hand-eye transform" came out 1-2 m long). Within a pair the
  one whose ``hand_T_eye`` is the shorter is taken: a result with ``|t_X|`` over :data:`SWAP_MIN_M` and
  :data:`SWAP_RATIO` times ``|t_Y|`` is what swapped roles produce, and is refused with the flags that swap back.

The check reports the flags to use (relative to the files as read); :func:`calibrate_in_conventions` (the
pipeline's retry) refuses (:class:`ConventionError`, or a quality problem when a result was computed) or, with
``auto_convention``, uses them and warns.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from calib import se3
from calib.classic import solve_classic
from calib.errors import CalibrationError, ConventionError, InsufficientMotionError, NotConvergedError
from calib.options import DEFAULT_MAX_OFFSET_S, CalibrationOptions
from calib.stats import mad_sigma, noise_blocks
from calib.streams import PoseStream, slow_stream_name
from calib.sync import estimate_time_offset
from calib.synchronised import synchronised_samples
from common.units import NS_PER_S

if TYPE_CHECKING:
    from calib.result import Calibration

__all__ = ["ConventionError", "calibrate_in_conventions", "check_convention"]

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: residuals above this many times the streams' own noise are suspicious (the real ETH sets are at 1.3-1.5)
SUSPICIOUS_RATIO = 5.0
#: another convention is taken only when its residual-over-noise is this many times smaller
CLEARLY_BETTER = 4.0
#: a hand_T_eye longer than this and SWAP_RATIO times base_T_target looks like swapped roles
SWAP_MIN_M = 0.25
SWAP_RATIO = 2.0
#: both streams inverted under a drifting fixed frame: hand_T_eye from the first and the second half of the recording
#: (relative motions, :func:`split_consistency`) moves SPLIT_RATIO times more, in rotation and in translation, in
#: the convention as used than with both streams inverted, and at least SPLIT_MIN_RAD (simulation with 1 % drift:
#: 7-30x and 11-60x; the ETH recordings in the right convention: 1.7-1.9x and 0.9x)
SPLIT_RATIO = 4.0
SPLIT_MIN_RAD = float(np.deg2rad(0.5))
#: noise floors (per axis) so that noise-free simulations do not divide by zero
_NOISE_FLOOR = (5e-5, 5e-6)
#: the median of |v| for v ~ N(0, s^2 I_3) is 1.5382 s
_MEDIAN_CHI3 = 1.5382


def flags_text(invert_hand: bool, invert_eye: bool) -> str:
    """The command-line flags for a convention (``"the files as given"`` for none)."""
    flags = [f for f, on in (("--invert-hand", invert_hand), ("--invert-eye", invert_eye)) if on]
    return " ".join(flags) if flags else "the files as given (no --invert-hand / --invert-eye)"


def invert_stream(stream: PoseStream, flag: str) -> PoseStream:
    """The stream with every pose inverted (``fixed_T_moving`` <-> ``moving_T_fixed``), noting why."""
    return PoseStream(stream.t_ns, se3.inv(stream.poses), stream.name, (*stream.notes, f"inverted ({flag})"))


def apply_convention(
    hand: PoseStream, eye: PoseStream, invert_hand: bool, invert_eye: bool
) -> tuple[PoseStream, PoseStream]:
    return (
        invert_stream(hand, "--invert-hand") if invert_hand else hand,
        invert_stream(eye, "--invert-eye") if invert_eye else eye,
    )


def high_frequency_noise(poses: FloatArray) -> tuple[float, float]:
    """Per-axis white noise of a pose stream (rad, m) from its third differences (std ``sqrt(20) s``).

    Third differences cancel motion up to constant acceleration, so what remains at camera and robot rates is the
    measurement noise; the MAD ignores outliers. Streams longer than :data:`calib.stats.NOISE_SAMPLES` are measured on
    blocks of :data:`calib.stats.NOISE_BLOCK` consecutive samples spread evenly over them.
    """
    p = np.asarray(poses, dtype=np.float64)
    if len(p) < 5:
        return float("nan"), float("nan")
    index = noise_blocks(len(p))
    blocks = p[None] if index is None else p[index]
    rot = blocks[:, :, :3, :3]
    steps = se3.rotvec_from_matrix(np.swapaxes(rot[:, :-1], -1, -2) @ rot[:, 1:])
    d3_rot = (steps[:, 2:] - 2.0 * steps[:, 1:-1] + steps[:, :-2]).reshape(-1, 3)
    x = blocks[:, :, :3, 3]
    d3_pos = (x[:, 3:] - 3.0 * x[:, 2:-1] + 3.0 * x[:, 1:-2] - x[:, :-3]).reshape(-1, 3)
    return mad_sigma(d3_rot) / np.sqrt(20.0), mad_sigma(d3_pos) / np.sqrt(20.0)


@dataclass(frozen=True)
class _StreamsNoise:
    """:func:`high_frequency_noise` of a hand and an eye stream (rad, m), measured once."""

    hand: tuple[float, float]
    eye: tuple[float, float]

    @classmethod
    def of(cls, hand_poses: FloatArray, eye_poses: FloatArray) -> _StreamsNoise:
        return cls(high_frequency_noise(hand_poses), high_frequency_noise(eye_poses))

    def expected(self, lever_m: float) -> tuple[float, float]:
        """:func:`expected_residual` for the lever arm ``lever_m``."""
        (hr, ht), (er, et) = self.hand, self.eye
        lever = float(lever_m)
        rot = max(float(np.hypot(hr, er)), _NOISE_FLOOR[0])
        trans = max(float(np.sqrt(ht**2 + et**2 + (hr * lever) ** 2)), _NOISE_FLOOR[1])
        return rot, trans


def expected_residual(hand_poses: FloatArray, eye_poses: FloatArray, lever_m: float) -> tuple[float, float]:
    """Per-axis residual a rigid fit should reach given the streams' own noise (rad, m): both streams' noise,
    and the hand's rotation noise on the lever arm ``lever_m = |t_X|``."""
    return _StreamsNoise.of(hand_poses, eye_poses).expected(lever_m)


def per_axis_from_norms(norms: FloatArray) -> float:
    """Robust per-axis sigma from the magnitudes of 3-D residuals."""
    return float(np.median(np.asarray(norms))) / _MEDIAN_CHI3 if len(norms) else float("nan")


@dataclass(frozen=True)
class ConventionFit:
    """How one convention (flags relative to the files) fits: residual and expected noise per axis."""

    invert_hand: bool
    invert_eye: bool
    residual_rotation_rad: float
    residual_translation_m: float
    noise_rotation_rad: float
    noise_translation_m: float
    hand_eye_m: float  # |t| of the fitted hand_T_eye
    target_m: float  # |t| of the fitted base_T_target

    @property
    def ratio(self) -> float:
        """Residual over expected noise (the worse of rotation and translation)."""
        return max(
            self.residual_rotation_rad / self.noise_rotation_rad,
            self.residual_translation_m / self.noise_translation_m,
        )

    @property
    def flags(self) -> str:
        return flags_text(self.invert_hand, self.invert_eye)

    def summary(self) -> dict[str, object]:
        return {
            "invert_hand": self.invert_hand,
            "invert_eye": self.invert_eye,
            "residual_rotation_deg": round(float(np.rad2deg(self.residual_rotation_rad)), 5),
            "residual_translation_mm": round(self.residual_translation_m * 1e3, 4),
            "noise_rotation_deg": round(float(np.rad2deg(self.noise_rotation_rad)), 5),
            "noise_translation_mm": round(self.noise_translation_m * 1e3, 4),
            "residual_over_noise": round(self.ratio, 2),
            "hand_T_eye_length_m": round(self.hand_eye_m, 4),
            "base_T_target_length_m": round(self.target_m, 4),
        }


@dataclass(frozen=True)
class ConventionCheck:
    """Result of :func:`check_convention` (``quality.convention``).

    ``given`` is the convention used (the user's flags), ``result`` its fit; ``fits`` the alternatives fitted
    (empty when the residuals were not suspicious); ``suggested`` the flags to use instead, or None;
    ``adopted`` whether the calibration was recomputed with them (``auto_convention``).
    """

    given: tuple[bool, bool]
    result: ConventionFit | None
    fits: tuple[ConventionFit, ...]
    suggested: tuple[bool, bool] | None
    reason: str
    adopted: bool = False

    @property
    def checked(self) -> bool:
        return bool(self.fits)

    def problems(self) -> list[str]:
        if self.suggested is None or self.adopted:
            return []
        return [
            f"pose convention: {self.reason}; rerun with {flags_text(*self.suggested)} (or --auto-convention to use it)"
        ]

    def items(self) -> list[str]:
        """Short statements: the fit as used, the alternatives when fitted, the suggestion."""
        used = flags_text(*self.given)
        if self.result is None:
            out = [f"{used}: no rigid fit"]
        else:
            out = [f"{used}: residual {self.result.ratio:.1f} x the streams' own noise"]
        if self.checked:
            out.append("other conventions: " + ", ".join(f"{f.flags}: {f.ratio:.1f} x" for f in self.fits))
        if self.suggested is not None:
            verb = "USED" if self.adopted else "suggested"
            out.append(f"{verb}: {flags_text(*self.suggested)} ({self.reason})")
        return out

    def describe(self) -> list[str]:
        """Console lines."""
        return [f"{'convention' if i == 0 else '':<13}  {item}" for i, item in enumerate(self.items())]

    def summary(self) -> dict[str, object]:
        return {
            "given": {"invert_hand": self.given[0], "invert_eye": self.given[1]},
            "fit": None if self.result is None else self.result.summary(),
            "checked_alternatives": [f.summary() for f in self.fits],
            "suggested": None
            if self.suggested is None
            else {
                "invert_hand": self.suggested[0],
                "invert_eye": self.suggested[1],
                "flags": flags_text(*self.suggested),
            },
            "adopted": self.adopted,
            "reason": self.reason,
            "thresholds": {
                "suspicious_residual_over_noise": SUSPICIOUS_RATIO,
                "clearly_better_factor": CLEARLY_BETTER,
                "swap_min_m": SWAP_MIN_M,
                "swap_ratio": SWAP_RATIO,
            },
        }


def quick_fit(
    base_T_hands: FloatArray,
    target_T_eyes: FloatArray,
    flags: tuple[bool, bool],
    hand_stream: FloatArray,
    eye_stream: FloatArray,
) -> ConventionFit | None:
    """Rigid fit of synchronised poses (already in the convention ``flags``): Park on a well-spread subset,
    base_T_target by the chordal mean, per-axis residuals over all samples, against the expected noise of the
    whole streams (``hand_stream``, ``eye_stream``, same convention). None when OpenCV cannot solve."""
    try:
        sol = solve_classic(base_T_hands, target_T_eyes, "park", max_poses=40)
    except CalibrationError as exc:
        log.debug("convention %s: no fit (%s)", flags, exc)
        return None
    noise = expected_residual(hand_stream, eye_stream, float(np.linalg.norm(sol.hand_T_eye[:3, 3])))
    x, y = _polish(base_T_hands, target_T_eyes, sol.hand_T_eye, sol.base_T_target, noise)
    pred = se3.inv(y) @ base_T_hands @ x
    rot = per_axis_from_norms(se3.rotation_error_rad(target_T_eyes, pred))
    trans = per_axis_from_norms(se3.translation_error(target_T_eyes, pred))
    noise = expected_residual(hand_stream, eye_stream, float(np.linalg.norm(x[:3, 3])))
    return ConventionFit(
        flags[0], flags[1], rot, trans, noise[0], noise[1],
        float(np.linalg.norm(x[:3, 3])), float(np.linalg.norm(y[:3, 3])),
    )  # fmt: skip


def _polish(
    hands: FloatArray, eyes: FloatArray, x0: FloatArray, y0: FloatArray, noise: tuple[float, float]
) -> tuple[FloatArray, FloatArray]:
    """A few robust Gauss-Newton steps on the absolute residual ``inv(Y) H X`` vs ``E`` from Park's answer (which
    minimises a relative-motion criterion), so that every convention is judged by the same residual."""
    step = max(1, len(hands) // 150)
    h, e = hands[::step], eyes[::step]
    e_rot_t = np.swapaxes(e[:, :3, :3], 1, 2)

    def residual(p: FloatArray) -> FloatArray:
        x = x0 @ se3.exp(p[:6])
        y = y0 @ se3.exp(p[6:])
        pred = se3.inv(y) @ h @ x
        rot = se3.rotvec_from_matrix(e_rot_t @ pred[:, :3, :3]) / noise[0]
        return np.concatenate([rot.ravel(), ((pred[:, :3, 3] - e[:, :3, 3]) / noise[1]).ravel()])

    res = least_squares(
        residual, np.zeros(12), loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=15, tr_solver="lsmr"
    )
    return x0 @ se3.exp(res.x[:6]), y0 @ se3.exp(res.x[6:])


def split_consistency(
    base_T_hands: FloatArray, target_T_eyes: FloatArray, t_s: FloatArray, parts: int = 2
) -> tuple[float, float]:
    """How far hand_T_eye moves between ``parts`` contiguous time parts of synchronised samples: the solver of
    [13] on each part's relative motions (spans up to 2 s, which a drifting fixed frame does not reach); the largest
    rotation (rad) and translation (m) difference between parts. In the right convention X is the same in every
    part whatever the fixed frames do; with both streams inverted the fitted "X" is base_T_target composed with the
    eye frame's drift, which moves from part to part (module docstring)."""
    from calib.handeye import solve_handeye_screw
    from calib.pairs import select_motion_pairs

    edges = np.linspace(t_s[0], t_s[-1], parts + 1)
    xs = []
    for a, b in itertools.pairwise(edges):
        k = (t_s >= a) & (t_s <= b)
        pairs = select_motion_pairs(base_T_hands[k], target_T_eyes[k], t_s[k], spans_s=(0.25, 0.5, 1.0, 2.0))
        xs.append(solve_handeye_screw(pairs, interpolated="hand", min_axis_spread_deg=0.0).hand_T_eye)
    rot = max(float(se3.rotation_error_rad(xs[i], xs[j])) for i in range(parts) for j in range(i + 1, parts))
    trans = max(float(se3.translation_error(xs[i], xs[j])) for i in range(parts) for j in range(i + 1, parts))
    return rot, trans


def _both_inverted_under_drift(hand_at: FloatArray, eye_at: FloatArray, t_s: FloatArray) -> str | None:
    """The reason to invert both streams when hand_T_eye moves between the halves of the recording as used and
    holds still with both inverted (:data:`SPLIT_RATIO`, :data:`SPLIT_MIN_RAD`), else None."""
    try:
        g_rot, g_trans = split_consistency(hand_at, eye_at, t_s)
        f_rot, f_trans = split_consistency(se3.inv(hand_at), se3.inv(eye_at), t_s)
    except CalibrationError as exc:
        log.debug("split consistency not measured: %s", exc)
        return None
    log.debug("split: as used %.3f deg %.2f mm, both inverted %.3f deg %.2f mm", np.rad2deg(g_rot), g_trans * 1e3,
              np.rad2deg(f_rot), f_trans * 1e3)  # fmt: skip
    if g_rot > SPLIT_MIN_RAD and g_rot > SPLIT_RATIO * f_rot and g_trans > SPLIT_RATIO * f_trans:
        return (
            f"hand_T_eye moves {np.rad2deg(g_rot):.2f} deg / {g_trans * 1e3:.1f} mm between the two halves of the "
            f"recording and only {np.rad2deg(f_rot):.2f} deg / {f_trans * 1e3:.1f} mm with both streams inverted: "
            "a drifting fixed frame seen through both inverted streams"
        )
    return None


def swapped_roles(fit: ConventionFit, long_hand_eye: bool = False) -> bool:
    """The size rule: the transform the set-up expects to be the shorter comes out over :data:`SWAP_MIN_M` and
    :data:`SWAP_RATIO` times the other (what inverting both streams produces: module docstring)."""
    short_m, long_m = (fit.target_m, fit.hand_eye_m)
    if long_hand_eye:
        short_m, long_m = long_m, short_m
    return long_m > SWAP_MIN_M and long_m > SWAP_RATIO * short_m


def _swap_reason(fit: ConventionFit) -> str:
    return (
        f"hand_T_eye comes out {fit.hand_eye_m:.2f} m long and base_T_target {fit.target_m:.2f} m: "
        "the fit is as good with both streams inverted and the two transforms' roles swapped"
    )


def check_convention(
    hand: PoseStream,
    eye: PoseStream,
    given: tuple[bool, bool],
    *,
    hand_at: FloatArray,
    eye_at: FloatArray,
    result: ConventionFit | None,
    long_hand_eye: bool = False,
    t_s: FloatArray | None = None,
    frame_drifts: bool = False,
) -> ConventionCheck:
    """Decide whether another convention fits clearly better (see the module docstring).

    Parameters
    ----------
    hand, eye : the streams in the convention ``given`` (used for their own noise).
    given : the user's (invert_hand, invert_eye).
    hand_at, eye_at : (K, 4, 4) synchronised samples of those streams (the faster interpolated at the slower).
    result : the calibration's own fit in ``given`` (None when it failed).
    long_hand_eye : the set-up makes hand_T_eye the longer of the two transforms (eye-to-hand's solver form:
        ``base_T_camera`` against ``flange_T_target``), so the size test for swapped roles runs the other way.
    t_s : (K,) times of ``hand_at`` / ``eye_at``: with them, residuals that no single inversion explains are also
        tested for both streams inverted under a drifting fixed frame (:func:`split_consistency`);
    frame_drifts : the eye stream's fixed frame was found drifting (:mod:`calib.drift`; the result then comes from
        relative motions, whose residuals match the noise in either convention of the pair): test that too.
    """
    flip = (not given[0], not given[1])
    if result is not None and result.ratio <= SUSPICIOUS_RATIO:
        if swapped_roles(result, long_hand_eye):
            return ConventionCheck(given, result, (), flip, _swap_reason(result))
        drifting = None if t_s is None or not frame_drifts else _both_inverted_under_drift(hand_at, eye_at, t_s)
        if drifting is not None:
            return ConventionCheck(given, result, (), flip, drifting)
        return ConventionCheck(given, result, (), None, "the residuals match the streams' own noise")
    fits: list[ConventionFit] = []
    # Inverting both streams fits exactly as well as neither (module docstring): only the single flips are new,
    # and the convention as used is fitted only when the calibration itself failed.
    candidates = [(flip[0], given[1]), (given[0], flip[1])]
    for flags in [given, *candidates] if result is None else candidates:
        h = hand_at if flags[0] == given[0] else se3.inv(hand_at)
        e = eye_at if flags[1] == given[1] else se3.inv(eye_at)
        hs = hand.poses if flags[0] == given[0] else se3.inv(hand.poses)
        es = eye.poses if flags[1] == given[1] else se3.inv(eye.poses)
        fit = quick_fit(h, e, flags, hs, es)
        if fit is not None:
            fits.append(fit)
    as_given = next((f for f in fits if (f.invert_hand, f.invert_eye) == given), None)
    reference = as_given.ratio if as_given is not None else (result.ratio if result is not None else np.inf)
    others = [f for f in fits if (f.invert_hand, f.invert_eye) not in (given, flip)]
    if not others:
        return ConventionCheck(given, result, tuple(fits), None, "no other convention could be fitted")
    best_ratio = min(f.ratio for f in others)
    if not best_ratio * CLEARLY_BETTER <= reference:
        # No single inversion is better; the size rule holds whatever the residuals (a drifting fixed frame, or
        # noisy streams, keep both pairs' residuals high alike).
        sized = result if result is not None else as_given
        if sized is not None and swapped_roles(sized, long_hand_eye):
            return ConventionCheck(given, result, tuple(fits), flip, _swap_reason(sized))
        drifting = None if t_s is None else _both_inverted_under_drift(hand_at, eye_at, t_s)
        if drifting is not None:
            return ConventionCheck(given, result, tuple(fits), flip, drifting)
        return ConventionCheck(
            given, result, tuple(fits), None,
            f"no other convention fits clearly better (best {best_ratio:.1f} x noise against {reference:.1f} x)",
        )  # fmt: skip

    # The two single inversions fit alike: take the one whose hand_T_eye is the shorter (the other swaps roles).
    def shortness(f: ConventionFit) -> float:  # of the transform the set-up expects to be the shorter
        return f.target_m / max(f.hand_eye_m, 1e-9) if long_hand_eye else f.hand_eye_m / max(f.target_m, 1e-9)

    pick = min(others, key=shortness)
    reason = (
        f"no rigid hand_T_eye fits the streams as used (residual {reference:.0f} x their own noise), "
        f"with {pick.flags} it is {pick.ratio:.1f} x"
    )
    return ConventionCheck(given, result, tuple(fits), (pick.invert_hand, pick.invert_eye), reason)


#: a calibration of streams in the conventions given (:func:`calib.pipeline._calibrate_streams`), with the callback
#: it calls on CHESS's start (``base_T_hands``, ``target_T_eyes``, X, base_T_target)
InitialSolution = Callable[[FloatArray, FloatArray, FloatArray, FloatArray], None]
Solve = Callable[[PoseStream, PoseStream, CalibrationOptions, InitialSolution | None], "Calibration"]


def calibrate_in_conventions(
    hand: PoseStream, eye: PoseStream, options: CalibrationOptions, long_hand_eye: bool, solve: Solve
) -> Calibration:
    """``solve`` in the conventions the options give (``invert_hand``, ``invert_eye``), checked for another that
    fits (``check_convention``), and refused or (``auto_convention``) recalibrated in the one found, with a warning.

    A refusal: :class:`ConventionError` when nothing could be calibrated, else a problem in ``quality.convention``.
    ``long_hand_eye``: X is expected to be the longer transform (eye-to-hand's solver form, :mod:`calib.setups`),
    which turns the size test for swapped roles round.
    """

    def run(h: PoseStream, e: PoseStream, on_initial_solution: InitialSolution | None = None) -> Calibration:
        return solve(h, e, options, on_initial_solution)

    checking = options.check_convention
    given = (options.invert_hand, options.invert_eye)
    hand_c, eye_c = apply_convention(hand, eye, *given)
    early_check = _EarlyConventionCheck(hand_c, eye_c, given, long_hand_eye)
    failure: CalibrationError | None = None
    early: ConventionCheck | None = None
    try:
        cal: Calibration | None = run(hand_c, eye_c, on_initial_solution=early_check if checking else None)
    except (InsufficientMotionError, NotConvergedError) as exc:
        if not checking:
            raise
        cal, failure = None, exc
    except _ConventionFound as found:
        cal, early = None, found.check
    if not checking and cal is not None:
        return cal
    clock = time.perf_counter()
    check = early or _check_convention(hand_c, eye_c, given, cal, options, long_hand_eye, early_check.noise)
    log.debug("convention check %.3f s: %s", time.perf_counter() - clock, check.reason)
    if check.suggested is not None and options.auto_convention:
        adopted = run(*apply_convention(hand, eye, *check.suggested))
        note = f"pose convention: used {flags_text(*check.suggested)}, because {check.reason}"
        q = dataclasses.replace(
            adopted.quality,
            convention=dataclasses.replace(check, adopted=True),
            warnings=(*adopted.quality.warnings, note),
        )
        return dataclasses.replace(adopted, quality=q)
    if cal is None:
        if check.suggested is not None:
            raise ConventionError(check.problems()[0], check.suggested) from failure
        if failure is None:  # pragma: no cover - early_check raises only with a suggestion
            raise CalibrationError(check.reason)
        raise failure
    return dataclasses.replace(cal, quality=dataclasses.replace(cal.quality, convention=check))


class _EarlyConventionCheck:
    """On CHESS's start: stop before the refinement when no rigid X fits and another convention does
    (raises :class:`_ConventionFound`)."""

    def __init__(self, hand_c: PoseStream, eye_c: PoseStream, given: tuple[bool, bool], long_hand_eye: bool) -> None:
        self.hand_c, self.eye_c, self.given, self.long_hand_eye = hand_c, eye_c, given, long_hand_eye

    @functools.cached_property
    def noise(self) -> _StreamsNoise:
        """The streams' noise, measured once for this check and the one after the calibration."""
        return _StreamsNoise.of(self.hand_c.poses, self.eye_c.poses)

    def __call__(self, hand_q: FloatArray, eye_q: FloatArray, x: FloatArray, y: FloatArray) -> None:
        hand_c, eye_c, given = self.hand_c, self.eye_c, self.given
        step = max(1, len(hand_q) // 1000)
        h, e = hand_q[::step], eye_q[::step]
        pred = se3.inv(y) @ h @ x
        lever = float(np.linalg.norm(x[:3, 3]))
        noise = self.noise.expected(lever)
        start = ConventionFit(
            given[0], given[1], per_axis_from_norms(se3.rotation_error_rad(e, pred)),
            per_axis_from_norms(se3.translation_error(e, pred)), noise[0], noise[1], lever,
            float(np.linalg.norm(y[:3, 3])),
        )  # fmt: skip
        if start.ratio > SUSPICIOUS_RATIO:
            found = check_convention(hand_c, eye_c, given, hand_at=h, eye_at=e, result=start,
                                        long_hand_eye=self.long_hand_eye)  # fmt: skip
            if found.suggested is not None and found.fits:
                raise _ConventionFound(found)


class _ConventionFound(Exception):
    """Raised from CHESS's start to skip the refinement when another convention fits (not a user error)."""

    def __init__(self, check: ConventionCheck) -> None:
        super().__init__(check.reason)
        self.check = check


def _check_convention(
    hand: PoseStream,
    eye: PoseStream,
    given: tuple[bool, bool],
    cal: Calibration | None,
    options: CalibrationOptions,
    long_hand_eye: bool,
    noise: _StreamsNoise,
) -> ConventionCheck:
    """:func:`calib.convention.check_convention` on the streams as used, with ``cal``'s own fit (None: failed);
    ``noise``: the streams' (:class:`_StreamsNoise`)."""
    result = None
    time_offset_s, max_offset_s = options.time_offset_s, options.max_offset_s
    drifts = cal is not None and cal.quality.fixed_frame_drift is not None and cal.quality.fixed_frame_drift.detected
    if cal is not None:
        lever = float(np.linalg.norm(cal.hand_T_eye[:3, 3]))
        expected = noise.expected(lever)
        result = ConventionFit(
            given[0], given[1], per_axis_from_norms(cal.quality.rotation_residual_rad),
            per_axis_from_norms(cal.quality.translation_residual_m), expected[0], expected[1], lever,
            float(np.linalg.norm(cal.base_T_target[:3, 3])),
        )  # fmt: skip
        # The cross-correlation's offset: a refinement in the wrong convention may have dragged its own.
        offset = cal.time_offset_s if cal.offset_estimate is None else float(cal.offset_estimate.offset_s)
    elif time_offset_s is not None:
        offset = time_offset_s
    else:  # the offset does not depend on the conventions (screw invariants are inversion-invariant)
        if max_offset_s is None:
            max_offset_s = min(DEFAULT_MAX_OFFSET_S, 0.5 * min(hand.duration_s, eye.duration_s))
        est = estimate_time_offset(hand, eye, max_offset_s=max_offset_s, min_peak=0.0, max_ambiguity=float("inf"))
        offset = float(est.offset_s)
    origin_ns = int(hand.t_ns[0])
    slow_name = slow_stream_name(hand, eye)
    hand_at, eye_at, t_at = synchronised_samples(hand, eye.shifted(int(round(offset * NS_PER_S))), origin_ns, slow_name)
    step = max(1, len(hand_at) // 1000)
    return check_convention(
        hand, eye, given, hand_at=hand_at[::step], eye_at=eye_at[::step], result=result, long_hand_eye=long_hand_eye,
        t_s=t_at[::step], frame_drifts=drifts,
    )  # fmt: skip
