"""[motion]'s noise keys reach the planner's noise model, and bad ones are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from calib.motion.limits import SHIFT_PX, TIMING_S, PlanningProblem
from calib.motion.planner import flange_information
from station.config import load_config
from station.errors import ConfigError
from station.motion.setup import nominal_rig, planning_problem


def _problem(*overrides: str) -> PlanningProblem:
    config = load_config("sim", list(overrides))
    return planning_problem(config, nominal_rig(config))


def test_defaults_are_the_twins() -> None:
    c = _problem().corners
    assert c.shift_px == SHIFT_PX and c.timing_s == TIMING_S


def test_measured_persisting_errors_replace_the_defaults() -> None:
    p = _problem("motion.corner_shift_px=[0.002, 0.001]", "motion.frame_time_error_ms=0.013",
                 "motion.corner_noise_px=0.05")  # fmt: skip
    assert p.corners.shift_px == (0.002, 0.001)
    assert p.corners.timing_s == pytest.approx(13e-6)
    assert p.corners.pixel_px == 0.05


def test_no_persisting_errors_leave_no_middle() -> None:
    """With both at 0 the prediction is white noise and the floor: the planner builds no persisting-error middle."""
    p = _problem("motion.corner_shift_px=[0, 0]", "motion.frame_time_error_ms=0")
    t = np.array([0.0, 0.5])
    flanges = np.repeat(p.base_T_flange_start[None], 2, axis=0)
    _, _, middle = flange_information(p, t, flanges, np.zeros((2, 3)), np.zeros((2, 3)), None, estimate_offset=True)
    assert middle is None
    _, _, middle = flange_information(_problem(), t, flanges, np.zeros((2, 3)), np.zeros((2, 3)), None,
                                      estimate_offset=True)  # fmt: skip
    assert middle is not None


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("motion.corner_shift_px=[0.1]", "corner_shift_px"),
        ("motion.corner_shift_px=[2.0, 0.0]", "corner_shift_px"),
        ("motion.frame_time_error_ms=-1", "frame_time_error_ms"),
    ],
)
def test_bad_noise_keys_are_named(override: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        load_config("sim", [override])
