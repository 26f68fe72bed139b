"""KUKA FRI-like UDP monitoring stream: flange pose and joints from the controller, one reply per datagram.

The datagram format is the station's own (:mod:`drivers.fri_format`, ``docs/kuka_udp_format.md``). The driver
binds a local UDP socket, accepts datagrams only from the configured peer, stamps each on arrival (the kernel's
receive timestamp where the OS provides it), answers each accepted datagram with a reply carrying the reflected
sequence counter and the host send time, and measures the round-trip time from what the controller echoes back.

Sequence accounting (uint32, wrap-aware):

- a jump forward by ``n > 1``: ``gaps += 1``, ``dropped += n - 1`` (numbers missing from the emitted stream);
- the same number again, or an older number already seen: ``duplicates += 1``, not emitted;
- an older number not seen before: ``reordered += 1``, not emitted (it was already counted in ``dropped``,
  because the emitted stream never contains it);
- an older number more than ``restart_window`` behind: the controller restarted its session; tracking restarts.

Controller time is mapped onto the host clock with :class:`drivers.clock.ClockMapper`.
"""

from __future__ import annotations

import logging
import math
import platform
import socket
import struct
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

from common.units import NS_PER_MS, NS_PER_S
from drivers import fri_format
from drivers.base import Driver, PosePayload, Sample, host_time_ns
from drivers.clock import ClockMapper
from drivers.errors import DriverConnectionError, DriverIOError

log = logging.getLogger(__name__)

_TIMESPEC = struct.Struct("@ll")
# Python does not name SO_TIMESTAMPNS; 35 is its value in Linux's generic socket ABI (x86, ARM, RISC-V).
_LINUX_GENERIC_ABI = sys.platform.startswith("linux") and platform.machine() in {
    "x86_64",
    "i686",
    "aarch64",
    "armv7l",
    "riscv64",
}
_SO_TIMESTAMPNS: int | None = getattr(socket, "SO_TIMESTAMPNS", 35 if _LINUX_GENERIC_ABI else None)
#: a kernel stamp older than this at read time is not believed. Queued datagrams are as old as the reader was
#: late (seconds while the other devices of a station open), so the bound is loose; a stamp from the future
#: (beyond a millisecond) is never believed.
_STAMP_MAX_AGE_NS = 120 * NS_PER_S
_STAMP_MAX_AHEAD_NS = NS_PER_MS
#: RTT samples above this are treated as a stale echo (e.g. after a pause), not as a measurement
_RTT_MAX_NS = 10 * NS_PER_S
_RTT_WINDOW = 1000


@dataclass(frozen=True, slots=True)
class RTTStats:
    """Round-trip time statistics in seconds over the last :data:`_RTT_WINDOW` measurements.

    Attributes
    ----------
    count : measurements since open.
    last_s, min_s, mean_s, max_s : of the window; NaN before the first measurement.
    """

    count: int
    last_s: float
    min_s: float
    mean_s: float
    max_s: float


class _RateLimitedLog:
    """Warn the first few times per kind, then only every ``every``-th time, so a flood never floods the log."""

    def __init__(self, first: int = 5, every: int = 1000) -> None:
        self._counts: dict[str, int] = {}
        self._first = first
        self._every = every

    def warn(self, kind: str, msg: str, *args: object) -> None:
        n = self._counts.get(kind, 0) + 1
        self._counts[kind] = n
        if n <= self._first or n % self._every == 0:
            log.warning("%s (#%d): " + msg, kind, n, *args)


