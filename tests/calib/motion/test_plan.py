"""MotionPlan: checked once when built, every malformed field named."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from calib.motion import MotionPlan, MotionPlanError


def _poses(n: int) -> np.ndarray:
    t = np.arange(n) / 500.0
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(np.outer(np.sin(t), [0.1, 0.2, 0.0])).as_matrix()
    out[:, :3, 3] = [0.4, 0.1, 0.3] + 0.01 * np.sin(t)[:, None]
    return out


def test_a_plan_gets_a_content_id_and_interpolates() -> None:
    n = 501
    plan = MotionPlan(np.arange(n) / 500.0, _poses(n), stops=((0.2, 0.4),))
    assert len(plan.plan_id) == 16 and plan.duration_s == pytest.approx(1.0)
    again = MotionPlan(np.arange(n) / 500.0, _poses(n), stops=((0.2, 0.4),), plan_id=plan.plan_id)
    assert again.plan_id == plan.plan_id
    np.testing.assert_allclose(plan.pose_at(plan.t_s[10]), plan.base_T_flanges[10], atol=1e-12)
    assert plan.still_mask().sum() == 101


def test_the_interpolator_is_built_once_and_not_pickled() -> None:
    n = 501
    plan = MotionPlan(np.arange(n) / 500.0, _poses(n))
    t = np.linspace(-0.1, 1.1, 97)
    slerp = Slerp(plan.t_s, Rotation.from_matrix(plan.base_T_flanges[:, :3, :3]))
    first = plan.pose_at(t)  # as built at every call before it was kept
    np.testing.assert_array_equal(first[:, :3, :3], slerp(np.clip(t, 0.0, 1.0)).as_matrix())
    assert plan.__dict__.get("_slerp_cache") is not None
    np.testing.assert_array_equal(plan.pose_at(t), first)
    copy = pickle.loads(pickle.dumps(plan))
    assert "_slerp_cache" not in copy.__dict__ and copy.plan_id == plan.plan_id
    np.testing.assert_array_equal(copy.pose_at(t), first)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"t_s": np.arange(11) / 500.0 + 0.1}, "t_s"),
        ({"t_s": np.r_[0.0, np.cumsum(np.full(10, 0.003))]}, "t_s"),
        ({"base_T_flanges": np.zeros((11, 4, 4))}, "base_T_flanges"),
        ({"base_T_flanges": _poses(10)}, "base_T_flanges"),
        ({"q_rad": np.zeros((11, 6))}, "robot_model"),
        ({"q_rad": np.zeros((11, 5)), "robot_model": "UR5e"}, "q_rad"),
        ({"kind": "wiggle"}, "kind"),
        ({"stops": ((0.01, 0.5),)}, "stops"),
        ({"stops": ((0.01, 0.015), (0.012, 0.018))}, "stops"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"plan_id": "0123456789abcdef"}, "plan_id"),
    ],
)
def test_each_malformed_field_is_named(change: dict, field: str) -> None:
    args = {"t_s": np.arange(11) / 500.0, "base_T_flanges": _poses(11)} | change
    with pytest.raises(MotionPlanError, match=f"field '{field}'"):
        MotionPlan(**args)
