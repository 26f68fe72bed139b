"""The Universal Robots RTDE wire format, protocol version 2: pure encode/decode functions and dataclasses.

Every package is a 3-byte header, ``uint16 size`` (header included) and ``uint8 type``, followed by a payload;
all numbers are big-endian. The package types, each named after its ASCII letter:

=====================================  ====  =========================================================
type                                   byte  payload (client -> controller / controller -> client)
=====================================  ====  =========================================================
``REQUEST_PROTOCOL_VERSION``           'V'   ``uint16 version`` / ``uint8 accepted``
``GET_URCONTROL_VERSION``              'v'   empty / ``uint32 major, minor, bugfix, build``
``TEXT_MESSAGE``                       'M'   ``uint8 len, message, uint8 len, source, uint8 level`` (both)
``DATA_PACKAGE``                       'U'   ``uint8 recipe_id`` + the recipe's values, packed in order
``CONTROL_PACKAGE_SETUP_OUTPUTS``      'O'   ``float64 frequency_hz`` + ``"name,name,..."`` /
                                             ``uint8 recipe_id`` + ``"TYPE,TYPE,..."``
``CONTROL_PACKAGE_SETUP_INPUTS``       'I'   ``"name,name,..."`` / ``uint8 recipe_id`` + ``"TYPE,TYPE,..."``
``CONTROL_PACKAGE_START``              'S'   empty / ``uint8 accepted``
``CONTROL_PACKAGE_PAUSE``              'P'   empty / ``uint8 accepted``
=====================================  ====  =========================================================

A variable the controller does not know is answered with the type ``NOT_FOUND`` (and, for inputs, one another
interface already writes with ``IN_USE``); the recipe is then not created (recipe id 0). The ur_rtde client
sends its variable list with a trailing comma (``"timestamp,actual_TCP_pose,"``), which the decoder accepts.

Malformed input raises :class:`RTDEProtocolError` (a :class:`drivers.errors.DriverIOError`) whose message
says what was expected and what arrived.
"""

from __future__ import annotations

import enum
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from drivers.errors import DriverIOError

PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")
HEADER_SIZE = HEADER.size
MAX_PACKAGE_SIZE = 0xFFFF
NOT_FOUND = "NOT_FOUND"
IN_USE = "IN_USE"


class RTDEProtocolError(DriverIOError):
    """Bytes that are not a valid RTDE v2 package (bad size, unknown type, truncated or inconsistent payload)."""


class PackageType(enum.IntEnum):
    """RTDE package types; the value is the ASCII code of the letter the protocol documentation names."""

    REQUEST_PROTOCOL_VERSION = ord("V")
    GET_URCONTROL_VERSION = ord("v")
    TEXT_MESSAGE = ord("M")
    DATA_PACKAGE = ord("U")
    CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
    CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
    CONTROL_PACKAGE_START = ord("S")
    CONTROL_PACKAGE_PAUSE = ord("P")


#: RTDE variable type -> struct format of its value (big-endian applied by the recipe)
TYPE_FORMATS: dict[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

#: number of scalars in a value of each type
TYPE_LENGTHS: dict[str, int] = {name: int(fmt[:-1]) if len(fmt) > 1 else 1 for name, fmt in TYPE_FORMATS.items()}

# The controller's output variables (RTDE guide, PolyScope 5.11 / 3.15) and their types.
_OUTPUTS_6D = (
    "target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_current "
    "actual_current_window joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force target_TCP_pose "
    "target_TCP_speed joint_temperatures actual_joint_voltage payload_inertia ft_raw_wrench"
).split()
_OUTPUTS_3D = "actual_tool_accelerometer elbow_position elbow_velocity payload_cog".split()
_OUTPUTS_DOUBLE = (
    "timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum actual_main_voltage "
    "actual_robot_voltage actual_robot_current standard_analog_input0 standard_analog_input1 "
    "standard_analog_output0 standard_analog_output1 io_current euromap67_24V_voltage euromap67_24V_current "
    "tool_analog_input0 tool_analog_input1 tool_output_current tool_temperature tcp_force_scalar payload "
    "joint_position_deviation_ratio collision_detection_ratio"
).split()
_OUTPUTS_INT32 = "robot_mode safety_mode safety_status tool_output_voltage".split()
_OUTPUTS_UINT32 = (
    "runtime_state robot_status_bits safety_status_bits analog_io_types euromap67_input_bits euromap67_output_bits "
    "tool_mode tool_analog_input_types output_bit_registers0_to_31 output_bit_registers32_to_63 "
    "input_bit_registers0_to_31 input_bit_registers32_to_63 script_control_line time_scale_source"
).split()
_OUTPUTS_UINT64 = "actual_digital_input_bits actual_digital_output_bits".split()

OUTPUT_TYPES: dict[str, str] = {
    **dict.fromkeys(_OUTPUTS_6D, "VECTOR6D"),
    **dict.fromkeys(_OUTPUTS_3D, "VECTOR3D"),
    **dict.fromkeys(_OUTPUTS_DOUBLE, "DOUBLE"),
    **dict.fromkeys(_OUTPUTS_INT32, "INT32"),
    **dict.fromkeys(_OUTPUTS_UINT32, "UINT32"),
    **dict.fromkeys(_OUTPUTS_UINT64, "UINT64"),
    "joint_mode": "VECTOR6INT32",
}

INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}

