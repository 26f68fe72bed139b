"""The held-out folds' reprojection left for after the result (the TUI shows a result before it): the same numbers
as computed at once, in the result JSON the TUI writes."""

from __future__ import annotations

import json
from pathlib import Path

from calib.simulation import World
from station.calibration.calibrate import calibrate_recording
from station.tui.outcome import calibrate_and_report


def test_the_heldout_reprojection_computed_later_is_the_same(
    good_recording: tuple[Path, World], tmp_path: Path
) -> None:
    path, _ = good_recording
    now = calibrate_recording(path, processes=1)
    later = calibrate_recording(path, processes=1, heldout_later=True)
    assert now.heldout_reprojection and now.heldout_pending is None and now.with_heldout() is now
    assert later.heldout_reprojection == () and later.heldout_pending is not None
    done = later.with_heldout()
    assert done.heldout_reprojection == now.heldout_reprojection and done.heldout_pending is None
    early: list[object] = []
    outcome = calibrate_and_report(path, tmp_path, processes=1, on_result=early.append)
    assert len(early) == 1 and outcome.result_json is not None
    doc = json.loads(outcome.result_json.read_text())
    assert doc["quality"]["cross_validation"]["heldout_reprojection_px"] == list(now.heldout_reprojection)
