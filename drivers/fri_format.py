"""The station's KUKA FRI-like UDP datagrams: a monitoring message and its reply, fixed size, little-endian.

This is the station's own format in the spirit of FRI's monitoring message (no KUKA SDK code or protobuf files);
``docs/kuka_udp_format.md`` is the full specification. Summary:

Monitoring datagram (controller -> host), :data:`MONITOR_SIZE` = 156 bytes::

    off size type        field
      0   4  char[4]     magic b"KFRI"
      4   2  uint16      version (1)
      6   2  uint16      message id (1 = monitoring)
      8   4  uint32      sequence counter (+1 per datagram, wraps)
     12   4  uint32      reflected sequence counter (reply seq of the last reply received, 0 = none yet)
     16   8  int64       echoed host time, ns (host send time carried by that reply, 0 = none)
     24   4  uint32      echo hold, ns (controller time between receiving that reply and sending this datagram)
     28   4  uint32      controller time, seconds
     32   4  uint32      controller time, nanoseconds (< 1e9)
     36   1  uint8       session state (:class:`SessionState`)
     37   1  uint8       connection quality (:class:`Quality`)
     38   2  uint16      reserved (0)
     40  56  float64[7]  measured joint positions, rad
     96  24  float64[3]  flange position in the robot base frame, m
    120  32  float64[4]  flange orientation quaternion (x, y, z, w), unit norm
    152   4  uint32      CRC-32 (zlib / IEEE 802.3) of bytes 0..151

Reply datagram (host -> controller), :data:`REPLY_SIZE` = 40 bytes::

      0   4  char[4]     magic b"KFRI"
      4   2  uint16      version (1)
      6   2  uint16      message id (2 = reply)
      8   4  uint32      reply sequence counter (host's own, +1 per reply)
     12   4  uint32      reflected sequence counter (seq of the monitoring datagram answered)
     16   8  int64       host send time of this reply, ns since the Unix epoch
     24   8  int64       host receive time of the answered monitoring datagram, ns
     32   4  uint32      reserved (0)
     36   4  uint32      CRC-32 of bytes 0..35

Round-trip time: the controller copies the reply's sequence counter and host send time into its next monitoring
datagram together with how long it held them; the host computes ``rtt = arrival - echoed_host_ns - echo_hold_ns``.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass

from common.units import NS_PER_S
from drivers.errors import DriverIOError

MAGIC = b"KFRI"
VERSION = 1
MSG_MONITOR = 1
MSG_REPLY = 2
N_JOINTS = 7
UINT32_MOD = 1 << 32

_MONITOR_BODY = struct.Struct("<4sHHIIqIIIBBH7d3d4d")
_REPLY_BODY = struct.Struct("<4sHHIIqqI")
_CRC = struct.Struct("<I")
MONITOR_SIZE = _MONITOR_BODY.size + _CRC.size
REPLY_SIZE = _REPLY_BODY.size + _CRC.size

#: tolerance on the quaternion norm of a decoded datagram (float64 on the wire: anything looser is corruption)
QUAT_NORM_TOL = 1e-6


class FRIFormatError(DriverIOError):
    """A datagram that is not a well-formed message of this format (size, magic, version, CRC, values)."""


class SessionState(enum.IntEnum):
    """Session state byte, after FRI's session states."""

    IDLE = 0
    MONITORING_WAIT = 1
    MONITORING_READY = 2
    COMMANDING_WAIT = 3
    COMMANDING_ACTIVE = 4


class Quality(enum.IntEnum):
    """Connection quality byte as judged by the controller from the replies it receives."""

    POOR = 0
    FAIR = 1
    GOOD = 2
    EXCELLENT = 3


@dataclass(frozen=True, slots=True)
class MonitorMessage:
    """One monitoring datagram, decoded.

    Attributes
    ----------
    seq : sequence counter (uint32).
    reflected_seq : reply sequence counter of the last reply the controller received (0 = none).
    echoed_host_ns : host send time carried by that reply, ns since the Unix epoch (0 = none).
    echo_hold_ns : controller time between receiving that reply and sending this datagram, ns.
    controller_ns : controller time of the measurement, ns on the controller clock.
    session_state, quality : raw bytes (see :class:`SessionState`, :class:`Quality`).
    joints_rad : (7,) measured joint positions, rad.
    position_m : (3,) flange position in the base frame, m.
    quat_xyzw : (4,) flange orientation in the base frame, unit quaternion (x, y, z, w).
    """

    seq: int
    reflected_seq: int
    echoed_host_ns: int
    echo_hold_ns: int
    controller_ns: int
    session_state: int
    quality: int
    joints_rad: tuple[float, ...]
    position_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class ReplyMessage:
    """One reply datagram, decoded (all times ns on the host clock)."""

    reply_seq: int
    reflected_seq: int
    host_send_ns: int
    host_receive_ns: int


def _check_uint32(name: str, value: int) -> None:
    if not 0 <= value < UINT32_MOD:
        raise FRIFormatError(f"{name}={value} does not fit in uint32")


