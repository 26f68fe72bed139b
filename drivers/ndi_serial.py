"""Optical tracker over a serial line in the NDI combined-API style (INIT, PINIT/PENA, TSTART, TX polling).

The protocol (framing, CRC16, TX reply layout) is in :mod:`drivers.ndi_protocol`. The device free-runs its
camera at ``rate_hz``; the driver polls ``TX:0001`` a little faster than that and emits each new frame once
(deduplicated by frame number). The frame number is the device clock (``frame / rate_hz``): jumps count as gaps,
and :class:`drivers.clock.ClockMapper` maps it onto the host clock, each reply being stamped when its CR arrives.
Poses are converted to the station's conventions: quaternion (w, x, y, z) -> ``quat_xyzw``, mm -> m.

Faults: a reply with a bad CRC (or unparsable) counts in ``stats.malformed`` and the command is sent again;
after ``max_bad_replies`` in a row the driver raises :class:`DriverIOError`. A tool out of view (``MISSING``) is
skipped and counted (:attr:`NDISerialDriver.missing`). No new frame within the read timeout raises
:class:`DriverTimeoutError` (from :meth:`Driver.read`); a port that cannot be opened, or a device that does not
answer ``INIT``, raises :class:`DriverConnectionError` naming the path. A frame counter that falls back by more
than two seconds of frames means the device restarted: the driver starts over (``stats.reconnects``) with a
fresh clock map.

Not covered: serial-break reset, binary ``BX`` replies, loading tool definition files (``PVWR``) for passive
tools: the tool must already be known to the device (wired/active tools, or a ROM loaded beforehand).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import serial

from common.units import NS_PER_S
from drivers import ndi_protocol as proto
from drivers.base import Driver, PosePayload, Sample, host_time_ns
from drivers.clock import ClockMapper
from drivers.errors import DriverConnectionError, DriverIOError

log = logging.getLogger(__name__)

#: COMM baud-rate codes
_BAUD_CODES = {9600: "0", 14400: "1", 19200: "2", 38400: "3", 57600: "4", 115200: "5", 921600: "6", 230400: "A"}
_FRAME_MOD = 1 << 32


class NDISerialDriver(Driver):
    """Driver of an NDI-style optical tracker on a serial port.

    Options
    -------
    port : device path (``/dev/ttyUSB0``, or :attr:`NDITracker.port` for the twin). Required.
    baudrate : link rate while tracking (default 115200; switched to with ``COMM`` when it differs).
    initial_baudrate : rate the device listens at after power-up (default 9600, NDI's reset rate).
    rate_hz : the device's camera frame rate (default 60), which turns frame numbers into device time.
    frame_id : frame name of the samples (default ``"tracker"``: tool pose in the tracker frame).
    handle : port handle of the tool to report (default: the first enabled one).
    poll_factor : TX polls per camera frame (default 2, so no frame is missed).
    reply_timeout_s : how long to wait for one reply while tracking (default 0.5 s).
    setup_timeout_s : how long to wait for a reply while setting up (default 2 s).
    max_bad_replies : consecutive bad replies (CRC, framing) before :class:`DriverIOError` (default 3).
    latency_s : known delay between exposure and reply, removed from mapped times (default 0).
    clock_bucket_s : :class:`ClockMapper` bucket (default: 30 frames, at least 0.5 s, so each bucket's minimum
        delay comes from enough polls); clock_window_s : its fit window (default 30 s).
    """

    name = "ndi_serial"
    kind = "pose"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        if "port" not in options:
            raise DriverConnectionError(f"{self.name}: option 'port' (serial device path) is required")
        self._port = str(options["port"])
        self._baudrate = int(options.get("baudrate", 115200))
        self._initial_baudrate = int(options.get("initial_baudrate", 9600))
        self._rate_hz = float(options.get("rate_hz", 60.0))
        self._frame_id = str(options.get("frame_id", "tracker"))
        handle = options.get("handle")
        self._want_handle = None if handle is None else int(handle)
        self._poll_factor = float(options.get("poll_factor", 2.0))
        self._reply_timeout_s = float(options.get("reply_timeout_s", 0.5))
        self._setup_timeout_s = float(options.get("setup_timeout_s", 2.0))
        self._max_bad = int(options.get("max_bad_replies", 3))
        self._latency_ns = round(float(options.get("latency_s", 0.0)) * NS_PER_S)
        if not 1.0 <= self._rate_hz <= 500.0 or self._poll_factor < 1.0 or self._max_bad < 1:
            raise ValueError(
                f"need rate_hz in [1, 500], poll_factor >= 1, max_bad_replies >= 1; got {self._rate_hz}, "
                f"{self._poll_factor}, {self._max_bad}"
            )
        self._bucket_s = float(options.get("clock_bucket_s", max(0.5, 30.0 / self._rate_hz)))
        self._window_s = float(options.get("clock_window_s", 30.0))
        for baud in (self._baudrate, self._initial_baudrate):
            if baud not in _BAUD_CODES:
                raise ValueError(f"baudrate {baud} not supported by COMM (one of {sorted(_BAUD_CODES)})")
        self._serial: serial.Serial | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        self._handle: int | None = None
        self._bad_in_row = 0
        self._last_frame: int | None = None  # unwrapped
        self._last_raw_frame: int | None = None
        self._frame_wraps = 0
        self._tool_visible = True
        self._next_poll = 0.0
        self._clock = ClockMapper(bucket_s=self._bucket_s, window_s=self._window_s, min_delay_ns=self._latency_ns)
        self.firmware = ""
        self.missing = 0
        self.repeat_polls = 0
        self.reply_timeouts = 0

    # -- lifecycle -------------------------------------------------------------------------------------
    def _open(self) -> None:
        self._reset_state()
        try:
            self._serial = serial.Serial(
                self._port, baudrate=self._initial_baudrate, timeout=self._setup_timeout_s, write_timeout=1.0
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverConnectionError(f"{self.name}: cannot open serial port {self._port}: {exc}") from exc
        try:
            self._setup()
        except BaseException:  # whatever stopped the set-up (Ctrl-C too): the port is not left open; re-raised
            self._serial.close()
            self._serial = None
            raise

    def _setup(self) -> None:
        ser = self._serial
        if ser is None:
            raise DriverConnectionError(f"{self.name}: serial port {self._port} is not open")
        got = self._command("INIT", "", self._setup_timeout_s)
        if got is None and self._baudrate != self._initial_baudrate:
            ser.baudrate = self._baudrate  # the device may still run at the rate of a previous session
            got = self._command("INIT", "", self._setup_timeout_s)
        if got is None:
            raise DriverConnectionError(
                f"{self.name}: no reply to INIT from {self._port} within {self._setup_timeout_s:.1f} s "
                f"at {self._initial_baudrate} or {self._baudrate} baud"
            )
        if ser.baudrate != self._baudrate:
            self._expect_okay("COMM", f"{_BAUD_CODES[self._baudrate]}0000")
            time.sleep(0.1)  # NDI: wait before talking at the new rate
            ser.baudrate = self._baudrate
        self.firmware = self._required("VER", "4").strip()
        for handle, _ in self._phsr("02"):
            self._expect_okay("PINIT", f"{handle:02X}")
        for handle, _ in self._phsr("03"):
            self._expect_okay("PENA", f"{handle:02X}D")
        enabled = [h for h, _ in self._phsr("04")]
        if self._want_handle is not None:
            if self._want_handle not in enabled:
                raise DriverConnectionError(
                    f"{self.name}: port handle {self._want_handle:02X} not enabled on {self._port} "
                    f"(enabled: {[f'{h:02X}' for h in enabled]})"
                )
            self._handle = self._want_handle
        elif enabled:
            self._handle = enabled[0]
        else:
            raise DriverConnectionError(f"{self.name}: no enabled tool on {self._port} after PINIT/PENA")
        self._expect_okay("TSTART", "")
        log.info(
            "%s: tracking handle %02X on %s at %d baud (%s)",
            self.name,
            self._handle,
            self._port,
            ser.baudrate,
            self.firmware.splitlines()[0] if self.firmware else "?",
        )

    def _close(self) -> None:
        ser = self._serial
        if ser is None:
            return
        try:
            self._command("TSTOP", "", min(self._reply_timeout_s, 0.3))
        except DriverIOError as exc:  # the device may already be gone or stalled: closing must still work
            log.debug("%s: TSTOP on close failed: %s", self.name, exc)
        finally:
            self._serial = None
            ser.close()

    # -- transactions ----------------------------------------------------------------------------------
    def _command(self, name: str, params: str, timeout_s: float) -> tuple[str, int] | None:
        """Send a command and return (reply data, host receive ns), or None when no reply came in time.

        A corrupt reply is counted and the command sent again; ``max_bad_replies`` in a row raise.
        An ``ERRORxx`` reply raises :class:`proto.NDIErrorReply`.
        """
        ser = self._serial
        if ser is None:
            raise DriverConnectionError(f"{self.name}: serial port {self._port} is not open")
        deadline = time.monotonic() + timeout_s
        frame = proto.encode_command(name, params)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                ser.reset_input_buffer()  # strictly request/reply: anything pending is a late, stale reply
                ser.write(frame)
                ser.timeout = remaining
                raw = ser.read_until(proto.CR)
            except (serial.SerialException, OSError) as exc:
                raise DriverConnectionError(f"{self.name}: serial I/O on {self._port} failed: {exc}") from exc
            host_ns = host_time_ns()
            if not raw.endswith(proto.CR):
                if raw:
                    log.debug("%s: partial reply %r to %s dropped", self.name, raw, name)
                return None
            try:
                data = proto.decode_reply(raw)
            except proto.NDIProtocolError as exc:
                self._bad_reply(f"reply to {name}: {exc}")
                continue
            self._bad_in_row = 0
            code = proto.error_code(data)
            if code is not None:
                raise proto.NDIErrorReply(code, name)
            return data, host_ns

    def _bad_reply(self, why: str) -> None:
        self.stats.malformed += 1
        self._bad_in_row += 1
        log.warning(
            "%s: bad reply %d of %d in a row on %s: %s", self.name, self._bad_in_row, self._max_bad, self._port, why
        )
        if self._bad_in_row >= self._max_bad:
            raise DriverIOError(
                f"{self.name}: {self._bad_in_row} consecutive bad replies from {self._port} (limit {self._max_bad});"
                f" last: {why}"
            )

    def _required(self, name: str, params: str) -> str:
        got = self._command(name, params, self._setup_timeout_s)
        if got is None:
            raise DriverConnectionError(
                f"{self.name}: no reply to {name} from {self._port} within {self._setup_timeout_s:.1f} s"
            )
        return got[0]

    def _expect_okay(self, name: str, params: str) -> None:
        data = self._required(name, params)
        if data != "OKAY":
            raise DriverIOError(f"{self.name}: {name}:{params} answered {data!r} (expected OKAY)")

    def _phsr(self, option: str) -> list[tuple[int, int]]:
        """Port handles and their 3-hex-digit status from ``PHSR:<option>``."""
        data = self._required("PHSR", option)
        try:
            count = int(data[:2], 16)
            entries = [(int(data[i : i + 2], 16), int(data[i + 2 : i + 5], 16)) for i in range(2, 2 + 5 * count, 5)]
        except ValueError:
            raise DriverIOError(f"{self.name}: malformed PHSR:{option} reply {data!r}") from None
        if len(data) != 2 + 5 * count:
            raise DriverIOError(f"{self.name}: PHSR:{option} reply {data!r} has {len(data)} chars for {count} handles")
        return entries

    # -- reading ---------------------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> Sample | None:
        deadline = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            remaining = deadline - now
            if remaining <= 0:
                return None
            wait = self._next_poll - now
            if wait > 0:
                time.sleep(min(wait, remaining))
                continue
            self._next_poll = time.monotonic() + 1.0 / (self._rate_hz * self._poll_factor)
            got = self._poll(min(remaining, self._reply_timeout_s))
            if got is None:
                continue
            sample = self._on_tx(*got)
            if sample is not None:
                return sample

    def _poll(self, timeout_s: float) -> tuple[proto.TXReply, int] | None:
        try:
            got = self._command("TX", f"{proto.TX_TRANSFORMS:04X}", timeout_s)
        except proto.NDIErrorReply as exc:
            if exc.code != 0x0C:
                raise
            # the device left tracking mode (it was reset or re-initialised): restart tracking once
            log.warning("%s: %s; sending TSTART again", self.name, exc)
            self.stats.reconnects += 1
            self._expect_okay("TSTART", "")
            return None
        if got is None:
            self.reply_timeouts += 1
            return None
        data, host_ns = got
        try:
            return proto.parse_tx(data), host_ns
        except proto.NDIProtocolError as exc:
            self._bad_reply(f"TX reply: {exc}")
            return None

    def _unwrap(self, raw: int) -> int:
        if (
            self._last_raw_frame is not None
            and raw < self._last_raw_frame
            and self._last_raw_frame - raw > _FRAME_MOD // 2
        ):
            self._frame_wraps += 1
        self._last_raw_frame = raw
        return raw + self._frame_wraps * _FRAME_MOD

    def _on_tx(self, reply: proto.TXReply, host_ns: int) -> Sample | None:
        handle = self._handle
        record = reply.find(handle) if handle is not None else None
        if record is None:
            self._bad_reply(f"TX reply without handle {handle} (has {[r.handle for r in reply.handles]})")
            return None
        frame = self._unwrap(record.frame)
        last = self._last_frame
        if last is not None and frame < last - 2 * self._rate_hz:
            # far back: the device restarted its frame counter (power glitch, re-initialised): start over
            log.warning("%s: frame counter fell back from %d to %d: device restarted", self.name, last, frame)
            self.stats.reconnects += 1
            self._clock = ClockMapper(bucket_s=self._bucket_s, window_s=self._window_s, min_delay_ns=self._latency_ns)
            self._frame_wraps = 0
            self._last_raw_frame = record.frame
            frame, last = record.frame, None
        if last is not None and frame <= last:
            if frame == last:
                self.repeat_polls += 1
            else:
                self.stats.reordered += 1
                log.warning("%s: frame number went back from %d to %d", self.name, last, frame)
            return None
        if last is not None and frame - last > 1:
            self.stats.gaps += 1
            self.stats.dropped += frame - last - 1
        self._last_frame = frame
        if record.status != "ok" or record.quat_wxyz is None or record.translation_mm is None:
            self.missing += 1
            if self._tool_visible:
                log.info("%s: tool %02X %s at frame %d", self.name, record.handle, record.status, frame)
            self._tool_visible = False
            return None
        if not self._tool_visible:
            log.info("%s: tool %02X back in view at frame %d", self.name, record.handle, frame)
            self._tool_visible = True
        w, x, y, z = record.quat_wxyz
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not 0.5 < norm < 1.5:
            self._bad_reply(f"quaternion norm {norm:.4f} at frame {frame}")
            return None
        device_ns = round(frame * NS_PER_S / self._rate_hz)
        stamp_ns = self._clock.update(device_ns, host_ns)
        tx, ty, tz = record.translation_mm
        payload = PosePayload(
            frame_id=self._frame_id,
            position_m=(tx / 1000.0, ty / 1000.0, tz / 1000.0),
            quat_xyzw=(x / norm, y / norm, z / norm, w / norm),
            extra={
                "rms_mm": record.rms_mm,
                "port_status": record.port_status,
                "system_status": reply.system_status,
                "out_of_volume": bool(record.port_status & proto.PORT_OUT_OF_VOLUME),
                "frame": record.frame,
            },
        )
        return Sample(host_ns=host_ns, stamp_ns=stamp_ns, device_ns=device_ns, seq=frame, kind="pose", payload=payload)

    # -- introspection ---------------------------------------------------------------------------------
    def link_stats(self) -> dict[str, Any]:
        """Counters beyond :class:`DriverStats`: missing-tool frames, repeated polls, reply timeouts, clock."""
        extra: dict[str, Any] = {
            "missing": self.missing,
            "repeat_polls": self.repeat_polls,
            "reply_timeouts": self.reply_timeouts,
            "handle": None if self._handle is None else f"{self._handle:02X}",
            "firmware": self.firmware,
            "clock_mapping": self._clock.mapping_record(),
        }
        if self.stats.samples:
            extra.update(self._clock.summary())
        return extra
