"""The simulated KUKA controller in its own process, as the real one is on its own machine.

At 1 kHz the twin's send thread, and the pose it computes for every datagram, would otherwise compete for the
recorder's interpreter with the driver it feeds. :class:`KukaStreamerProcess` runs a
:class:`~drivers.sim.kuka_streamer.KukaStreamer` in a ``spawn`` child that builds its ``pose_at`` from
``world_factory`` (``"module:function"`` called with ``world_args``), so the one simulated world feeds it without
``drivers`` importing ``calib``. The child dies with its parent, even after ``kill -9``.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import logging
import multiprocessing
import multiprocessing.connection
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.errors import DriverConnectionError
from drivers.sim.kuka_streamer import KukaStreamer, StreamerStats
from drivers.sim.ur_controller import die_with_parent, load_world, parent_alive, set_realtime_priority

log = logging.getLogger(__name__)


def static_pose_function(
    position_m: Sequence[float] = (0.4, 0.1, 0.3), quat_xyzw: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    """A ``world_factory``: the flange standing still at ``position_m`` (m), ``quat_xyzw``."""
    position, quat = np.asarray(position_m, dtype=np.float64), np.asarray(quat_xyzw, dtype=np.float64)
    if position.shape != (3,) or quat.shape != (4,) or not abs(np.linalg.norm(quat) - 1.0) < 1e-6:
        raise ValueError(f"need a position (3,) and a unit quaternion (4,), got {position_m!r}, {quat_xyzw!r}")

    def pose_at(t_host_s: float) -> tuple[np.ndarray, np.ndarray]:
        return position, quat

    return pose_at


@dataclass(frozen=True)
class _ChildConfig:
    target: tuple[str, int]
    bind: tuple[str, int]
    world_factory: str
    world_args: dict[str, Any] = field(default_factory=dict)
    period_s: float = 0.001
    clock_offset_s: float = 0.0
    latency_s: float = 0.0
    parent_pid: int | None = None
    log_level: int = logging.WARNING
    rt_priority: int = 0


def _stream(config: _ChildConfig, stop: Any, conn: multiprocessing.connection.Connection) -> None:
    """Child entry point: start the streamer, report ``ready`` (or the error), stream until ``stop``."""
    logging.basicConfig(level=config.log_level, format="%(asctime)s kuka-twin %(levelname)s %(message)s")
    if config.parent_pid is not None:
        die_with_parent(config.parent_pid)
    if config.rt_priority > 0:  # before the streamer's thread starts: it inherits the policy
        set_realtime_priority(config.rt_priority, "simulated KUKA controller")
    try:
        pose_at, _ = load_world(config.world_factory, config.world_args)
        streamer = KukaStreamer(
            config.target,
            pose_at,  # type: ignore[arg-type]  # the factory's contract: pose_at(t_host_s) -> (position, quat)
            period_s=config.period_s,
            clock_offset_s=config.clock_offset_s,
            latency_s=config.latency_s,
            bind=config.bind,
        ).start()
    except Exception as exc:  # reported to the parent, which raises it as a project error
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        conn.close()
        return
    conn.send(("ready", streamer.local_address))
    try:
        while not stop.wait(0.2) and parent_alive(config.parent_pid) and streamer.running:
            pass
    finally:
        streamer.stop()
        try:
            conn.send(("stats", dataclasses.asdict(streamer.stats)))
        except OSError:  # the parent is gone
            pass
        conn.close()


class KukaStreamerProcess:
    """A :class:`KukaStreamer` sending to ``target`` from a child process; a context manager.

    Parameters
    ----------
    target : (address, port) of the driver; loopback only.
    world_factory, world_args : ``"module:function"`` and its keyword arguments, called in the child; it returns
        ``pose_at(t_host_s) -> (position_m (3,), quat_xyzw (4,))``, the flange in the robot base.
    period_s, clock_offset_s, latency_s : as for :class:`KukaStreamer`.
    bind : (address, port) the datagrams are sent from; loopback only, port 0 picks a free one.
    ready_timeout_s : how long :meth:`start` waits for the child to stream.
    rt_priority : ``SCHED_FIFO`` priority of the child, 1..99 (0, the default: normal scheduling). The real
        controller is a hard real-time machine; on a loaded host the simulated one is late without it. Needs the
        privilege; without it the child runs normally and logs a warning.

    ``stats`` holds the streamer's :class:`StreamerStats` once stopped.
    """

    def __init__(
        self,
        target: tuple[str, int],
        world_factory: str = f"{__name__}:static_pose_function",
        world_args: dict[str, Any] | None = None,
        *,
        period_s: float = 0.001,
        clock_offset_s: float = 0.0,
        latency_s: float = 0.0,
        bind: tuple[str, int] = ("127.0.0.1", 0),
        ready_timeout_s: float = 30.0,
        rt_priority: int = 0,
    ) -> None:
        for address in (target[0], bind[0]):
            try:
                loopback = ipaddress.ip_address(address).version == 4 and ipaddress.ip_address(address).is_loopback
            except ValueError:
                loopback = False
            if not loopback:
                raise DriverConnectionError(f"the simulated KUKA controller uses loopback only, got {address!r}")
        if not 0.001 <= period_s <= 0.01 or not 0 <= rt_priority <= 99:
            raise ValueError(f"need period_s in [0.001, 0.01] s, rt_priority in 0..99; got {period_s}, {rt_priority}")
        self.config = _ChildConfig(
            (str(target[0]), int(target[1])), (str(bind[0]), int(bind[1])), world_factory, dict(world_args or {}),
            float(period_s), float(clock_offset_s), float(latency_s), rt_priority=int(rt_priority),
        )  # fmt: skip
        self.ready_timeout_s = ready_timeout_s
        self.stats = StreamerStats()
        self.local_address: tuple[str, int] | None = None
        self._process: Any = None
        self._conn: multiprocessing.connection.Connection | None = None
        self._stop: Any = None

    @property
    def pid(self) -> int | None:
        """Process id of the child while started, else None."""
        return None if self._process is None else self._process.pid

    def start(self) -> KukaStreamerProcess:
        """Start the child and wait until it streams; :class:`DriverConnectionError` if it cannot."""
        if self._process is not None:
            return self
        ctx = multiprocessing.get_context("spawn")
        parent_conn, child_conn = ctx.Pipe(duplex=False)
        self._stop = ctx.Event()
        self._conn = parent_conn
        config = dataclasses.replace(self.config, parent_pid=os.getpid(), log_level=logging.getLogger().level)
        self._process = ctx.Process(target=_stream, args=(config, self._stop, child_conn), daemon=True,
                                    name=f"kuka-twin-{config.bind[0]}")  # fmt: skip
        self._process.start()
        child_conn.close()
        what, detail = self._wait_message(self.ready_timeout_s)
        if what != "ready":
            self.stop()
            raise DriverConnectionError(f"simulated KUKA controller on {self.config.bind[0]} did not start: {detail}")
        self.local_address = (str(detail[0]), int(detail[1]))
        log.info("simulated KUKA controller %s:%d streaming to %s:%d", *self.local_address, *self.config.target)
        return self

    def _wait_message(self, timeout_s: float) -> tuple[str, Any]:
        assert self._conn is not None
        try:
            if self._conn.poll(timeout_s):
                message: tuple[str, Any] = self._conn.recv()
                return message
        except (EOFError, OSError):
            code = self._process.exitcode if self._process is not None else None
            return "error", f"process exited (exit code {code})"
        return "error", f"no answer within {timeout_s:.1f} s"

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop streaming and join the child (terminate or kill it if it does not exit); twice is harmless."""
        if self._process is None:
            return
        process, self._process = self._process, None
        self._stop.set()
        if self._conn is not None and process.exitcode is None:
            what, detail = self._wait_message(timeout_s)
            if what == "stats":
                self.stats = StreamerStats(**detail)
        process.join(timeout_s)
        if process.exitcode is None:
            log.warning("simulated KUKA controller pid %d did not exit within %.1f s; killing it", process.pid,
                        timeout_s)  # fmt: skip
            process.kill()
            process.join(1.0)
        process.close()
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> KukaStreamerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
