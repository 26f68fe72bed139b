"""``station calibrate`` end to end on synthetic recordings, each refusal with its message, and the exports."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib import se3
from calib.simulation import World
from station.cli import main
from station.report.exports import (
    EXPORT_FILES,
    parse_matrix_text,
    parse_ros1_static_tf,
    parse_ros2_static_tf,
    parse_ur_tcp,
    parse_urdf_joint,
)
from tests.station.support.synthetic_recording import DEFAULT_TIME_OFFSET_S, write_synthetic_recording

OFFSET = DEFAULT_TIME_OFFSET_S  # that of good_recording (conftest.py)


def test_calibrate_recording_end_to_end(good_recording, tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from station.report import charts

    def no_workers(*args: object) -> None:
        raise AssertionError("--processes 1: the report's figures are drawn in this process, not in workers")

    monkeypatch.setattr(charts, "_draw_in_parallel", no_workers)
    path, world = good_recording
    out, report, exports = tmp_path / "result.json", tmp_path / "report", tmp_path / "exports"
    rc = main(["calibrate", str(path), "--out", str(out), "--report", str(report), "--exports", str(exports),
               "--processes", "1"])  # fmt: skip
    text = capsys.readouterr().out
    assert rc == 0, text
    for expected in ("detection", "intrinsics /camera/calibration", "eq. (18)", "reprojection", "ground truth"):
        assert expected in text
    doc = json.loads(out.read_text())
    assert {"hand_T_eye", "base_T_target", "time_offset_s", "method", "quality", "intrinsics", "detection"} <= set(doc)
    assert abs(doc["time_offset_s"] - OFFSET) < 1e-3
    x = np.array(doc["hand_T_eye"])
    assert se3.rotation_error_rad(x, world.X) < np.deg2rad(0.2)
    assert se3.translation_error(x, world.X) < 2e-3
    assert doc["detection"]["frames_used"] > 0.9 * doc["detection"]["frames_total"]
    assert doc["quality"]["reprojection_px"]["overall_rms_px"] < 2.0
    # cross-validation: each time fold's result reprojects the frames it did not see about as well
    cv = doc["quality"]["cross_validation"]
    assert cv["folds_calibrated"] >= 2 and "held-out reprojection" in text
    held = [h["overall_rms_px"] for h in cv["heldout_reprojection_px"]]
    in_sample = doc["quality"]["reprojection_px"]["overall_rms_px"]
    assert len(held) == cv["folds_calibrated"] and max(held) < 2.0 * in_sample + 0.2
    assert doc["quality"]["uncertainty"]["method"] == "hac-sandwich"
    assert (report / "index.html").is_file() and (report / "fig_cross_validation.png").is_file()
    # Every export parses back to the calibrated transform.
    parsers = {
        "ros2": parse_ros2_static_tf,
        "ros1": parse_ros1_static_tf,
        "urdf": parse_urdf_joint,
        "ur_tcp": parse_ur_tcp,
        "matrix": parse_matrix_text,
    }
    assert set(parsers) == set(EXPORT_FILES)
    for key, parse in parsers.items():
        np.testing.assert_allclose(parse((exports / EXPORT_FILES[key]).read_text()), x, atol=1e-9)


def test_too_few_detections_refused_unless_forced(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "blank.mcap"
    # The board is in view for 3 s of 16 s: 45 usable frames, 19 % of them.
    world = World.random(np.random.default_rng(32))
    write_synthetic_recording(path, world, duration_s=16.0, visible_s=(6.0, 9.0), seed=3)
    out = tmp_path / "r.json"
    assert main(["calibrate", str(path), "--out", str(out), "--processes", "1"]) == 3
    err = capsys.readouterr().err
    assert "too few detections" in err and "no board" in err
    assert not out.exists()
    assert main(["calibrate", str(path), "--out", str(out), "--processes", "1", "--accept-unreliable"]) == 0
    assert out.exists()


def test_parallel_rotation_axes_refused(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    # No tilt: the camera only rolls about its optical axis, so every rotation axis is the same.
    world = World(tilt_rad=0.0, roll_rad=0.6)
    path = tmp_path / "roll.mcap"
    write_synthetic_recording(path, world, seed=4)
    assert main(["calibrate", str(path), "--processes", "1"]) == 3  # a result, refused as unreliable
    err = capsys.readouterr().err
    assert "parallel rotation axes: the hand's rotation axes spread only 0.0 deg (need 30)" in err, err
    assert "refusing the result (it would be written with --accept-unreliable)" in err, err


def test_intrinsics_from_file_or_from_the_recording(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    world = World.random(np.random.default_rng(33))
    path = tmp_path / "nocal.mcap"
    write_synthetic_recording(path, world, with_calibration=False, seed=5, duration_s=10.0)
    out = tmp_path / "r.json"
    assert main(["calibrate", str(path), "--out", str(out), "--processes", "1"]) == 0
    doc = json.loads(out.read_text())
    assert doc["intrinsics"]["source"].startswith("calibrated from")
    assert doc["intrinsics"]["rms_px"] < 1.0
    assert se3.rotation_error_rad(np.array(doc["hand_T_eye"]), world.X) < np.deg2rad(0.5)
    intr = tmp_path / "cam.json"
    intr.write_text(json.dumps({k: doc["intrinsics"][k] for k in ("K", "D", "width", "height")}))
    argv = ["calibrate", str(path), "--intrinsics", str(intr), "--out", str(out), "--processes", "1", "--overwrite"]
    assert main(argv) == 0
    assert json.loads(out.read_text())["intrinsics"]["source"] == str(intr)
    capsys.readouterr()


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: None, "no such recording"),
        (lambda p: p.write_bytes(b"not an mcap file at all"), "not an MCAP file"),
    ],
)
def test_bad_recordings_give_one_line(tmp_path, capsys, make, message) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "x.mcap"
    make(path)
    assert main(["calibrate", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_eye_to_hand_recording_gives_base_T_camera_and_base_to_camera_exports(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    # The camera stands still, the board is rendered where the flange carries it; the recording says eye-to-hand.
    world = World.random(np.random.default_rng(33), setup="eye-to-hand")
    path = tmp_path / "e2h.mcap"
    write_synthetic_recording(path, world, time_offset_s=OFFSET, seed=4)
    out, exports, report = tmp_path / "result.json", tmp_path / "exports", tmp_path / "report"
    rc = main(["calibrate", str(path), "--out", str(out), "--exports", str(exports), "--report", str(report),
               "--processes", "1"])  # fmt: skip
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "base_T_camera" in text and "flange_T_target" in text and "hand_T_eye" not in text
    doc = json.loads(out.read_text())
    assert doc["setup"] == "eye-to-hand" and "hand_T_eye" not in doc and "base_T_target" not in doc
    x, y = np.array(doc["base_T_camera"]), np.array(doc["flange_T_target"])
    assert se3.rotation_error_rad(x, world.X) < np.deg2rad(0.2)
    assert se3.translation_error(x, world.X) < 2e-3
    assert se3.translation_error(y, world.target_pose) < 2e-3
    assert abs(doc["time_offset_s"] - OFFSET) < 1e-3
    assert doc["quality"]["reprojection_px"]["overall_rms_px"] < 2.0
    # ROS publishes base -> camera; no UR TCP offset for a camera that is not on the flange
    ros2 = (exports / EXPORT_FILES["ros2"]).read_text()
    assert "--frame-id base_link --child-frame-id camera_optical_frame" in ros2
    np.testing.assert_allclose(parse_ros2_static_tf(ros2), x, atol=1e-9)
    np.testing.assert_allclose(parse_matrix_text((exports / "base_T_camera.txt").read_text()), x, atol=1e-9)
    assert not (exports / EXPORT_FILES["ur_tcp"]).exists()
    assert "base_T_camera" in (report / "index.html").read_text()


def test_a_stop_and_go_recording_calibrates_from_its_stops(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """``--stops auto``: the still segments of a simulated stop-and-go recording (rendered board images), each
    averaged; no time offset needed (the frames are stamped 30 ms late)."""
    world = World.random(np.random.default_rng(33)).with_speed(2.0)
    path = tmp_path / "stops.mcap"
    write_synthetic_recording(path, world, duration_s=15.0, stop_and_go=(0.8, 1.0))
    out = tmp_path / "result.json"
    rc = main(["calibrate", str(path), "--stops", "auto", "--out", str(out), "--processes", "1"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "static stops" in text and "reprojection" in text
    doc = json.loads(out.read_text())
    assert doc["stops"] >= 7
    x = np.array(doc["hand_T_eye"])
    sigma_mm = np.array(doc["quality"]["uncertainty"]["translation_mm"])
    err_mm = np.abs(x[:3, 3] - world.X[:3, 3]) * 1e3
    assert np.all(err_mm < 4 * sigma_mm), (err_mm, sigma_mm)
    assert se3.rotation_error_rad(x, world.X) < np.deg2rad(0.3)
