"""``--refine corners`` on the pose-level result: what replaces the pose-level result's judgement."""

from __future__ import annotations

import dataclasses

import numpy as np

from calib.corner_pipeline import LineDelay, refine_on_corners
from calib.crossval import FoldCheck
from calib.pipeline import calibrate
from calib.sim_corners import CameraSim, simulate_corners
from calib.simulation import World


def test_the_corner_level_result_is_judged_by_its_own_time_folds() -> None:
    # the pose-level folds refusing their result (as a fast plan's rolling-shutter PnP poses make them, 2.5-3.0
    # sigmas on the station's live runs) say nothing of the corner-level result, which has its own folds and sigma
    sim = simulate_corners(World.random(np.random.default_rng(15)), np.random.default_rng(16), CameraSim(),
                           duration_s=10.0, time_offset_s=0.0123)  # fmt: skip
    cal = calibrate(sim.hand, sim.eye)
    refusing = FoldCheck({"rotation": 9.0, "translation": 9.0}, np.full(3, 1e-3), np.full(3, 1e-3), np.full(3, 1e-4),
                         np.full(3, 1e-4))  # fmt: skip
    assert refusing.problems()
    posed = dataclasses.replace(cal, quality=dataclasses.replace(cal.quality, fold_check=refusing))
    assert posed.quality.problems()
    out, _ = refine_on_corners(posed, sim.corners, sim.camera.K, sim.camera.D, LineDelay(0.0, False, "global shutter"))
    check, cv = out.quality.fold_check, out.quality.cross_validation
    assert check is not None and cv is not None and check.fold_z_rms == cv.fold_z_rms
    assert out.uncertainty is not None
    np.testing.assert_allclose(check.reported_sigma_translation_m, out.uncertainty.translation_m)
    np.testing.assert_allclose(check.reported_sigma_rotation_rad, out.uncertainty.rotation_rad)
    assert not out.quality.problems() and not check.failing
