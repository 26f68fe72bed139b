"""The polyphase resampler is scipy's ``resample_poly(..., padtype="line")`` without importing scipy.signal."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import firwin, resample_poly

from calib.polyphase import HALF_ZEROS, lowpass_fir, resample_poly_line


@settings(max_examples=60, deadline=None)
@given(up=st.integers(1, 64), down=st.integers(1, 64), n=st.integers(2, 400), seed=st.integers(0, 2**31))
def test_same_as_scipy(up: int, down: int, n: int, seed: int) -> None:
    x = np.random.default_rng(seed).normal(size=(2, n)).cumsum(axis=1)
    expected = resample_poly(x, up, down, axis=1, padtype="line")
    got = resample_poly_line(x, up, down)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * max(1.0, float(np.abs(expected).max())))


@pytest.mark.parametrize(("up", "down"), [(50, 3), (3, 50), (7, 5), (1, 32)])
def test_filter_is_scipys(up: int, down: int) -> None:
    m = max(up, down)
    expected = firwin(2 * HALF_ZEROS * m + 1, 1.0 / m, window=("kaiser", 5.0)) * up
    np.testing.assert_allclose(lowpass_fir(up, down), expected, rtol=1e-12, atol=1e-15)


def test_unit_ratio_and_bad_factors() -> None:
    x = np.arange(5.0)
    np.testing.assert_array_equal(resample_poly_line(x, 4, 4), x)
    with pytest.raises(ValueError, match="at least 1"):
        resample_poly_line(x, 0, 3)


def test_the_time_offset_does_not_import_scipy_signal() -> None:
    code = "import sys, calib.sync, calib.refine, calib.pipeline; sys.exit('scipy.signal' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
