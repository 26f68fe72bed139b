"""The UR arm's joints along a planned motion, solved all samples at once from a seed where one is known.

:func:`common.ur_kinematics.inverse_along` follows the branch of the start joints sample by sample (a Python loop
over a thinned trajectory, then every sample refined at once). The planner solves the same motion many times:
scaled by the bisection over the limits (the start pose, scale 0, has the start joints everywhere; a scale
between two solved ones is seeded by interpolating their joints) and resampled for the plan (seeded by the check
grid's joints, interpolated in time). From such a seed all samples are solved in one vectorised Gauss-Newton; the
result is kept only when it stays on the branch (no joint jumps between neighbouring samples), else the
continuation decides.
"""

from __future__ import annotations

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
        try:
            q = urk.inverse(model, base_T_flanges, seed)
        except urk.UnreachablePoseError:
            pass
        else:
            jumps = np.abs(np.diff(np.concatenate([np.asarray(q_start)[None], q]), axis=0))
            if float(np.max(jumps)) < MAX_JOINT_STEP_RAD and float(np.max(np.abs(q - seed))) < MAX_FROM_SEED_RAD:
                return q
    return urk.inverse_along(model, base_T_flanges, q_start)


def seed_between(scales: dict[float, FloatArray], scale: float) -> FloatArray | None:
    """Joints at ``scale`` interpolated linearly between the nearest solved scales below and above it (``scales``
    maps a scale of the motion to its joints (N, 6)); None when no solved scale lies above."""
    below = max((s for s in scales if s <= scale), default=None)
    above = min((s for s in scales if s >= scale), default=None)
    if below is None or above is None:
        return None
    if above == below:
        return scales[below]
    f = (scale - below) / (above - below)
    return scales[below] + f * (scales[above] - scales[below])
