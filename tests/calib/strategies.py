"""Hypothesis strategies for rigid motions: rotation angles and axes, rotations, SE(3) poses, twists, screw motions,
batches of them, small pose perturbations and simulated worlds.

Every strategy draws its numbers from hypothesis (no integer seed turned into a numpy generator), so a failing
example shrinks to a readable one: angles shrink towards their lower bound, axes towards x, translations and twists
towards zero, batches towards identical members. Each strategy takes the bounds its property needs; a test that
narrows a range says in its docstring, or here, which singularity it keeps away from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from calib import se3
from calib.simulation import World

#: largest rotation angle whose SE(3) logarithm is well conditioned: log's inverse left Jacobian divides by
#: sin(theta) (calib.se3._left_jacobian_inv), and at theta = pi the rotation vector's sign is not determined.
LOG_MAX_ANGLE_RAD = 0.999 * np.pi


def finite_floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Floats in ``[lo, hi]``, no NaN or infinity."""
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def rotation_angles(min_angle: float = 0.0, max_angle: float = np.pi) -> st.SearchStrategy[float]:
    """Rotation angles (rad) in ``[min_angle, max_angle]``, a subset of ``[0, pi]``; they shrink to ``min_angle``.

    Hypothesis draws the bounds themselves often: 0 (no axis) and pi (axis sign undetermined) are the two
    singularities of the axis-angle form, so a property that does not hold there must exclude them here.
    """
    if not 0.0 <= min_angle <= max_angle <= np.pi:
        raise ValueError(f"need 0 <= min_angle <= max_angle <= pi, got [{min_angle}, {max_angle}]")
    return finite_floats(min_angle, max_angle)


@st.composite
def unit_axes(draw: st.DrawFn) -> np.ndarray:
    """Unit vectors (3,), uniform on the sphere (uniform height and azimuth, Archimedes); they shrink to +x."""
    z = draw(finite_floats(-1.0, 1.0))
    azimuth = draw(finite_floats(0.0, 2.0 * np.pi))
    r = np.sqrt(max(0.0, 1.0 - z * z))
    return np.array([r * np.cos(azimuth), r * np.sin(azimuth), z])


@st.composite
def rotvecs(draw: st.DrawFn, min_angle: float = 0.0, max_angle: float = np.pi) -> np.ndarray:
    """Rotation vectors (3,) = axis * angle with the angle in ``[min_angle, max_angle]``."""
    return draw(unit_axes()) * draw(rotation_angles(min_angle, max_angle))


@st.composite
def rotations(draw: st.DrawFn, min_angle: float = 0.0, max_angle: float = np.pi) -> np.ndarray:
    """Rotation matrices (3, 3) whose angle lies in ``[min_angle, max_angle]``."""
    return np.asarray(Rotation.from_rotvec(draw(rotvecs(min_angle, max_angle))).as_matrix())


def translations(max_trans: float = 2.0) -> st.SearchStrategy[np.ndarray]:
    """Vectors (3,) with every coordinate in ``[-max_trans, max_trans]`` (metres); they shrink to zero."""
    return hnp.arrays(np.float64, 3, elements=finite_floats(-max_trans, max_trans))


@st.composite
def poses(
    draw: st.DrawFn, max_angle: float = LOG_MAX_ANGLE_RAD, max_trans: float = 2.0, min_angle: float = 0.0
) -> np.ndarray:
    """SE(3) poses (4, 4): rotation angle in ``[min_angle, max_angle]``, translation coordinates within
    ``max_trans``. The default angle bound keeps away from pi, where :func:`calib.se3.log` is singular."""
    return se3.matrix_from_pos_rotvec(draw(translations(max_trans)), draw(rotvecs(min_angle, max_angle)))


def pose_batches(n: int, **pose_kwargs: Any) -> st.SearchStrategy[np.ndarray]:
    """``n`` poses (n, 4, 4) of :func:`poses` with the same bounds."""
    return st.lists(poses(**pose_kwargs), min_size=n, max_size=n).map(np.stack)


def _axes_spread(rotation_blocks: np.ndarray) -> float:
    """Second singular value of the stacked unit rotation axes: 0 when every axis is parallel to one line."""
    rv = Rotation.from_matrix(rotation_blocks).as_rotvec()
    axes = rv / np.linalg.norm(rv, axis=1, keepdims=True)
    return float(np.linalg.svd(axes, compute_uv=False)[1])


def motion_batches(
    n: int, min_angle: float = 0.05, max_angle: float = np.pi - 1e-3, max_trans: float = 0.3, min_spread: float = 0.2
) -> st.SearchStrategy[np.ndarray]:
    """``n >= 2`` relative motions (n, 4, 4) that determine a hand-eye rotation: each rotates by at least
    ``min_angle`` (a motion without rotation carries no axis) and no axis is shared by all (second singular value
    of the stacked axes at least ``min_spread``; parallel axes leave the rotation about them unobservable).
    ``max_angle`` below pi: there the sign of a rotation's quaternion is not fixed by its matrix.
    Random axes are almost never parallel, so the filter rejects few draws."""
    return pose_batches(n, min_angle=min_angle, max_angle=max_angle, max_trans=max_trans).filter(
        lambda motions: _axes_spread(motions[:, :3, :3]) >= min_spread
    )


