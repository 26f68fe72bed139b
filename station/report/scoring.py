"""Scoring a calibration against known ground truth (simulations, demos, benchmarks)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib import se3


@dataclass(frozen=True)
class Score:
    rotation_error_deg: float
    translation_error_mm: float
    offset_error_ms: float


def score(
    hand_T_eye: NDArray[np.float64], time_offset_s: float, true_hand_T_eye: NDArray[np.float64], true_offset_s: float
) -> Score:
    return Score(
        float(np.rad2deg(se3.rotation_error_rad(hand_T_eye, true_hand_T_eye))),
        float(se3.translation_error(hand_T_eye, true_hand_T_eye) * 1e3),
        float((time_offset_s - true_offset_s) * 1e3),
    )


def format_comparison(
    hand_T_eye: NDArray[np.float64],
    time_offset_s: float,
    true_hand_T_eye: NDArray[np.float64],
    true_offset_s: float,
    name: str = "hand_T_eye",
) -> str:
    """Estimate, truth and errors side by side (``name``: what X is, e.g. ``base_T_camera``)."""
    s = score(hand_T_eye, time_offset_s, true_hand_T_eye, true_offset_s)
    est_t, true_t = hand_T_eye[:3, 3] * 1e3, true_hand_T_eye[:3, 3] * 1e3
    est_r = se3.rotvec_from_matrix(hand_T_eye[:3, :3])
    true_r = se3.rotvec_from_matrix(true_hand_T_eye[:3, :3])
    rows = [
        f"{name:22}{'estimate':>34}{'ground truth':>34}{'error':>14}",
        f"{'translation [mm]':22}{_vec(est_t, 2):>34}{_vec(true_t, 2):>34}{s.translation_error_mm:>11.3f} mm",
        f"{'rotation vector [deg]':22}{_vec(np.rad2deg(est_r), 3):>34}{_vec(np.rad2deg(true_r), 3):>34}"
        f"{s.rotation_error_deg:>10.4f} deg",
        f"{'time offset [ms]':22}{time_offset_s * 1e3:>34.3f}{true_offset_s * 1e3:>34.3f}"
        f"{s.offset_error_ms:>+11.3f} ms",
    ]
    return "\n".join(rows)


def _vec(v: NDArray[np.float64], digits: int) -> str:
    return "[" + ", ".join(f"{x:.{digits}f}" for x in v) + "]"


def format_comparison_compact(
    hand_T_eye: NDArray[np.float64], time_offset_s: float, true_hand_T_eye: NDArray[np.float64], true_offset_s: float
) -> str:
    """Estimate, truth and errors in lines of about 70 characters (two lines per quantity), for a terminal."""
    s = score(hand_T_eye, time_offset_s, true_hand_T_eye, true_offset_s)
    est_t, true_t = hand_T_eye[:3, 3] * 1e3, true_hand_T_eye[:3, 3] * 1e3
    est_r = np.rad2deg(se3.rotvec_from_matrix(hand_T_eye[:3, :3]))
    true_r = np.rad2deg(se3.rotvec_from_matrix(true_hand_T_eye[:3, :3]))
    return "\n".join([
        f"{'translation':<12}estimate {_vec8(est_t, 3)} mm",
        f"{'':<12}truth    {_vec8(true_t, 3)} mm   error {s.translation_error_mm:.3f} mm",
        f"{'rotation':<12}estimate {_vec8(est_r, 3)} deg",
        f"{'':<12}truth    {_vec8(true_r, 3)} deg  error {s.rotation_error_deg:.4f} deg",
        f"{'time offset':<12}estimate {time_offset_s * 1e3:+.3f} ms   truth {true_offset_s * 1e3:+.3f} ms   "
        f"error {s.offset_error_ms:+.3f} ms",
    ])  # fmt: skip


def _vec8(v: NDArray[np.float64], digits: int) -> str:
    return "[" + ", ".join(f"{x:7.{digits}f}" for x in v) + "]"
