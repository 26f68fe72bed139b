"""Immutable pose streams: a trajectory of a moving frame in the stream's fixed frame."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib import se3
from calib.errors import PoseDataError
from common.timing import GAP_PERIODS
from common.units import NS_PER_S

#: the hand stream is the slow one only below this fraction of the eye's rate: equal nominal rates measure a
#: little apart, and then the eye (the camera, whose poses are the noisier) carries the residuals
SLOW_RATE_FRACTION = 0.99


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


def _check_times(t: NDArray[np.int64], name: str) -> None:
    if len(t) < 2:
        raise PoseDataError(f"{name}: need at least 2 poses, got {len(t)}")
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise PoseDataError(
            f"{name}: timestamps must increase strictly; sample {i + 1} is at "
            f"{t[i + 1] / NS_PER_S:.6f} s after {t[i] / NS_PER_S:.6f} s"
        )


@dataclass(frozen=True, eq=False)
class PoseStream:
    """A time-stamped pose trajectory, validated once when built.

    Attributes
    ----------
    t_ns : (N,) int64
        Sample times in nanoseconds on the stream's clock, strictly increasing.
    poses : (N, 4, 4) float64
        ``fixed_T_moving`` for every sample (e.g. ``base_T_hand`` or ``target_T_eye``).
    name : str
        Where the stream came from (file name, topic), used in messages.
    """

    t_ns: NDArray[np.int64]
    poses: NDArray[np.float64]
    name: str = "stream"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        t = np.array(self.t_ns, dtype=np.int64, copy=True)
        p = np.array(self.poses, dtype=np.float64, copy=True)
        if t.ndim != 1:
            raise PoseDataError(f"{self.name}: timestamps must be 1-D, got shape {t.shape}")
        if p.shape != (len(t), 4, 4):
            raise PoseDataError(f"{self.name}: expected poses of shape ({len(t)}, 4, 4), got {p.shape}")
        if len(t) < 2:
            raise PoseDataError(f"{self.name}: need at least 2 poses, got {len(t)}")
        if not np.all(np.isfinite(p)):
            bad = int(np.count_nonzero(~np.isfinite(p).all(axis=(1, 2))))
            raise PoseDataError(f"{self.name}: {bad} poses contain NaN or infinite values")
        _check_times(t, self.name)
        rot = p[:, :3, :3]
        ortho = np.abs(np.swapaxes(rot, 1, 2) @ rot - np.eye(3)).max(axis=(1, 2))
        if np.any(ortho > 1e-6) or np.any(np.linalg.det(rot) < 0):
            i = int(np.argmax(ortho))
            raise PoseDataError(f"{self.name}: pose {i} has no proper rotation (orthogonality error {ortho[i]:.2e})")
        if np.any(np.abs(p[:, 3, :] - [0.0, 0.0, 0.0, 1.0]) > 1e-9):
            raise PoseDataError(f"{self.name}: poses must have last row [0, 0, 0, 1]")
        object.__setattr__(self, "t_ns", _frozen(t))
        object.__setattr__(self, "poses", _frozen(p))
        object.__setattr__(self, "notes", tuple(self.notes))

    def _derived(self, t_ns: NDArray[np.int64], poses: NDArray[np.float64], notes: tuple[str, ...]) -> PoseStream:
        """A stream of samples of this one (a subset, or the times shifted): the poses passed the checks already,
        so only the times are checked again (on a 1e6-sample stream the pose checks cost ~25 ms per copy)."""
        # a new array (an index, a shift) is this stream's alone; a view of the frozen arrays stays frozen
        t = _frozen(t_ns) if t_ns.flags.writeable else t_ns
        p = _frozen(poses) if poses.flags.writeable else poses
        _check_times(t, self.name)
        out = object.__new__(PoseStream)
        for name, value in (("t_ns", t), ("poses", p), ("name", self.name), ("notes", tuple(notes))):
            object.__setattr__(out, name, value)
        return out

    @classmethod
    def from_seconds(
        cls, t_s: ArrayLike, poses: ArrayLike, name: str = "stream", notes: tuple[str, ...] = ()
    ) -> PoseStream:
        """Build from float seconds (rounded to the nearest nanosecond)."""
        t = np.rint(np.asarray(t_s, dtype=np.float64) * NS_PER_S).astype(np.int64)
        return cls(t, se3.as_poses(poses), name, notes)

    def __len__(self) -> int:
        return len(self.t_ns)

    def t_s(self, origin_ns: int = 0) -> NDArray[np.float64]:
        """Sample times in seconds relative to ``origin_ns``."""
        return (self.t_ns - np.int64(origin_ns)).astype(np.float64) / NS_PER_S

    @property
    def duration_s(self) -> float:
        return float(self.t_ns[-1] - self.t_ns[0]) / NS_PER_S

    @cached_property
    def rate_hz(self) -> float:
        """Nominal rate: 1 / median sample interval (robust to gaps and jitter); computed once per stream."""
        return float(NS_PER_S / np.median(np.diff(self.t_ns)))

    @property
    def positions(self) -> NDArray[np.float64]:
        return self.poses[:, :3, 3]

    @cached_property
    def quat_xyzw(self) -> NDArray[np.float64]:
        """(N, 4) unit quaternions of the rotations (either sign, :func:`calib.se3.quat_from_matrix`), computed once
        per stream (and handed on to its shifted copies and subsets): the relative rotations of the screw
        invariants, the refinement and the axis spread come from them, not from 3x3 products."""
        return _frozen(se3.quat_from_matrix(self.poses[:, :3, :3]))

    def select(
        self, mask_or_index: NDArray[np.bool_] | NDArray[np.intp] | slice, note: str | None = None
    ) -> PoseStream:
        """A new stream with the chosen samples."""
        notes = self.notes if note is None else (*self.notes, note)
        out = self._derived(self.t_ns[mask_or_index], self.poses[mask_or_index], notes)
        if "quat_xyzw" in self.__dict__:
            out.__dict__["quat_xyzw"] = _frozen(self.__dict__["quat_xyzw"][mask_or_index])
        return out

    def shifted(self, offset_ns: int) -> PoseStream:
        """A new stream with every timestamp moved by ``offset_ns``."""
        out = self._derived(self.t_ns + np.int64(offset_ns), self.poses, self.notes)
        for name in ("rate_hz", "quat_xyzw"):  # the same intervals and poses
            if name in self.__dict__:
                out.__dict__[name] = self.__dict__[name]
        return out

    def gaps(self, factor: float = GAP_PERIODS) -> NDArray[np.int64]:
        """Indices ``i`` where the interval ``t[i] -> t[i+1]`` exceeds ``factor`` nominal periods."""
        steps = np.diff(self.t_ns)
        return np.flatnonzero(steps > factor * np.median(steps)).astype(np.int64)


def slow_stream_name(hand: PoseStream, eye: PoseStream) -> Literal["hand", "eye"]:
    """The stream that is recovered and carries the residuals: the slower one, the eye when the rates are equal
    (within :data:`SLOW_RATE_FRACTION`); the other one is interpolated."""
    return "hand" if hand.rate_hz < eye.rate_hz * SLOW_RATE_FRACTION else "eye"


def gap_free(t_s: NDArray[np.float64], query_s: ArrayLike, gap_s: float) -> NDArray[np.bool_]:
    """Queries inside the span of ``t_s`` (increasing) whose bracketing interval is at most ``gap_s`` long."""
    q = np.asarray(query_s, dtype=np.float64)
    inside = (q >= t_s[0]) & (q <= t_s[-1])
    k = np.clip(np.searchsorted(t_s, q, side="right") - 1, 0, len(t_s) - 2)
    return inside & (t_s[k + 1] - t_s[k] <= gap_s)


def time_order(t_ns: NDArray[np.int64], noun: str = "samples") -> tuple[NDArray[np.intp], list[str]]:
    """Indices that sort ``t_ns`` (stable) and drop repeated timestamps (keeping the first), and what was done.

    For samples read from files and recordings, whose time stamps may go backwards or repeat.
    """
    notes = []
    backwards = int(np.count_nonzero(np.diff(t_ns) < 0))
    if backwards:
        notes.append(f"sorted by time: {backwards} timestamps went backwards")
    order = np.argsort(t_ns, kind="stable")
    dup = np.concatenate([[False], np.diff(t_ns[order]) == 0])
    if np.any(dup):
        notes.append(f"dropped {int(np.count_nonzero(dup))} {noun} with a duplicate timestamp (kept the first)")
    return order[~dup], notes