class KukaUDPDriver(Driver):
    """Driver of the FRI-like UDP monitoring stream.

    Options
    -------
    host : local address to bind (loopback or the robot-facing interface), default ``"127.0.0.1"``.
    port : local UDP port, default 30200 (0 picks a free port; see :attr:`local_address`).
    peer_host : the controller's address; datagrams from anywhere else are ignored and counted. Default: any.
    peer_port : the controller's source port; ``None`` (default) accepts any port of ``peer_host``.
    frame_id : frame name of the pose samples, default ``"flange"`` (pose of the flange in the robot base).
    latency_s : known constant delay between measurement and sending, removed from mapped times (default 0).
    restart_window : how far back a sequence number may fall before it counts as a session restart (1000).
    rcvbuf_bytes : socket receive buffer (default 1 MiB: 1 kHz stream, bursts while the reader is busy).
    clock_bucket_s, clock_window_s : :class:`ClockMapper` parameters (0.5 s, 30 s).
    """

    name = "kuka_udp"
    kind = "pose"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self._host = str(options.get("host", "127.0.0.1"))
        self._port = int(options.get("port", 30200))
        peer_host = options.get("peer_host")
        peer_port = options.get("peer_port")
        self._peer_host = None if peer_host is None else str(peer_host)
        self._peer_port = None if peer_port is None else int(peer_port)
        self._frame_id = str(options.get("frame_id", "flange"))
        self._latency_ns = round(float(options.get("latency_s", 0.0)) * NS_PER_S)
        self._restart_window = int(options.get("restart_window", 1000))
        self._rcvbuf = int(options.get("rcvbuf_bytes", 1 << 20))
        self._bucket_s = float(options.get("clock_bucket_s", 0.5))
        self._window_s = float(options.get("clock_window_s", 30.0))
        if not 0 <= self._port < 65536 or (self._peer_port is not None and not 0 < self._peer_port < 65536):
            raise DriverConnectionError(f"{self.name}: invalid port {self._port} or peer_port {self._peer_port}")
        if self._latency_ns < 0 or self._restart_window < 1:
            raise ValueError(f"need latency_s >= 0 and restart_window >= 1, got {options}")
        self._sock: socket.socket | None = None
        self._peer_ip: str | None = None
        self._kernel_stamps = False
        self._reset_link_state()

    def _reset_link_state(self) -> None:
        self._last_seq: int | None = None
        self._seen: deque[int] = deque(maxlen=256)
        self._seen_set: set[int] = set()
        self._clock = ClockMapper(bucket_s=self._bucket_s, window_s=self._window_s, min_delay_ns=self._latency_ns)
        self._reply_seq = 0
        self._last_echo_seq = 0
        self._rtts_ns: deque[int] = deque(maxlen=_RTT_WINDOW)
        self._rtt_count = 0
        self.foreign = 0
        self.restarts = 0
        self.replies_sent = 0
        self.reply_errors = 0
        self._warn = _RateLimitedLog()

    # -- lifecycle -------------------------------------------------------------------------------------
    def _open(self) -> None:
        self._reset_link_state()
        if self._peer_host is not None:
            try:  # datagrams carry the numeric source address: compare against that
                self._peer_ip = socket.gethostbyname(self._peer_host)
            except OSError as exc:
                raise DriverConnectionError(
                    f"{self.name}: cannot resolve peer_host {self._peer_host!r}: {exc}"
                ) from exc
        else:
            self._peer_ip = None
            log.warning("%s: no peer_host configured: accepting datagrams from any address", self.name)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._rcvbuf)
            if _SO_TIMESTAMPNS is not None:
                try:
                    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                    self._kernel_stamps = True
                except OSError:
                    self._kernel_stamps = False
            sock.bind((self._host, self._port))
        except OSError as exc:
            sock.close()
            raise DriverConnectionError(f"{self.name}: cannot bind UDP {self._host}:{self._port}: {exc}") from exc
        self._sock = sock
        log.info(
            "%s: listening on %s:%d for %s:%s (kernel stamps: %s)",
            self.name,
            *self.local_address,
            self._peer_host or "any",
            self._peer_port or "any",
            self._kernel_stamps,
        )

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound (address, port); the port is the real one when ``port=0`` was asked for."""
        if self._sock is None:
            raise DriverConnectionError(f"{self.name}: not open")
        addr = self._sock.getsockname()
        return str(addr[0]), int(addr[1])

    # -- reading ---------------------------------------------------------------------------------------
    def _receive(self, timeout_s: float) -> tuple[bytes, tuple[str, int], int] | None:
        """One datagram, its source and its arrival time on the host clock (ns), or None on timeout."""
        sock = self._sock
        if sock is None:
            raise DriverConnectionError(f"{self.name}: socket closed")
        sock.settimeout(max(timeout_s, 1e-6))
        try:
            if self._kernel_stamps:
                data, ancdata, _, addr = sock.recvmsg(2048, socket.CMSG_SPACE(_TIMESPEC.size))
                arrival = None
                for level, kind, cdata in ancdata:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
                        sec, nsec = _TIMESPEC.unpack_from(cdata)
                        arrival = sec * NS_PER_S + nsec
                now_ns = host_time_ns()
                believed = arrival is not None and -_STAMP_MAX_AHEAD_NS < now_ns - arrival < _STAMP_MAX_AGE_NS
                host_ns = arrival if believed and arrival is not None else now_ns
            else:
                data, addr = sock.recvfrom(2048)
                host_ns = host_time_ns()
        except TimeoutError:
            return None
        except ConnectionRefusedError:  # ICMP for an earlier reply: the peer went away for a moment
            return b"", ("", 0), host_time_ns()
        except OSError as exc:
            raise DriverIOError(f"{self.name}: receive failed on {self._host}:{self._port}: {exc}") from exc
        return data, (str(addr[0]), int(addr[1])), host_ns

    def _read(self, timeout_s: float) -> Sample | None:
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            got = self._receive(remaining)
            if got is None:
                return None
            data, addr, host_ns = got
            if not data:
                continue
            sample = self._handle(data, addr, host_ns)
            if sample is not None:
                return sample

    def _handle(self, data: bytes, addr: tuple[str, int], host_ns: int) -> Sample | None:
        if (self._peer_ip is not None and addr[0] != self._peer_ip) or (
            self._peer_port is not None and addr[1] != self._peer_port
        ):
            self.foreign += 1
            self.stats.malformed += 1
            self._warn.warn("foreign datagram", "%d bytes from %s:%d ignored", len(data), *addr)
            return None
        try:
            msg = fri_format.decode_monitor(data)
        except fri_format.FRIFormatError as exc:
            self.stats.malformed += 1
            self._warn.warn("malformed datagram", "from %s:%d: %s", addr[0], addr[1], exc)
            return None
        if not self._accept_seq(msg.seq):
            return None
        self._send_reply(msg.seq, addr, host_ns)
        rtt_ns = self._measure_rtt(msg, host_ns)
        stamp_ns = self._clock.update(msg.controller_ns, host_ns)
        payload = PosePayload(
            frame_id=self._frame_id,
            position_m=msg.position_m,
            quat_xyzw=msg.quat_xyzw,
            extra={
                "joints_rad": msg.joints_rad,
                "session_state": msg.session_state,
                "quality": msg.quality,
                "rtt_s": None if rtt_ns is None else rtt_ns / NS_PER_S,
            },
        )
        return Sample(
            host_ns=host_ns, stamp_ns=stamp_ns, device_ns=msg.controller_ns, seq=msg.seq, kind="pose", payload=payload
        )

    def _accept_seq(self, seq: int) -> bool:
        """Update the sequence accounting; True when the datagram is new and in order (to be emitted)."""
        stats = self.stats
        if self._last_seq is not None:
            delta = fri_format.seq_delta(seq, self._last_seq)
            if delta <= 0 and -delta > self._restart_window:
                self.restarts += 1
                log.warning(
                    "%s: sequence fell back from %d to %d (> %d): controller restarted its session",
                    self.name,
                    self._last_seq,
                    seq,
                    self._restart_window,
                )
                self._seen.clear()
                self._seen_set.clear()
            elif delta == 0 or (delta < 0 and seq in self._seen_set):
                stats.duplicates += 1
                log.debug("%s: duplicate seq %d (last %d)", self.name, seq, self._last_seq)
                return False
            elif delta < 0:
                stats.reordered += 1
                self._remember(seq)
                log.debug("%s: reordered seq %d arrived after %d", self.name, seq, self._last_seq)
                return False
            elif delta > 1:
                stats.gaps += 1
                stats.dropped += delta - 1
                log.debug("%s: %d datagrams lost between seq %d and %d", self.name, delta - 1, self._last_seq, seq)
        self._last_seq = seq
        self._remember(seq)
        return True

    def _remember(self, seq: int) -> None:
        if len(self._seen) == self._seen.maxlen:
            self._seen_set.discard(self._seen[0])
        self._seen.append(seq)
        self._seen_set.add(seq)

    def _send_reply(self, seq: int, addr: tuple[str, int], host_receive_ns: int) -> None:
        if self._sock is None:
            return
        self._reply_seq = (self._reply_seq + 1) % fri_format.UINT32_MOD or 1
        reply = fri_format.ReplyMessage(
            reply_seq=self._reply_seq, reflected_seq=seq, host_send_ns=host_time_ns(), host_receive_ns=host_receive_ns
        )
        try:
            self._sock.sendto(fri_format.encode_reply(reply), addr)
            self.replies_sent += 1
        except OSError as exc:  # a reply that cannot be sent must not stop the monitoring stream
            self.reply_errors += 1
            self._warn.warn("reply failed", "to %s:%d: %s", addr[0], addr[1], exc)

    def _measure_rtt(self, msg: fri_format.MonitorMessage, host_ns: int) -> int | None:
        if msg.reflected_seq == 0 or msg.echoed_host_ns == 0 or msg.reflected_seq == self._last_echo_seq:
            return None
        self._last_echo_seq = msg.reflected_seq
        rtt = host_ns - msg.echoed_host_ns - msg.echo_hold_ns
        if not 0 <= rtt <= _RTT_MAX_NS:
            log.debug("%s: implausible RTT %d ns from echo of reply %d ignored", self.name, rtt, msg.reflected_seq)
            return None
        self._rtts_ns.append(rtt)
        self._rtt_count += 1
        return rtt

    # -- introspection ---------------------------------------------------------------------------------
    def rtt_stats(self) -> RTTStats:
        """Round-trip statistics (s) from the controller's echoes of the replies."""
        if not self._rtts_ns:
            nan = math.nan
            return RTTStats(count=0, last_s=nan, min_s=nan, mean_s=nan, max_s=nan)
        window = self._rtts_ns
        return RTTStats(
            count=self._rtt_count,
            last_s=window[-1] / NS_PER_S,
            min_s=min(window) / NS_PER_S,
            mean_s=sum(window) / len(window) / NS_PER_S,
            max_s=max(window) / NS_PER_S,
        )

    def link_stats(self) -> dict[str, Any]:
        """Counters beyond :class:`DriverStats`: foreign datagrams, restarts, replies, RTT, clock estimate."""
        extra: dict[str, Any] = {
            "foreign": self.foreign,
            "restarts": self.restarts,
            "replies_sent": self.replies_sent,
            "reply_errors": self.reply_errors,
            "rtt": asdict(self.rtt_stats()),
            "kernel_timestamps": self._kernel_stamps,
            "clock_mapping": self._clock.mapping_record(),
        }
        if self.stats.samples:
            extra.update(self._clock.summary())
        return extra
