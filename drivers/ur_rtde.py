"""Universal Robots TCP pose over RTDE: every data package the controller sends (default), or the ``ur_rtde`` client.

With ``client = "stream"`` (the default) the driver reads the RTDE output stream from the socket itself
(:mod:`drivers.rtde_stream`): the handshake and recipe of ``ur_rtde``, then every data package in order; the
kernel's receive buffer holds them while the reader is late, so a recording loses none the controller sent. What
waits in the buffer when reading begins (sent while the recorder opened its other devices) is one burst: the clock
mapping starts from its newest package, so the older ones are not stamped with the burst's late receive time.

With ``client = "ur_rtde"`` it polls the ``ur_rtde`` client (``rtde_receive.RTDEReceiveInterface``), the client a
robot program that also moves the arm uses (``RTDEControlInterface``). That client's receive thread keeps only the
newest data package, so this driver polls it at about four times the robot rate and emits each controller packet
once; a poll or a receive thread that is late loses packets. A packet is accepted only when ``getTimestamp()`` reads
the same before and after ``getActualTCPPose()`` (pose and time from the same packet; the client locks per
getter, not per packet). Gaps are counted from the controller timestamp: a step of more than
``common.timing.GAP_PERIODS`` periods is one gap of ``round(step * frequency) - 1`` dropped packets.

Times: ``device_ns`` is the controller ``timestamp`` (seconds since controller start) in ns; ``stamp_ns`` is
that time mapped onto the host clock by :class:`drivers.clock.ClockMapper`; ``seq`` is a
counter of requested periods since open: it advances by one per packet and by the missed
count over a gap, so ``seq`` differences minus one are the dropped packets.

Polling is cheap on purpose: a poll is one ``getTimestamp()`` (the pose and joints are read only for a new
packet, the connection is checked only after two periods without one), then ``time.sleep`` of a quarter period.
Each gap is attributed in :meth:`URRTDEDriver.describe`: ``gaps_poller_late`` when this poller went longer than half a
period between two polls (it may have missed the packets), ``gaps_upstream`` when it polled at least every half
period and still missed them: they were in the client's state for less than that, arriving bunched (the client's
receive thread, or the controller, was late).

The pose is ``base_T_tcp`` as UR reports it: ``actual_TCP_pose = [x, y, z, rx, ry, rz]`` (m, rotation vector in
rad, robot base frame), converted to ``quat_xyzw``; the rotation vector and the joint angles ``actual_q`` (rad)
ride along in ``PosePayload.extra``.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

from scipy.spatial.transform import Rotation

from common.timing import GAP_PERIODS
from common.units import NS_PER_S
from drivers.base import Driver, PosePayload, Sample, host_time_ns
from drivers.clock import ClockMapper
from drivers.errors import DriverConnectionError, DriverError, DriverUnavailableError

logger = logging.getLogger(__name__)

#: the longest rotation vector a package may carry: UR sends angles in [0, pi]; 4 pi is generous, far below overflow
ROTVEC_MAX_RAD = 4 * math.pi

RTDE_PORT = 30004  # fixed by the ur_rtde client
#: the only variables requested, so the controller's output recipe stays small
VARIABLES = ("timestamp", "actual_TCP_pose", "actual_q")
#: a controller timestamp stepping back by more than this means the controller restarted
_RESTART_S = 1.0


class URRTDEDriver(Driver):
    """Pose driver for UR CB3 (125 Hz) and e-Series (500 Hz) robots over RTDE.

    Options
    -------
    host : controller IP address (default ``"127.0.0.1"``); the port is RTDE's 30004.
    frequency : output rate requested from the controller, Hz (125 CB3, 500 e-Series; default 500).
    frame_id : name of the robot base frame in the samples (default ``"base"``).
    joints : also read ``actual_q`` into ``extra["actual_q"]`` (default True).
    connect_timeout_s : TCP reachability check before the client connects (default 2.0).
    reconnect_attempts : tries after the connection drops before :class:`DriverConnectionError` (default 3).
    reconnect_interval_s : pause between those tries (default 0.5).
    poll_factor : polls per robot period (default 4).
    client : ``"stream"`` (default): read the RTDE output stream from the socket (:mod:`drivers.rtde_stream`),
        every package the controller sent, in order, however late this reader is (TCP buffers them); no polling,
        gaps are the controller's own. ``"ur_rtde"``: poll the ``ur_rtde`` client as described above (it keeps
        only the newest package: at 500 Hz a late poll loses some).
    rt_priority : real-time (``SCHED_FIFO``) priority, 1..99, of the thread that calls :meth:`read` and, with the
        ``ur_rtde`` client, of its receive threads (a late poll loses a packet; a late stream read only delays
        it), or 0 to leave the scheduling alone (default 0; needs the privilege to set real-time priorities, else a
        warning is logged).
    """

    name = "ur_rtde"
    kind = "pose"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.host = str(options.get("host", "127.0.0.1"))
        self.frequency = float(options.get("frequency", 500.0))
        self.frame_id = str(options.get("frame_id", "base"))
        self.joints = bool(options.get("joints", True))
        self.connect_timeout_s = float(options.get("connect_timeout_s", 2.0))
        self.reconnect_attempts = int(options.get("reconnect_attempts", 3))
        self.reconnect_interval_s = float(options.get("reconnect_interval_s", 0.5))
        poll_factor = float(options.get("poll_factor", 4.0))
        self.rt_priority = int(options.get("rt_priority", 0))
        self.client = str(options.get("client", "stream"))
        if self.client not in ("ur_rtde", "stream"):
            raise DriverError(f"ur_rtde: client must be 'ur_rtde' or 'stream', got {self.client!r}")
        self._stream: Any = None
        self._stream_read = False
        self._backlog: deque[tuple[int, tuple[Any, ...]]] = deque()
        self._last_host_ns = 0
        self._poller_rt = False
        #: the scheduling (thread id, policy, parameter) the thread that read had before :meth:`read` raised it
        self._reader_was: tuple[int, int, Any] | None = None
        if not 0 <= self.rt_priority <= 99:
            raise DriverError(f"ur_rtde: rt_priority must be in 0..99, got {self.rt_priority}")
        if not 1.0 <= self.frequency <= 500.0:
            raise DriverError(f"ur_rtde: frequency must be in [1, 500] Hz, got {self.frequency}")
        if self.reconnect_attempts < 0 or self.reconnect_interval_s < 0 or self.connect_timeout_s <= 0:
            raise DriverError(
                f"ur_rtde: need reconnect_attempts >= 0, reconnect_interval_s >= 0 and connect_timeout_s > 0, got "
                f"{self.reconnect_attempts}, {self.reconnect_interval_s}, {self.connect_timeout_s}"
            )
        if poll_factor < 1.0:
            raise DriverError(f"ur_rtde: poll_factor must be >= 1, got {poll_factor}")
        self.poll_interval_s = 1.0 / (self.frequency * poll_factor)
        self._rtde: Any = None
        self._clock = ClockMapper()
        self._last_ts: float | None = None
        self._seen_ts: float | None = None
        self._seq = -1
        self._warned_rate = False
        self._reset_poll_stats()

    def _reset_poll_stats(self) -> None:
        self._last_packet = time.monotonic()
        self._last_poll = math.inf  # the wait before the first read() after open is no poll gap
        self._poll_gap_max = 0.0  # longest interval between two polls since the last packet, s
        self._poll_gap_max_all = 0.0
        self._gaps_poller_late = 0
        self._gaps_upstream = 0

    # -- lifecycle -------------------------------------------------------------------------------------
    def _open(self) -> None:
        if self.client == "stream":
            self._open_stream()
            return
        try:
            import rtde_receive
        except ImportError as exc:
            raise DriverUnavailableError(
                f"ur_rtde: the ur_rtde package is missing ({exc}); pip install ur-rtde"
            ) from None
        self._check_reachable()
        variables = list(VARIABLES if self.joints else VARIABLES[:2])
        threads_before = _thread_ids()
        try:
            # (hostname, frequency, variables, verbose, use_upper_range_registers, rt_priority)
            rtde = rtde_receive.RTDEReceiveInterface(
                self.host, self.frequency, variables, False, False, self.rt_priority
            )
        except RuntimeError as exc:
            raise DriverConnectionError(f"ur_rtde: could not start RTDE with {self.host}:{RTDE_PORT}: {exc}") from None
        if not rtde.isConnected():
            self._release(rtde)
            raise DriverConnectionError(f"ur_rtde: {self.host}:{RTDE_PORT} closed RTDE before the first data package")
        self._rtde = rtde
        if self.rt_priority:
            # ur_rtde 1.6 ignores its rt_priority argument here: raise its receive threads ourselves.
            for tid in _thread_ids() - threads_before:
                _set_fifo(tid, self.rt_priority)
            self._poller_rt = False  # the reading thread is raised on its first read()
        self._clock = ClockMapper()
        self._last_ts = self._seen_ts = None
        self._seq = -1
        self._reset_poll_stats()
        logger.info("ur_rtde: connected to %s:%d at %.0f Hz", self.host, RTDE_PORT, self.frequency)

    def _open_stream(self) -> None:
        from drivers.rtde_stream import RTDEStream

        self._check_reachable()
        variables = list(VARIABLES if self.joints else VARIABLES[:2])
        self._stream = RTDEStream(self.host, RTDE_PORT, self.frequency, variables, self.connect_timeout_s)
        self._stream_read = False  # what waits when reading begins is one burst (_take_backlog)
        self._backlog.clear()
        self._clock = ClockMapper()
        self._last_ts = self._seen_ts = None
        self._seq = -1
        self._reset_poll_stats()
        logger.info("ur_rtde: streaming RTDE from %s:%d at %.0f Hz", self.host, RTDE_PORT, self.frequency)

    def _read_stream(self, timeout_s: float) -> Sample | None:
        deadline = time.monotonic() + timeout_s
        if not self._stream_read:
            self._stream_read = True
            self._take_backlog()
        while True:
            backlog = bool(self._backlog)
            try:
                item = self._backlog.popleft() if backlog else self._stream.next(max(0.0, deadline - time.monotonic()))
            except DriverConnectionError as exc:
                self._reconnect_stream(str(exc))
                continue
            if item is None:
                return None
            host_ns, values = item
            host_ns = max(host_ns, self._last_host_ns + 1)  # packages of one recv(): keep receive times increasing
            self._last_host_ns = host_ns
            ts = float(values[0])
            self._poll_gap_max = 0.0  # nothing polls: a gap is the controller's
            pose, q = list(values[1]), list(values[2]) if self.joints else None
            if self._well_formed(ts, pose, q) and self._accept(ts):
                return self._sample(ts, pose, q, host_ns, update_clock=not backlog)

    def _take_backlog(self) -> None:
        """Queue what waited in the socket when reading began and map the controller clock from its newest package.

        The packages came in one burst, all received at once; only the newest was sent about then. The clock
        mapping starts from that one: fed the burst in order, it would stamp the older packages from their late
        receive time (seconds late after the recorder opened a camera), and keep it until fresh packages came.
        """
        pending = self._stream.take_pending()
        newest = next((item for item in reversed(pending) if _finite_time(item[1][0])), None)
        if newest is not None:
            self._clock.update(round(float(newest[1][0]) * NS_PER_S), newest[0])
            logger.info("ur_rtde: %d packages waited when reading began (%.2f s at %.0f Hz)", len(pending),
                        len(pending) / self.frequency, self.frequency)  # fmt: skip
        self._backlog = deque(pending)

    def _reconnect_stream(self, why: str) -> None:
        from drivers.rtde_stream import RTDEStream

        variables = list(VARIABLES if self.joints else VARIABLES[:2])
        last_error = why
        for attempt in range(1, self.reconnect_attempts + 1):
            logger.warning("ur_rtde: stream from %s:%d lost (%s), reconnect %d/%d", self.host, RTDE_PORT, last_error,
                           attempt, self.reconnect_attempts)  # fmt: skip
            self._stream.close()
            try:
                self._stream = RTDEStream(self.host, RTDE_PORT, self.frequency, variables, self.connect_timeout_s)
                self.stats.reconnects += 1
                return
            except DriverConnectionError as exc:
                last_error = str(exc)
            time.sleep(self.reconnect_interval_s)
        raise DriverConnectionError(
            f"ur_rtde: lost {self.host}:{RTDE_PORT} and {self.reconnect_attempts} reconnects failed: {last_error}"
        )

    def _check_reachable(self) -> None:
        # The client's own connect can hang for minutes on an unreachable host; fail fast with a clear message.
        try:
            with socket.create_connection((self.host, RTDE_PORT), timeout=self.connect_timeout_s):
                pass
        except OSError as exc:
            raise DriverConnectionError(
                f"ur_rtde: cannot reach the RTDE server at {self.host}:{RTDE_PORT} within "
                f"{self.connect_timeout_s:.1f} s: {exc}"
            ) from None

    def _close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        if self._rtde is not None:
            self._release(self._rtde)
        # Dropping the last reference runs the C++ destructor (joins the receive thread, frees the socket).
        self._rtde = None
        if self._reader_was is not None:
            # The thread that read is the caller's (a test's main thread, a pool's worker): it goes on after the
            # driver, and at SCHED_FIFO it, and every process it starts, would take a core from the twins and
            # drivers at that priority for as long as it computes (the kernel may not throttle real-time tasks).
            _restore_scheduling(*self._reader_was)
            self._reader_was = None
            self._poller_rt = False

    @staticmethod
    def _release(rtde: Any) -> None:
        try:
            rtde.disconnect()
        except RuntimeError as exc:
            logger.warning("ur_rtde: disconnect failed: %s", exc)

    def _reconnect(self) -> None:
        """Re-establish RTDE after the client lost the connection; raise after ``reconnect_attempts`` failures."""
        last_error = "no attempt made"
        for attempt in range(1, self.reconnect_attempts + 1):
            logger.warning("ur_rtde: connection to %s:%d lost, reconnect %d/%d", self.host, RTDE_PORT, attempt,
                           self.reconnect_attempts)  # fmt: skip
            try:
                # reconnect() holds the GIL while it connects: check reachability first, with a timeout.
                self._check_reachable()
                if self._rtde.reconnect() and self._rtde.isConnected():
                    self.stats.reconnects += 1
                    return
                last_error = "reconnect() returned without a connection"
            except (RuntimeError, DriverConnectionError) as exc:
                last_error = str(exc)
            time.sleep(self.reconnect_interval_s)
        raise DriverConnectionError(
            f"ur_rtde: lost {self.host}:{RTDE_PORT} and {self.reconnect_attempts} reconnects failed: {last_error}"
        )

    # -- reading ---------------------------------------------------------------------------------------
    def _raise_reader(self) -> None:
        """Give the thread that reads ``rt_priority`` (once: a refusal is logged, not retried); :meth:`_close`
        gives it back the scheduling it had."""
        if self._reader_was is None:
            self._reader_was = _scheduling_of_caller()
        _set_fifo(0, self.rt_priority)
        self._poller_rt = True

    def _read(self, timeout_s: float) -> Sample | None:
        if self.rt_priority and not self._poller_rt:
            self._raise_reader()
        if self._stream is not None:
            return self._read_stream(timeout_s)
        # The hot loop: a poll is one getTimestamp() and one monotonic(); the pose is read only for a new
        # packet, and the connection checked only after two periods without one.
        rtde = self._rtde
        get_timestamp = rtde.getTimestamp
        monotonic = time.monotonic
        sleep = time.sleep
        interval = self.poll_interval_s
        stale_s = 2.0 / self.frequency
        deadline = monotonic() + timeout_s
        while True:
            now = monotonic()
            poll_gap = now - self._last_poll
            self._last_poll = now
            if poll_gap > self._poll_gap_max:
                self._poll_gap_max = poll_gap  # since the last packet; judges the next gap (_accept)
            try:
                ts = get_timestamp()
            except RuntimeError as exc:  # no state yet after a reconnect
                logger.debug("ur_rtde: state not readable yet: %s", exc)
                ts = math.nan
            if ts != self._seen_ts and ts == ts:  # a new packet (NaN: nothing readable)
                host_ns = host_time_ns()
                try:
                    pose = rtde.getActualTCPPose()
                    q = rtde.getActualQ() if self.joints else None
                    ts_after = get_timestamp()
                except RuntimeError as exc:
                    logger.debug("ur_rtde: state not readable yet: %s", exc)
                    ts_after = math.nan
                if ts_after != ts:  # the next packet landed while reading: pose and time may differ, re-read
                    continue
                self._seen_ts = ts  # judge each packet once, however often it is polled
                self._last_packet = now
                if self._well_formed(ts, pose, q) and self._accept(ts):
                    return self._sample(ts, pose, q, host_ns)
            elif now - self._last_packet > stale_s and not rtde.isConnected():
                self._reconnect()
                self._last_packet = monotonic()
                continue
            if now >= deadline:
                return None
            sleep(interval)

    def _well_formed(self, ts: float, pose: Sequence[float], q: Sequence[float] | None) -> bool:
        """False (counted as malformed, not emitted) for a package with a non-finite time, pose or joint value, or a
        rotation vector longer than :data:`ROTVEC_MAX_RAD` (its quaternion would be NaN beyond ~1e154)."""
        values = [ts, *pose, *(q or ())]
        if len(pose) == 6 and all(math.isfinite(v) for v in values) and math.hypot(*pose[3:]) <= ROTVEC_MAX_RAD:
            return True
        self.stats.malformed += 1
        if self.stats.malformed in (1, 10, 100, 1000):  # the first, then a decade at a time: no flood at 500 Hz
            logger.warning("ur_rtde: %d packages with a non-finite or missing value ignored (last: timestamp %r, "
                           "pose %r)", self.stats.malformed, ts, pose)  # fmt: skip
        return False

    def _accept(self, ts: float) -> bool:
        """Update gap statistics for a new controller timestamp ``ts``; False for a packet not to emit."""
        period = 1.0 / self.frequency
        last = self._last_ts
        if last is not None:
            step = ts - last
            if step < 0:
                if -step <= _RESTART_S:
                    self.stats.reordered += 1
                    return False
                logger.warning("ur_rtde: controller timestamp went back %.3f s; controller restarted", -step)
                self._clock = ClockMapper()
            elif step < 0.99 * period:
                # ur_rtde's reconnect() asks for the controller's full rate (500 Hz on e-Series) whatever was
                # requested first: emit no faster than requested (every 4th packet for 125 Hz).
                if not self._warned_rate:
                    logger.warning("ur_rtde: packets %.4f s apart, faster than the requested %.0f Hz; decimating",
                                   step, self.frequency)  # fmt: skip
                    self._warned_rate = True
                return False
            elif step > GAP_PERIODS * period:
                missed = round(step * self.frequency) - 1
                self.stats.gaps += 1
                self.stats.dropped += missed
                self._seq += missed
                # Polled at least once a period throughout: the packets never reached the client's state (its
                # receive thread or the controller was late); else this poller may have missed them.
                if self._poll_gap_max > 0.5 * period:
                    self._gaps_poller_late += 1
                else:
                    self._gaps_upstream += 1
                logger.debug("ur_rtde: gap of %.4f s (%d packets) at controller time %.3f s, longest poll gap "
                             "%.2f ms", step, missed, ts, 1e3 * self._poll_gap_max)  # fmt: skip
        self._poll_gap_max_all = max(self._poll_gap_max_all, self._poll_gap_max)
        self._poll_gap_max = 0.0
        self._last_ts = ts
        self._seq += 1
        return True

    def _sample(
        self, ts: float, pose: list[float], q: list[float] | None, host_ns: int, *, update_clock: bool = True
    ) -> Sample:
        device_ns = round(ts * NS_PER_S)
        # (a controller restart within the backlog starts a new mapping: that one starts from this package)
        fresh = update_clock or not self._clock.started
        stamp_ns = self._clock.update(device_ns, host_ns) if fresh else self._clock.to_host(device_ns)
        rotvec = (float(pose[3]), float(pose[4]), float(pose[5]))
        x, y, z, w = Rotation.from_rotvec(rotvec).as_quat(canonical=True)
        extra: dict[str, Any] = {"rotvec": rotvec, "controller_timestamp_s": ts}
        if q is not None:
            extra["actual_q"] = tuple(float(v) for v in q)
        payload = PosePayload(
            self.frame_id, (float(pose[0]), float(pose[1]), float(pose[2])), (float(x), float(y), float(z), float(w)),
            extra,
        )  # fmt: skip
        return Sample(host_ns, stamp_ns, device_ns, self._seq, "pose", payload)

    def describe(self) -> dict[str, Any]:
        info = super().describe()
        info.update(
            host=self.host,
            port=RTDE_PORT,
            frequency_hz=self.frequency,
            client=self.client,
            variables=",".join(VARIABLES if self.joints else VARIABLES[:2]),
            poll_interval_ms=1e3 * self.poll_interval_s,
            poll_gap_max_ms=1e3 * self._poll_gap_max_all,
            gaps_poller_late=self._gaps_poller_late,
            gaps_upstream=self._gaps_upstream,
            clock_mapping=self._clock.mapping_record(),
        )
        if self._last_ts is not None:
            info["clock_offset_ns"] = round(self._clock.offset_ns)
            info["clock_drift"] = self._clock.drift
        return info


def _finite_time(ts: Any) -> bool:
    """A controller timestamp the clock mapping can take (seconds since controller start: finite, below ~30 years)."""
    return isinstance(ts, float) and math.isfinite(ts) and abs(ts) < 1e9


def _thread_ids() -> set[int]:
    """Kernel thread ids of this process (Linux; empty elsewhere)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _scheduling_of_caller() -> tuple[int, int, Any] | None:
    """The calling thread's id, scheduling policy and parameter (None where the platform has no such thing)."""
    try:
        return threading.get_native_id(), os.sched_getscheduler(0), os.sched_getparam(0)
    except (OSError, AttributeError):
        return None


def _restore_scheduling(tid: int, policy: int, param: Any) -> None:
    """Give thread ``tid`` back ``policy`` and ``param``; a thread that has ended meanwhile is left."""
    try:
        os.sched_setscheduler(tid, policy, param)
    except (OSError, AttributeError) as exc:
        logger.info("ur_rtde: could not restore the scheduling of thread %d: %s", tid, exc)


def _set_fifo(tid: int, priority: int) -> bool:
    """Give thread ``tid`` (0: the calling thread) SCHED_FIFO ``priority``; False (logged) where not permitted."""
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (OSError, AttributeError) as exc:
        logger.warning("ur_rtde: cannot give thread %d real-time priority %d: %s", tid, priority, exc)
        return False