# Registers: (pattern, type, valid index range)
_REGISTERS: tuple[tuple[re.Pattern[str], str, range], ...] = (
    (re.compile(r"(?:output|input)_int_register_(\d+)"), "INT32", range(48)),
    (re.compile(r"(?:output|input)_double_register_(\d+)"), "DOUBLE", range(48)),
    (re.compile(r"(?:output|input)_bit_register_(\d+)"), "BOOL", range(64, 128)),
)


def output_variable_type(name: str) -> str:
    """RTDE type of the controller output ``name``, or ``NOT_FOUND``."""
    return OUTPUT_TYPES.get(name) or _register_type(name, "output_") or _register_type(name, "input_") or NOT_FOUND


def input_variable_type(name: str) -> str:
    """RTDE type of the controller input ``name``, or ``NOT_FOUND``."""
    return INPUT_TYPES.get(name) or _register_type(name, "input_") or NOT_FOUND


def _register_type(name: str, prefix: str) -> str | None:
    if not name.startswith(prefix):
        return None
    for pattern, rtype, valid in _REGISTERS:
        match = pattern.fullmatch(name)
        if match and int(match.group(1)) in valid:
            return rtype
    return None


# -- packages ------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Package:
    """One RTDE package: its type and raw payload (header stripped)."""

    type: PackageType
    payload: bytes


def encode_package(ptype: PackageType | int, payload: bytes = b"") -> bytes:
    """Header + payload of one package; raise :class:`RTDEProtocolError` when it exceeds 65535 bytes."""
    size = HEADER_SIZE + len(payload)
    if size > MAX_PACKAGE_SIZE:
        raise RTDEProtocolError(f"RTDE package of {size} bytes exceeds the {MAX_PACKAGE_SIZE}-byte limit")
    return HEADER.pack(size, int(ptype)) + payload


def decode_header(data: bytes | bytearray | memoryview) -> tuple[int, PackageType]:
    """``(size, type)`` of the package starting at ``data[0]`` (needs at least 3 bytes)."""
    if len(data) < HEADER_SIZE:
        raise RTDEProtocolError(f"RTDE header needs {HEADER_SIZE} bytes, got {len(data)}")
    size, code = HEADER.unpack_from(data)
    if size < HEADER_SIZE:
        raise RTDEProtocolError(f"RTDE package size {size} is smaller than its {HEADER_SIZE}-byte header")
    try:
        ptype = PackageType(code)
    except ValueError:
        raise RTDEProtocolError(f"unknown RTDE package type {code} ({chr(code)!r}), size {size}") from None
    return size, ptype


def decode_package(data: bytes | bytearray | memoryview) -> Package:
    """Decode exactly one package; the size field must match ``len(data)``."""
    size, ptype = decode_header(data)
    if size != len(data):
        raise RTDEProtocolError(f"RTDE {ptype.name} says {size} bytes but {len(data)} were given")
    return Package(ptype, bytes(data[HEADER_SIZE:size]))


