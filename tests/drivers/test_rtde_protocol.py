"""RTDE v2 wire format: round trips, sizes, the variable table, and clear errors on malformed input."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.errors import DriverIOError
from drivers.sim import rtde_protocol as rp


def test_header_is_big_endian_size_then_type() -> None:
    data = rp.encode_package(rp.PackageType.CONTROL_PACKAGE_START)
    assert data == b"\x00\x03S"
    assert rp.decode_header(data) == (3, rp.PackageType.CONTROL_PACKAGE_START)


def test_package_type_letters() -> None:
    letters = {t.name: chr(t.value) for t in rp.PackageType}
    assert letters == {
        "REQUEST_PROTOCOL_VERSION": "V",
        "GET_URCONTROL_VERSION": "v",
        "TEXT_MESSAGE": "M",
        "DATA_PACKAGE": "U",
        "CONTROL_PACKAGE_SETUP_OUTPUTS": "O",
        "CONTROL_PACKAGE_SETUP_INPUTS": "I",
        "CONTROL_PACKAGE_START": "S",
        "CONTROL_PACKAGE_PAUSE": "P",
    }


def test_protocol_version_request_matches_ur_rtde_bytes() -> None:
    # What ur_rtde 1.6 sends on connect, logged from the real client.
    data = rp.encode_request_protocol_version(2)
    assert data == b"\x00\x05V\x00\x02"
    assert rp.decode_request_protocol_version(rp.decode_package(data).payload) == 2
    reply = rp.encode_accepted(rp.PackageType.REQUEST_PROTOCOL_VERSION, True)
    assert reply == b"\x00\x04V\x01"
    assert rp.decode_accepted(rp.decode_package(reply).payload) is True


def test_controller_version_round_trip() -> None:
    version = rp.ControllerVersion(5, 11, 3, 108)
    data = rp.encode_controller_version(version)
    assert len(data) == 3 + 16
    assert rp.decode_controller_version(rp.decode_package(data).payload) == version


def test_setup_outputs_accepts_ur_rtde_trailing_comma() -> None:
    payload = struct.pack(">d", 500.0) + b"timestamp,actual_TCP_pose,actual_q,"
    request = rp.decode_setup_outputs(payload)
    assert request == rp.SetupOutputs(500.0, ("timestamp", "actual_TCP_pose", "actual_q"))
    again = rp.decode_setup_outputs(rp.decode_package(rp.encode_setup_outputs(request)).payload)
    assert again == request


def test_setup_reply_and_inputs_round_trip() -> None:
    reply = rp.SetupReply(3, ("DOUBLE", "VECTOR6D", "NOT_FOUND"))
    data = rp.encode_setup_reply(rp.PackageType.CONTROL_PACKAGE_SETUP_OUTPUTS, reply)
    assert data[3] == 3 and data.endswith(b"DOUBLE,VECTOR6D,NOT_FOUND")
    assert rp.decode_setup_reply(rp.decode_package(data).payload) == reply
    names = ("input_int_register_24", "speed_slider_fraction")
    assert rp.decode_setup_inputs(rp.decode_package(rp.encode_setup_inputs(names)).payload) == names


def test_text_message_round_trip() -> None:
    msg = rp.TextMessage("output frequency 900 Hz outside (0, 500] Hz", "RTDE", 1)
    assert rp.decode_text_message(rp.decode_package(rp.encode_text_message(msg)).payload) == msg


def test_variable_types() -> None:
    assert rp.output_variable_type("timestamp") == "DOUBLE"
    assert rp.output_variable_type("actual_TCP_pose") == "VECTOR6D"
    assert rp.output_variable_type("joint_mode") == "VECTOR6INT32"
    assert rp.output_variable_type("actual_digital_input_bits") == "UINT64"
    assert rp.output_variable_type("robot_status_bits") == "UINT32"
    assert rp.output_variable_type("robot_mode") == "INT32"
    assert rp.output_variable_type("payload_cog") == "VECTOR3D"
    assert rp.output_variable_type("output_int_register_47") == "INT32"
    assert rp.output_variable_type("output_double_register_12") == "DOUBLE"
    assert rp.output_variable_type("output_bit_register_64") == "BOOL"
    assert rp.output_variable_type("output_int_register_48") == rp.NOT_FOUND
    assert rp.output_variable_type("output_bit_register_63") == rp.NOT_FOUND
    assert rp.output_variable_type("bogus") == rp.NOT_FOUND
    assert rp.input_variable_type("standard_digital_output") == "UINT8"
    assert rp.input_variable_type("actual_q") == rp.NOT_FOUND


def test_recipe_sizes() -> None:
    names = ("timestamp", "actual_TCP_pose", "actual_q")
    recipe = rp.Recipe(1, names, [rp.output_variable_type(n) for n in names])
    assert recipe.size == 3 + 1 + 8 + 48 + 48
    every = rp.Recipe(2, list(rp.TYPE_FORMATS), list(rp.TYPE_FORMATS))
    scalar_bytes = {"BOOL": 1, "UINT8": 1, "UINT32": 4, "UINT64": 8, "INT32": 4, "DOUBLE": 8}
    expected = sum(scalar_bytes.get(t, 0) for t in rp.TYPE_FORMATS) + 3 * 8 + 6 * 8 + 6 * 4 + 6 * 4
    assert every.size == 3 + 1 + expected


vector6 = st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=6, max_size=6)


@given(
    ts=st.floats(min_value=0, max_value=1e7),
    pose=vector6,
    mode=st.integers(-(2**31), 2**31 - 1),
    bits=st.integers(0, 2**64 - 1),
    flag=st.booleans(),
)
def test_data_package_round_trip(ts: float, pose: list[float], mode: int, bits: int, flag: bool) -> None:
    recipe = rp.Recipe(7, ("timestamp", "actual_TCP_pose", "robot_mode", "actual_digital_input_bits", "b"),
                       ("DOUBLE", "VECTOR6D", "INT32", "UINT64", "BOOL"))  # fmt: skip
    data = recipe.pack([ts, pose, mode, bits, flag])
    package = rp.decode_package(data)
    assert package.type == rp.PackageType.DATA_PACKAGE
    assert package.payload[0] == 7
    assert recipe.unpack(package.payload) == (ts, tuple(pose), mode, bits, flag)


def test_reader_splits_a_stream_at_any_boundary() -> None:
    recipe = rp.Recipe(1, ("timestamp",), ("DOUBLE",))
    stream = b"".join(
        [
            rp.encode_accepted(rp.PackageType.REQUEST_PROTOCOL_VERSION, True),
            rp.encode_controller_version(rp.ControllerVersion(5, 11)),
            *(recipe.pack([i * 0.002]) for i in range(5)),
        ]
    )
    for chunk in (1, 2, 5, 7, len(stream)):
        reader = rp.PackageReader()
        packages = [p for i in range(0, len(stream), chunk) for p in reader.feed(stream[i : i + chunk])]
        assert [p.type for p in packages][:2] == [
            rp.PackageType.REQUEST_PROTOCOL_VERSION,
            rp.PackageType.GET_URCONTROL_VERSION,
        ]
        assert [recipe.unpack(p.payload)[0] for p in packages[2:]] == [i * 0.002 for i in range(5)]
        assert reader.pending == 0


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"\x00", "needs 3 bytes, got 1"),
        (b"\x00\x02U", "size 2 is smaller"),
        (b"\x00\x04X\x00", "unknown RTDE package type 88"),
        (b"\x00\x09U\x01", "says 9 bytes but 4"),
    ],
)
def test_malformed_packages_raise(data: bytes, match: str) -> None:
    with pytest.raises(rp.RTDEProtocolError, match=match):
        rp.decode_package(data)


def test_malformed_payloads_raise() -> None:
    assert issubclass(rp.RTDEProtocolError, DriverIOError)
    with pytest.raises(rp.RTDEProtocolError, match="must be 16 bytes, got 4"):
        rp.decode_controller_version(b"\x00\x00\x00\x05")
    with pytest.raises(rp.RTDEProtocolError, match="needs a frequency and names, got 8"):
        rp.decode_setup_outputs(struct.pack(">d", 500.0))
    with pytest.raises(rp.RTDEProtocolError, match="empty name"):
        rp.decode_setup_outputs(struct.pack(">d", 500.0) + b"timestamp,,actual_q")
    with pytest.raises(rp.RTDEProtocolError, match="says 9 bytes, only 2 left"):
        rp.decode_text_message(b"\x09ab")
    recipe = rp.Recipe(1, ("timestamp", "actual_q"), ("DOUBLE", "VECTOR6D"))
    with pytest.raises(rp.RTDEProtocolError, match="must be 57 bytes, got 9"):
        recipe.unpack(b"\x01" + bytes(8))
    with pytest.raises(rp.RTDEProtocolError, match="recipe id 2, expected 1"):
        recipe.unpack(b"\x02" + bytes(56))
    with pytest.raises(rp.RTDEProtocolError, match="actual_q needs 6 values, got 3"):
        recipe.pack([0.0, [1.0, 2.0, 3.0]])
    with pytest.raises(rp.RTDEProtocolError, match="unsupported types"):
        rp.Recipe(1, ("x",), ("STRING",))
    with pytest.raises(rp.RTDEProtocolError, match="exceeds the 65535-byte limit"):
        rp.encode_package(rp.PackageType.TEXT_MESSAGE, bytes(70000))
