"""Every export of hand_T_eye parses back to the same transform; conventions checked against known values."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calib import se3
from station.report import exports
from station.report.exports import (
    EXPORT_FILES,
    PARSERS,
    ExportError,
    export_texts,
    matrix_from_rpy,
    parse_matrix_text,
    parse_ros1_static_tf,
    parse_ros2_static_tf,
    parse_ur_tcp,
    parse_urdf_joint,
    rpy_from_matrix,
    write_exports,
)
from tests.calib.strategies import poses

TOL = 1e-12


def _assert_same(a: np.ndarray, b: np.ndarray, tol: float = TOL) -> None:
    assert np.abs(a - b).max() <= tol, f"max deviation {np.abs(a - b).max():.3g}\n{a}\n{b}"


@st.composite
def gimbal_poses(draw: st.DrawFn) -> np.ndarray:
    """Poses whose URDF pitch is within 1e-3 rad (or exactly at) +-pi/2."""
    sign = draw(st.sampled_from([-1.0, 1.0]))
    delta = draw(st.sampled_from([0.0, 1e-12, 1e-9, 1e-6])) * draw(st.sampled_from([-1.0, 1.0]))
    delta = draw(st.one_of(st.just(delta), st.floats(-1e-3, 1e-3)))
    roll = draw(st.floats(-math.pi, math.pi))
    yaw = draw(st.floats(-math.pi, math.pi))
    rot = matrix_from_rpy(roll, sign * (math.pi / 2 - abs(delta)), yaw)
    trans = draw(st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3))
    return se3.make_poses(rot, trans)


@settings(max_examples=200, deadline=None)
@given(pose=st.one_of(poses(max_angle=math.pi), gimbal_poses()))
def test_every_export_parses_back(pose: np.ndarray) -> None:
    texts = export_texts(pose, "tool0", "camera_optical_frame")
    assert set(texts) == set(PARSERS) == set(EXPORT_FILES)
    for key, text in texts.items():
        _assert_same(PARSERS[key](text), pose)


@settings(max_examples=200, deadline=None)
@given(roll=st.floats(-math.pi, math.pi), pitch=st.floats(-math.pi / 2, math.pi / 2), yaw=st.floats(-math.pi, math.pi))
def test_rpy_round_trip_reconstructs_the_rotation(roll: float, pitch: float, yaw: float) -> None:
    rot = matrix_from_rpy(roll, pitch, yaw)
    back = rpy_from_matrix(rot)
    assert -math.pi / 2 <= back[1] <= math.pi / 2
    _assert_same(matrix_from_rpy(*back), rot, 1e-13)


def test_urdf_rpy_is_fixed_axis_zyx() -> None:
    # URDF: R = Rz(yaw) Ry(pitch) Rx(roll), i.e. scipy's extrinsic "xyz" with angles (roll, pitch, yaw).
    rng = np.random.default_rng(3)
    for roll, pitch, yaw in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], (20, 3)):
        ref = Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()
        _assert_same(matrix_from_rpy(roll, pitch, yaw), ref, 1e-14)
        _assert_same(np.array(rpy_from_matrix(ref)), np.array([roll, pitch, yaw]), 1e-12)
    # a pure yaw of 90 deg maps the child's x axis onto the parent's y axis
    joint = parse_urdf_joint('<joint name="j" type="fixed"><origin xyz="0 0 0" rpy="0 0 1.5707963267948966"/></joint>')
    _assert_same(joint[:3, :3] @ [1.0, 0.0, 0.0], np.array([0.0, 1.0, 0.0]), 1e-15)


def test_known_transform_spelled_out() -> None:
    pose = se3.matrix_from_pos_rotvec([0.032, -0.051, 0.087], [0.0, 0.0, math.pi / 2])
    texts = export_texts(pose, "tool0", "cam")
    q = math.sqrt(0.5)
    num = r"(\S+)"
    ros2 = re.fullmatch(
        "ros2 run tf2_ros static_transform_publisher --x 0.032 --y -0.051 --z 0.087 "
        f"--qx {num} --qy {num} --qz {num} --qw {num} --frame-id tool0 --child-frame-id cam",
        texts["ros2"],
    )
    assert ros2 is not None, texts["ros2"]
    assert np.allclose([float(v) for v in ros2.groups()], [0.0, 0.0, q, q], rtol=0, atol=1e-15)
    ros1 = re.fullmatch(
        f"rosrun tf2_ros static_transform_publisher 0.032 -0.051 0.087 {num} {num} {num} {num} tool0 cam",
        texts["ros1"],
    )
    assert ros1 is not None, texts["ros1"]
    assert np.allclose([float(v) for v in ros1.groups()], [0.0, 0.0, q, q], rtol=0, atol=1e-15)
    origin = re.search(r'<origin xyz="0.032 -0.051 0.087" rpy="0.0 0.0 (\S+)"/>', texts["urdf"])
    assert origin is not None, texts["urdf"]
    assert abs(float(origin.group(1)) - math.pi / 2) < 1e-15
    assert '<parent link="tool0"/>' in texts["urdf"] and '<child link="cam"/>' in texts["urdf"]
    assert '<joint name="tool0_to_cam" type="fixed">' in texts["urdf"]
    ur = re.fullmatch(r"p\[0.032, -0.051, 0.087, 0.0, 0.0, (\S+)\]", texts["ur_tcp"])
    assert ur is not None, texts["ur_tcp"]
    assert abs(float(ur.group(1)) - math.pi / 2) < 1e-15
    rows = [ln for ln in texts["matrix"].splitlines() if not ln.startswith("#")]
    assert len(rows) == 4
    _assert_same(np.loadtxt(rows), pose, 0.0)


def test_parsers_accept_common_variants() -> None:
    pose = se3.matrix_from_pos_rotvec([0.1, 0.2, 0.3], [0.4, -0.5, 0.6])
    ur = exports.ur_tcp(pose)
    _assert_same(parse_ur_tcp(f"set_tcp({ur})  # from the calibration"), pose)
    _assert_same(parse_ur_tcp(ur.removeprefix("p")), pose)
    _assert_same(parse_ur_tcp("0.1 0.2 0.3 0.4 -0.5 0.6"), pose)
    _assert_same(parse_matrix_text(str(pose.tolist())), pose)
    _assert_same(parse_matrix_text("\n".join(" , ".join(map(repr, r)) for r in pose[:3])), pose)
    # ROS 2 roll/pitch/yaw form and ROS 1 yaw-pitch-roll positional form
    roll, pitch, yaw = rpy_from_matrix(pose[:3, :3])
    t = "--x 0.1 --y 0.2 --z 0.3"
    _assert_same(
        parse_ros2_static_tf(
            f"ros2 run tf2_ros static_transform_publisher {t} --roll {roll!r} "
            f"--pitch {pitch!r} --yaw {yaw!r} --frame-id a --child-frame-id b"
        ),
        pose,
    )
    _assert_same(
        parse_ros1_static_tf(f"static_transform_publisher 0.1 0.2 0.3 {yaw!r} {pitch!r} {roll!r} a b 100"), pose
    )
    # a full URDF document with the joint inside
    doc = f'<robot name="r"><link name="tool0"/>{exports.urdf_joint(pose)}</robot>'
    _assert_same(parse_urdf_joint(doc), pose)


@pytest.mark.parametrize(
    ("parser", "text", "match"),
    [
        (parse_ros2_static_tf, "ros2 run tf2_ros static_transform_publisher", "no --x"),
        (parse_ros2_static_tf, "--x 1 --qx 0 --qy 0 --qz 0 --qw 2", "not a unit quaternion"),
        (parse_ros1_static_tf, "rosrun tf2_ros static_transform_publisher 1 2 3 a b", "got 3"),
        (parse_urdf_joint, "<joint><origin xyz='1 2'/></joint>", "3 xyz"),
        (parse_urdf_joint, "<joint", "well-formed"),
        (parse_urdf_joint, "<link name='a'/>", "no <joint>"),
        (parse_ur_tcp, "p[1, 2, 3]", "6 numbers"),
        (parse_matrix_text, "1 2 3", "16"),
        (parse_matrix_text, "2 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1", "proper rotation"),
    ],
)
def test_parse_errors_say_what_is_wrong(parser, text: str, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ExportError, match=match):
        parser(text)


def test_export_rejects_bad_input() -> None:
    with pytest.raises(ExportError, match="shape"):
        export_texts(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = -1.0
    with pytest.raises(ExportError, match="proper rotation"):
        export_texts(bad)
    with pytest.raises(ExportError, match="frame name"):
        exports.ros2_static_tf(np.eye(4), "tool 0", "cam")


def test_write_exports_writes_every_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(7)
    pose = se3.matrix_from_pos_rotvec(rng.uniform(-0.1, 0.1, 3), Rotation.random(rng=rng).as_rotvec())
    paths = write_exports(tmp_path / "out", pose, hand_frame="flange", eye_frame="cam_optical")
    assert set(paths) == set(EXPORT_FILES)
    texts = export_texts(pose, "flange", "cam_optical")
    for key, path in paths.items():
        assert path.parent == tmp_path / "out" and path.name == EXPORT_FILES[key]
        content = path.read_text(encoding="utf-8")
        assert content == texts[key] + "\n"
        _assert_same(PARSERS[key](content), pose)
    assert re.search(r"--frame-id flange --child-frame-id cam_optical$", texts["ros2"])
