"""Resampling (CHESS step 2) and the time offset by masked GCC (step 3), against simulated ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from calib.errors import InsufficientMotionError, TimeOffsetError
from calib.screw import ScrewSignal, screw_invariants
from calib.simulation import World, perturb_poses, simulate_streams
from calib.streams import PoseStream
from calib.sync import (
    GRID_PER_SLOW_RATE,
    MIN_GRID_COVERAGE,
    bridge_gaps,
    default_grid_rate_hz,
    estimate_time_offset,
    masked_ncc,
    resample_signal,
    resample_to_grid,
    screw_scale,
)

NOISE = (np.deg2rad(0.2), 0.0005)


def sine_signal(rate_hz: float, duration_s: float, rng: np.random.Generator, jitter_s: float = 0.0) -> ScrewSignal:
    t = 0.3 + np.arange(0.0, duration_s, 1.0 / rate_hz) + jitter_s * rng.uniform(-1, 1, round(duration_s * rate_hz))
    return ScrewSignal(
        t_s=t,
        theta_rate=1.0 + 0.5 * np.sin(2 * np.pi * 0.7 * t),
        d_rate=0.02 * np.cos(2 * np.pi * 0.4 * t),
        span_s=np.full(len(t), 1.0 / rate_hz),
        valid=np.ones(len(t), dtype=bool),
        rate_hz=rate_hz,
        step=1,
        origin_ns=0,
        name="sine",
    )


def test_resample_signal_reproduces_a_band_limited_signal_on_the_grid() -> None:
    rng = np.random.default_rng(0)
    sig = sine_signal(30.0, 20.0, rng, jitter_s=0.5e-3)
    grid = resample_signal(sig, 500.0, d_scale=10.0, translation="d")
    assert (grid.up, grid.down) == (50, 3)
    t = np.arange(grid.n0, grid.n0 + len(grid.values)) / 500.0
    assert t[0] >= sig.t_s[0] and grid.n0 == np.ceil(sig.t_s[0] * 500.0 - 1e-9)
    ok = grid.valid
    assert 0.9 * len(ok) < np.count_nonzero(ok) < len(ok)  # the FIR half-length at both ends is invalid
    assert not ok[0] and not ok[-1]
    np.testing.assert_allclose(grid.values.real[ok], 1.0 + 0.5 * np.sin(2 * np.pi * 0.7 * t[ok]), atol=2e-3)
    np.testing.assert_allclose(grid.values.imag[ok], 0.2 * np.cos(2 * np.pi * 0.4 * t[ok]), atol=2e-3)


def test_resample_marks_gaps_invalid_and_keeps_the_rest() -> None:
    rng = np.random.default_rng(1)
    full = sine_signal(30.0, 20.0, rng)
    keep = ~((full.t_s > 8.0) & (full.t_s < 8.7))
    sig = ScrewSignal(
        full.t_s[keep], full.theta_rate[keep], full.d_rate[keep], full.span_s[keep], full.valid[keep], 30.0, 1, 0
    )
    grid = resample_signal(sig, 300.0, d_scale=1.0)
    t = np.arange(grid.n0, grid.n0 + len(grid.values)) / 300.0
    assert not grid.valid[(t > 8.0) & (t < 8.7)].any()
    far = (np.abs(t - 8.35) > 1.0) & (t > 1.0) & (t < 19.0)
    assert grid.valid[far].all()


def test_resample_to_grid_aligns_both_signals_on_one_origin() -> None:
    rng = np.random.default_rng(2)
    a, b = sine_signal(500.0, 10.0, rng), sine_signal(30.0, 6.0, rng)
    pair = resample_to_grid(a, b, 500.0)
    assert len(pair.hand) == len(pair.eye) == len(pair.t_s)
    assert pair.t0_s == pytest.approx(np.ceil(0.3 * 500 - 1e-9) / 500)
    expected = 1.0 + 0.5 * np.sin(2 * np.pi * 0.7 * pair.t_s)
    np.testing.assert_allclose(pair.hand.real[pair.hand_valid], expected[pair.hand_valid], atol=1e-9)
    np.testing.assert_allclose(pair.eye.real[pair.eye_valid], expected[pair.eye_valid], atol=3e-3)
    assert pair.d_scale > 0 and pair.translation == "klein"
    other_origin = ScrewSignal(b.t_s, b.theta_rate, b.d_rate, b.span_s, b.valid, 30.0, 1, origin_ns=5)
    with pytest.raises(ValueError, match="origins"):
        resample_to_grid(a, other_origin, 500.0)


def test_screw_scale_weights_by_noise_and_handles_constant_d() -> None:
    rng = np.random.default_rng(3)
    clean = sine_signal(100.0, 10.0, rng)
    spread = screw_scale(clean, clean, method="spread", translation="d")
    # robust spreads of 1 + 0.5 sin and 0.02 cos are in the ratio of their amplitudes
    assert spread == pytest.approx(0.5 / 0.02, rel=0.05)
    noisy = ScrewSignal(
        clean.t_s,
        clean.theta_rate + 0.01 * rng.standard_normal(len(clean)),
        clean.d_rate + 0.004 * rng.standard_normal(len(clean)),
        clean.span_s,
        clean.valid,
        100.0,
        1,
        0,
    )
    assert screw_scale(noisy, noisy, translation="d") == pytest.approx(0.01 / 0.004, rel=0.1)
    flat = ScrewSignal(clean.t_s, clean.theta_rate, np.zeros(len(clean)), clean.span_s, clean.valid, 100.0, 1, 0)
    assert screw_scale(flat, flat, translation="d") == 0.0


N_NCC = 40


def ncc_by_definition(
    a: np.ndarray, va: np.ndarray, b: np.ndarray, vb: np.ndarray, lag: int, min_overlap: int
) -> tuple[int, float]:
    """(overlap, rho) of lag ``lag`` straight from the formula in :func:`masked_ncc`'s docstring (NaN: too short)."""
    n = len(a)
    idx = np.arange(max(0, -lag), min(n, n - lag))
    m = va[idx + lag] & vb[idx]
    x, y = a[idx + lag][m], b[idx][m]
    if len(x) < min_overlap:
        return len(x), float("nan")
    x, y = x - x.mean(), y - y.mean()
    return len(x), float(np.real(np.sum(x * np.conj(y))) / np.sqrt(np.sum(np.abs(x) ** 2) * np.sum(np.abs(y) ** 2)))


