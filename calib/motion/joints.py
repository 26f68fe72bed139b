"""The UR arm's joints along a planned motion, solved all samples at once from a seed where one is known.

:func:`common.ur_kinematics.inverse_along` follows the branch of the start joints sample by sample (a Python loop
over a thinned trajectory, then every sample refined at once). The planner solves the same motion many times:
scaled by the bisection over the limits (the start pose, scale 0, has the start joints everywhere; a scale
between two solved ones is seeded by interpolating their joints) and resampled for the plan (seeded by the check
grid's joints, interpolated in time). The first, unscaled, motion is reached the same way through a few
growing scales, each seeded by extrapolating the two before (:func:`joints_through_scales`). From such a seed all
samples are solved in one vectorised Gauss-Newton; the result is kept only when it stays on the branch (no joint
jumps between neighbouring samples, near its seed), else the continuation decides.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from common import ur_kinematics as urk

FloatArray = NDArray[np.float64]

#: a seeded solution whose joints move more than this between neighbouring samples (rad) left the branch: at the
#: check's 50 Hz it is 25 rad/s, far beyond any UR joint's speed
MAX_JOINT_STEP_RAD = 0.5
#: and it stays within this of its seed (rad): an interpolated seed is close to the answer
MAX_FROM_SEED_RAD = 0.5


def joints_along(
    model: str, base_T_flanges: FloatArray, q_start: FloatArray, seed: FloatArray | None = None
) -> FloatArray:
    """Joints (N, 6) along ``base_T_flanges`` (N, 4, 4) on the branch of ``q_start``; ``seed`` (N, 6) a guess
    near the answer (raises :class:`~common.ur_kinematics.UnreachablePoseError` as ``inverse_along`` does)."""
    if seed is not None:
        q, residual = urk.inverse_each(model, base_T_flanges, seed)
        if _on_branch(q, residual, q_start, seed):
            return q
    return urk.inverse_along(model, base_T_flanges, q_start)


def _on_branch(q: FloatArray, residual: FloatArray, q_start: FloatArray, seed: FloatArray) -> bool:
    jumps = np.abs(np.diff(np.concatenate([np.asarray(q_start)[None], q]), axis=0))
    return bool(
        np.all(residual < urk.IK_TOLERANCE_M)
        and float(np.max(jumps)) < MAX_JOINT_STEP_RAD
        and float(np.max(np.abs(q - seed))) < MAX_FROM_SEED_RAD
    )


def joints_through_scales(
    model: str, flanges_at: Callable[[float], FloatArray], q_start: FloatArray, scales: Sequence[float]
) -> dict[float, FloatArray]:
    """Joints (N, 6) of the motion scaled by each of the growing ``scales`` (``flanges_at(scale)`` its flange poses
    (N, 4, 4)), from the start joints at scale 0, each solved at once from the extrapolation of the two before;
    the scales reached (with 0), up to the first that leaves the branch."""
    poses0 = flanges_at(0.0)
    solved = {0.0: np.broadcast_to(np.asarray(q_start, dtype=np.float64), (len(poses0), 6))}
    history = [(0.0, solved[0.0])]
    for scale in scales:
        (s1, q1) = history[-1]
        seed = q1
        if len(history) > 1:
            (s0, q0) = history[-2]
            seed = q1 + (q1 - q0) * (scale - s1) / (s1 - s0)
        q, residual = urk.inverse_each(model, flanges_at(scale), seed)
        if not _on_branch(q, residual, q_start, seed):
            break
        solved[scale] = q
        history.append((scale, q))
    return solved


def seed_between(scales: dict[float, FloatArray], scale: float) -> FloatArray | None:
    """Joints at ``scale`` interpolated linearly between the nearest solved scales below and above it (``scales``
    maps a scale of the motion to its joints (N, 6)), or extrapolated from the two nearest below when none lies
    above (the larger scales did not reach their poses); None when neither can be."""
    below = sorted(s for s in scales if s <= scale)
    above = min((s for s in scales if s >= scale), default=None)
    if not below:
        return None
    if above is None:
        if len(below) < 2:
            return None
        s0, s1 = below[-2], below[-1]
        return scales[s1] + (scales[s1] - scales[s0]) * (scale - s1) / (s1 - s0)
    if above == below[-1]:
        return scales[above]
    f = (scale - below[-1]) / (above - below[-1])
    return scales[below[-1]] + f * (scales[above] - scales[below[-1]])
