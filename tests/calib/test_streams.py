"""PoseStream validation at construction."""

from __future__ import annotations

import numpy as np
import pytest

from calib.errors import PoseDataError
from calib.streams import PoseStream


def _poses(n: int) -> np.ndarray:
    return np.repeat(np.eye(4)[None], n, axis=0)


def test_stream_is_immutable() -> None:
    s = PoseStream(np.arange(5) * 10, _poses(5))
    with pytest.raises(ValueError):
        s.poses[0, 0, 0] = 2.0
    with pytest.raises(ValueError):
        s.t_ns[0] = 3


@pytest.mark.parametrize(
    ("t", "poses", "message"),
    [
        (np.array([0, 10, 10, 20]), _poses(4), "increase strictly"),
        (np.arange(4), _poses(3), "expected poses of shape"),
        (np.arange(1), _poses(1), "at least 2"),
    ],
)
def test_invalid_streams(t: np.ndarray, poses: np.ndarray, message: str) -> None:
    with pytest.raises(PoseDataError, match=message):
        PoseStream(t, poses)


def test_nan_and_improper_rotation_refused() -> None:
    p = _poses(3)
    p[1, 0, 0] = np.nan
    with pytest.raises(PoseDataError, match="NaN"):
        PoseStream(np.arange(3), p)
    p = _poses(3)
    p[1, :3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(PoseDataError, match="proper rotation"):
        PoseStream(np.arange(3), p)


def test_rate_and_gaps() -> None:
    t = np.concatenate([np.arange(100), np.arange(150, 200)]) * 2_000_000
    s = PoseStream(t, _poses(len(t)))
    assert s.rate_hz == pytest.approx(500.0)
    assert list(s.gaps()) == [99]
