"""Execute a planned flange trajectory on a Universal Robots arm through ur_rtde's ``RTDEControlInterface``.

Safety, in order (``docs/motion.md``):

1. :func:`check_plan`: the whole plan against :class:`MotionLimits` (TCP speed and acceleration, rotation speed
   and acceleration, the workspace box) before anything connects; the first violation is a :class:`MotionError`
   naming the instant, the value and the limit.
2. Connect (a controller that refuses remote control is a :class:`MotionError` saying so); the robot's actual
   pose must be within ``max_start_offset_m`` / ``max_start_offset_deg`` of the plan's start, else nothing moves;
   a smaller offset is closed with a slow moveL.
3. Stream the plan: ``servoL`` at the controller rate (``mode="servoL"``, the default; each target leads the plan
   by ``lead_s`` to cancel the servo's lag), or ``moveL`` through waypoints every ``waypoint_spacing_s`` with
   blends (``mode="moveL"``).
4. Every cycle: an abort request (:class:`threading.Event` / ``multiprocessing.Event``) stops the robot with
   ``servoStop`` at the deceleration that brakes within ``ABORT_BRAKE_SHARE`` of ``stopping_distance_m``, the
   rest left for the reaction (:func:`abort_decel`; measured: the distance from the pose at the request to the
   pose at rest is in the report); a protective or emergency
   stop, or the connection lost, ends the motion with a :class:`MotionError` naming the cause, after the stop.

:func:`execute_plan` blocks (run it where nothing else needs the interpreter: the pybind11 calls of ur_rtde hold
the GIL); :class:`MotionProcess` runs it in a process of its own, which the recorder uses.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from station.errors import MotionError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: the slowest deceleration an abort uses (m/s^2): a stop from creeping speed still ends promptly
MIN_ABORT_DECEL_M_S2 = 0.5
#: the share of the stopping distance the abort's braking may use: the rest is left for the reaction, the travel
#: from the request to the controller's first decelerating cycle (the host's latency: seeing the request, the
#: command reaching the controller; 30 mm of the default 50 mm are 150 ms at 0.2 m/s). Braking within 0.8 of it,
#: the TUI's abort on a loaded 2-core machine stopped 61 mm after the request (21 mm of reaction)
ABORT_BRAKE_SHARE = 0.4
#: the hardest the abort brakes (m/s^2) when the station's acceleration limit, chosen for a smooth excitation
#: (1 m/s^2 by default), cannot brake within the share: a stop is not a planned motion (ur_rtde's servoStop and
#: stopL default to 10 m/s^2)
ABORT_MAX_DECEL_M_S2 = 4.0
#: the TCP speed (m/s) under which the robot counts as at rest
REST_SPEED_M_S = 1e-4
#: a servo cycle this process is later for than this many cycles moves the schedule back (``_slide_if_late``)
LATE_CYCLES_SLIDE = 5
#: servo cycles between two progress reports of the motion process
PROGRESS_CYCLES = 50
#: a motion process that, once streaming, reports nothing for this long is ended (:meth:`MotionProcess.wait`):
#: longer than what follows the last report (servoing onto the end, SETTLE_TIMEOUT_S; coming to rest, 10 s)
MOTION_STALL_S = 30.0
#: after the last servo target: how long to keep servoing to the plan's end, how close counts as there
SETTLE_TIMEOUT_S = 2.0
SETTLED_M = 2e-4
SETTLED_RAD = math.radians(0.02)
#: how long the data stream may take to report the stop that ended the control script (s)
SAFETY_STATUS_WAIT_S = 0.5
#: what the motion reads of the controller's data stream (``getActualTCPPose``, ``getActualTCPSpeed``; the safety
#: status bits behind ``isProtectiveStopped`` / ``isEmergencyStopped``): ur_rtde's receive interface subscribes to
#: some 55 variables by default, which the controller packs and the client parses 500 times a second
RECEIVE_VARIABLES = ("actual_TCP_pose", "actual_TCP_speed", "safety_status_bits")
#: what ur_rtde's RuntimeError says when the socket went under a read, a write or its reconnection's socket calls
#: (boost.asio's messages: "set_option: Bad file descriptor" on the closed socket, "open: Already open" when the
#: reconnection opens the socket the drop left open, "connect: Connection refused"), or when its
#: reconnection could not read the controller's version from the dashboard (``RTDEControlInterface::reconnect``
#: asks it first; mid-motion nothing else does, so the connection was lost: seen when the dashboard's new
#: connection was closed under it), or when it gave up reconnecting ("Could not recover from losing connection to
#: robot!")
_SOCKET_ERROR = re.compile(
    r"broken pipe|connection reset|end of file|not connected|bad file descriptor|polyscopeversion::parse failed"
    r"|losing connection"
    r"|\b(?:read|write|receive|send|set_option|open|connect)\b:",
    re.IGNORECASE,
)


def controller_failure(host: str, exc: Exception) -> str:
    """What went wrong when a ur_rtde call raised during a motion: a socket that went under a read or a write is a
    lost connection (whichever of the two noticed first), anything else the controller's failure."""
    if _SOCKET_ERROR.search(str(exc)):
        return f"the connection to the UR controller at {host} was lost during the motion ({exc})"
    return f"the UR controller at {host} failed during the motion: {exc}"


