"""The console summary of a result whose sigma the folds widened: the shown sigma is the fold-implied one and the
model's is printed beside it."""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.crossval import check_fold_sigmas
from calib.options import CalibrationOptions
from calib.result import widen_to_folds
from calib.simulation import World, perturb_poses
from calib.stops import Stops, calibrate_stops
from station.report.text import format_calibration


def test_a_widened_sigma_is_printed_with_the_models_beside_it() -> None:
    rng = np.random.default_rng(4)
    world = World.random(rng)
    t = np.linspace(0.0, 60.0, 10)
    eyes = perturb_poses(world.target_T_eye(t), np.deg2rad(0.2), 0.0005, rng)
    cal = calibrate_stops(Stops.from_poses(world.base_T_hand(t), eyes), CalibrationOptions(check_convention=False))
    u, cv = cal.uncertainty, cal.quality.cross_validation
    assert u is not None and cv is not None
    assert "widened" not in format_calibration(cal)
    fold_mm = np.array([9.0, 8.0, 7.0])  # folds far wider than the model's ~1 mm
    wide = dataclasses.replace(cv, fold_z_rms={"rotation": 1.0, "translation": 4.0},
                               fold_sigma_translation_m=fold_mm * 1e-3)  # fmt: skip
    check = check_fold_sigmas(wide, u.rotation_rad, u.translation_m)
    shown = dataclasses.replace(cal, uncertainty=widen_to_folds(u, check),
                                quality=dataclasses.replace(cal.quality, fold_check=check))  # fmt: skip
    text = format_calibration(shown)
    assert "translation widened to the fold-implied sigma" in text
    assert "± [9.000, 8.000, 7.000]" in text  # the translation line shows the folds' sigma
    model = ", ".join(f"{v:.3f}" for v in u.translation_m * 1e3)
    assert f"the model's: [{model}] mm" in text
    assert any("refits leaving one stop out" in p.message for p in shown.quality.problems())
