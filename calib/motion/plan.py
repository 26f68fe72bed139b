"""A time-parametrised flange trajectory for a calibration: :class:`MotionPlan`.

``base_T_flanges[i]`` is the flange pose (tool0, no TCP) in the robot's base frame at ``t_s[i]`` seconds after
the start of the motion, sampled uniformly at ``rate_hz``. ``q_rad`` holds the joint positions along it when the
plan was made for a UR model (``robot_model``). ``stops`` are the still intervals of a stop-and-go plan.
The plan is checked once when built: shapes, finite values, rigid poses, uniform time, the kind, the stops and
its ``plan_id`` (a hash of the content, so a plan file edited by hand is recognised).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calib.errors import CalibrationError

FloatArray = NDArray[np.float64]

#: what a plan is for: the short safe wiggle that gives a rough X, the planned excitation, or a stop-and-go plan
PLAN_KINDS = ("bootstrap", "excitation", "stop-and-go")
#: the rate plans are sampled at unless told otherwise (a UR e-Series controller's 500 Hz)
DEFAULT_RATE_HZ = 500.0
#: how far a pose's rotation may be from orthonormal, and the sample times from the uniform grid (relative)
_ORTHONORMAL_TOL = 1e-6
_UNIFORM_TOL = 1e-6


class MotionPlanError(CalibrationError):
    """A motion plan that is malformed (shapes, values, time) or does not fit its limits; names the field."""


def _field_error(name: str, message: str) -> MotionPlanError:
    return MotionPlanError(f"field '{name}': {message}")


@dataclass(frozen=True)
class MotionPlan:
    """A flange trajectory in the robot's base frame, uniform in time from 0.

    Attributes
    ----------
    t_s : (N,) seconds from the start of the motion, 0 first, uniform at ``rate_hz``.
    base_T_flanges : (N, 4, 4) flange poses in the base frame, metres.
    q_rad : (N, 6) UR joint positions along the plan (for ``robot_model``), or None.
    kind : one of :data:`PLAN_KINDS`.
    stops : still intervals ``(start_s, end_s)``, sorted, disjoint, within the plan.
    info : JSON-ready facts: predicted sigmas, the binding constraints, the limits used.
    rate_hz : the sample rate.
    robot_model : the UR model ``q_rad`` was computed for (a key of ``common.ur_kinematics.UR_MODELS``), or None.
    plan_id : hex digest of the content; computed when empty, checked when given.
    """

    t_s: FloatArray
    base_T_flanges: FloatArray
    q_rad: FloatArray | None = None
    kind: str = "excitation"
    stops: tuple[tuple[float, float], ...] = ()
    info: dict[str, Any] = field(default_factory=dict)
    rate_hz: float = DEFAULT_RATE_HZ
    robot_model: str | None = None
    plan_id: str = ""

    def __post_init__(self) -> None:
        t = _check_times(self.t_s, self.rate_hz)
        poses = _check_poses(self.base_T_flanges, len(t))
        q = None if self.q_rad is None else _check_joints(self.q_rad, len(t))
        if q is not None and not self.robot_model:
            raise _field_error("robot_model", "joint positions are given but not the UR model they are for")
        if self.kind not in PLAN_KINDS:
            raise _field_error("kind", f"{self.kind!r} is not one of {', '.join(PLAN_KINDS)}")
        stops = _check_stops(self.stops, float(t[-1]))
        if not isinstance(self.info, dict):
            raise _field_error("info", f"must be a mapping, got {type(self.info).__name__}")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "base_T_flanges", poses)
        object.__setattr__(self, "q_rad", q)
        object.__setattr__(self, "stops", stops)
        object.__setattr__(self, "rate_hz", float(self.rate_hz))
        digest = self.content_hash()
        if not self.plan_id:
            object.__setattr__(self, "plan_id", digest)
        elif self.plan_id != digest:
            raise _field_error(
                "plan_id", f"{self.plan_id!r} does not match the content ({digest!r}): the plan was changed"
            )

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def __len__(self) -> int:
        return len(self.t_s)

    def content_hash(self) -> str:
        """16 hex digits of SHA-256 over the poses, joints, sample count and rate, kind and stops (not ``info``)."""
        h = hashlib.sha256()
        h.update(f"{self.kind}|{self.rate_hz!r}|{len(self.t_s)}|{self.robot_model}|{self.stops!r}|".encode())
        h.update(np.ascontiguousarray(self.base_T_flanges, dtype="<f8").tobytes())
        if self.q_rad is not None:
            h.update(np.ascontiguousarray(self.q_rad, dtype="<f8").tobytes())
        return h.hexdigest()[:16]

    def pose_at(self, t_s: float | FloatArray) -> FloatArray:
        """Flange pose(s) ``(..., 4, 4)`` at ``t_s`` (clamped to the plan): position linear, rotation slerped."""
        tq = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)
        out = np.zeros((*tq.shape, 4, 4))
        out[..., :3, :3] = self._slerp()(tq.ravel()).as_matrix().reshape((*tq.shape, 3, 3))
        for k in range(3):
            out[..., k, 3] = np.interp(tq, self.t_s, self.base_T_flanges[:, k, 3])
        out[..., 3, 3] = 1.0
        return out

    def _slerp(self) -> Any:
        """The rotations' interpolator, built on first use and kept (building it costs ~25 ms for a 30 s plan at
        500 Hz, which an offline render of the plan paid at every frame); not pickled."""
        slerp = self.__dict__.get("_slerp_cache")
        if slerp is None:
            from scipy.spatial.transform import Rotation, Slerp

            slerp = Slerp(self.t_s, Rotation.from_matrix(self.base_T_flanges[:, :3, :3]))
            self.__dict__["_slerp_cache"] = slerp
        return slerp

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_slerp_cache"}

    def still_mask(self) -> NDArray[np.bool_]:
        """(N,) True at the samples inside a stop."""
        mask = np.zeros(len(self.t_s), dtype=bool)
        for a, b in self.stops:
            mask |= (self.t_s >= a) & (self.t_s <= b)
        return mask


def _check_times(t_s: Any, rate_hz: Any) -> FloatArray:
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        raise _field_error("rate_hz", f"must be a number, got {rate_hz!r}") from None
    if not (np.isfinite(rate) and 1.0 <= rate <= 10_000.0):
        raise _field_error("rate_hz", f"{rate!r} Hz is outside 1..10000 Hz")
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise _field_error("t_s", f"must be a 1-D array of at least 2 times, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise _field_error("t_s", "has non-finite values")
    if t[0] != 0.0:
        raise _field_error("t_s", f"must start at 0, starts at {t[0]!r} s")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise _field_error("t_s", f"is not strictly increasing (first at sample {int(np.argmax(dt <= 0)) + 1})")
    worst = float(np.max(np.abs(dt * rate - 1.0)))
    if worst > _UNIFORM_TOL * max(1.0, len(t) / 1000):
        raise _field_error("t_s", f"is not uniform at {rate:g} Hz (a step differs by {worst:.2g} of the period)")
    return t


def _check_poses(poses: Any, n: int) -> FloatArray:
    p = np.asarray(poses, dtype=np.float64)
    if p.shape != (n, 4, 4):
        raise _field_error("base_T_flanges", f"must have shape ({n}, 4, 4) like t_s, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise _field_error("base_T_flanges", "has non-finite values")
    if np.any(np.abs(p[:, 3, :] - [0.0, 0.0, 0.0, 1.0]) > 1e-12):
        raise _field_error("base_T_flanges", "last row of a pose is not [0, 0, 0, 1]")
    r = p[:, :3, :3]
    err = np.abs(r @ np.swapaxes(r, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad = (err > _ORTHONORMAL_TOL) | (det < 0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise _field_error("base_T_flanges", f"pose {i} is not a rotation (|R R^T - I| = {err[i]:.2g})")
    return p


def _check_joints(q: Any, n: int) -> FloatArray:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (n, 6):
        raise _field_error("q_rad", f"must have shape ({n}, 6) like t_s, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise _field_error("q_rad", "has non-finite values")
    return arr


def _check_stops(stops: Any, duration_s: float) -> tuple[tuple[float, float], ...]:
    out: list[tuple[float, float]] = []
    try:
        pairs = [(float(a), float(b)) for a, b in stops]
    except (TypeError, ValueError):
        raise _field_error("stops", "must be a list of [start_s, end_s] pairs") from None
    prev_end = -np.inf
    for k, (a, b) in enumerate(pairs):
        if not (np.isfinite(a) and np.isfinite(b) and 0.0 <= a < b <= duration_s + 1e-9):
            raise _field_error("stops", f"stop {k} [{a!r}, {b!r}] s is not an interval inside 0..{duration_s:g} s")
        if a < prev_end:
            raise _field_error("stops", f"stop {k} starts before stop {k - 1} ends")
        prev_end = b
        out.append((a, b))
    return tuple(out)