@st.composite
def masked_signals(draw: st.DrawFn, n: int, offset: complex, min_valid: int) -> tuple[np.ndarray, np.ndarray]:
    """A complex signal (n,) with a validity mask (n,) of at least ``min_valid`` valid samples.

    The drawn part (within +-2, real and imaginary) rides on ``offset + exp(i k)``: a signal that shrinks to no
    drawn part still varies over any 2 samples, so the normalisation of the correlation never divides by zero."""
    k = np.arange(n)
    parts = draw(hnp.arrays(np.float64, (2, n), elements=st.floats(-2.0, 2.0)))
    valid = draw(hnp.arrays(np.bool_, n).filter(lambda m: np.count_nonzero(m) >= min_valid))
    return offset + np.exp(1j * k) + parts[0] + 1j * parts[1], valid


@settings(max_examples=30, deadline=None)
@given(
    a=masked_signals(N_NCC, 3.0, 5),
    b=masked_signals(N_NCC, -1.0, 5),
    max_lag=st.integers(1, 12),
    min_overlap=st.integers(2, 30),
)
def test_masked_ncc_equals_its_definition(
    a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], max_lag: int, min_overlap: int
) -> None:
    """Every lag's overlap and correlation as the formula says, NaN exactly where the overlap is too short."""
    lags, rho, overlap = masked_ncc(a[0], a[1], b[0], b[1], max_lag, min_overlap=min_overlap)
    np.testing.assert_array_equal(lags, np.arange(-max_lag, max_lag + 1))
    expected = [ncc_by_definition(a[0], a[1], b[0], b[1], int(lag), min_overlap) for lag in lags]
    np.testing.assert_array_equal(overlap, [cnt for cnt, _ in expected])
    np.testing.assert_allclose(rho, [r for _, r in expected], rtol=0, atol=1e-9)  # NaN where NaN is expected


