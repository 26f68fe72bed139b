"""The one simulated world: ground-truth motion, the calibration unknowns and the noise model (eq. 17).

Everything simulated in the project (test generators, benchmarks, every simulated device) draws from
:class:`World`. Twins that run in another process rebuild the same world from :meth:`World.to_params`.

The camera (eye) orbits the calibration target so that the target stays in view, rolling about its optical
axis; the flange (hand) follows rigidly through ``hand_T_eye``. This gives rotation about many axes, which the
hand-eye problem needs, at angular speeds of a slow, careful hand-guided capture (below about 1 rad/s).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib import se3
from calib.streams import NS_PER_S, PoseStream

FloatArray = NDArray[np.float64]

#: 2026-01-01T00:00:00Z: simulated streams carry realistic epoch timestamps so that float precision bugs show.
DEFAULT_EPOCH_NS = 1_767_225_600 * NS_PER_S


def _default_hand_T_eye() -> list[list[float]]:
    pose = se3.matrix_from_pos_rotvec([0.032, -0.051, 0.087], [0.21, -0.34, 1.48])
    return pose.tolist()


def _default_base_T_target() -> list[list[float]]:
    pose = se3.matrix_from_pos_rotvec([0.62, 0.18, 0.05], [3.05, 0.12, -0.08])
    return pose.tolist()


@dataclass(frozen=True)
class World:
    """Ground truth of a simulated station.

    Parameters
    ----------
    hand_T_eye : (4, 4) pose of the camera in the flange frame (the unknown X).
    base_T_target : (4, 4) pose of the calibration target in the robot base frame.
    target_center : (3,) point on the target the camera looks at, target frame, metres.
    standoff_m : mean camera distance from ``target_center``.
    tilt_rad, roll_rad : amplitudes of the orbit (tilt about two axes) and of the roll about the optical axis.
    frequencies_hz : five incommensurate frequencies driving tilt x, tilt y, roll, distance, look-at wobble.
    phases_rad : five phases (randomised per seed by :meth:`random`).
    """

    hand_T_eye: list[list[float]] = field(default_factory=_default_hand_T_eye)
    base_T_target: list[list[float]] = field(default_factory=_default_base_T_target)
    target_center: tuple[float, float, float] = (0.12, 0.09, 0.0)
    standoff_m: float = 0.45
    standoff_amplitude_m: float = 0.07
    tilt_rad: float = 0.42
    roll_rad: float = 0.55
    wobble_m: float = 0.025
    frequencies_hz: tuple[float, float, float, float, float] = (0.131, 0.173, 0.097, 0.059, 0.211)
    phases_rad: tuple[float, float, float, float, float] = (0.0, 1.1, 2.3, 0.7, 4.0)
    epoch_ns: int = DEFAULT_EPOCH_NS

    @classmethod
    def random(cls, rng: np.random.Generator, **overrides: Any) -> World:
        """A world with random X, target pose and motion phases (for property-style simulations)."""
        x = se3.matrix_from_pos_rotvec(rng.uniform(-0.1, 0.1, 3), Rotation.random(rng=rng).as_rotvec())
        target = se3.matrix_from_pos_rotvec(
            rng.uniform([0.4, -0.3, -0.1], [0.8, 0.3, 0.2]), Rotation.random(rng=rng).as_rotvec()
        )
        params: dict[str, Any] = {
            "hand_T_eye": x.tolist(),
            "base_T_target": target.tolist(),
            "phases_rad": tuple(float(p) for p in rng.uniform(0, 2 * np.pi, 5)),
        }
        params.update(overrides)
        return cls(**params)

    def with_speed(self, factor: float) -> World:
        """The same world traversed ``factor`` times faster: every motion frequency scaled, amplitudes kept, so
        angular speeds scale by ``factor`` and accelerations (the bias of linear interpolation) by its square."""
        if not factor > 0:
            raise ValueError(f"speed factor must be > 0, got {factor}")
        f0, f1, f2, f3, f4 = (float(f) * factor for f in self.frequencies_hz)
        return replace(self, frequencies_hz=(f0, f1, f2, f3, f4))

    def to_params(self) -> dict[str, Any]:
        """JSON-serialisable parameters; ``World(**params)`` rebuilds the same world."""
        return {
            "hand_T_eye": [list(r) for r in self.hand_T_eye],
            "base_T_target": [list(r) for r in self.base_T_target],
            "target_center": list(self.target_center),
            "standoff_m": self.standoff_m,
            "standoff_amplitude_m": self.standoff_amplitude_m,
            "tilt_rad": self.tilt_rad,
            "roll_rad": self.roll_rad,
            "wobble_m": self.wobble_m,
            "frequencies_hz": list(self.frequencies_hz),
            "phases_rad": list(self.phases_rad),
            "epoch_ns": self.epoch_ns,
        }

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> World:
        p = dict(params)
        for key in ("target_center", "frequencies_hz", "phases_rad"):
            if key in p:
                p[key] = tuple(p[key])
        return cls(**p)

    @property
    def X(self) -> FloatArray:
        return np.array(self.hand_T_eye, dtype=np.float64)

    @property
    def target_pose(self) -> FloatArray:
        return np.array(self.base_T_target, dtype=np.float64)

    def target_T_eye(self, t_s: ArrayLike) -> FloatArray:
        """Camera pose in the target frame at world times ``t_s`` (seconds since ``epoch_ns``), (N, 4, 4)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        w = 2.0 * np.pi * np.asarray(self.frequencies_hz)[:, None] * t[None, :] + np.asarray(self.phases_rad)[:, None]
        tilt_x = self.tilt_rad * np.sin(w[0])
        tilt_y = self.tilt_rad * np.sin(w[1])
        roll = self.roll_rad * np.sin(w[2])
        dist = self.standoff_m + self.standoff_amplitude_m * np.sin(w[3])
        wobble = self.wobble_m * np.stack([np.sin(w[4]), np.cos(1.3 * w[4]), np.zeros_like(t)], axis=-1)
        # Canonical camera frame = target frame (x right, y down, z into the target): it looks along +z.
        rot = (
            Rotation.from_euler("y", tilt_y[:, None])
            * Rotation.from_euler("x", tilt_x[:, None])
            * Rotation.from_euler("z", roll[:, None])
        ).as_matrix()
        view_dir = rot[:, :, 2]
        look_at = np.asarray(self.target_center)[None, :] + wobble
        position = look_at - dist[:, None] * view_dir
        return se3.make_poses(rot, position)

    def base_T_hand(self, t_s: ArrayLike) -> FloatArray:
        """Flange pose in the robot base frame at world times ``t_s``, (N, 4, 4)."""
        return self.target_pose @ self.target_T_eye(t_s) @ se3.inv(self.X)


