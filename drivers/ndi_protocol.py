"""NDI combined-API style serial protocol: framing, CRC16, fixed-point numbers, commands and the TX reply.

Framing (as NDI documents it)
-----------------------------
Command: ``NAME:params`` + CRC16 as 4 upper-case hex digits + ``CR``; the CRC covers every character before it,
the colon included. ``NAME params`` + ``CR`` (a space instead of the colon) is the CRC-less form.
Reply: ``data`` + CRC16 of ``data`` as 4 hex digits + ``CR``; ``data`` is ``OKAY``, ``ERRORxx`` (xx = 2 hex
digits, see :data:`ERROR_MEANINGS`) or the command's reply. CRC16 is CRC-16/ARC: polynomial x^16 + x^15 + x^2 + 1
(0xA001 reflected), initial value 0, no final XOR; ``RESET`` -> ``BE6F``, ``123456789`` -> ``BB3D``.

Numbers
-------
Fixed-point decimal with an explicit sign and an implied decimal point: ``+05897`` with 4 implied decimals is
0.5897. Widths count the sign: quaternion components 6 characters (sign + 5 digits, 4 decimals, unitless),
translations 7 characters (sign + 6 digits, 2 decimals, mm), RMS error 6 characters (sign + 5 digits, 4 decimals,
mm). (These are the widths of NDI's 51-character transform field: 4 x 6 + 3 x 7 + 6.)

TX reply layout (reply option ``0001``, transformations), CRC and CR stripped
---------------------------------------------------------------------------
::

    NN                                  number of handles, 2 hex
    per handle:
      HH                                port handle, 2 hex
      then one of
        Q0 QX QY QZ TX TY TZ ERR        6+6+6+6 + 7+7+7 + 6 = 51 characters (quaternion scalar first)
        MISSING                         tool out of view (no transform)
        DISABLED                        port handle not enabled
      PPPPPPPP                          port status, 8 hex (:data:`PORT_OCCUPIED` ...)
      FFFFFFFF                          frame number, 8 hex (free-running camera frame counter)
      LF
    SSSS                                system status, 4 hex (0000 = no fault)

Example: one tool (handle 0A) with identity rotation at (123.45, -6.78, 1500.00) mm, RMS error 0.0120 mm, port
status 00000031 (occupied, initialized, enabled), frame 00001A2B, system status 0000, then the CRC and CR::

    01 0A +10000 +00000 +00000 +00000 +012345 -000678 +150000 +00120 00000031 00001A2B <LF> 0000 B9AF <CR>

(spaces added between the fields for reading; the wire has none). The same tool out of view, one frame later:
``01 0A MISSING 00000031 00001A2C <LF> 0000`` + CRC + CR.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.errors import DriverIOError

CR = b"\r"
LF = "\n"

QUAT_WIDTH, QUAT_DECIMALS = 6, 4
TRANS_WIDTH, TRANS_DECIMALS = 7, 2
RMS_WIDTH, RMS_DECIMALS = 6, 4
TRANSFORM_WIDTH = 4 * QUAT_WIDTH + 3 * TRANS_WIDTH + RMS_WIDTH  # 51

#: port status bits (low byte of the 8-hex-digit port status)
PORT_OCCUPIED = 0x01
PORT_INITIALIZED = 0x10
PORT_ENABLED = 0x20
PORT_OUT_OF_VOLUME = 0x40
PORT_PARTIALLY_OUT_OF_VOLUME = 0x80

#: reply option of TX/BX for transformation data
TX_TRANSFORMS = 0x0001

ERROR_MEANINGS: dict[int, str] = {
    0x01: "invalid command",
    0x02: "command too long",
    0x03: "command too short",
    0x04: "invalid CRC calculated for command",
    0x05: "time-out on command execution",
    0x07: "incorrect number of parameters",
    0x08: "invalid port handle selected",
    0x0C: "command invalid in the current operating mode",
    0x0D: "no tool assigned to port handle",
    0x14: "port handle not initialized",
}


class NDIProtocolError(DriverIOError):
    """A reply or command that does not follow the protocol (framing, field widths, values)."""


class NDICRCError(NDIProtocolError):
    """A frame whose CRC16 does not match its content."""


class NDIErrorReply(DriverIOError):
    """The device answered ``ERRORxx``."""

    def __init__(self, code: int, command: str = "") -> None:
        meaning = ERROR_MEANINGS.get(code, "unknown error")
        where = f" to {command}" if command else ""
        super().__init__(f"device replied ERROR{code:02X}{where}: {meaning}")
        self.code = code


# -- CRC and numbers ---------------------------------------------------------------------------------------
def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/ARC of ``data`` continuing from ``crc`` (0 to start), the checksum NDI frames carry."""
    for byte in data:
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ byte) & 0xFF]
    return crc


