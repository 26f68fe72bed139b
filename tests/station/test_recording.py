"""The recording format: round trip, the committed golden file, recovery of cut files, the independent checker."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from calib import se3
from calib.simulation import DEFAULT_EPOCH_NS
from station.errors import ConfigError, RecordingFormatError
from station.recording.encode import encode_metadata, encode_pose, encode_raw, raw_clock
from station.recording.reader import open_recording
from station.recording.topics import (
    CAMERA_CALIBRATION,
    CAMERA_IMAGE,
    ROBOT_POSE,
    STATS_TOPIC,
    StreamTopics,
    default_namespace,
)
from station.recording.truth import recorded_truth
from station.recording.writer import RecordingWriter
from tests.station.golden import generate_golden as gg
from tests.station.support.recording_checker import run_checker


# -- the golden file --------------------------------------------------------------------------------------------
def test_golden_file_reads_back_field_by_field() -> None:
    rec = open_recording(gg.GOLDEN)
    assert rec.complete
    counts = {t: i.count for t, i in rec.topics.items()}
    assert counts == {
        "/robot/pose": gg.N_POSES,
        "/robot/raw": gg.N_POSES,
        "/camera/calibration": 1,
        "/camera/image": gg.N_IMAGES,
        "/camera/raw": gg.N_IMAGES,
        "/station/stats": 1,
    }
    schemas = {t: i.schema for t, i in rec.topics.items()}
    assert schemas["/robot/pose"] == "foxglove.PoseInFrame"
    assert schemas["/camera/image"] == "foxglove.CompressedImage"
    assert schemas["/camera/calibration"] == "foxglove.CameraCalibration"
    assert rec.topics["/robot/raw"].message_encoding == "json"

    hand = rec.read_pose_stream(ROBOT_POSE)
    t_expected = gg.pose_times_ns()
    np.testing.assert_array_equal(hand.t_ns, t_expected)
    np.testing.assert_array_equal(hand.log_ns, t_expected + gg.POSE_LATENCY_NS)
    np.testing.assert_array_equal(hand.seq, np.arange(gg.N_POSES))
    expected_poses = gg.world().base_T_hand((t_expected - DEFAULT_EPOCH_NS) / 1e9)
    np.testing.assert_allclose(hand.poses, expected_poses, atol=1e-12)
    assert hand.frame_id == "base"

    images = list(rec.iter_images(CAMERA_IMAGE))
    assert [im.format for im in images] == ["jpeg", "png", "jpeg"]
    np.testing.assert_array_equal([im.t_ns for im in images], gg.image_times_ns())
    assert images[0].data[:2] == b"\xff\xd8" and images[0].data[-2:] == b"\xff\xd9"
    np.testing.assert_array_equal(images[1].decode(), gg.image_pixels(1))  # PNG is lossless
    assert np.abs(images[2].decode().astype(int) - gg.image_pixels(2)).mean() < 3.0

    cam = rec.camera_calibration()
    assert cam is not None
    np.testing.assert_array_equal(cam.intrinsics.K, gg.K)
    np.testing.assert_array_equal(cam.intrinsics.D, gg.D)
    assert (cam.intrinsics.image_size, cam.distortion_model, cam.frame_id) == ((32, 24), "plumb_bob", "camera")

    # metadata values are strings: numbers as JSON, strings as they are
    assert rec.metadata["calibration_target"] == {
        "type": "charuco",
        "squares_x": "8",
        "squares_y": "6",
        "square_length_m": "0.03",
        "marker_length_m": "0.022",
        "dictionary": "DICT_5X5_100",
    }
    assert rec.calibration_target() == gg.TARGET
    assert (rec.hand_topic, rec.eye_topic) == (ROBOT_POSE, CAMERA_IMAGE)
    truth = recorded_truth(rec)
    assert truth is not None and truth.time_offset_s == gg.TIME_OFFSET_S
    np.testing.assert_array_equal(truth.hand_T_eye, gg.world().X)

    raw = [m.message for m in rec.iter_messages(["/robot/raw"])]
    assert raw[3]["device_ns"] == gg.DEVICE_ORIGIN_NS + 3 * gg.POSE_PERIOD_NS
    assert raw[3]["stamp_ns"] == int(t_expected[3]) and raw[3]["extra"]["actual_q"] == pytest.approx([0.3] * 6)
    cam_raw = [m.message for m in rec.iter_messages(["/camera/raw"])]
    assert cam_raw[0]["device_ns"] is None
    stats = rec.stats()
    assert stats == {ROBOT_POSE: {"samples": gg.N_POSES}, CAMERA_IMAGE: {"samples": gg.N_IMAGES}}


def test_regenerated_golden_matches_committed_by_content(tmp_path: Path) -> None:
    fresh = tmp_path / "golden_small.mcap"
    gg.write_golden(fresh)
    a, b = open_recording(gg.GOLDEN), open_recording(fresh)
    assert a.metadata == b.metadata
    assert {t: (i.schema, i.count, i.first_log_ns, i.last_log_ns) for t, i in a.topics.items()} == {
        t: (i.schema, i.count, i.first_log_ns, i.last_log_ns) for t, i in b.topics.items()
    }
    compared = Counter()
    for ma, mb in zip(a.iter_messages(), b.iter_messages(), strict=True):
        assert (ma.topic, ma.log_ns, ma.publish_ns, ma.sequence) == (mb.topic, mb.log_ns, mb.publish_ns, mb.sequence)
        SAME_CONTENT.get(ma.topic, _same_message)(ma.message, mb.message)
        compared[ma.topic] += 1
    assert compared[CAMERA_IMAGE] == gg.N_IMAGES and compared[ROBOT_POSE] == gg.N_POSES


def _same_pixels(a: Any, b: Any) -> None:
    """JPEG bytes may differ between libjpeg builds: compare pixels."""
    pa = cv2.imdecode(np.frombuffer(a.data, np.uint8), cv2.IMREAD_UNCHANGED)
    pb = cv2.imdecode(np.frombuffer(b.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert a.format == b.format
    assert np.abs(pa.astype(int) - pb.astype(int)).max() <= 2


def _same_pose(a: Any, b: Any) -> None:
    """Computed by scipy: allow the last bits to differ between versions."""
    pa, pb = a.pose, b.pose
    va = [pa.position.x, pa.position.y, pa.position.z, pa.orientation.x, pa.orientation.y, pa.orientation.z]
    vb = [pb.position.x, pb.position.y, pb.position.z, pb.orientation.x, pb.orientation.y, pb.orientation.z]
    assert va == pytest.approx(vb, abs=1e-12) and a.timestamp == b.timestamp
    assert a.frame_id == b.frame_id


def _same_message(a: Any, b: Any) -> None:
    assert a == b


SAME_CONTENT = {CAMERA_IMAGE: _same_pixels, ROBOT_POSE: _same_pose}


def test_golden_passes_the_independent_checker() -> None:
    result = run_checker(gg.GOLDEN, "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["complete"] and report["file_in_log_time_order"]
    assert report["statistics_record"]["matches_read"]
    pose = next(t for t in report["topics"] if t["topic"] == ROBOT_POSE)
    assert pose["timestamp_strictly_increasing"] and pose["log_time_strictly_increasing"]
    assert abs(pose["pose"]["quat_norm_min"] - 1) < 1e-9 and abs(pose["pose"]["quat_norm_max"] - 1) < 1e-9
    image = next(t for t in report["topics"] if t["topic"] == CAMERA_IMAGE)
    assert image["image"]["jpeg_markers_bad"] == 0 and image["image"]["empty"] == 0
    calib = next(t for t in report["topics"] if t["topic"] == CAMERA_CALIBRATION)
    assert calib["calibration"]["first"]["K"] == gg.K.ravel().tolist()


# -- writing and reading ------------------------------------------------------------------------------------------
def test_round_trip_of_random_poses(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 257
    poses = se3.matrix_from_pos_rotvec(rng.uniform(-1, 1, (n, 3)), rng.uniform(-3, 3, (n, 3)))
    pos, quat = se3.pos_quat_from_matrix(poses)
    quat *= rng.uniform(0.9, 1.1, (n, 1))  # not unit: the writer normalises
    t_ns = DEFAULT_EPOCH_NS + np.cumsum(rng.integers(1_000_000, 3_000_000, n))
    path = tmp_path / "poses.mcap"
    w = RecordingWriter(path, chunk_size=2048)
    for k in range(n):
        w.write_pose("/tracker/pose", int(t_ns[k]) + 500, int(t_ns[k]), k, "tracker", pos[k], quat[k])
    w.finish()
    stream = open_recording(path).read_pose_stream("/tracker/pose")
    np.testing.assert_array_equal(stream.t_ns, t_ns)
    np.testing.assert_allclose(stream.poses, poses, atol=1e-12)
    assert stream.frame_id == "tracker"
    assert len(stream.to_pose_stream()) == n


def test_refuses_to_overwrite_unless_forced(tmp_path: Path) -> None:
    path = tmp_path / "exists.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(ConfigError, match="exists"):
        RecordingWriter(path)
    assert path.read_bytes() == b"precious"
    w = RecordingWriter(path, force=True)
    w.finish()
    assert open_recording(path).complete


def test_bad_input_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingFormatError, match="non-zero quaternion"):
        encode_pose(0, "base", (0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(RecordingFormatError, match="finite position"):
        encode_pose(0, "base", (np.nan, 0, 0), (0, 0, 0, 1))
    w = RecordingWriter(tmp_path / "bad.mcap")
    with pytest.raises(RecordingFormatError, match="fx, fy > 0"):
        w.write_calibration("/camera/calibration", 0, 0, "camera", np.zeros((3, 3)), [0] * 5, 10, 10)
    with pytest.raises(RecordingFormatError, match="'jpeg' or 'png'"):
        w.write_image("/camera/image", 0, 0, 0, "camera", "bmp", b"")
    w.finish()
    with pytest.raises(ConfigError, match="namespace"):
        StreamTopics("robot", "pose")
    with pytest.raises(RecordingFormatError, match="no recording"):
        open_recording(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(RecordingFormatError, match="not an MCAP"):
        open_recording(junk, recover=True)
    with pytest.raises(RecordingFormatError, match="no topic /robot/pose"):
        open_recording(tmp_path / "bad.mcap").read_pose_stream(ROBOT_POSE)
    with pytest.raises(RecordingFormatError, match=r"expected foxglove\.PoseInFrame"):
        open_recording(gg.GOLDEN).read_pose_stream(CAMERA_IMAGE)


def test_metadata_encoding_and_namespaces() -> None:
    assert encode_metadata({"a": "text", "b": 8, "c": [1.5, 2], "d": True, "e": None}) == {
        "a": "text",
        "b": "8",
        "c": "[1.5, 2]",
        "d": "true",
        "e": "null",
    }
    assert default_namespace("ur_rtde", "hand") == "/robot"
    assert default_namespace("ndi_serial", "hand") == "/tracker"
    assert default_namespace("v4l2_camera", "eye") == "/camera"


# -- recovery -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("keep_fraction", "messages_lost"), [(0.35, True), (0.6, True), (0.97, False)])
def test_cut_file_is_refused_then_recovered_up_to_the_damage(
    tmp_path: Path, keep_fraction: float, messages_lost: bool
) -> None:
    """A cut inside the data section loses the messages after it; beyond it (0.97) only the summary is lost."""
    full = open_recording(gg.GOLDEN)
    data = gg.GOLDEN.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep_fraction)])
    with pytest.raises(RecordingFormatError, match=r"incomplete.*--recover"):
        open_recording(cut)
    rec = open_recording(cut, recover=True)
    assert not rec.complete and rec.recovery.stopped_by is not None
    assert rec.recovery.good_bytes <= len(data) * keep_fraction
    got = list(rec.iter_messages())
    want = list(full.iter_messages())
    assert 0 < len(got) and rec.recovery.messages == len(got)
    assert (len(got) < len(want)) == messages_lost and len(got) <= len(want)
    # what was recovered is exactly the beginning of the complete file
    for a, b in zip(got, want, strict=False):
        assert (a.topic, a.log_ns, a.sequence) == (b.topic, b.log_ns, b.sequence)
    assert rec.calibration_target() == gg.TARGET  # metadata written first survives
    result = run_checker(cut, "--recover")
    assert result.returncode == 0, result.stderr
    assert run_checker(cut).returncode == 2  # and the checker agrees that it is incomplete


def test_stats_topic_is_json(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    w = RecordingWriter(path)
    w.write_stats(DEFAULT_EPOCH_NS, {ROBOT_POSE: {"samples": 1, "rate_hz": np.float64(2.5)}}, final=False)
    w.finish()
    (msg,) = list(open_recording(path).iter_messages([STATS_TOPIC]))
    assert msg.message == {"final": False, "streams": {ROBOT_POSE: {"samples": 1, "rate_hz": 2.5}}}


@pytest.mark.parametrize("device_ns", [None, 0, 3_600_340_000_000, -5])
def test_raw_clock_reads_the_head_of_the_station_body_as_json_does(device_ns: int | None) -> None:
    body = encode_raw(1_798_158_253_791_594_791, -20, device_ns, 7, {"rotvec": [0.1, 0.2], "device_ns": 99})
    doc = json.loads(body)
    assert raw_clock(body) == (doc["stamp_ns"], doc["device_ns"])
    # another writer's key order or spacing: decoded whole
    other = json.dumps({"device_ns": device_ns, "stamp_ns": 12, "extra": {}}).encode()
    assert raw_clock(other) == (12, device_ns)
    with pytest.raises(RecordingFormatError, match="RawSample"):
        raw_clock(b'{"device_ns": 1}')


def test_poses_decoded_as_arrays_equal_protobuf_message_by_message(tmp_path: Path) -> None:
    from station.recording.encode import PROTO_CLASSES, decode_poses
    from station.sources.decode import pose_samples

    rng = np.random.default_rng(5)
    stamps = [1_798_158_253_791_520_512, 1_798_158_254_000_000_000, 0, -5, 127, 9_200_000_000_000_000_000]
    positions = [rng.normal(size=3), np.zeros(3), np.array([0.0, 1.5, 0.0]), rng.normal(size=3), np.ones(3),
                 rng.normal(size=3)]  # fmt: skip
    quats = [rng.normal(size=4), np.array([0.0, 0.0, 0.0, 1.0]), rng.normal(size=4), np.array([1.0, 0, 0, 0]),
             rng.normal(size=4), rng.normal(size=4)]  # fmt: skip
    bodies = [encode_pose(t, frame, p, q).SerializeToString()
              for t, p, q in zip(stamps, positions, quats, strict=True) for frame in ("base", "")]  # fmt: skip
    t_ns, pos, quat = decode_poses(bodies)
    for i, body in enumerate(bodies):  # zeros left out, no nanoseconds, negative and huge stamps: all as protobuf
        msg = PROTO_CLASSES["foxglove.PoseInFrame"]()
        msg.ParseFromString(body)
        t, _, _, p, q = pose_samples("foxglove.PoseInFrame", msg, "/robot/pose")[0]
        assert (t_ns[i], tuple(pos[i]), tuple(quat[i])) == (t, tuple(p), tuple(q))
    with pytest.raises(RecordingFormatError, match="does not decode"):
        decode_poses([b"\x0a\xff\xff"])
    # a recording's hand poses: the same through the arrays as through the messages
    from station.sources.readers import McapSource

    path = tmp_path / "poses.mcap"
    gg.write_golden(path)
    source = McapSource(path, recover=False)
    arrays = source.pose_arrays(ROBOT_POSE)
    assert arrays is not None
    slow = [(log, *s) for _, log, m in source.messages([ROBOT_POSE])
            for s in pose_samples("foxglove.PoseInFrame", m, ROBOT_POSE)]  # fmt: skip
    assert len(slow) > 10
    np.testing.assert_array_equal(arrays[0], [s[0] for s in slow])
    np.testing.assert_array_equal(arrays[1], [s[1] for s in slow])
    np.testing.assert_array_equal(arrays[2], [s[4] for s in slow])
    np.testing.assert_array_equal(arrays[3], [s[5] for s in slow])
    assert source.pose_arrays(CAMERA_IMAGE) is None  # not a pose topic: messages decode it