class PackageReader:
    """Incremental decoder for a byte stream: :meth:`feed` bytes, get the complete packages back."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[Package]:
        self._buffer += data
        packages = []
        while len(self._buffer) >= HEADER_SIZE:
            size, _ = decode_header(self._buffer)
            if len(self._buffer) < size:
                break
            packages.append(decode_package(memoryview(self._buffer)[:size]))
            del self._buffer[:size]
        return packages

    @property
    def pending(self) -> int:
        """Bytes of an incomplete package held back."""
        return len(self._buffer)


# -- control messages -----------------------------------------------------------------------------------
def _expect(payload: bytes, size: int, what: str) -> None:
    if len(payload) != size:
        raise RTDEProtocolError(f"RTDE {what} payload must be {size} bytes, got {len(payload)}")


def encode_request_protocol_version(version: int = PROTOCOL_VERSION) -> bytes:
    return encode_package(PackageType.REQUEST_PROTOCOL_VERSION, struct.pack(">H", version))


def decode_request_protocol_version(payload: bytes) -> int:
    _expect(payload, 2, "REQUEST_PROTOCOL_VERSION request")
    return int(struct.unpack(">H", payload)[0])


def encode_accepted(ptype: PackageType, accepted: bool) -> bytes:
    """Reply to REQUEST_PROTOCOL_VERSION, CONTROL_PACKAGE_START or CONTROL_PACKAGE_PAUSE."""
    return encode_package(ptype, struct.pack(">B", 1 if accepted else 0))


def decode_accepted(payload: bytes) -> bool:
    _expect(payload, 1, "accepted reply")
    return payload[0] != 0


@dataclass(frozen=True, slots=True)
class ControllerVersion:
    """URControl version: major 3 = CB3 (125 Hz), major 5 = e-Series (500 Hz)."""

    major: int
    minor: int
    bugfix: int = 0
    build: int = 0


def encode_controller_version(version: ControllerVersion) -> bytes:
    body = struct.pack(">4I", version.major, version.minor, version.bugfix, version.build)
    return encode_package(PackageType.GET_URCONTROL_VERSION, body)


def decode_controller_version(payload: bytes) -> ControllerVersion:
    _expect(payload, 16, "GET_URCONTROL_VERSION reply")
    return ControllerVersion(*struct.unpack(">4I", payload))


@dataclass(frozen=True, slots=True)
class TextMessage:
    """A log message; ``level`` 0 exception, 1 error, 2 warning, 3 info."""

    message: str
    source: str = ""
    level: int = 3


def _short_string(text: str, what: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 255:
        raise RTDEProtocolError(f"RTDE text {what} of {len(raw)} bytes exceeds 255")
    return bytes([len(raw)]) + raw


def encode_text_message(msg: TextMessage) -> bytes:
    body = _short_string(msg.message, "message") + _short_string(msg.source, "source") + bytes([msg.level])
    return encode_package(PackageType.TEXT_MESSAGE, body)


def decode_text_message(payload: bytes) -> TextMessage:
    fields: list[str] = []
    offset = 0
    for what in ("message", "source"):
        if offset >= len(payload):
            raise RTDEProtocolError(f"RTDE TEXT_MESSAGE truncated before its {what} length ({len(payload)} bytes)")
        n = payload[offset]
        end = offset + 1 + n
        if end > len(payload):
            raise RTDEProtocolError(f"RTDE TEXT_MESSAGE {what} says {n} bytes, only {len(payload) - offset - 1} left")
        fields.append(payload[offset + 1 : end].decode("utf-8", errors="replace"))
        offset = end
    if offset + 1 != len(payload):
        raise RTDEProtocolError(f"RTDE TEXT_MESSAGE has {len(payload) - offset} bytes after its source (expected 1)")
    return TextMessage(fields[0], fields[1], payload[offset])


def _names(text: bytes, what: str) -> tuple[str, ...]:
    try:
        decoded = text.decode("ascii")
    except UnicodeDecodeError as exc:
        raise RTDEProtocolError(f"RTDE {what} variable list is not ASCII ({exc})") from None
    names = tuple(n.strip() for n in decoded.split(","))
    if names and names[-1] == "":  # ur_rtde ends the list with a comma
        names = names[:-1]
    if not names or any(not n for n in names):
        raise RTDEProtocolError(f"RTDE {what} variable list {decoded!r} has an empty name")
    return names


@dataclass(frozen=True, slots=True)
class SetupOutputs:
    """Client request: stream ``names`` at ``frequency_hz``."""

    frequency_hz: float
    names: tuple[str, ...]


def encode_setup_outputs(request: SetupOutputs) -> bytes:
    body = struct.pack(">d", request.frequency_hz) + ",".join(request.names).encode("ascii")
    return encode_package(PackageType.CONTROL_PACKAGE_SETUP_OUTPUTS, body)


def decode_setup_outputs(payload: bytes) -> SetupOutputs:
    if len(payload) < 9:
        raise RTDEProtocolError(f"RTDE SETUP_OUTPUTS request needs a frequency and names, got {len(payload)} bytes")
    (frequency,) = struct.unpack_from(">d", payload)
    return SetupOutputs(float(frequency), _names(payload[8:], "SETUP_OUTPUTS"))


def encode_setup_inputs(names: Sequence[str]) -> bytes:
    return encode_package(PackageType.CONTROL_PACKAGE_SETUP_INPUTS, ",".join(names).encode("ascii"))


def decode_setup_inputs(payload: bytes) -> tuple[str, ...]:
    return _names(payload, "SETUP_INPUTS")


@dataclass(frozen=True, slots=True)
class SetupReply:
    """Controller reply to a setup: the recipe id (0 = not created) and one type per requested name."""

    recipe_id: int
    types: tuple[str, ...]


def encode_setup_reply(ptype: PackageType, reply: SetupReply) -> bytes:
    return encode_package(ptype, bytes([reply.recipe_id]) + ",".join(reply.types).encode("ascii"))


def decode_setup_reply(payload: bytes) -> SetupReply:
    if len(payload) < 2:
        raise RTDEProtocolError(f"RTDE setup reply needs a recipe id and types, got {len(payload)} bytes")
    return SetupReply(payload[0], _names(payload[1:], "setup reply"))


# -- recipes and data packages ----------------------------------------------------------------------------
class Recipe:
    """The layout of a data package: recipe id, variable names and their RTDE types.

    ``pack(values)`` takes one value per variable (a scalar, or a sequence of 3 or 6 for vector types) and
    returns the whole DATA_PACKAGE; ``unpack(payload)`` returns the values (vectors as tuples).
    """

    def __init__(self, recipe_id: int, names: Sequence[str], types: Sequence[str]) -> None:
        if not 1 <= recipe_id <= 255:
            raise RTDEProtocolError(f"RTDE recipe id must be in 1..255, got {recipe_id}")
        if len(names) != len(types) or not names:
            raise RTDEProtocolError(f"RTDE recipe needs one type per name, got {len(names)} names, {len(types)} types")
        unknown = [t for t in types if t not in TYPE_FORMATS]
        if unknown:
            raise RTDEProtocolError(f"RTDE recipe has unsupported types {unknown} (known: {sorted(TYPE_FORMATS)})")
        self.recipe_id = recipe_id
        self.names = tuple(names)
        self.types = tuple(types)
        self._lengths = [TYPE_LENGTHS[t] for t in types]
        self._struct = struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types))

    @property
    def size(self) -> int:
        """Bytes of the whole DATA_PACKAGE, header included."""
        return HEADER_SIZE + self._struct.size

    def pack(self, values: Sequence[Any]) -> bytes:
        if len(values) != len(self.names):
            raise RTDEProtocolError(f"RTDE recipe {self.recipe_id} has {len(self.names)} variables, got {len(values)}")
        flat: list[Any] = [self.recipe_id]
        for name, n, value in zip(self.names, self._lengths, values, strict=True):
            if n == 1:
                flat.append(value)
            else:
                items = list(value)
                if len(items) != n:
                    raise RTDEProtocolError(f"RTDE variable {name} needs {n} values, got {len(items)}")
                flat.extend(items)
        try:
            body = self._struct.pack(*flat)
        except struct.error as exc:
            raise RTDEProtocolError(f"RTDE recipe {self.recipe_id} cannot pack {values!r}: {exc}") from None
        return HEADER.pack(HEADER_SIZE + len(body), PackageType.DATA_PACKAGE) + body

    def unpack(self, payload: bytes) -> tuple[Any, ...]:
        """Values of a DATA_PACKAGE payload (header stripped) in recipe order."""
        if len(payload) != self._struct.size:
            raise RTDEProtocolError(
                f"RTDE data package for recipe {self.recipe_id} must be {self._struct.size} bytes, got {len(payload)}"
            )
        flat = self._struct.unpack(payload)
        if flat[0] != self.recipe_id:
            raise RTDEProtocolError(f"RTDE data package has recipe id {flat[0]}, expected {self.recipe_id}")
        out: list[Any] = []
        i = 1
        for n in self._lengths:
            out.append(flat[i] if n == 1 else tuple(flat[i : i + n]))
            i += n
        return tuple(out)