def format_fixed(value: float, width: int, decimals: int) -> str:
    """``value`` as sign + ``width - 1`` digits with ``decimals`` implied decimals (``+05897``).

    Rounds to the nearest representable step; raises :class:`NDIProtocolError` when it does not fit.
    """
    if value != value or value in (float("inf"), float("-inf")):
        raise NDIProtocolError(f"cannot encode non-finite value {value}")
    scaled = round(value * 10**decimals)
    digits = width - 1
    if abs(scaled) >= 10**digits:
        limit = (10**digits - 1) / 10**decimals
        raise NDIProtocolError(
            f"value {value} does not fit in {digits} digits with {decimals} decimals (|v| <= {limit})"
        )
    sign = "-" if scaled < 0 else "+"
    return f"{sign}{abs(scaled):0{digits}d}"


def parse_fixed(text: str, decimals: int) -> float:
    """Inverse of :func:`format_fixed`: ``"+05897"`` with 4 decimals -> 0.5897."""
    if len(text) < 2 or text[0] not in "+-" or not text[1:].isdigit() or not text[1:].isascii():
        raise NDIProtocolError(f"malformed fixed-point field {text!r}")
    value = int(text[1:]) / 10**decimals
    return -value if text[0] == "-" else value


_HEX_DIGITS = frozenset("0123456789ABCDEFabcdef")


def _parse_hex(text: str, what: str) -> int:
    # int(text, 16) alone would also take "0x", "+", "_" and whitespace
    if not text or not _HEX_DIGITS.issuperset(text):
        raise NDIProtocolError(f"malformed {what} {text!r} (expected hex digits)")
    return int(text, 16)


# -- framing -----------------------------------------------------------------------------------------------
def encode_command(name: str, params: str = "", *, with_crc: bool = True) -> bytes:
    """``NAME:params<CRC16><CR>`` (or ``NAME params<CR>`` without CRC) as bytes."""
    if not name.isalnum() or not name.isupper():
        raise NDIProtocolError(f"command name {name!r} must be upper-case letters and digits")
    if with_crc:
        body = f"{name}:{params}".encode("ascii")
        return body + f"{crc16(body):04X}".encode("ascii") + CR
    return f"{name} {params}".encode("ascii") + CR


def decode_command(frame: bytes) -> tuple[str, str]:
    """Parse a command frame (with or without the trailing CR) into (name, params); checks the CRC form."""
    text = frame.rstrip(CR).decode("ascii", errors="replace")
    if ":" in text:
        name, rest = text.split(":", 1)
        if len(rest) < 4:
            raise NDIProtocolError(f"command {text!r} too short for its CRC16")
        params, crc_text = rest[:-4], rest[-4:]
        expected = crc16(f"{name}:{params}".encode("ascii", errors="replace"))
        if _parse_hex(crc_text, "command CRC") != expected:
            raise NDICRCError(f"command {text!r}: CRC {crc_text} != computed {expected:04X}")
    elif " " in text:
        name, params = text.split(" ", 1)
    else:
        name, params = text, ""
    if not name or not name.isalnum():
        raise NDIProtocolError(f"malformed command name in {text!r}")
    return name.upper(), params


def encode_reply(data: str) -> bytes:
    """``data<CRC16><CR>`` as bytes."""
    body = data.encode("ascii")
    return body + f"{crc16(body):04X}".encode("ascii") + CR


def decode_reply(frame: bytes) -> str:
    """Strip and check the CRC of one reply frame (CR included or not); return the data text.

    Raises :class:`NDICRCError` on a CRC mismatch and :class:`NDIProtocolError` on a frame too short to carry one.
    """
    body = frame[:-1] if frame.endswith(CR) else frame
    if len(body) < 4:
        raise NDIProtocolError(f"reply {frame!r} of {len(frame)} bytes is too short for a CRC16")
    data, crc_text = body[:-4], body[-4:]
    got = _parse_hex(crc_text.decode("ascii", errors="replace"), "reply CRC")
    expected = crc16(data)
    if got != expected:
        raise NDICRCError(f"reply CRC {got:04X} != computed {expected:04X} over {len(data)} bytes")
    try:
        return data.decode("ascii")
    except UnicodeDecodeError:
        raise NDIProtocolError(f"reply with non-ASCII data {data!r}") from None


def error_code(data: str) -> int | None:
    """The xx of an ``ERRORxx`` reply, or None for any other reply."""
    if data.startswith("ERROR") and len(data) == 7:
        return _parse_hex(data[5:], "error code")
    return None