def test_masked_ncc_searches_no_further_than_the_signals_overlap() -> None:
    # a search range of 1e9 samples must not allocate them: beyond n samples no lag overlaps (--max-offset 1e6)
    rng = np.random.default_rng(4)
    n = 50
    a, b = rng.normal(size=n) + 0j, rng.normal(size=n) + 0j
    valid = np.ones(n, dtype=bool)
    lags, rho, _ = masked_ncc(a, valid, b, valid, 10**9, min_overlap=5)
    near, rho_near, _ = masked_ncc(a, valid, b, valid, n, min_overlap=5)
    np.testing.assert_array_equal(lags, near)
    np.testing.assert_array_equal(rho, rho_near)


def simulate(seed: int, offset_s: float, **kw: object) -> tuple[PoseStream, PoseStream, float]:
    rng = np.random.default_rng(seed)
    params: dict[str, object] = {"hand_rate_hz": 200.0, "eye_rate_hz": 30.0, "duration_s": 30.0}
    params.update(kw)
    hand, eye, truth = simulate_streams(World.random(rng), rng, time_offset_s=offset_s, **params)  # type: ignore[arg-type]
    return hand, eye, truth.time_offset_s


@pytest.mark.parametrize("offset_s", [0.3137, -0.4521])
def test_offset_sign_convention_both_ways(offset_s: float) -> None:
    hand, eye, truth = simulate(10, offset_s, eye_noise=NOISE, eye_jitter_s=0.5e-3)
    est = estimate_time_offset(hand, eye, max_offset_s=1.0)
    assert est.offset_s == pytest.approx(truth, abs=3e-3)
    assert abs(est.offset_s - truth) < 5 * est.sigma_s
    assert est.peak > 0.9 and est.ambiguity < 0.9 and est.curvature_per_s2 < 0
    assert est.lags_s.shape == est.correlation.shape and est.grid_rate_hz == pytest.approx(hand.rate_hz)
    # The same streams with the eye stamps moved 0.1 s later: the offset grows by 0.1 s.
    later = estimate_time_offset(hand, eye.shifted(-100_000_000), max_offset_s=1.0)
    assert later.offset_s - est.offset_s == pytest.approx(0.1, abs=1e-3)


@pytest.mark.parametrize(
    ("hand_rate", "eye_rate", "offset_s"),
    [(100.0, 30.0, 0.0137), (100.0, 30.0, -0.2562), (20.0, 60.0, 0.0031), (30.0, 30.0, 0.4444),
     (500.0, 30.0, 0.0137), (700.0, 30.0, -0.3131)],  # the last two on a grid divided down to 125 and 140 Hz
)  # fmt: skip
def test_sub_sample_accuracy_without_noise(hand_rate: float, eye_rate: float, offset_s: float) -> None:
    hand, eye, truth = simulate(4, offset_s, hand_rate_hz=hand_rate, eye_rate_hz=eye_rate, eye_noise=(0.0, 0.0))
    est = estimate_time_offset(hand, eye, max_offset_s=1.0)
    period = 1.0 / est.grid_rate_hz
    assert abs(truth * est.grid_rate_hz - round(truth * est.grid_rate_hz)) > 0.1  # not on the grid
    assert abs(est.offset_s - truth) < 0.01 * period  # bias of the parabolic peak + resampling
    assert est.offset_s == pytest.approx(truth, abs=1e-4)


@pytest.mark.parametrize(
    ("hand_rate", "eye_rate", "grid_rate"),
    [(500.0, 30.0, 125.0), (700.0, 30.0, 140.0), (1000.0, 30.0, 125.0), (2000.0, 30.0, 125.0), (200.0, 30.0, 200.0),
     (100.0, 30.0, 100.0), (20.0, 60.0, 60.0), (30.0, 30.0, 30.0), (30.0, 500.0, 125.0)],
)  # fmt: skip
def test_the_grid_is_the_faster_rate_divided_down_to_a_few_times_the_slower(
    hand_rate: float, eye_rate: float, grid_rate: float
) -> None:
    def stream(rate_hz: float) -> PoseStream:
        return PoseStream(np.arange(round(rate_hz)) * round(1e9 / rate_hz), np.tile(np.eye(4), (round(rate_hz), 1, 1)))

    fs = default_grid_rate_hz(stream(hand_rate), stream(eye_rate))
    assert fs == pytest.approx(grid_rate, rel=1e-6)
    assert fs >= GRID_PER_SLOW_RATE * min(hand_rate, eye_rate) or fs == pytest.approx(max(hand_rate, eye_rate))


