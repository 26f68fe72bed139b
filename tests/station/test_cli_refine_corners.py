"""``station calibrate --refine corners``: the corner-level refinement of a recording, end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib import se3
from station.cli import main
from tests.station.support.synthetic_recording import DEFAULT_TIME_OFFSET_S


def test_refine_corners_end_to_end(good_recording, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path, world = good_recording
    docs = {}
    for level in ("poses", "corners"):
        out = tmp_path / f"{level}.json"
        rc = main(["calibrate", str(path), "--out", str(out), "--processes", "1", "--refine", level,
                   "--line-delay-us", "0"])  # fmt: skip
        text = capsys.readouterr().out
        assert rc == 0, text
        assert ("refined on corners:" in text) == (level == "corners")
        docs[level] = json.loads(out.read_text())
    doc = docs["corners"]
    assert doc["refine"] == "corners" and docs["poses"]["refine"] == "poses"
    corner = doc["quality"]["corner_refinement"]
    assert corner["frames"] > 0.9 * doc["detection"]["frames_used"] and corner["corners"] > 10 * corner["frames"]
    assert doc["line_delay"] == {"us": 0.0, "sigma_us": 0.0, "source": "given", "row_ref_px": pytest.approx(239.5)}
    x = np.array(doc["hand_T_eye"])
    assert abs(doc["time_offset_s"] - DEFAULT_TIME_OFFSET_S) < 1e-3
    assert se3.rotation_error_rad(x, world.X) < np.deg2rad(0.2)
    assert se3.translation_error(x, world.X) < 2e-3
    # the sigmas, cross-validation and observability are the corner-level fit's
    assert doc["quality"]["uncertainty"]["method"] == "hac-sandwich"
    assert doc["quality"]["cross_validation"]["folds_calibrated"] >= 2
    assert doc["quality"]["uncertainty"]["translation_mm"] != docs["poses"]["quality"]["uncertainty"]["translation_mm"]


@pytest.mark.parametrize("value", ["-3", "fast", "5000"])
def test_bad_line_delay_is_one_line(good_recording, capsys, value) -> None:  # type: ignore[no-untyped-def]
    path, _ = good_recording
    rc = main(["calibrate", str(path), "--refine", "corners", "--line-delay-us", value])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "--line-delay-us" in err[0]


def test_the_default_level_for_recordings() -> None:
    from calib.errors import CalibrationError
    from calib.options import DEFAULT_RECORDING_REFINE
    from station.calibration.calibrate import _refine_level

    assert DEFAULT_RECORDING_REFINE == "corners"
    assert _refine_level(None, "refined", None, False) == "corners"
    # the corner level estimates no clock drift: --drift alone keeps the pose level, asking for both is refused
    assert _refine_level(None, "refined", None, True) == "poses"
    assert _refine_level("corners", "refined", None, True) == "corners"
    assert _refine_level(None, "chess", None, False) == "poses"  # no refinement to carry on
    assert _refine_level(None, "refined", "auto", False) == "poses"
    with pytest.raises(CalibrationError, match="unknown refinement level"):
        _refine_level("pixels", "refined", None, False)