@dataclass(frozen=True)
class GroundTruth:
    """What a simulated pair of streams was made from, in the conventions of the calibration result."""

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    time_offset_s: float
    clock_drift: float = 0.0


def perturb_poses(poses: ArrayLike, sigma_rot_rad: float, sigma_trans: float, rng: np.random.Generator) -> FloatArray:
    """Noise model of the paper's eq. (17): ``T @ [rodrigues(sigma_r v_r), sigma_t v_t]``, v ~ N(0, I)."""
    poses = se3.as_poses(poses)
    n = poses.reshape(-1, 4, 4).shape[0]
    rv = sigma_rot_rad * rng.standard_normal((n, 3))
    tv = sigma_trans * rng.standard_normal((n, 3))
    noise = se3.matrix_from_pos_rotvec(tv, rv).reshape(poses.shape)
    return poses @ noise


def simulate_streams(
    world: World,
    rng: np.random.Generator,
    *,
    hand_rate_hz: float = 500.0,
    eye_rate_hz: float = 30.0,
    duration_s: float = 60.0,
    time_offset_s: float = 0.0,
    eye_noise: tuple[float, float] = (np.deg2rad(0.2), 0.0005),
    hand_noise: tuple[float, float] = (0.0, 0.0),
    eye_jitter_s: float = 0.0,
    hand_jitter_s: float = 0.0,
    hand_span_s: tuple[float, float] | None = None,
    eye_span_s: tuple[float, float] | None = None,
    clock_drift: float = 0.0,
    start_s: float = 5.0,
) -> tuple[PoseStream, PoseStream, GroundTruth]:
    """Sample the world into a hand stream and an eye stream with the project's time-offset convention.

    The hand stream is stamped with world time. An eye sample stamped ``s`` (seconds since ``epoch_ns``)
    was taken at world (= hand-stream) time ``s + time_offset_s + clock_drift * s``.

    ``hand_span_s`` / ``eye_span_s`` are (start, stop) in seconds relative to ``start_s`` for streams that
    start and stop at different times (default: the whole ``duration_s``). Noise is eq. (17) on each pose,
    ``*_noise = (sigma_rot_rad, sigma_trans_m)``; jitter is Gaussian noise on the timestamps.
    """
    hs = hand_span_s or (0.0, duration_s)
    es = eye_span_s or (0.0, duration_s)
    t_hand = start_s + np.arange(hs[0], hs[1], 1.0 / hand_rate_hz)
    # Eye frames tick on the camera's own clock; their world capture times follow from the offset convention.
    s_eye_nominal = start_s + np.arange(es[0], es[1], 1.0 / eye_rate_hz)
    t_eye_true = s_eye_nominal + time_offset_s + clock_drift * s_eye_nominal
    hand_stamp = t_hand + hand_jitter_s * rng.standard_normal(t_hand.shape)
    eye_stamp = s_eye_nominal + eye_jitter_s * rng.standard_normal(s_eye_nominal.shape)
    hand_poses = world.base_T_hand(t_hand)
    eye_poses = world.target_T_eye(t_eye_true)
    if hand_noise[0] > 0 or hand_noise[1] > 0:
        hand_poses = perturb_poses(hand_poses, hand_noise[0], hand_noise[1], rng)
    if eye_noise[0] > 0 or eye_noise[1] > 0:
        eye_poses = perturb_poses(eye_poses, eye_noise[0], eye_noise[1], rng)
    hand = _stream(world, hand_stamp, hand_poses, "sim-hand")
    eye = _stream(world, eye_stamp, eye_poses, "sim-eye")
    truth = GroundTruth(world.X, world.target_pose, time_offset_s, clock_drift)
    return hand, eye, truth


def _stream(world: World, stamp_s: FloatArray, poses: FloatArray, name: str) -> PoseStream:
    order = np.argsort(stamp_s, kind="stable")
    t_ns = world.epoch_ns + np.rint(stamp_s[order] * NS_PER_S).astype(np.int64)
    keep = np.concatenate([[True], np.diff(t_ns) > 0])
    return PoseStream(t_ns[keep], poses[order][keep], name)