def test_a_slower_stream_of_a_frame_every_few_seconds_still_gets_a_grid_the_faster_one_fits() -> None:
    # a camera starved of CPU (11 frames in 20 s, 0.73 Hz) beside a 500 Hz robot: the grid divided down to ~4x
    # the eye's rate was 3.5 Hz, 1/141 of the robot's, which the resampling (up/down with a denominator of at
    # most 32) could not express: a ValueError out of `station demo`
    hand, eye, truth = simulate(
        6, 0.02, hand_rate_hz=500.0, eye_rate_hz=0.75, eye_noise=NOISE, duration_s=60.0, eye_span_s=(2.0, 58.0)
    )
    fs = default_grid_rate_hz(hand, eye)
    assert fs == pytest.approx(500.0 / 32)
    est = estimate_time_offset(hand, eye, max_offset_s=0.5)
    assert est.grid_rate_hz == pytest.approx(fs)
    assert est.offset_s == pytest.approx(truth, abs=0.05)  # 42 frames: 6.7 ms off


def test_a_grid_too_coarse_for_a_stream_is_refused_as_the_data_s_fault() -> None:
    hand, eye, _ = simulate(6, 0.02, hand_rate_hz=500.0, eye_rate_hz=30.0, eye_noise=NOISE)
    with pytest.raises(TimeOffsetError, match=r"below 1/32 of the 500\.0 Hz stream"):
        estimate_time_offset(hand, eye, grid_rate_hz=3.5, max_offset_s=0.5)


def test_eye_faster_gaps_and_different_start_stop() -> None:
    hand, eye, truth = simulate(
        5, -0.6, hand_rate_hz=20.0, eye_rate_hz=60.0, eye_noise=NOISE, eye_jitter_s=0.5e-3, eye_span_s=(4.0, 26.0)
    )
    t = eye.t_s(int(eye.t_ns[0]))
    holes = ((t > 5.0) & (t < 5.7)) | ((t > 12.0) & (t < 12.7))
    eye = eye.select(~holes)
    est = estimate_time_offset(hand, eye, max_offset_s=1.5)
    assert est.offset_s == pytest.approx(truth, abs=5e-3)
    pair = est.resampled
    t_grid = pair.t_s
    hole_s = float(eye.t_s(pair.origin_ns)[np.argmax(np.diff(eye.t_ns) > 5e7)])  # last frame before hole 1
    # gaps (eye clock) are masked on the eye signal and nowhere on the hand signal
    assert not pair.eye_valid[(t_grid > hole_s + 0.05) & (t_grid < hole_s + 0.65)].any()
    assert pair.eye_valid[(t_grid > hole_s + 2.0) & (t_grid < hole_s + 5.0)].all()
    assert pair.hand_valid[(t_grid > 2.0) & (t_grid < 28.0)].all()