# -- the TX reply ------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class HandleRecord:
    """One handle of a TX reply.

    Attributes
    ----------
    handle : port handle (0..255).
    status : ``"ok"``, ``"missing"`` or ``"disabled"``.
    quat_wxyz : (4,) rotation of the tool in the tracker frame, scalar first as NDI sends it (None unless ok).
    translation_mm : (3,) tool origin in the tracker frame, mm (None unless ok).
    rms_mm : RMS fit error of the tool's markers, mm (None unless ok).
    port_status : 32-bit port status word.
    frame : frame number (uint32).
    """

    handle: int
    status: str
    quat_wxyz: tuple[float, float, float, float] | None
    translation_mm: tuple[float, float, float] | None
    rms_mm: float | None
    port_status: int
    frame: int


@dataclass(frozen=True, slots=True)
class TXReply:
    """A decoded TX reply: the handle records and the system status word."""

    handles: tuple[HandleRecord, ...]
    system_status: int

    def find(self, handle: int) -> HandleRecord | None:
        for record in self.handles:
            if record.handle == handle:
                return record
        return None


def encode_tx(reply: TXReply) -> str:
    """The data text of a TX reply (option 0001), without CRC and CR."""
    if not 0 <= len(reply.handles) <= 0xFF:
        raise NDIProtocolError(f"{len(reply.handles)} handles do not fit in 2 hex digits")
    parts = [f"{len(reply.handles):02X}"]
    for rec in reply.handles:
        if not 0 <= rec.handle <= 0xFF or not 0 <= rec.frame <= 0xFFFFFFFF or not 0 <= rec.port_status <= 0xFFFFFFFF:
            raise NDIProtocolError(f"handle {rec.handle}, frame {rec.frame} or port status out of range")
        parts.append(f"{rec.handle:02X}")
        if rec.status == "ok":
            if rec.quat_wxyz is None or rec.translation_mm is None or rec.rms_mm is None:
                raise NDIProtocolError(f"handle {rec.handle:02X}: status ok needs quaternion, translation and RMS")
            parts.extend(format_fixed(q, QUAT_WIDTH, QUAT_DECIMALS) for q in rec.quat_wxyz)
            parts.extend(format_fixed(t, TRANS_WIDTH, TRANS_DECIMALS) for t in rec.translation_mm)
            parts.append(format_fixed(rec.rms_mm, RMS_WIDTH, RMS_DECIMALS))
        elif rec.status == "missing":
            parts.append("MISSING")
        elif rec.status == "disabled":
            parts.append("DISABLED")
        else:
            raise NDIProtocolError(f"handle status {rec.status!r} is not ok, missing or disabled")
        parts.append(f"{rec.port_status:08X}{rec.frame:08X}{LF}")
    if not 0 <= reply.system_status <= 0xFFFF:
        raise NDIProtocolError(f"system status {reply.system_status} does not fit in 4 hex digits")
    parts.append(f"{reply.system_status:04X}")
    return "".join(parts)


def parse_tx(data: str) -> TXReply:
    """Parse the data text of a TX reply (option 0001); raise :class:`NDIProtocolError` on any deviation."""
    count = _parse_hex(data[:2], "handle count")
    pos = 2
    records = []
    for _ in range(count):
        handle = _parse_hex(data[pos : pos + 2], "port handle")
        pos += 2
        quat = trans = rms = None
        if data.startswith("MISSING", pos):
            status, pos = "missing", pos + 7
        elif data.startswith("DISABLED", pos):
            status, pos = "disabled", pos + 8
        else:
            field = data[pos : pos + TRANSFORM_WIDTH]
            if len(field) != TRANSFORM_WIDTH:
                raise NDIProtocolError(f"handle {handle:02X}: transform of {len(field)} chars ({TRANSFORM_WIDTH})")
            cuts = [QUAT_WIDTH] * 4 + [TRANS_WIDTH] * 3 + [RMS_WIDTH]
            fields, start = [], 0
            for width in cuts:
                fields.append(field[start : start + width])
                start += width
            q = [parse_fixed(f, QUAT_DECIMALS) for f in fields[:4]]
            t = [parse_fixed(f, TRANS_DECIMALS) for f in fields[4:7]]
            quat, trans = (q[0], q[1], q[2], q[3]), (t[0], t[1], t[2])
            rms = parse_fixed(fields[7], RMS_DECIMALS)
            status, pos = "ok", pos + TRANSFORM_WIDTH
        port_status = _parse_hex(data[pos : pos + 8], "port status")
        frame = _parse_hex(data[pos + 8 : pos + 16], "frame number")
        pos += 16
        if data[pos : pos + 1] != LF:
            raise NDIProtocolError(f"handle {handle:02X}: expected LF at {pos}, got {data[pos : pos + 1]!r}")
        pos += 1
        records.append(HandleRecord(handle, status, quat, trans, rms, port_status, frame))
    tail = data[pos:]
    if len(tail) != 4:
        raise NDIProtocolError(f"TX reply ends with {tail!r} (expected 4 hex digits of system status)")
    return TXReply(handles=tuple(records), system_status=_parse_hex(tail, "system status"))
