"""The simulated UR arm that obeys: commands integrated into the TCP pose under speed and acceleration limits.

Pure numpy, no sockets: the fake controller (:mod:`drivers.sim.ur_obey`) calls the command methods as the control
script's registers change and :meth:`CommandedArm.step` once per controller tick. Poses are ``base_T_tcp``
``(4, 4)`` (the TCP is the flange: the twin has no TCP offset); velocities are the linear velocity (m/s) and the
angular velocity (rad/s), both in the base frame.

What the twin models of the controller, in its own simple terms (``docs/motion.md`` lists what it does not):

``servo``  (servoL)
    a first-order tracker of the newest target with time constant ``lookahead_time``: the demanded velocity is
    ``error / lookahead_time``, saturated at the speed limits and reached under the acceleration limits. A target
    further than ``max_servo_deviation_m`` / ``_rad`` from the actual pose (a jump no streamed trajectory makes)
    is a protective stop. The twin is no hard real-time machine: when its own process was late, the arm was
    stepped through the missed ticks on the last target it had read, so the controller grants the deviation that
    lateness makes at the speed limits (:meth:`CommandedArm.allow_following_lag`); a real controller is never late.
``speed``  (speedL)
    the commanded twist, reached at the commanded acceleration; after ``time`` (> 0) it decelerates to rest.
``move``   (moveL, a moveL path with blends)
    a trapezoidal profile along the piecewise-linear path (position linear, rotation slerped per segment) at the
    commanded speed and acceleration; a segment with blend radius 0 ends at rest, one with a blend does not stop.
``stop``   (stopL, stopJ, servoStop, speedStop, the end of the script)
    decelerates at the given rate to rest.

Limits (:class:`ArmLimits`): a speedL or moveL speed above ``tcp_speed_m_s`` / ``tcp_rot_speed_rad_s``, a servo
jump, a pose outside
the workspace box, or joint positions (through ``joints_of``) outside the joint limits or moving faster than
``joint_speed_rad_s`` are a protective stop: the arm decelerates at ``protective_decel_m_s2`` to rest and obeys
nothing until :meth:`unlock_protective_stop`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
#: ``joints_of(base_T_tcp (4, 4), q_near (6,)) -> q (6,)`` or ``None`` when the pose has no IK solution
JointsOf = Callable[[FloatArray, FloatArray], FloatArray | None]


def exp_so3(w: FloatArray) -> FloatArray:
    """Rotation matrix (3, 3) of the rotation vector ``w`` (Rodrigues; scipy's objects cost too much per tick)."""
    theta = math.sqrt(float(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(theta) / theta) * K + ((1.0 - math.cos(theta)) / (theta * theta)) * (K @ K)


def log_so3(R: FloatArray) -> FloatArray:
    """Rotation vector (3,) of the rotation matrix ``R`` (angle in [0, pi])."""
    cos = max(-1.0, min(1.0, 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)))
    theta = math.acos(cos)
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * vee
    if theta > math.pi - 1e-3:  # sin(theta) ~ 0: the axis from the symmetric part
        return _rotvec_near_pi(R)
    return (theta / (2.0 * math.sin(theta))) * vee


try:  # the numpy backend of scipy's Rotation, without the object's checks (~0.2 ms a call; ~10 us this way)
    from scipy.spatial.transform import _rotation_cy as _rotation_backend
except ImportError:  # another scipy: the public way, the same numbers
    _rotation_backend = None  # type: ignore[assignment]


def matrix_of_rotvec(rotvec: FloatArray) -> FloatArray:
    """``Rotation.from_rotvec(rotvec).as_matrix()`` (3, 3), the same numbers, by scipy's numpy backend without the
    Rotation object (~16 -> ~4 us: a servo command's target at every tick)."""
    if _rotation_backend is not None:
        v = np.ascontiguousarray(rotvec, dtype=np.float64).reshape(1, 3)
        return np.asarray(_rotation_backend.as_matrix(np.asarray(_rotation_backend.from_rotvec(v))))[0]
    return np.asarray(Rotation.from_rotvec(rotvec).as_matrix(), dtype=np.float64)


def _rotvec_near_pi(R: FloatArray) -> FloatArray:
    """``Rotation.from_matrix(R).as_rotvec()``, the same numbers: scipy checks the matrix (determinant, ``R R^T``
    within 1e-12 of the identity) and orthogonalises it by an SVD when it fails; a rotation the arm integrated
    passes, and is converted as it is (``assume_valid``) when its ``R R^T`` is within 1e-13 of the identity here
    (a margin on scipy's own test); anything else takes scipy's whole way. The flange of a robot looking down is
    a half turn from the base: this is the arm's pose at every tick."""
    if _rotation_backend is not None:
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R.tolist()
        det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
        tol = 1e-13  # R R^T, entry by entry
        if (
            det > 0.0
            and abs(a0 * a0 + a1 * a1 + a2 * a2 - 1.0) <= tol
            and abs(b0 * b0 + b1 * b1 + b2 * b2 - 1.0) <= tol
            and abs(c0 * c0 + c1 * c1 + c2 * c2 - 1.0) <= tol
            and abs(a0 * b0 + a1 * b1 + a2 * b2) <= tol
            and abs(a0 * c0 + a1 * c1 + a2 * c2) <= tol
            and abs(b0 * c0 + b1 * c1 + b2 * c2) <= tol
        ):
            m = np.ascontiguousarray(R, dtype=np.float64).reshape(1, 3, 3)
            quat = np.asarray(_rotation_backend.from_matrix(m, assume_valid=True))
            return np.asarray(_rotation_backend.as_rotvec(quat), dtype=np.float64)[0]
    return np.asarray(Rotation.from_matrix(R).as_rotvec(), dtype=np.float64)


#: lever arm (m) that turns a rotation (rad) into a path length of a move (the larger of the two counts)
MOVE_ROTATION_LEVER_M = 0.1


@dataclass(frozen=True)
class ArmLimits:
    """The twin's safety limits (a UR e-Series' normal-mode defaults, rounded).

    ``workspace_min_m`` / ``workspace_max_m``: the box (base frame, m) the TCP must stay in; ``joint_min_rad`` /
    ``joint_max_rad``: per joint. ``accel_*``: what the arm can do (a demand above saturates, it does not stop).
    """

    tcp_speed_m_s: float = 1.0
    tcp_rot_speed_rad_s: float = 3.0
    accel_m_s2: float = 10.0
    accel_rad_s2: float = 30.0
    protective_decel_m_s2: float = 5.0
    protective_decel_rad_s2: float = 15.0
    joint_speed_rad_s: float = 3.14
    max_servo_deviation_m: float = 0.05
    max_servo_deviation_rad: float = 0.3
    workspace_min_m: tuple[float, float, float] = (-1.0, -1.0, -0.2)
    workspace_max_m: tuple[float, float, float] = (1.0, 1.0, 1.2)
    joint_min_rad: tuple[float, ...] = (-2 * math.pi,) * 6
    joint_max_rad: tuple[float, ...] = (2 * math.pi,) * 6

    def to_dict(self) -> dict[str, object]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class _Move:
    """A move along waypoints: cumulative path lengths, speed, acceleration, and the segments that stop."""

    start_p: FloatArray
    start_R: FloatArray
    points: list[FloatArray]
    rotations: list[FloatArray]
    speed: float
    accel: float
    blends: list[float]
    profile: list[tuple[float, float, float]] = field(default_factory=list)  # (t0, s0, s1) per stop-to-stop run
    lengths: FloatArray = field(default_factory=lambda: np.zeros(0))
    t_s: float = 0.0


def _trapezoid(length: float, speed: float, accel: float, t: float) -> tuple[float, bool]:
    """Distance covered at time ``t`` by a rest-to-rest trapezoid of ``length`` (and whether it is done)."""
    if length <= 0.0:
        return 0.0, True
    t_acc = speed / accel
    if accel * t_acc * t_acc >= length:  # triangular
        t_acc = math.sqrt(length / accel)
        speed = accel * t_acc
    t_cruise = (length - accel * t_acc * t_acc) / speed
    total = 2 * t_acc + t_cruise
    if t >= total:
        return length, True
    if t < t_acc:
        return 0.5 * accel * t * t, False
    if t < t_acc + t_cruise:
        return 0.5 * accel * t_acc * t_acc + speed * (t - t_acc), False
    rest = total - t
    return length - 0.5 * accel * rest * rest, False


class CommandedArm:
    """The arm's state and the commands of the control script (module docstring); :meth:`step` integrates.

    Parameters
    ----------
    base_T_tcp : (4, 4) start pose.
    limits : the safety limits.
    joints_of : inverse kinematics for the joint positions (and the joint limits); ``None``: joints are zeros
        and only the Cartesian limits apply.
    q : (6,) start joint positions (rad), the IK's seed.
    """

    def __init__(
        self,
        base_T_tcp: FloatArray,
        limits: ArmLimits | None = None,
        joints_of: JointsOf | None = None,
        q: FloatArray | None = None,
    ) -> None:
        self.limits = limits or ArmLimits()
        self.joints_of = joints_of
        self.p = np.array(base_T_tcp[:3, 3], dtype=np.float64)
        self.R = np.array(base_T_tcp[:3, :3], dtype=np.float64)
        self.v = np.zeros(3)
        self.w = np.zeros(3)
        self.q = np.zeros(6) if q is None else np.asarray(q, dtype=np.float64).copy()
        self.qd = np.zeros(6)
        self.mode = "idle"
        self.protective_stop: str | None = None  # why, while stopped
        self.emergency_stop = False
        self._servo_target: tuple[FloatArray, FloatArray] | None = None
        self._tau_s = 0.1
        self._lag_allowance_s = 0.0
        self._speed = (np.zeros(3), np.zeros(3), 1.0, 0.0, 0.0)  # v, w, accel, time, elapsed
        self._decel = (1.0, 1.0)
        self._move: _Move | None = None
        self._halted_in_protective = False
        if self.joints_of is not None:
            q0 = self.joints_of(self.pose(), self.q)
            if q0 is not None:
                self.q = np.asarray(q0, dtype=np.float64)

    # -- state ------------------------------------------------------------------------------------------------
    def pose(self) -> FloatArray:
        """``base_T_tcp`` (4, 4)."""
        out = np.eye(4)
        out[:3, :3] = self.R
        out[:3, 3] = self.p
        return out

    def ur_pose(self) -> FloatArray:
        """UR's ``[x, y, z, rx, ry, rz]`` (m, rotation vector rad)."""
        return np.concatenate([self.p, log_so3(self.R)])

    def tcp_speed(self) -> FloatArray:
        """UR's ``actual_TCP_speed`` ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s)."""
        return np.concatenate([self.v, self.w])

    @property
    def at_rest(self) -> bool:
        return bool(np.linalg.norm(self.v) < 1e-6 and np.linalg.norm(self.w) < 1e-6 and self._move is None)

    @property
    def busy(self) -> bool:
        """A blocking command (a move, a stop) still runs."""
        return self._move is not None or (self.mode == "stop" and not self.at_rest)

    # -- commands ---------------------------------------------------------------------------------------------
    def _obeys(self, what: str) -> bool:
        if self.protective_stop is not None or self.emergency_stop:
            logger.info("ignored %s: the arm is %s", what, "emergency stopped" if self.emergency_stop else "stopped")
            return False
        return True

    def servo(self, base_T_target: FloatArray, lookahead_time_s: float) -> None:
        """servoL / servoJ: track ``base_T_target`` (4, 4) with time constant ``lookahead_time_s``."""
        if not self._obeys("servo"):
            return
        self._move = None
        self.mode = "servo"
        self._servo_target = (np.array(base_T_target[:3, 3], dtype=np.float64), np.array(base_T_target[:3, :3]))
        self._tau_s = max(float(lookahead_time_s), 1e-3)

    def allow_following_lag(self, late_s: float) -> None:
        """The controller's process was ``late_s`` late and stepped the arm on a stale target: for as long, the
        servo deviation allowed grows by what the speed limits cover in the time still owed."""
        self._lag_allowance_s = max(self._lag_allowance_s, float(late_s))

    def speed(self, twist: FloatArray, accel: float, time_s: float) -> None:
        """speedL: the twist ``[v (m/s), w (rad/s)]`` (base frame) at acceleration ``accel`` (m/s^2) for ``time_s``
        (0: until the next command)."""
        if not self._obeys("speedL"):
            return
        twist = np.asarray(twist, dtype=np.float64)
        self._move = None
        self.mode = "speed"
        self._speed = (twist[:3].copy(), twist[3:].copy(), max(float(accel), 1e-6), float(time_s), 0.0)

    def move(self, waypoints: list[tuple[FloatArray, float, float, float]]) -> None:
        """moveL through ``[(base_T_tcp (4, 4), speed m/s, accel m/s^2, blend m), ...]``; the speed and acceleration
        of the first waypoint hold for the path."""
        if not self._obeys("moveL") or not waypoints:
            return
        too_fast = [v for _, v, _, _ in waypoints if v > self.limits.tcp_speed_m_s * 1.0001]
        if too_fast:
            self.trigger_protective_stop(
                f"commanded moveL speed {too_fast[0]:.3f} m/s exceeds the limit {self.limits.tcp_speed_m_s:g} m/s"
            )
            return
        points = [np.asarray(T[:3, 3], dtype=np.float64) for T, *_ in waypoints]
        rotations = [np.array(T[:3, :3], dtype=np.float64) for T, *_ in waypoints]
        _, speed, accel, _ = waypoints[0]
        blends = [b for *_, b in waypoints]
        move = _Move(self.p.copy(), self.R.copy(), points, rotations, max(speed, 1e-6), max(accel, 1e-6), blends)
        ps, rs = [move.start_p, *points], [move.start_R, *rotations]
        lengths = [
            max(
                float(np.linalg.norm(ps[i + 1] - ps[i])),
                MOVE_ROTATION_LEVER_M * float(np.linalg.norm(log_so3(rs[i + 1] @ rs[i].T))),
            )
            for i in range(len(points))
        ]
        move.lengths = np.concatenate([[0.0], np.cumsum(lengths)])
        # runs between the waypoints where the arm comes to rest (blend 0, and the last)
        s0 = 0.0
        for i, blend in enumerate(blends):
            if blend <= 0.0 or i == len(blends) - 1:
                move.profile.append((0.0, s0, float(move.lengths[i + 1])))
                s0 = float(move.lengths[i + 1])
        self._move = move
        self.mode = "move"
        self.v[:] = 0.0
        self.w[:] = 0.0

    def stop(self, decel_m_s2: float) -> None:
        """stopL / stopJ / servoStop / speedStop: decelerate to rest at ``decel_m_s2`` (rotation likewise scaled)."""
        self._move = None
        self.mode = "stop"
        decel = max(float(decel_m_s2), 1e-3)
        self._decel = (decel, decel * self.limits.accel_rad_s2 / self.limits.accel_m_s2)

    def trigger_protective_stop(self, why: str) -> None:
        if self.protective_stop is None:
            logger.warning("protective stop: %s", why)
            self.protective_stop = why
        self._move = None
        self.mode = "stop"
        self._decel = (self.limits.protective_decel_m_s2, self.limits.protective_decel_rad_s2)

    def unlock_protective_stop(self) -> bool:
        """The dashboard's ``unlock protective stop``: allowed once the arm is at rest."""
        if self.protective_stop is None:
            return True
        if not self.at_rest:
            return False
        self.protective_stop = None
        self.mode = "idle"
        return True

    def trigger_emergency_stop(self) -> None:
        """An emergency stop: as a protective stop, released only by :meth:`release_emergency_stop`."""
        self.emergency_stop = True
        self._move = None
        self.mode = "stop"
        self._decel = (self.limits.protective_decel_m_s2, self.limits.protective_decel_rad_s2)

    # -- integration ------------------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance ``dt_s`` seconds."""
        if self._move is not None:
            self._step_move(dt_s)
        else:
            v_des, w_des, acc_lin, acc_ang = self._demand(dt_s)
            why = self._servo_violation() if self.mode == "servo" else None
            if self.mode == "speed":
                why = self._speed_violation(v_des, w_des)
            if why is not None:
                self.trigger_protective_stop(why)
                v_des, w_des = np.zeros(3), np.zeros(3)
                acc_lin, acc_ang = self._decel
            v_des = self._clip(v_des, self.limits.tcp_speed_m_s)
            w_des = self._clip(w_des, self.limits.tcp_rot_speed_rad_s)
            self.v = self._approach(self.v, v_des, acc_lin * dt_s)
            self.w = self._approach(self.w, w_des, acc_ang * dt_s)
            self.p = self.p + self.v * dt_s
            self.R = exp_so3(self.w * dt_s) @ self.R
        self._lag_allowance_s = max(0.0, self._lag_allowance_s - dt_s)
        self._check_pose(dt_s)

    def _demand(self, dt_s: float) -> tuple[FloatArray, FloatArray, float, float]:
        lim = self.limits
        if self.mode == "servo" and self._servo_target is not None:
            p_t, R_t = self._servo_target
            return (p_t - self.p) / self._tau_s, log_so3(R_t @ self.R.T) / self._tau_s, lim.accel_m_s2, lim.accel_rad_s2
        if self.mode == "speed":
            v, w, accel, time_s, elapsed = self._speed
            elapsed += dt_s
            self._speed = (v, w, accel, time_s, elapsed)
            if time_s > 0.0 and elapsed > time_s:
                return np.zeros(3), np.zeros(3), accel, accel * lim.accel_rad_s2 / lim.accel_m_s2
            return v, w, accel, accel * lim.accel_rad_s2 / lim.accel_m_s2
        if self.mode == "stop":
            return np.zeros(3), np.zeros(3), *self._decel
        return np.zeros(3), np.zeros(3), lim.accel_m_s2, lim.accel_rad_s2

    def _servo_violation(self) -> str | None:
        """A servo target further from the actual pose than any streamed trajectory puts it (a jump)."""
        if self._servo_target is None:
            return None
        p_t, R_t = self._servo_target
        lim = self.limits
        d, angle = float(np.linalg.norm(p_t - self.p)), float(np.linalg.norm(log_so3(R_t @ self.R.T)))
        limit_m = lim.max_servo_deviation_m + self._lag_allowance_s * lim.tcp_speed_m_s
        limit_rad = lim.max_servo_deviation_rad + self._lag_allowance_s * lim.tcp_rot_speed_rad_s
        if d > limit_m:
            return f"servo target {1000 * d:.0f} mm from the actual TCP (at most {1000 * limit_m:.0f} mm)"
        if angle > limit_rad:
            return (f"servo target {math.degrees(angle):.1f} deg from the actual TCP (at most "
                    f"{math.degrees(limit_rad):.1f} deg)")  # fmt: skip
        return None

    @staticmethod
    def _clip(v: FloatArray, limit: float) -> FloatArray:
        norm = float(np.linalg.norm(v))
        return v if norm <= limit else v * (limit / norm)

    def _speed_violation(self, v_des: FloatArray, w_des: FloatArray) -> str | None:
        lim = self.limits
        v, w = float(np.linalg.norm(v_des)), float(np.linalg.norm(w_des))
        if v > lim.tcp_speed_m_s * 1.0001:
            return f"commanded TCP speed {v:.3f} m/s exceeds the limit {lim.tcp_speed_m_s:g} m/s"
        if w > lim.tcp_rot_speed_rad_s * 1.0001:
            return f"commanded TCP rotation speed {w:.3f} rad/s exceeds the limit {lim.tcp_rot_speed_rad_s:g} rad/s"
        return None

    @staticmethod
    def _approach(current: FloatArray, target: FloatArray, max_step: float) -> FloatArray:
        delta = target - current
        norm = float(np.linalg.norm(delta))
        if norm <= max_step:
            return target.copy()
        return current + delta * (max_step / norm)

    def _step_move(self, dt_s: float) -> None:
        move = self._move
        assert move is not None
        move.t_s += dt_s
        t, s, done = move.t_s, 0.0, True
        for _, s0, s1 in move.profile:
            duration = self._run_duration(s1 - s0, move.speed, move.accel)
            if t < duration:
                s, done = s0 + _trapezoid(s1 - s0, move.speed, move.accel, t)[0], False
                break
            t -= duration
            s = s1
        p_old, R_old = self.p, self.R
        self.p, self.R = self._pose_along(move, s)
        self.v = (self.p - p_old) / dt_s
        self.w = log_so3(self.R @ R_old.T) / dt_s
        if done:
            self._move = None
            self.mode = "idle"
            self.v[:] = 0.0
            self.w[:] = 0.0

    @staticmethod
    def _run_duration(length: float, speed: float, accel: float) -> float:
        if length <= 0.0:
            return 0.0
        t_acc = speed / accel
        if accel * t_acc * t_acc >= length:
            return 2 * math.sqrt(length / accel)
        return 2 * t_acc + (length - accel * t_acc * t_acc) / speed

    @staticmethod
    def _pose_along(move: _Move, s: float) -> tuple[FloatArray, FloatArray]:
        lengths = move.lengths
        i = int(np.clip(np.searchsorted(lengths, s, side="right") - 1, 0, len(move.points) - 1))
        seg = lengths[i + 1] - lengths[i]
        f = 1.0 if seg <= 0 else float(np.clip((s - lengths[i]) / seg, 0.0, 1.0))
        p0 = move.start_p if i == 0 else move.points[i - 1]
        R0 = move.start_R if i == 0 else move.rotations[i - 1]
        p = p0 + f * (move.points[i] - p0)
        R = exp_so3(f * log_so3(move.rotations[i] @ R0.T)) @ R0
        return p, R

    def _check_pose(self, dt_s: float) -> None:
        lim = self.limits
        # plain floats: the same comparisons without numpy's per-call cost (every tick)
        box = zip(self.p.tolist(), lim.workspace_min_m, lim.workspace_max_m, strict=True)
        if self.protective_stop is None and any(x < lo or x > hi for x, lo, hi in box):
            self.trigger_protective_stop(
                f"TCP at {np.round(self.p, 3).tolist()} m left the workspace box {list(lim.workspace_min_m)}.."
                f"{list(lim.workspace_max_m)} m"
            )
        if self.joints_of is None:
            return
        q = self.joints_of(self.pose(), self.q)
        if q is None:
            if self.protective_stop is None:
                self.trigger_protective_stop(f"no joint solution for the TCP at {np.round(self.p, 3).tolist()} m")
            return
        q = np.asarray(q, dtype=np.float64)
        self.qd = (q - self.q) / dt_s
        self.q = q
        if self.protective_stop is not None:
            return
        if np.any(q < np.asarray(lim.joint_min_rad)) or np.any(q > np.asarray(lim.joint_max_rad)):
            self.trigger_protective_stop(f"joint positions {np.round(q, 3).tolist()} rad outside the joint limits")
        elif float(np.max(np.abs(self.qd))) > lim.joint_speed_rad_s:
            j = int(np.argmax(np.abs(self.qd)))
            self.trigger_protective_stop(
                f"joint {j} speed {abs(self.qd[j]):.2f} rad/s exceeds the limit {lim.joint_speed_rad_s:g} rad/s"
            )
