"""``station record`` / ``inspect`` / ``drivers`` end to end: every config, the simulated station, kill -9, Ctrl-C."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib import se3
from calib.simulation import World
from drivers.sim import free_loopback_address
from station import cli
from station.config import (
    SIM_ONLY_DRIVERS,
    bundled_configs,
    config_source,
    documented_options,
    load_config,
    parse_config,
)
from station.errors import ConfigError, RecordingFormatError
from station.recording.clock import fitted_pose_stream
from station.recording.detections import read_detections
from station.recording.reader import open_recording
from station.recording.topics import CAMERA_IMAGE, ROBOT_POSE, detections_topic_of
from station.recording.truth import recorded_truth
from tests.diskfull import DiskFullFile
from tests.processes import PROJECT_ROOT, children_named, process_gone
from tests.station.support.recorder_process import IDEAL_CAMERA, SIM, SMALL, sim_args, start_recorder
from tests.station.support.recording_checker import run_checker
from tests.waiting import wait_until

DETECTIONS = detections_topic_of(CAMERA_IMAGE)

CONFIGS = sorted((PROJECT_ROOT / "station" / "configs").glob("*.toml"))


def test_there_are_configs_and_sim_is_the_default() -> None:
    names = {p.name for p in CONFIGS}
    assert {"sim.toml", "ur_e_series_v4l2.toml", "kuka_fri_v4l2.toml", "ndi_tracker_v4l2.toml"} <= names
    assert {"sim_kuka.toml", "sim_ndi.toml"} <= names
    from station.commands.record import DEFAULT_CONFIG

    assert Path(str(config_source(DEFAULT_CONFIG))) == PROJECT_ROOT / "station" / "configs" / "sim.toml"


def test_a_bare_name_is_a_bundled_config_and_a_file_wins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # one copy: the package's station/configs/ is what the editable install reads and what the wheel ships (no
    # second folder, nor a link, which a checkout without symlinks turns into a text file)
    bundled = bundled_configs()
    assert {Path(str(f)).parent for f in bundled.values()} == {PROJECT_ROOT / "station" / "configs"}
    assert sorted(bundled) == sorted(p.stem for p in CONFIGS)
    top = PROJECT_ROOT / "configs"
    assert not top.exists() and not top.is_symlink(), f"{top}: the configurations live in station/configs/ only"
    monkeypatch.chdir(tmp_path)
    assert load_config("sim").raw == load_config("sim.toml").raw == load_config(SIM).raw
    assert load_config("sim_kuka").device("hand").driver == "kuka_udp"
    # a file of that name in the working folder is read rather than the bundled one; a path is never a name
    (tmp_path / "sim.toml").write_text(SIM.read_text().replace("frequency = 500", "frequency = 125"))
    assert load_config("sim.toml").device("hand").options["frequency"] == 125
    assert load_config("sim").device("hand").options["frequency"] == 500
    with pytest.raises(ConfigError, match=r"^no configuration file at sub/sim.toml \(bundled configurations, by "
                       r"name: kuka_fri_v4l2, ndi_tracker_v4l2, sim, "):  # fmt: skip
        load_config("sub/sim.toml")
    with pytest.raises(ConfigError, match=r"^no configuration file at simm "):
        load_config("simm")


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_config_parses_and_validates(path: Path) -> None:
    config = load_config(path)
    assert {d.role for d in config.devices} == {"hand", "eye"}
    assert config.target.as_metadata()["type"] in ("charuco", "chessboard")
    assert (config.sim is not None) == path.name.startswith("sim")
    for device in config.devices:
        assert device.nominal_rate_hz is not None, f"{device.name} has no nominal rate"
    for device in [d for d in config.devices if d.driver not in SIM_ONLY_DRIVERS]:
        assert documented_options(device.driver), f"{device.driver} documents no options"  # its options were checked


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_config_passes_the_cli(path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # An --out that is a folder is refused after the configuration was read and checked, before any device opens.
    assert cli.main(["record", "--config", str(path), "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"station record: error: --out {tmp_path} is a directory; give a file name"


def test_switching_the_hand_driver_drops_the_options_of_the_old_one(caplog: pytest.LogCaptureFixture) -> None:
    # sim.toml's robot has no host (its fake controller draws one): an option of both drivers, set before the switch
    config = load_config(SIM, ["devices.robot.options.host=127.0.0.42", "devices.robot.driver=kuka_udp"])
    robot = config.device("hand")
    assert robot.driver == "kuka_udp" and robot.options == {"host": "127.0.0.42"}
    assert "dropped the options kuka_udp does not take: frequency, rt_priority" in caplog.text
    assert "frequency" not in config.raw["devices"][0]["options"]  # the recorded configuration is the one used
    # an option set together with the new driver is not dropped: refused, naming the driver it belongs to
    with pytest.raises(ConfigError, match=r"no option 'frequency' \('frequency' is an option of ur_rtde\) "
                       r"\(options of kuka_udp: clock_bucket_s, "):  # fmt: skip
        load_config(SIM, ["devices.robot.driver=kuka_udp", "devices.robot.options.frequency=1000"])


def test_bad_configs_fail_with_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = SIM.read_text()
    cases = {
        "unknown driver": (text.replace('driver = "ur_rtde"', 'driver = "ur_rtdx"'), "unknown driver 'ur_rtdx'"),
        "bad role": (text.replace('role = "hand"', 'role = "foot"'), "must be 'hand' or 'eye'"),
        "typo": (text.replace("[station]\n", "[station]\nnmae = 'x'\n"), "unknown key 'nmae'"),
        "toml": (text + "\n[[broken\n", "not valid TOML"),
        "dictionary": (text.replace("DICT_5X5_100", "5x5"), "OpenCV ArUco dictionary"),
        "two hands": (text.replace('role = "eye"', 'role = "hand"'), "exactly one device with role 'hand', got 2"),
    }
    for name, (body, message) in cases.items():
        with pytest.raises(ConfigError, match=message):
            parse_config(body, name)
    with pytest.raises(ConfigError, match="has no option 'hostt'"):
        load_config(SIM, ["devices.robot.options.hostt=127.0.0.42"])
    with pytest.raises(ConfigError, match="no device named 'arm'"):
        load_config(SIM, ["devices.arm.options.host=127.0.0.42"])
    with pytest.raises(ConfigError, match="must be in"):
        load_config(SIM, ["sim.eye.latency_s=-1"])
    assert cli.main(["record", "--config", str(tmp_path / "none.toml"), "--duration", "1"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no configuration file at" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    out = tmp_path / "x.mcap"
    args = ["record", "--config", str(bad), "--out", str(out), "--set", "devices.robot.options.frequency=5000"]
    assert cli.main(args) == 1
    err = capsys.readouterr().err.strip()
    assert "frequency must be in [1, 500] Hz" in err and err.count("\n") == 0
    assert not out.exists()  # nothing recorded: no empty file left behind
    args = ["record", "--config", str(bad), "--out", str(out), "--set", "devices.robot.options.host=127.0.0.1"]
    assert cli.main(args) == 1
    assert "other than 127.0.0.1" in capsys.readouterr().err


def test_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.mcap"
    out.write_bytes(b"keep me")
    assert cli.main(["record", "--config", str(SIM), "--duration", "1", "--out", str(out)]) == 1
    assert "exists (add --overwrite to replace it)" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"


def test_record_the_simulated_station_then_inspect(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.mcap"
    out.write_bytes(b"old")
    # The stamp convention is checked frame by frame with PnP poses, so the camera is the ideal one here; the
    # realistic default (rolling shutter, 8 ms exposure) is recorded and calibrated in test_sim_stations.py and
    # its stamps are checked in tests/station/test_camera_timing_options.py.
    ideal = sim_args(extra=IDEAL_CAMERA)
    argv = ["record", "--config", str(SIM), "--duration", "2", "--out", str(out), "--overwrite", *ideal]
    assert cli.main(argv) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]  # written beside it, then renamed over it
    printed = capsys.readouterr().out
    assert ROBOT_POSE in printed and CAMERA_IMAGE in printed
    rec = open_recording(out)
    assert rec.topics[ROBOT_POSE].count > 200 and rec.topics[CAMERA_IMAGE].count > 20
    truth = recorded_truth(rec)
    # configured 0.004 - 0.012, plus the hand driver's clock-mapping delay measured from the recording
    assert truth is not None and truth.time_offset_s == pytest.approx(0.004 - 0.012, abs=1e-3)
    assert truth.values["hand_stamp_error_nominal_s"] == 0.004
    cam = rec.camera_calibration()
    assert cam is not None and cam.intrinsics.image_size == (640, 480)
    first = next(rec.iter_images())
    assert first.decode().shape[:2] == (480, 640)
    assert rec.calibration_target() == {
        "type": "charuco",
        "squares_x": 8,
        "squares_y": 6,
        "square_length_m": 0.03,
        "marker_length_m": 0.022,
        "dictionary": "DICT_5X5_100",
    }
    assert rec.metadata_json("station")["versions"]["station"]
    check = run_checker(out)
    assert check.returncode == 0, check.stderr

    assert cli.main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "complete" in text and "/robot/pose" in text and "clock relations" in text and "time_offset_s" in text
    assert cli.main(["inspect", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    topics = {t["topic"]: t for t in report["topics"]}
    assert topics[ROBOT_POSE]["count"] == rec.topics[ROBOT_POSE].count
    # The camera's latency_s (45 ms) is the least delay between capture and delivery; a busy host adds to it.
    assert topics[CAMERA_IMAGE]["latency_ms_median"] >= 45.0 - 0.5
    assert topics["/robot/raw"]["clock"]["samples"] == rec.topics[ROBOT_POSE].count
    # the robot's clock as a calibration refits it; the camera's buffer stamps are not refitted
    (session,) = topics["/robot/raw"]["clock"]["whole_recording_fit"]["sessions"]
    assert session["samples"] == rec.topics[ROBOT_POSE].count and abs(session["drift_ppm"]) < 200
    assert "whole_recording_fit" not in topics["/camera/raw"]["clock"]
    assert "calibration refits it over the whole recording" in text
    assert report["ground_truth"]["time_offset_s"] == pytest.approx(truth.time_offset_s, abs=1e-9)
    check_ground_truth_conventions(out)
    check_hand_timing(out, max_shift_s=3e-5)


def test_a_full_disk_under_overwrite_keeps_what_was_recorded_under_the_name_given(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import station.recording.writer

    out = tmp_path / "run.mcap"
    out.write_bytes(b"old")
    # full after about 1.5 s: several chunks (closed every flush_interval_s, 0.4 s) are whole on disk, so the robot's
    # samples are there whatever the order the devices started in (with 400 kB, one chunk of 0.4 s, the camera's
    # first frames could fill the disk before the chunk with the robot's first samples was whole: a CI failure)
    monkeypatch.setattr(station.recording.writer, "open", lambda path, mode: DiskFullFile(path, 2_000_000, mode),
                        raising=False)  # fmt: skip
    argv = ["record", "--config", str(SIM), "--duration", "30", "--out", str(out), "--overwrite", *sim_args()]
    assert cli.main(argv) != 0
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "the disk is full writing" in err and f"{out}:" in err and "replacing" not in err, err
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]
    rec = open_recording(out, recover=True)
    assert rec.topics[ROBOT_POSE].count > 0 and rec.topics[CAMERA_IMAGE].count > 0


def check_hand_convention(path: Path, max_error_deg: float) -> None:
    """Recorded hand poses match the world's ``base_T_flange`` at ``stamp - e_h``, and clearly not at ``stamp``: the
    stamps a calibration reads (the device clock fitted over the whole recording), whose error ``e_h`` is."""
    rec = open_recording(path)
    truth = recorded_truth(rec)
    assert truth is not None and rec.hand_topic is not None
    world = World.from_params(truth.values["world"])
    e_h = truth.values["hand_stamp_error_s"]
    assert truth.values["hand_stamps"] == "fitted"
    hand = fitted_pose_stream(rec, rec.hand_topic)
    settled = slice(None)  # from the first sample: the fit needs no settling

    def hand_error_deg(shift_s: float) -> float:
        ref = world.base_T_flange((hand.t_ns[settled] - world.epoch_ns) / 1e9 - shift_s)
        return float(np.degrees(np.median(se3.rotation_error_rad(ref, hand.poses[settled]))))

    assert hand_error_deg(e_h) < max_error_deg and hand_error_deg(e_h) < 0.3 * hand_error_deg(0.0)


def test_record_the_simulated_eye_to_hand_station(tmp_path: Path) -> None:
    # The camera twin stands still and renders the board where the simulated robot's flange carries it.
    out = tmp_path / "e2h.mcap"
    config = PROJECT_ROOT / "station" / "configs" / "sim_eye_to_hand.toml"
    argv = ["record", "--config", str(config), "--duration", "2", "--out", str(out), *sim_args()]
    assert cli.main(argv) == 0
    rec = open_recording(out)
    assert rec.setup == "eye-to-hand"
    truth = recorded_truth(rec)
    assert truth is not None and truth.setup == "eye-to-hand"
    np.testing.assert_allclose(truth.hand_T_eye, truth.values["base_T_camera"])
    np.testing.assert_allclose(truth.base_T_target, truth.values["flange_T_target"])
    world = World.from_params(truth.values["world"])
    assert world.setup == "eye-to-hand"
    check_ground_truth_conventions(out)


def check_hand_timing(path: Path, max_shift_s: float) -> None:
    """The ground truth's ``e_h`` to within ``max_shift_s``: the recorded hand positions are the world's at
    ``stamp - e_h``, to first order in the time shift ``((p_rec - p_world) . v) / |v|^2`` (median over samples).

    Precise enough to see the hand driver's clock-mapping delay (0.1-0.2 ms), which a configured ``e_h`` misses
    and which showed as a constant +0.1-0.2 ms "offset error" of every simulated calibration."""
    rec = open_recording(path)
    truth = recorded_truth(rec)
    assert truth is not None and rec.hand_topic is not None
    world = World.from_params(truth.values["world"])
    hand = fitted_pose_stream(rec, rec.hand_topic)  # the stamps a calibration reads, whose median error e_h is
    settled = slice(None)
    t = (hand.t_ns[settled] - world.epoch_ns) / 1e9 - truth.values["hand_stamp_error_s"]
    p_world = world.base_T_hand(t)[:, :3, 3]
    velocity = (world.base_T_hand(t + 1e-4)[:, :3, 3] - p_world) / 1e-4
    moving = np.linalg.norm(velocity, axis=1) > 0.01  # m/s: the shift is ill-defined at rest
    d = hand.poses[settled][:, :3, 3] - p_world
    shift = np.sum(d * velocity, axis=1)[moving] / np.sum(velocity**2, axis=1)[moving]
    assert abs(float(np.median(shift))) < max_shift_s, f"hand stamps are off the ground truth by {np.median(shift)} s"


def check_ground_truth_conventions(path: Path) -> None:
    """The recorded streams follow the ground truth: hand stamps are ``e_h`` late, eye stamps ``e_e`` late.

    Hand: recorded poses against the world's ``base_T_flange`` at ``stamp - e_h`` (and, to show the check can fail,
    without the shift). Eye: ChArUco pose by solvePnP on recorded images against ``camera_T_target`` at
    ``stamp - e_e``, with the recorded intrinsics and target.
    """
    rec = open_recording(path)
    truth = recorded_truth(rec)
    assert truth is not None
    world = World.from_params(truth.values["world"])
    e_h, e_e = truth.values["hand_stamp_error_s"], truth.values["eye_stamp_error_s"]
    assert truth.time_offset_s == pytest.approx(e_h - e_e)
    np.testing.assert_allclose(truth.hand_T_eye, world.X)
    check_hand_convention(path, max_error_deg=0.02)
    cam, target = rec.camera_calibration(), rec.calibration_target()
    assert cam is not None and target is not None
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target["dictionary"]))
    board = cv2.aruco.CharucoBoard(
        (target["squares_x"], target["squares_y"]), target["square_length_m"], target["marker_length_m"], dictionary
    )
    detector = cv2.aruco.CharucoDetector(board)
    errors: dict[float, list[float]] = {0.0: [], e_e: []}
    for i, image in enumerate(rec.iter_images(rec.eye_topic or CAMERA_IMAGE)):
        if i % 5:
            continue
        corners, ids, _, _ = detector.detectBoard(image.decode())
        if ids is None or len(ids) < 8:
            continue
        obj, img = board.matchImagePoints(corners, ids)
        ok, rvec, tvec = cv2.solvePnP(obj, img, cam.intrinsics.K, cam.intrinsics.D)
        assert ok
        eye_T_target = se3.matrix_from_pos_rotvec(tvec.ravel(), rvec.ravel())
        for shift in errors:
            ref = world.camera_T_target((image.t_ns - world.epoch_ns) / 1e9 - shift)[0]
            errors[shift].append(float(np.degrees(se3.rotation_error_rad(ref, eye_T_target))))
    assert len(errors[e_e]) >= 5, "the board was not detected in the simulated images"
    right, wrong = np.median(errors[e_e]), np.median(errors[0.0])
    assert right < 0.1 and right < 0.5 * wrong


def test_drivers_lists_every_registry_driver(capsys: pytest.CaptureFixture[str]) -> None:
    from drivers import registry

    assert cli.main(["drivers", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == [e.name for e in registry.entries()]
    assert all(isinstance(r["available"], bool) and r["reason"] for r in rows)
    assert cli.main(["drivers"]) == 0
    assert "ur_rtde" in capsys.readouterr().out


# -- the recorder as a process: kill -9 and Ctrl-C -----------------------------------------------------------------
def recovered_count(path: Path, topic: str) -> int:
    """Samples of ``topic`` readable so far from the recording being written at ``path``."""
    try:
        info = open_recording(path, recover=True).topics.get(topic)
    except RecordingFormatError:  # nothing flushed yet
        return 0
    return 0 if info is None else info.count


def wait_for_samples(path: Path, counts: dict[str, int], timeout_s: float = 30.0) -> None:
    """Wait until the running recorder has flushed at least ``counts[topic]`` samples of each topic."""
    wait_until(lambda: all(recovered_count(path, t) >= n for t, n in counts.items()), timeout_s,
               f"{counts} samples in {path.name}", poll_s=0.2)  # fmt: skip


@pytest.mark.realtime
def test_kill_9_loses_at_most_the_last_second(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    proc = start_recorder(out)
    # the board detected while recording too (a worker process at the lowest priority: give it time to start)
    wait_for_samples(out, {ROBOT_POSE: 500, CAMERA_IMAGE: 15, DETECTIONS: 3}, timeout_s=90.0)
    workers = children_named(proc.pid, "station-detect")
    assert len(workers) == 1
    kill_ns = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    rec = open_recording(out, recover=True)
    assert not rec.complete
    for topic in (ROBOT_POSE, CAMERA_IMAGE):
        info = rec.topics[topic]
        assert info.count > 0 and info.last_log_ns is not None
        lost_s = (kill_ns - info.last_log_ns) / 1e9
        assert lost_s < 1.0, f"{topic}: last recovered sample {lost_s:.3f} s before the kill"
    assert recorded_truth(rec) is not None  # metadata written at the start survives
    found = read_detections(rec, CAMERA_IMAGE)
    assert found is not None and len(found.detections) >= 3
    frames = {(i.log_ns, i.t_ns) for i in rec.iter_images(CAMERA_IMAGE)}
    assert all((d.frame_host_ns, d.frame_stamp_ns) in frames for d in found.detections)
    check = run_checker(out, "--recover")
    assert check.returncode == 0, check.stderr
    # the worker died with the recorder
    wait_until(lambda: all(process_gone(w) for w in workers), 10.0, "the detection worker gone")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl_c", "sigterm"])
def test_ctrl_c_finalises_a_readable_file(tmp_path: Path, signum: int) -> None:
    out = tmp_path / "interrupted.mcap"
    proc = start_recorder(out)
    wait_for_samples(out, {ROBOT_POSE: 101})
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr
    assert "finalising" in stderr and "recorded" in stdout
    rec = open_recording(out)  # complete: no recovery needed
    assert rec.complete and rec.topics[ROBOT_POSE].count > 100
    stats = rec.stats()
    assert stats is not None and stats[ROBOT_POSE]["samples"] == rec.topics[ROBOT_POSE].count
    check = run_checker(out)
    assert check.returncode == 0, check.stderr


@pytest.mark.parametrize("existing", [False, True])
def test_a_real_config_without_its_devices_fails_in_one_line(
    existing: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "real.mcap"
    if existing:  # --overwrite replaces it only once the new recording has something in it
        out.write_bytes(b"the last recording")
    config = PROJECT_ROOT / "station" / "configs" / "ur_e_series_v4l2.toml"
    # loopback only: nobody serves RTDE on this address (drawn, its port checked free), so the robot refuses at once
    host = free_loopback_address(tcp_ports=[30004])
    argv = ["record", "--config", str(config), "--duration", "1", "--out", str(out), *(["--overwrite"] * existing)]
    argv += ["--set", f"devices.robot.options.host={host}", "--set", "devices.robot.options.connect_timeout_s=1"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "device 'robot' (ur_rtde) did not open" in err and host in err
    assert [p.name for p in tmp_path.iterdir()] == (["real.mcap"] if existing else [])
    if existing:
        assert out.read_bytes() == b"the last recording"


HAND_TWINS = {
    "kuka_udp": 'driver = "kuka_udp"\nrole = "hand"\nrate_hz = 250\n[devices.options]\n'
    "port = 30311\nlatency_s = 0.001\n",
    "ndi_serial": 'driver = "ndi_serial"\nrole = "hand"\n[devices.options]\nport = "/dev/ttyUSB0"\nrate_hz = 60\n',
}


@pytest.mark.parametrize("driver", sorted(HAND_TWINS))
def test_other_hand_twins_record_the_same_world(
    tmp_path: Path, driver: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text = SIM.read_text()
    start = text.index('driver = "ur_rtde"')
    end = text.index("[[devices]]", start)
    config = tmp_path / f"{driver}.toml"
    config.write_text(text[:start] + HAND_TWINS[driver] + "\n" + text[end:])
    out = tmp_path / f"{driver}.mcap"
    argv = [
        "record",
        "--config",
        str(config),
        "--duration",
        "2.5",
        "--out",
        str(out),
        "--set",
        "sim.hand.latency_s=0.02",
    ]
    for item in SMALL:
        argv += ["--set", item]
    assert cli.main(argv) == 0, capsys.readouterr().err
    rec = open_recording(out)
    assert rec.hand_topic == ("/tracker/pose" if driver == "ndi_serial" else ROBOT_POSE)
    assert rec.topics[rec.hand_topic].count > 50
    truth = recorded_truth(rec)
    expected_e_h = 0.02 - (0.001 if driver == "kuka_udp" else 0.0)
    assert truth is not None and truth.values["hand_stamp_error_nominal_s"] == pytest.approx(expected_e_h)
    # the stamps measured against the twin's clock carry the link's least delay beside it (UDP, a TX poll on a pty)
    assert 0.0 <= truth.values["hand_stamp_error_s"] - expected_e_h < 0.01, truth.values["hand_stamp_error_s"]
    # the tracker's stamps come from 60 Hz frame numbers polled over a serial line: a looser bound
    check_hand_convention(out, max_error_deg=0.05 if driver == "kuka_udp" else 0.15)