@st.composite
def twists(
    draw: st.DrawFn, max_angular_speed: float = 1.0, max_linear_speed: float = 0.2, min_angular_speed: float = 0.0
) -> np.ndarray:
    """Constant twists (6,) = (v, omega) as :func:`calib.se3.exp` takes them: ``|omega|`` in
    ``[min_angular_speed, max_angular_speed]`` rad/s, every coordinate of ``v`` within ``max_linear_speed`` m/s."""
    omega = draw(rotvecs(min_angular_speed, max_angular_speed))
    return np.concatenate([draw(translations(max_linear_speed)), omega])


@dataclass(frozen=True)
class ScrewMotion:
    """A rigid motion by its screw (Chasles): rotation ``theta`` about the line through ``point`` along the unit
    ``axis``, and translation ``d`` along that line (eqs. (3)-(4))."""

    theta: float
    d: float
    axis: np.ndarray
    point: np.ndarray

    @property
    def pose(self) -> np.ndarray:
        """The motion as a (4, 4) pose: ``p -> R (p - point) + point + d axis``."""
        rot = Rotation.from_rotvec(self.theta * self.axis).as_matrix()
        return se3.make_poses(rot, (np.eye(3) - rot) @ self.point + self.d * self.axis)


@st.composite
def screw_motions(
    draw: st.DrawFn, min_angle: float = 0.0, max_angle: float = np.pi, max_pitch_m: float = 0.5, max_trans: float = 1.0
) -> ScrewMotion:
    """Screw motions with ``theta`` in ``[min_angle, max_angle]``, ``|d| <= max_pitch_m`` and the axis through a
    point within ``max_trans`` of the origin."""
    return ScrewMotion(
        theta=draw(rotation_angles(min_angle, max_angle)),
        d=draw(finite_floats(-max_pitch_m, max_pitch_m)),
        axis=draw(unit_axes()),
        point=draw(translations(max_trans)),
    )


@st.composite
def perturbations(draw: st.DrawFn, n: int, max_rot_rad: float, max_trans: float) -> np.ndarray:
    """``n`` small poses (n, 4, 4): rotation vector and translation coordinates uniform-ish within the bounds,
    for measurement noise (``noisy = truth @ perturbation``). They shrink to no noise at all."""
    rv = draw(hnp.arrays(np.float64, (n, 3), elements=finite_floats(-max_rot_rad, max_rot_rad)))
    t = draw(hnp.arrays(np.float64, (n, 3), elements=finite_floats(-max_trans, max_trans)))
    return se3.matrix_from_pos_rotvec(t, rv)


@st.composite
def worlds(draw: st.DrawFn, **overrides: Any) -> World:
    """Eye-in-hand simulated worlds over the ranges of :meth:`calib.simulation.World.random`: any rotation of X
    with its translation within 0.1 m, any rotation of the target 0.4 to 0.8 m in front of the base, random
    phases of the five motion frequencies. ``overrides`` are further :class:`World` fields."""
    hand_T_eye = se3.matrix_from_pos_rotvec(draw(translations(0.1)), draw(rotvecs()))
    target_pos = np.array(
        [draw(finite_floats(0.4, 0.8)), draw(finite_floats(-0.3, 0.3)), draw(finite_floats(-0.1, 0.2))]
    )
    base_T_target = se3.matrix_from_pos_rotvec(target_pos, draw(rotvecs()))
    phases = tuple(draw(finite_floats(0.0, 2.0 * np.pi)) for _ in range(5))
    params: dict[str, Any] = {
        "hand_T_eye": hand_T_eye.tolist(),
        "base_T_target": base_T_target.tolist(),
        "phases_rad": phases,
        **overrides,
    }
    return World(**params)


@st.composite
def sorted_times(draw: st.DrawFn, n: int, start_s: float, stop_s: float) -> np.ndarray:
    """``n`` distinct times (n,) in ``[start_s, stop_s]``, increasing (seconds)."""
    times = draw(st.lists(finite_floats(start_s, stop_s), min_size=n, max_size=n, unique=True))
    return np.sort(np.asarray(times, dtype=np.float64))


def random_poses(rng: np.random.Generator, n: int, trans: float = 1.0) -> np.ndarray:
    """``n`` poses (n, 4, 4) for example-based tests with a seeded generator: Haar-uniform rotations, translation
    coordinates uniform within ``trans``."""
    return se3.matrix_from_pos_rotvec(rng.uniform(-trans, trans, (n, 3)), Rotation.random(n, rng=rng).as_rotvec())