class PlanLike(Protocol):
    """What the executor needs of a :class:`calib.motion.plan.MotionPlan`."""

    @property
    def t_s(self) -> FloatArray: ...

    @property
    def base_T_flanges(self) -> FloatArray: ...

    @property
    def plan_id(self) -> str: ...


@dataclass(frozen=True)
class MotionLimits:
    """The station's limits on a planned motion (tighter than the robot's safety limits).

    Speeds and accelerations of the TCP (the flange): linear in m/s, m/s^2; rotation in rad/s, rad/s^2. The
    workspace is a box in the base frame (m). ``stopping_distance_m``: how far the TCP may travel after an abort.
    """

    tcp_speed_m_s: float = 0.5
    tcp_rot_speed_rad_s: float = 1.5
    tcp_accel_m_s2: float = 3.0
    tcp_rot_accel_rad_s2: float = 10.0
    workspace_min_m: tuple[float, float, float] = (-1.0, -1.0, -0.1)
    workspace_max_m: tuple[float, float, float] = (1.0, 1.0, 1.1)
    stopping_distance_m: float = 0.05
    max_start_offset_m: float = 0.05
    max_start_offset_deg: float = 10.0

    def __post_init__(self) -> None:
        for name in ("tcp_speed_m_s", "tcp_rot_speed_rad_s", "tcp_accel_m_s2", "tcp_rot_accel_rad_s2",
                     "stopping_distance_m", "max_start_offset_m", "max_start_offset_deg"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise MotionError(f"motion limit {name} must be a positive number, got {value!r}")
        if not all(lo < hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise MotionError(f"motion workspace box {self.workspace_min_m}..{self.workspace_max_m} m is empty")


@dataclass(frozen=True)
class ExecuteOptions:
    """How to drive the robot.

    ``host``: the controller's address. ``mode``: ``"servoL"`` or ``"moveL"``. ``lookahead_s``, ``gain``:
    servoL's smoothing (ur_rtde's ranges 0.03..0.2 s, 100..2000). ``lead_s``: each servo target is the plan's pose
    this much ahead (``None``: ``lookahead_s``). ``waypoint_spacing_s``, ``blend_m``: the moveL path. ``approach_m_s``:
    speed of the moveL to the plan's start. ``rt_priority``: ``SCHED_FIFO`` priority of the motion process (0: off).
    """

    host: str
    mode: str = "servoL"
    lookahead_s: float = 0.03
    gain: float = 300.0
    lead_s: float | None = None
    waypoint_spacing_s: float = 0.2
    blend_m: float = 0.01
    approach_m_s: float = 0.05
    frequency_hz: float = 500.0
    rt_priority: int = 0

    def __post_init__(self) -> None:
        if self.mode not in ("servoL", "moveL"):
            raise MotionError(f"motion mode must be 'servoL' or 'moveL', got {self.mode!r}")
        if not 0.03 <= self.lookahead_s <= 0.2 or not 100 <= self.gain <= 2000:
            raise MotionError(
                f"servoL lookahead {self.lookahead_s} s / gain {self.gain} outside 0.03..0.2 s / 100..2000"
            )


@dataclass(frozen=True)
class PlanCheck:
    """The plan's peaks against the limits it was checked with."""

    max_speed_m_s: float
    max_rot_speed_rad_s: float
    max_accel_m_s2: float
    max_rot_accel_rad_s2: float
    duration_s: float


@dataclass
class ExecutionReport:
    """What happened: ``outcome`` is ``completed``, ``aborted`` or ``failed`` (``reason`` says why).

    ``t_s`` (M,), ``executed_ur`` (M, 6): the robot's actual TCP pose ``[x, y, z, rx, ry, rz]`` read by the executor
    at plan time ``t_s``; ``stop_distance_m``: TCP travel from the abort request to rest.
    """

    plan_id: str
    mode: str
    outcome: str = "failed"
    reason: str | None = None
    started_at_s: float = 0.0
    ended_at_plan_s: float = 0.0
    stop_distance_m: float | None = None
    stop_decel_m_s2: float | None = None
    stream_wall_s: float | None = None  # wall time of the streaming (a late process streams a plan slower)
    late_cycles: int = 0  # servo cycles this process was late for by more than LATE_CYCLES_SLIDE
    late_slide_s: float = 0.0  # how far those moved the streaming's schedule back
    t_s: list[float] = field(default_factory=list)
    executed_ur: list[list[float]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """JSON-ready, without the samples."""
        d = asdict(self)
        d.pop("t_s")
        d.pop("executed_ur")
        return d


# -- checking ---------------------------------------------------------------------------------------------------
def _twists(t_s: FloatArray, poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Linear (N-1, 3) and angular (N-1, 3) velocities between consecutive poses (base frame)."""
    dt = np.diff(t_s)[:, None]
    v = np.diff(poses[:, :3, 3], axis=0) / dt
    rel = Rotation.from_matrix(poses[1:, :3, :3]) * Rotation.from_matrix(poses[:-1, :3, :3]).inv()
    return v, rel.as_rotvec() / dt


def start_offset(actual: FloatArray, start: FloatArray) -> tuple[float, float]:
    """How far the robot's pose ``actual`` (4, 4) stands from a plan's ``start`` (4, 4): (m, deg)."""
    dist = float(np.linalg.norm(actual[:3, 3] - start[:3, 3]))
    angle = float(
        np.degrees((Rotation.from_matrix(start[:3, :3]) * Rotation.from_matrix(actual[:3, :3]).inv()).magnitude())
    )
    return dist, angle


def check_plan(t_s: FloatArray, poses: FloatArray, limits: MotionLimits) -> PlanCheck:
    """Check the whole plan against ``limits``; raise :class:`MotionError` at the first violation."""
    t = np.asarray(t_s, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64)
    if t.ndim != 1 or len(t) < 3 or p.shape != (len(t), 4, 4):
        raise MotionError(f"a plan needs >= 3 timed poses (N,) and (N, 4, 4), got {t.shape} and {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))) or not np.all(np.diff(t) > 0):
        raise MotionError("a plan needs finite poses at strictly increasing times")
    low, high = np.asarray(limits.workspace_min_m), np.asarray(limits.workspace_max_m)
    outside = np.flatnonzero(np.any((p[:, :3, 3] < low) | (p[:, :3, 3] > high), axis=1))
    if len(outside):
        i = int(outside[0])
        raise MotionError(
            f"the plan leaves the workspace box {list(limits.workspace_min_m)}..{list(limits.workspace_max_m)} m at "
            f"t = {t[i]:.2f} s (TCP at {np.round(p[i, :3, 3], 3).tolist()} m)"
        )
    v, w = _twists(t, p)
    tm = 0.5 * (t[1:] + t[:-1])
    a = np.diff(v, axis=0) / np.diff(tm)[:, None]
    alpha = np.diff(w, axis=0) / np.diff(tm)[:, None]
    peaks = [
        ("TCP speed", np.linalg.norm(v, axis=1), limits.tcp_speed_m_s, "m/s", tm),
        ("TCP rotation speed", np.linalg.norm(w, axis=1), limits.tcp_rot_speed_rad_s, "rad/s", tm),
        ("TCP acceleration", np.linalg.norm(a, axis=1), limits.tcp_accel_m_s2, "m/s^2", t[1:-1]),
        ("TCP rotation acceleration", np.linalg.norm(alpha, axis=1), limits.tcp_rot_accel_rad_s2, "rad/s^2", t[1:-1]),
    ]
    for what, values, limit, unit, times in peaks:
        over = np.flatnonzero(values > limit)
        if len(over):
            i = int(over[0])
            raise MotionError(
                f"the plan exceeds the {what} limit at t = {times[i]:.2f} s: {values[i]:.3g} {unit} > {limit:g} {unit}"
            )
    return PlanCheck(
        float(np.max(np.linalg.norm(v, axis=1))), float(np.max(np.linalg.norm(w, axis=1))),
        float(np.max(np.linalg.norm(a, axis=1))) if len(a) else 0.0,
        float(np.max(np.linalg.norm(alpha, axis=1))) if len(alpha) else 0.0, float(t[-1] - t[0]),
    )  # fmt: skip


def ur_from_pose(pose: FloatArray) -> list[float]:
    """UR's ``[x, y, z, rx, ry, rz]`` of a pose ``(4, 4)``."""
    return [*map(float, pose[:3, 3]), *map(float, Rotation.from_matrix(pose[:3, :3]).as_rotvec())]


def ur_from_poses(poses: FloatArray) -> list[list[float]]:
    """:func:`ur_from_pose` of each of ``poses`` (N, 4, 4), the same numbers, in one call of scipy (a 30 s plan's
    15,000 servo targets: 1.9 s of CPU one by one, 0.03 s so)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return []
    rotvecs = Rotation.from_matrix(poses[:, :3, :3]).as_rotvec()
    return np.concatenate([poses[:, :3, 3], rotvecs], axis=1).tolist()


def pose_from_ur(values: Any) -> FloatArray:
    v = np.asarray(values, dtype=np.float64).reshape(6)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(v[3:]).as_matrix()
    out[:3, 3] = v[:3]
    return out


# -- executing --------------------------------------------------------------------------------------------------
def _connect(host: str) -> tuple[Any, Any]:
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise MotionError(f"the ur_rtde package is missing ({exc}); pip install ur-rtde") from None
    try:
        # frequency -1: ur_rtde's default, the controller's rate (500 Hz on an e-Series, 125 Hz on a CB3)
        receive = rtde_receive.RTDEReceiveInterface(host, -1.0, list(RECEIVE_VARIABLES))
    except RuntimeError as exc:
        raise MotionError(f"cannot read the UR controller at {host} over RTDE: {exc}") from None
    try:
        control = rtde_control.RTDEControlInterface(host)
    except RuntimeError as exc:
        receive.disconnect()
        text = str(exc)
        if "remote control" in text.lower():
            raise MotionError(
                f"the UR controller at {host} refuses remote control ({text}): switch the teach pendant to Remote "
                "Control; nothing moved"
            ) from None
        raise MotionError(f"cannot take control of the UR controller at {host}: {text}; nothing moved") from None
    return control, receive


class _Stopped(Exception):
    """The controller ended the motion (a protective or emergency stop, the connection lost)."""


class _Run:
    """One execution: the two ur_rtde interfaces, the abort flag and the report being filled."""

    def __init__(self, plan: PlanLike, options: ExecuteOptions, limits: MotionLimits, abort: Any) -> None:
        self.plan = plan
        self.options = options
        self.limits = limits
        self.abort = abort
        self.report = ExecutionReport(plan.plan_id, options.mode)
        self.control: Any = None
        self.receive: Any = None
        self.t0 = 0.0
        self.progress: Any = None  # progress(plan_t) every PROGRESS_CYCLES cycles

    def _sample(self, plan_t: float) -> list[float]:
        pose = list(self.receive.getActualTCPPose())
        self.report.t_s.append(plan_t)
        self.report.executed_ur.append(pose)
        return pose

    def _check_safety(self, plan_t: float) -> None:
        r = self.receive
        if r.isEmergencyStopped():
            raise _Stopped(f"the controller reported an emergency stop at t = {plan_t:.2f} s of the plan")
        if r.isProtectiveStopped():
            raise _Stopped(f"the controller reported a protective stop at t = {plan_t:.2f} s of the plan")

    def _check_controller(self, plan_t: float, command_ok: bool = True) -> None:
        r, c = self.receive, self.control
        self._check_safety(plan_t)
        lost = [
            what
            for what, bad in (
                ("the control connection is closed", not c.isConnected()),
                ("the data connection is closed", not r.isConnected()),
                ("the control script no longer runs", not c.isProgramRunning()),
                ("the controller refused the command", not command_ok),
            )
            if bad
        ]
        if lost and r.isConnected():
            # A stop ends the control script at once, and its safety status may reach us a few data packages later:
            # the stop, if there was one, is the cause to name, not the script it ended.
            deadline = time.monotonic() + SAFETY_STATUS_WAIT_S
            while time.monotonic() < deadline:
                self._check_safety(plan_t)
                time.sleep(0.01)
        if lost:
            raise _Stopped(
                f"the connection to the UR controller at {self.options.host} was lost at t = {plan_t:.2f} s of the "
                f"plan ({', '.join(lost)})"
            )

    def approach(self) -> None:
        actual = pose_from_ur(self.receive.getActualTCPPose())
        start = self.plan.base_T_flanges[0]
        dist, angle = start_offset(actual, start)
        lim = self.limits
        if dist > lim.max_start_offset_m or angle > lim.max_start_offset_deg:
            raise MotionError(
                f"the robot stands {1000 * dist:.0f} mm / {angle:.1f} deg from the plan's start (at most "
                f"{1000 * lim.max_start_offset_m:.0f} mm / {lim.max_start_offset_deg:g} deg): jog it to the start or "
                "plan from where it stands; nothing moved"
            )
        if dist > 5e-4 or angle > 0.05:
            log.info("moving %.1f mm / %.2f deg to the plan's start", 1000 * dist, angle)
            ok = self.control.moveL(ur_from_pose(start), self.options.approach_m_s, 0.5)
            self._check_controller(0.0, bool(ok))

    def stream_servo(self) -> None:
        o = self.options
        plan = self.plan
        dt = 1.0 / o.frequency_hz
        lead = o.lookahead_s if o.lead_s is None else o.lead_s
        duration = float(plan.t_s[-1])
        t_lead = np.minimum(np.arange(0.0, duration + dt / 2, dt) + lead, duration)
        targets = ur_from_poses(_poses_at(plan, t_lead))  # before the loop: a cycle is 2 ms
        c = self.control
        self.t0 = time.monotonic()
        for i, target in enumerate(targets):
            plan_t = i * dt
            if self.abort.is_set():
                self._abort(plan_t)
                return
            ok = c.servoL(target, 0.0, 0.0, dt, o.lookahead_s, o.gain)
            self._sample(plan_t)
            if not ok or i % 10 == 0:
                self._check_controller(plan_t, bool(ok))
            if self.progress is not None and i % PROGRESS_CYCLES == 0:
                self.progress(plan_t)
            self._slide_if_late(i + 1, dt)
            _sleep_until(self.t0 + (i + 1) * dt)
        self.report.ended_at_plan_s = duration
        self.report.stream_wall_s = time.monotonic() - self.t0 + self.report.late_slide_s
        if self.report.late_cycles:
            log.warning("the servo stream was late %d times and slid %.0f ms in all (a loaded machine)",
                        self.report.late_cycles, 1e3 * self.report.late_slide_s)  # fmt: skip
        self._converge(targets[-1], duration)
        self._settle(duration)

    def _slide_if_late(self, next_cycle: int, dt: float) -> None:
        """Move the schedule back when this process was late for cycle ``next_cycle`` by more than
        ``LATE_CYCLES_SLIDE`` cycles: the targets are then sent on, one per cycle, from where the stream stopped.
        Catching up instead would send the missed targets back-to-back; the controller acts on the newest only,
        so the robot, held at the last target while this process was away, would be told to jump by the plan's
        travel over the lateness (a protective stop on a real UR as on the twin)."""
        late_s = time.monotonic() - (self.t0 + next_cycle * dt)
        if late_s > LATE_CYCLES_SLIDE * dt:
            self.t0 += late_s
            self.report.late_cycles += 1
            self.report.late_slide_s += late_s
            log.info("servo stream %.1f ms late at cycle %d: the schedule slides", 1e3 * late_s, next_cycle)

    def _converge(self, end: list[float], plan_t: float) -> None:
        """Keep servoing to the plan's end until the robot is there (a process that was late streams the last
        targets late, and servoStop alone would halt the robot short of the end), at most ``SETTLE_TIMEOUT_S``."""
        o = self.options
        c = self.control
        dt = 1.0 / o.frequency_hz
        goal = np.asarray(end, dtype=np.float64)
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        i = 0
        start = time.monotonic()
        while time.monotonic() < deadline:
            if self.abort.is_set():
                return
            ok = c.servoL(end, 0.0, 0.0, dt, o.lookahead_s, o.gain)
            actual = np.asarray(self.receive.getActualTCPPose(), dtype=np.float64)
            if not ok or i % 10 == 0:
                self._check_controller(plan_t, bool(ok))
            angle = (Rotation.from_rotvec(goal[3:]) * Rotation.from_rotvec(actual[3:]).inv()).magnitude()
            if np.linalg.norm(actual[:3] - goal[:3]) < SETTLED_M and angle < SETTLED_RAD and self._speed() < 1e-3:
                return
            i += 1
            _sleep_until(start + i * dt)
        log.warning("the robot did not reach the plan's end within %.1f s", SETTLE_TIMEOUT_S)

    def stream_path(self) -> None:
        o = self.options
        plan = self.plan
        duration = float(plan.t_s[-1])
        times = np.append(np.arange(o.waypoint_spacing_s, duration, o.waypoint_spacing_s), duration)
        poses = _poses_at(plan, times)
        v, _ = _twists(plan.t_s, plan.base_T_flanges)
        speed = max(float(np.mean(np.linalg.norm(v, axis=1))), 1e-3)
        path = [[*ur, speed, self.limits.tcp_accel_m_s2, o.blend_m] for ur in ur_from_poses(poses)]
        path[-1][-1] = 0.0
        c = self.control
        self.t0 = time.monotonic()
        if not c.moveL(path, True):
            self._check_controller(0.0, False)
        while True:
            plan_t = time.monotonic() - self.t0
            if self.abort.is_set():
                self._abort(plan_t)
                return
            self._sample(plan_t)
            self._check_controller(plan_t)
            if plan_t > 0.2 and self._speed() < REST_SPEED_M_S:
                break
            time.sleep(0.002)
        self.report.ended_at_plan_s = time.monotonic() - self.t0
        self.report.stream_wall_s = self.report.ended_at_plan_s

    def _speed(self) -> float:
        return float(np.linalg.norm(np.asarray(self.receive.getActualTCPSpeed())[:3]))

    def _settle(self, plan_t: float) -> None:
        self.control.servoStop(self.limits.tcp_accel_m_s2)
        self._wait_rest(plan_t)

    def _wait_rest(self, plan_t: float, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self._speed() >= REST_SPEED_M_S:
            if time.monotonic() > deadline:
                raise MotionError(f"the robot did not come to rest within {timeout_s:g} s after t = {plan_t:.2f} s")
            time.sleep(0.002)

    def _abort(self, plan_t: float) -> None:
        before = np.asarray(self.receive.getActualTCPPose())
        speed = self._speed()
        decel = abort_decel(speed, self.limits)
        log.warning("abort at t = %.2f s: stopping from %.3f m/s at %.2f m/s^2", plan_t, speed, decel)
        if self.options.mode == "servoL":
            self.control.servoStop(decel)
        else:
            self.control.stopL(decel, False)
        self._wait_rest(plan_t)
        after = np.asarray(self.receive.getActualTCPPose())
        self.report.stop_distance_m = float(np.linalg.norm(after[:3] - before[:3]))
        self.report.stop_decel_m_s2 = decel
        travel_mm, braking_mm = 1e3 * self.report.stop_distance_m, 1e3 * speed * speed / (2.0 * decel)
        log.info("at rest %.1f mm after the request: %.1f mm braking from %.3f m/s, %.1f mm reaction",
                 travel_mm, braking_mm, speed, travel_mm - braking_mm)  # fmt: skip
        self.report.ended_at_plan_s = plan_t
        self.report.outcome = "aborted"
        self.report.reason = f"aborted at t = {plan_t:.2f} s of the plan"

    def stop_quietly(self) -> None:
        """After a failure: stop what can still be stopped, then let go of the controller."""
        try:
            if self.control is not None and self.control.isConnected():
                self.control.servoStop(self.limits.tcp_accel_m_s2)
                self.control.stopScript()
        except RuntimeError as exc:  # the connection is gone: the controller stops the script itself
            log.info("stopping after the failure: %s", exc)

    def close(self) -> None:
        for iface in (self.control, self.receive):
            if iface is not None:
                try:
                    iface.disconnect()
                except RuntimeError as exc:
                    log.info("disconnect: %s", exc)
        self.control = self.receive = None


def abort_decel(speed_m_s: float, limits: MotionLimits) -> float:
    """The abort's deceleration (m/s^2) from TCP speed ``speed_m_s``: braking within ``ABORT_BRAKE_SHARE`` of the
    stopping distance, at least ``MIN_ABORT_DECEL_M_S2``, at most ``ABORT_MAX_DECEL_M_S2`` or the station's
    acceleration limit if that is higher (a speed too high to brake within the share brakes at that most)."""
    wanted = speed_m_s * speed_m_s / (2.0 * ABORT_BRAKE_SHARE * limits.stopping_distance_m)
    return min(max(MIN_ABORT_DECEL_M_S2, wanted), max(ABORT_MAX_DECEL_M_S2, limits.tcp_accel_m_s2))


def _sleep_until(deadline: float) -> None:
    """Sleep to the next servo cycle. Not ur_rtde's ``waitPeriod``: on Linux it sleeps to a slack before the
    cycle's end and then spins on ``clock_gettime`` comparing the nanoseconds field only, so a cycle ending just
    before a second boundary can spin until that field comes round again, up to a second; at the real-time
    priority of the motion process that holds a core (on the 2-core simulated station the recorder's hand stream
    then had 14 s gaps during a motion). A late cycle is not waited for (the schedule stays absolute)."""
    left = deadline - time.monotonic()
    if left > 0:
        time.sleep(left)


def _poses_at(plan: PlanLike, t_s: FloatArray) -> FloatArray:
    pose_at = getattr(plan, "pose_at", None)
    if callable(pose_at):
        return np.asarray(pose_at(t_s))
    from scipy.spatial.transform import Slerp

    t = np.clip(t_s, plan.t_s[0], plan.t_s[-1])
    out = np.zeros((len(t), 4, 4))
    out[:, :3, :3] = Slerp(plan.t_s, Rotation.from_matrix(plan.base_T_flanges[:, :3, :3]))(t).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(t, plan.t_s, plan.base_T_flanges[:, k, 3])
    out[:, 3, 3] = 1.0
    return out


def execute_plan(
    plan: PlanLike,
    options: ExecuteOptions,
    limits: MotionLimits,
    abort: Any | None = None,
    progress: Any | None = None,
) -> ExecutionReport:
    """Check, connect, approach and run ``plan`` (module docstring); returns the report of a completed or aborted
    motion, raises :class:`MotionError` for a refused or failed one (the robot stopped; ``error.report`` holds
    what was executed)."""
    check_plan(plan.t_s, plan.base_T_flanges, limits)
    run = _Run(plan, options, limits, abort if abort is not None else threading.Event())
    run.progress = progress
    run.report.started_at_s = time.time()
    try:
        run.control, run.receive = _connect(options.host)
        log.info("connected to %s in %.2f s", options.host, time.time() - run.report.started_at_s)
        run.approach()
        log.info("at the plan's start after %.2f s", time.time() - run.report.started_at_s)
        if options.mode == "servoL":
            run.stream_servo()
        else:
            run.stream_path()
        if run.report.outcome != "aborted":
            run.report.outcome = "completed"
        return run.report
    except _Stopped as exc:
        run.report.reason = str(exc)
        run.stop_quietly()
        error = MotionError(f"{exc}; the motion ended")
        error.report = run.report  # type: ignore[attr-defined]
        raise error from None
    except RuntimeError as exc:  # ur_rtde lost the controller in a call
        run.report.reason = str(exc)
        run.stop_quietly()
        error = MotionError(f"{controller_failure(options.host, exc)}; the motion ended")
        error.report = run.report  # type: ignore[attr-defined]
        raise error from None
    finally:
        try:
            if run.control is not None:
                run.control.stopScript()
        except RuntimeError as exc:
            log.info("stopScript: %s", exc)
        run.close()


# -- in a process of its own ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlanArrays:
    """The part of a plan the executor needs, picklable."""

    t_s: FloatArray
    base_T_flanges: FloatArray
    plan_id: str

    @classmethod
    def of(cls, plan: PlanLike) -> PlanArrays:
        return cls(np.asarray(plan.t_s), np.asarray(plan.base_T_flanges), str(plan.plan_id))


def _motion_child(
    plan: PlanArrays, options: ExecuteOptions, limits: MotionLimits, abort: Any, conn: Any, parent_pid: int
) -> None:
    from drivers.process import start_child

    start_child(logging.WARNING, "motion", parent_pid, options.rt_priority, "motion process")
    try:
        report = execute_plan(plan, options, limits, abort, lambda t: conn.send(("progress", t)))
        conn.send(("done", report))
    except MotionError as exc:
        conn.send(("error", str(exc), getattr(exc, "report", None)))
    conn.close()


class MotionProcess:
    """:func:`execute_plan` in a ``spawn`` process: ur_rtde's calls hold the interpreter, and ur_rtde crashes
    (SIGSEGV) when the controller drops the connection mid-motion; neither may take the recorder with it.

    :meth:`start`, then :meth:`abort` (any thread) or :meth:`wait`; :attr:`plan_t` is the newest plan time
    reported. A process that dies is a :class:`MotionError` naming how, after the controller's program is stopped
    through its dashboard (the robot then stops); so is one that, once streaming, reports nothing for
    :data:`MOTION_STALL_S` (ur_rtde can hang reconnecting to a controller that dropped the connection): it is
    killed first.
    """

    def __init__(self, plan: PlanLike, options: ExecuteOptions, limits: MotionLimits) -> None:
        import multiprocessing

        check_plan(plan.t_s, plan.base_T_flanges, limits)  # refused here, before a process starts
        self._ctx = multiprocessing.get_context("spawn")
        self._abort = self._ctx.Event()
        self._plan = PlanArrays.of(plan)
        self.options = options
        self.limits = limits
        self._plan_t: float | None = None
        self._process: Any = None
        self._conn: Any = None
        self._result: tuple[Any, ...] | None = None
        #: one reader of the pipe at a time: a progress poll from another thread (the TUI's plan_t) interleaved
        #: with wait()'s read of the large final report and the report was lost ("ended with exit code 0")
        self._reading = threading.Lock()

    def start(self) -> MotionProcess:
        import os

        receiver, sender = self._ctx.Pipe(duplex=False)
        self._process = self._ctx.Process(
            target=_motion_child,
            args=(self._plan, self.options, self.limits, self._abort, sender, os.getpid()),
            name="motion",
            daemon=True,
        )
        self._process.start()
        sender.close()
        self._conn = receiver
        return self

    def abort(self) -> None:
        self._abort.set()

    def _drain(self, timeout_s: float, blocking: bool = True) -> None:
        """Read what the motion sent; with ``blocking`` False, nothing when another thread reads (it will)."""
        if not self._reading.acquire(blocking):
            return
        try:
            conn = self._conn
            if conn is None or self._result is not None:
                return
            while conn.poll(timeout_s):
                msg = conn.recv()
                if msg[0] == "progress":
                    self._plan_t = float(msg[1])
                    timeout_s = 0.0
                    continue
                self._result = msg
                return
        except (EOFError, OSError):
            return
        finally:
            self._reading.release()

    @property
    def plan_t(self) -> float | None:
        """The newest plan time (s) the motion reported, ``None`` before it started (any thread, never blocks)."""
        self._drain(0.0, blocking=False)
        return self._plan_t

    @property
    def running(self) -> bool:
        self._drain(0.0, blocking=False)
        return self._result is None and self._process is not None and self._process.is_alive()

    def wait(self, timeout_s: float | None = None) -> ExecutionReport:
        """The report of a completed or aborted motion; :class:`MotionError` for a refused, failed or crashed one."""
        import time as _time

        deadline = None if timeout_s is None else _time.monotonic() + timeout_s
        heard, seen = _time.monotonic(), self._plan_t  # the newest progress and when it was first seen here
        while self._result is None and self._process.is_alive():
            now = _time.monotonic()
            if deadline is not None and now > deadline:
                raise MotionError(f"the motion did not end within {timeout_s:g} s")
            self._drain(0.1)
            if self._plan_t != seen:  # also a report another thread read (plan_t)
                heard, seen = now, self._plan_t
            elif self._plan_t is not None and now - heard > MOTION_STALL_S and self._result is None:
                self._process.kill()
                self._process.join(5.0)
                self._stop_program()
                raise MotionError(
                    f"the motion process stopped reporting for {MOTION_STALL_S:g} s at t = {self._plan_t:.2f} s of "
                    f"the plan and was ended (ur_rtde hangs so reconnecting to a controller at {self.options.host} "
                    "that dropped the connection); the controller's program was stopped"
                )
        self._drain(0.0)
        self._process.join(5.0)
        result, self._result = self._result, None
        if result is None:
            code = self._process.exitcode
            self._stop_program()
            how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            at = "" if self._plan_t is None else f" at t = {self._plan_t:.2f} s of the plan"
            raise MotionError(
                f"the motion process ended with {how}{at} (ur_rtde crashes so when the controller at "
                f"{self.options.host} drops the connection); the controller's program was stopped"
            )
        if result[0] == "done":
            return result[1]
        error = MotionError(result[1])
        error.report = result[2]  # type: ignore[attr-defined]
        raise error

    def _stop_program(self) -> None:
        from drivers.errors import DriverError
        from drivers.ur_dashboard import DashboardClient

        try:
            with DashboardClient(self.options.host) as dashboard:
                dashboard.request("stop")
        except DriverError as exc:
            log.warning("could not stop the program through the dashboard: %s", exc)

    def close(self) -> None:
        if self._process is not None and self._process.is_alive():
            self.abort()
            self._process.join(10.0)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
