"""Hypothesis strategies for rigid transforms."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calib import se3


@st.composite
def poses(draw: st.DrawFn, max_angle: float = np.pi * 0.999, max_trans: float = 2.0) -> np.ndarray:
    axis = np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3)))
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    angle = draw(st.floats(0.0, max_angle))
    trans = draw(st.lists(st.floats(-max_trans, max_trans), min_size=3, max_size=3))
    return se3.matrix_from_pos_rotvec(trans, axis / np.linalg.norm(axis) * angle)


def random_poses(rng: np.random.Generator, n: int, trans: float = 1.0) -> np.ndarray:
    return se3.matrix_from_pos_rotvec(rng.uniform(-trans, trans, (n, 3)), Rotation.random(n, rng=rng).as_rotvec())