def dropped_in_bursts(stream: PoseStream, keep: float, seed: int) -> PoseStream:
    """The stream with frames dropped as a starved camera drops them: runs of frames kept and lost alike."""
    rng = np.random.default_rng(seed)
    kept = np.repeat(rng.random(len(stream) // 3 + 1) < keep, 3)[: len(stream)]
    return stream.select(kept)


def test_a_stream_with_gaps_throughout_is_bridged_for_the_correlation() -> None:
    # A camera starved of CPU delivered a third of its frames in bursts: every gap invalidated the resampling
    # filter's support around it, 0.03 s of 26 s stayed valid, and those few samples correlated at 1.00 with the
    # hand 307 ms from the offset (a recording of the simulated UR station under load).
    hand, eye, truth = simulate(7, -0.008, hand_rate_hz=500.0, eye_noise=NOISE)
    eye = dropped_in_bursts(eye, keep=0.4, seed=3)
    assert len(eye.gaps(2.5)) > 50
    est = estimate_time_offset(hand, eye, max_offset_s=1.0)
    assert est.bridged == ("eye",)
    assert est.offset_s == pytest.approx(truth, abs=0.02)  # within the refinement's basin (50 ms at least)
    # what the correlation had without the bridge: too little of the eye signal valid
    unbridged = resample_to_grid(est.hand_signal, screw_invariants(eye, est.resampled.origin_ns, est.span_s),
                                 est.grid_rate_hz)  # fmt: skip
    assert np.count_nonzero(unbridged.eye_valid) < MIN_GRID_COVERAGE * eye.duration_s * est.grid_rate_hz
    # a stream with a few holes is not bridged (test_eye_faster_gaps_and_different_start_stop: its masks)
    clean = estimate_time_offset(hand, simulate(7, -0.008, hand_rate_hz=500.0, eye_noise=NOISE)[1], max_offset_s=1.0)
    assert clean.bridged == ()


def test_bridging_interpolates_across_gaps_up_to_its_limit_only() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.5, 0.6, 2.6, 2.7])  # a 0.3 s gap, then a 2 s one
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, 0, 3] = t  # moving along x at 1 m/s
    stream = PoseStream.from_seconds(t, poses)
    bridged = bridge_gaps(stream, max_gap_s=1.0)
    t_b = bridged.t_s(int(stream.t_ns[0]))
    np.testing.assert_allclose(np.diff(t_b[t_b < 0.65]), 0.1, atol=1e-9)  # the 0.3 s gap filled at the rate
    assert not np.any((t_b > 0.65) & (t_b < 2.55))  # the 2 s one kept
    np.testing.assert_allclose(bridged.positions[:, 0], t_b, atol=1e-9)
    assert bridged.notes[-1] == "gaps up to 1 s bridged by interpolation"


def test_search_range_is_respected() -> None:
    hand, eye, _ = simulate(6, 0.8, eye_noise=NOISE)
    with pytest.raises(TimeOffsetError, match="edge of the searched lags"):
        estimate_time_offset(hand, eye, max_offset_s=0.5)
    est = estimate_time_offset(hand, eye, max_offset_s=0.9)
    assert np.abs(est.lags_s).max() <= 0.9 + 1e-12
    assert est.offset_s == pytest.approx(0.8, abs=5e-3)


def test_refuses_pure_noise() -> None:
    hand, eye, _ = simulate(7, 0.0)
    rng = np.random.default_rng(8)
    still = perturb_poses(np.repeat(eye.poses[:1], len(eye), axis=0), NOISE[0], NOISE[1], rng)
    noise = PoseStream(eye.t_ns, still, "still-camera")
    with pytest.raises(TimeOffsetError, match=r"correlation peak 0\.\d\d below 0\.3"):
        estimate_time_offset(hand, noise, max_offset_s=2.0)


def test_refuses_no_motion() -> None:
    hand, eye, _ = simulate(9, 0.0)
    frozen = PoseStream(eye.t_ns, np.repeat(eye.poses[:1], len(eye), axis=0), "frozen")
    with pytest.raises(InsufficientMotionError, match=r"angular speed std 0\.0000 rad/s"):
        estimate_time_offset(hand, frozen)


def test_refuses_periodic_motion_over_several_periods() -> None:
    # Every frequency 0.5 Hz and no wobble: the world repeats every 2 s.
    world = World(frequencies_hz=(0.5, 0.5, 0.5, 0.5, 0.5), wobble_m=0.0)
    rng = np.random.default_rng(11)
    hand, eye, _ = simulate_streams(
        world, rng, hand_rate_hz=200.0, eye_rate_hz=30.0, duration_s=30.0, time_offset_s=0.1
    )
    with pytest.raises(TimeOffsetError, match=r"second peak at [+-]\d\.\d{3} s is (0\.9\d|1\.00) of the main peak"):
        estimate_time_offset(hand, eye, max_offset_s=5.0)
    # Within less than one period the same motion is unambiguous.
    est = estimate_time_offset(hand, eye, max_offset_s=0.6)
    assert est.offset_s == pytest.approx(0.1, abs=3e-3)


def test_rejects_bad_arguments() -> None:
    hand, eye, _ = simulate(12, 0.0)
    with pytest.raises(ValueError, match="max_offset_s"):
        estimate_time_offset(hand, eye, max_offset_s=-1.0)
    with pytest.raises(ValueError, match="min_overlap_fraction"):
        estimate_time_offset(hand, eye, min_overlap_fraction=0.0)
