"""``station calibrate-poses`` end to end, and each bad input with its one-line error."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.posefile import write_pose_file
from calib.simulation import World, simulate_streams
from station.cli import main
from tests.diskfull import fill_disk_for_results

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def pose_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, float, np.ndarray]:
    folder = tmp_path_factory.mktemp("poses")
    rng = np.random.default_rng(21)
    world = World.random(rng)
    hand, eye, truth = simulate_streams(world, rng, duration_s=15, time_offset_s=0.237, eye_jitter_s=0.0005)
    write_pose_file(folder / "hand.csv", hand, "csv")
    write_pose_file(folder / "eye.tum", eye, "tum")
    return folder / "hand.csv", folder / "eye.tum", truth.time_offset_s, truth.hand_T_eye


def test_calibrate_poses_prints_summary_and_writes_json(pose_files, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    hand, eye, offset, x_true = pose_files
    out = tmp_path / "result.json"
    assert main(["calibrate-poses", str(hand), str(eye), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for expected in ("time offset", "hand_T_eye", "translation", "rotation", "residuals", "motions used", " mm"):
        assert expected in text
    doc = json.loads(out.read_text())
    assert doc["method"] == "refined"
    assert abs(doc["time_offset_s"] - offset) < 5e-4
    assert se3.rotation_error_rad(np.array(doc["hand_T_eye"]), x_true) < np.deg2rad(0.1)
    assert doc["inputs"]["hand"]["file"].endswith("hand.csv")


def test_method_and_search_range_options(pose_files, capsys) -> None:  # type: ignore[no-untyped-def]
    hand, eye, _, _ = pose_files
    assert main(["calibrate-poses", str(hand), str(eye), "--method", "park", "--max-offset", "0.5"]) == 0
    assert "park" in capsys.readouterr().out
    # The true offset (237 ms) lies outside a 0.1 s search range: refused, not garbage.
    assert main(["calibrate-poses", str(hand), str(eye), "--max-offset", "0.1"]) == 1
    assert "edge of the searched lags" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.csv", "{eye}"], "no such file"),
        (["{hand}", "{eye}", "--max-offset", "-1"], "--max-offset must be positive"),
        (["{hand}", "{eye}", "--max-offset", "0.001"], "spans fewer than 2 periods"),
        (["{bad}", "{eye}"], "expected 8 columns"),
        (["{hand}", "{eye}", "--out", "{tmp}"], "is a directory"),
    ],
)
def test_bad_input_gives_one_line_and_nonzero_exit(pose_files, tmp_path, capsys, args, message) -> None:  # type: ignore[no-untyped-def]
    hand, eye, _, _ = pose_files
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n" * 20)
    argv = [a.format(hand=hand, eye=eye, bad=bad, tmp=tmp_path) for a in args]
    assert main(["calibrate-poses", *argv]) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_a_full_disk_keeps_the_previous_result_and_is_one_line(pose_files, tmp_path, capsys, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    hand, eye, _, _ = pose_files
    out = tmp_path / "result.json"
    out.write_text('{"previous": true}\n')
    fill_disk_for_results(monkeypatch, limit=200)
    assert main(["calibrate-poses", str(hand), str(eye), "--out", str(out), "--overwrite"]) == 1
    err = capsys.readouterr().err.strip()
    assert "No space left on device" in err and "unchanged" in err and len(err.splitlines()) == 1, err
    assert out.read_text() == '{"previous": true}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_console_entry_point_runs(pose_files) -> None:  # type: ignore[no-untyped-def]
    hand, _, _, _ = pose_files
    proc = subprocess.run(
        [sys.executable, "-m", "station.cli", "calibrate-poses", str(hand), "/nonexistent/eye.tum"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1
    assert proc.stderr.strip().startswith("station calibrate-poses: error:")
    assert "Traceback" not in proc.stderr


def test_eye_to_hand_pose_files_give_base_T_camera_and_flange_T_target(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    # hand file base_T_flange, eye file camera_T_target as solvePnP returns it
    rng = np.random.default_rng(22)
    world = World.random(rng, setup="eye-to-hand")
    hand, eye, truth = simulate_streams(world, rng, duration_s=15, time_offset_s=-0.081, eye_jitter_s=0.0005)
    write_pose_file(tmp_path / "base_T_flange.tum", hand, "tum")
    write_pose_file(tmp_path / "camera_T_target.csv", eye, "csv")
    out = tmp_path / "result.json"
    args = ["calibrate-poses", str(tmp_path / "base_T_flange.tum"), str(tmp_path / "camera_T_target.csv")]
    assert main([*args, "--setup", "eye-to-hand", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "base_T_camera (pose of the fixed camera in the robot base frame" in text
    assert "flange_T_target" in text and "hand_T_eye" not in text
    doc = json.loads(out.read_text())
    assert doc["setup"] == "eye-to-hand" and "hand_T_eye" not in doc
    assert se3.rotation_error_rad(np.array(doc["base_T_camera"]), truth.hand_T_eye) < np.deg2rad(0.1)
    assert se3.translation_error(np.array(doc["base_T_camera"]), truth.hand_T_eye) < 1e-3
    assert se3.translation_error(np.array(doc["flange_T_target"]), truth.base_T_target) < 1e-3
    assert abs(doc["time_offset_s"] - truth.time_offset_s) < 1e-3


def test_demo_poses_only_eye_to_hand_scores_base_T_camera(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["demo", "--poses-only", "--setup", "eye-to-hand", "--seed", "3", "--duration", "10"]) == 0
    text = capsys.readouterr().out
    assert "eye-to-hand" in text and "flange_T_target" in text
    rows = {line.split("[")[0].strip(): line for line in text.splitlines() if line.startswith(("translation [", "rot"))}
    assert text.count("base_T_camera") >= 2  # the result and the comparison with the truth
    trans_err_mm = float(rows["translation"].split()[-2])
    rot_err_deg = float(rows["rotation vector"].split()[-2])
    assert trans_err_mm < 1.0 and rot_err_deg < 0.1


def test_planar_motion_refused_with_the_numbers_unless_fixed_or_forced(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(23)
    world = World.random(rng, motion="planar")
    hand, eye, truth = simulate_streams(world, rng, duration_s=20, time_offset_s=0.02)
    write_pose_file(tmp_path / "hand.csv", hand, "csv")
    write_pose_file(tmp_path / "eye.csv", eye, "csv")
    files = [str(tmp_path / "hand.csv"), str(tmp_path / "eye.csv")]
    out = tmp_path / "r.json"
    assert main(["calibrate-poses", *files, "--out", str(out)]) == 3
    captured = capsys.readouterr()
    assert "translation of hand_T_eye along hand-frame" in captured.err and "--fix hand_T_eye.z=" in captured.err
    assert "observability" in captured.out
    assert not out.exists()
    z = truth.hand_T_eye[2, 3]
    assert main(["calibrate-poses", *files, "--out", str(out), "--fix", f"hand_T_eye.z={z}"]) == 0
    doc = json.loads(out.read_text())
    assert doc["hand_T_eye"][2][3] == pytest.approx(z)
    assert doc["quality"]["observability"]["problems"] == []
    assert main(["calibrate-poses", *files, "--out", str(out), "--accept-unreliable", "--overwrite"]) == 0
    assert json.loads(out.read_text())["quality"]["observability"]["translation_mm"]["unconstrained"]
    assert main(["calibrate-poses", *files, "--fix", "hand_T_eye.w=1"]) == 1
    assert "cannot read --fix" in capsys.readouterr().err


def test_inverted_eye_file_refused_with_the_flag_to_use(pose_files, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from calib.posefile import read_pose_file
    from calib.streams import PoseStream

    hand, eye, _, x_true = pose_files
    stream = read_pose_file(eye).stream
    inverted = tmp_path / "eye_T_target.csv"
    write_pose_file(inverted, PoseStream(stream.t_ns, se3.inv(stream.poses), "eye"), "csv")
    out = tmp_path / "r.json"
    assert main(["calibrate-poses", str(hand), str(inverted), "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "rerun with --invert-eye" in err and "own noise" in err
    assert not out.exists()
    assert main(["calibrate-poses", str(hand), str(inverted), "--invert-eye", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["quality"]["convention"]["given"] == {"invert_hand": False, "invert_eye": True}
    assert se3.rotation_error_rad(np.array(doc["hand_T_eye"]), x_true) < np.deg2rad(0.1)
    assert (
        main(["calibrate-poses", str(hand), str(inverted), "--auto-convention", "--out", str(out), "--overwrite"]) == 0
    )
    assert "USED: --invert-eye" in capsys.readouterr().out
    assert json.loads(out.read_text())["quality"]["convention"]["adopted"] is True


VISP = ROOT / ".." / "shared" / "data" / "visp_eye_in_hand"
#: the reference end-effector -> camera transform ViSP publishes with its data (../shared/data/README.md)
VISP_REF = se3.matrix_from_pos_rotvec([0.05772, -0.03392, -0.04228], [0.001784, 0.009174, 1.581782])


@pytest.mark.skipif(not VISP.is_dir(), reason="../shared/data/visp_eye_in_hand is not present")
def test_visp_stops_through_the_cli_land_on_the_published_result(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    board = tmp_path / "board.toml"
    board.write_text(
        '[target]\ntype = "chessboard"\ninner_corners_x = 9\ninner_corners_y = 6\nsquare_length_m = 0.0236\n'
    )
    common = [str(VISP / "franka_pose_rPe_*.yaml"), str(VISP / "franka_image-*.png"),
              "--intrinsics", str(VISP / "franka_camera.xml"), "--target", str(board)]  # fmt: skip
    out = tmp_path / "park.json"
    assert main(["calibrate-poses", "--stops", *common, "--method", "park", "--out", str(out)]) == 0
    x = np.array(json.loads(out.read_text())["hand_T_eye"])
    assert se3.translation_error(x, VISP_REF) < 3e-4 and np.rad2deg(se3.rotation_error_rad(x, VISP_REF)) < 0.05
    out = tmp_path / "refined.json"
    assert main(["calibrate-poses", "--stops", *common, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "8 static stops" in text and "jackknife" in text
    doc = json.loads(out.read_text())
    assert doc["stops"] == 8
    x = np.array(doc["hand_T_eye"])
    sigma_mm = np.array(doc["quality"]["uncertainty"]["translation_mm"])
    # the least squares on the absolute loop and ViSP's solver agree far inside the result's own sigma
    assert se3.translation_error(x, VISP_REF) * 1e3 < 0.5 * float(np.min(sigma_mm))
    assert np.rad2deg(se3.rotation_error_rad(x, VISP_REF)) < 0.05
    # the leave-one-stop-out check passes ViSP's set (fold z rms 1.22 rotation, 0.81 translation)
    check = doc["quality"]["fold_check"]
    assert check["basis"] == "stops" and check["failing"] == [] and max(check["fold_z_rms"].values()) < 2.0


def _stop_table(path: Path, poses: np.ndarray) -> None:
    pos, quat = se3.pos_quat_from_matrix(poses)
    rows = [" ".join(f"{v:.9f}" for v in (k, *p, *q)) for k, (p, q) in enumerate(zip(pos, quat, strict=True))]
    path.write_text("# stop x y z qx qy qz qw\n" + "\n".join(rows) + "\n")


def test_stop_tables_calibrate_and_bad_stop_files_give_one_line(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(12)
    world = World.random(rng)
    t = (np.arange(10) + rng.uniform(0.0, 0.5, 10)) * 6.0
    _stop_table(tmp_path / "hand.txt", world.base_T_hand(t))
    _stop_table(tmp_path / "eye.txt", world.target_T_eye(t))
    _stop_table(tmp_path / "eye9.txt", world.target_T_eye(t[:9]))
    hand, eye = str(tmp_path / "hand.txt"), str(tmp_path / "eye.txt")
    assert (
        main(["calibrate-poses", "--stops", hand, eye, "--out", str(tmp_path / "r.json"), "--accept-unreliable"]) == 0
    )
    x = np.array(json.loads((tmp_path / "r.json").read_text())["hand_T_eye"])
    assert se3.translation_error(x, world.X) < 1e-5
    capsys.readouterr()
    assert main(["calibrate-poses", "--stops", hand, str(tmp_path / "eye9.txt")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the hand has 10 stops and the eye 9" in err[0]
    assert main(["calibrate-poses", "--stops", hand, str(tmp_path / "pose_*.yaml")]) == 1
    assert "no stop files there" in capsys.readouterr().err