def _with_crc(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body))


def _check_frame(data: bytes, size: int, msg_id: int, what: str) -> None:
    if len(data) != size:
        raise FRIFormatError(f"{what} datagram of {len(data)} bytes (expected {size})")
    if data[:4] != MAGIC:
        raise FRIFormatError(f"{what} datagram with magic {data[:4]!r} (expected {MAGIC!r})")
    version, got_id = struct.unpack_from("<HH", data, 4)
    if version != VERSION:
        raise FRIFormatError(f"{what} datagram of version {version} (expected {VERSION})")
    if got_id != msg_id:
        raise FRIFormatError(f"{what} datagram with message id {got_id} (expected {msg_id})")
    (crc,) = _CRC.unpack_from(data, size - _CRC.size)
    actual = zlib.crc32(data[: size - _CRC.size])
    if crc != actual:
        raise FRIFormatError(f"{what} datagram CRC 0x{crc:08x} != computed 0x{actual:08x}")


def encode_monitor(msg: MonitorMessage) -> bytes:
    """Encode a monitoring datagram (:data:`MONITOR_SIZE` bytes); raise :class:`FRIFormatError` on bad fields."""
    for name in ("seq", "reflected_seq", "echo_hold_ns"):
        _check_uint32(name, getattr(msg, name))
    if msg.controller_ns < 0:
        raise FRIFormatError(f"controller time {msg.controller_ns} ns is negative")
    sec, nsec = divmod(msg.controller_ns, NS_PER_S)
    _check_uint32("controller seconds", sec)
    if len(msg.joints_rad) != N_JOINTS or len(msg.position_m) != 3 or len(msg.quat_xyzw) != 4:
        raise FRIFormatError(
            f"need 7 joints, 3 position and 4 quaternion values, got "
            f"{len(msg.joints_rad)}, {len(msg.position_m)}, {len(msg.quat_xyzw)}"
        )
    body = _MONITOR_BODY.pack(
        MAGIC,
        VERSION,
        MSG_MONITOR,
        msg.seq,
        msg.reflected_seq,
        msg.echoed_host_ns,
        msg.echo_hold_ns,
        sec,
        nsec,
        msg.session_state,
        msg.quality,
        0,
        *msg.joints_rad,
        *msg.position_m,
        *msg.quat_xyzw,
    )
    return _with_crc(body)


def decode_monitor(data: bytes) -> MonitorMessage:
    """Decode and validate a monitoring datagram; raise :class:`FRIFormatError` when it is not well formed."""
    _check_frame(data, MONITOR_SIZE, MSG_MONITOR, "monitoring")
    fields = _MONITOR_BODY.unpack_from(data, 0)
    seq, reflected, echoed, hold, sec, nsec, state, quality = fields[3:11]
    values = fields[12:]
    if nsec >= NS_PER_S:
        raise FRIFormatError(f"controller nanoseconds {nsec} >= 1e9")
    if not all(math.isfinite(v) for v in values):
        raise FRIFormatError(f"non-finite joint or pose value in datagram seq {seq}")
    quat = values[10:14]
    norm = math.sqrt(sum(q * q for q in quat))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise FRIFormatError(f"quaternion norm {norm:.9f} in datagram seq {seq} (need 1 +- {QUAT_NORM_TOL})")
    return MonitorMessage(
        seq=seq,
        reflected_seq=reflected,
        echoed_host_ns=echoed,
        echo_hold_ns=hold,
        controller_ns=sec * NS_PER_S + nsec,
        session_state=state,
        quality=quality,
        joints_rad=tuple(values[0:7]),
        position_m=(values[7], values[8], values[9]),
        quat_xyzw=(quat[0], quat[1], quat[2], quat[3]),
    )


def encode_reply(msg: ReplyMessage) -> bytes:
    """Encode a reply datagram (:data:`REPLY_SIZE` bytes)."""
    _check_uint32("reply_seq", msg.reply_seq)
    _check_uint32("reflected_seq", msg.reflected_seq)
    body = _REPLY_BODY.pack(
        MAGIC, VERSION, MSG_REPLY, msg.reply_seq, msg.reflected_seq, msg.host_send_ns, msg.host_receive_ns, 0
    )
    return _with_crc(body)


def decode_reply(data: bytes) -> ReplyMessage:
    """Decode and validate a reply datagram; raise :class:`FRIFormatError` when it is not well formed."""
    _check_frame(data, REPLY_SIZE, MSG_REPLY, "reply")
    _, _, _, reply_seq, reflected, send_ns, recv_ns, _ = _REPLY_BODY.unpack_from(data, 0)
    return ReplyMessage(reply_seq=reply_seq, reflected_seq=reflected, host_send_ns=send_ns, host_receive_ns=recv_ns)


def seq_delta(seq: int, last: int) -> int:
    """Signed distance ``seq - last`` on the uint32 circle, in ``[-2**31, 2**31)``."""
    diff = (seq - last) % UINT32_MOD
    return diff - UINT32_MOD if diff >= UINT32_MOD // 2 else diff
