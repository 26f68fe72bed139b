"""drivers.clock: the device clock mapped onto the host clock from the lower envelope of the delays."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.clock import MAX_DRIFT, ClockMapper, fit_device_clock

NS = 1_000_000_000


def _observations(
    rng: np.random.Generator, duration_s: float, rate_hz: float, offset_ns: int, drift: float
) -> tuple[np.ndarray, np.ndarray]:
    """Device times and host arrival times: ``host = device + offset + drift * device + delay``, delay >= 0.2 ms."""
    device_ns = (np.arange(int(duration_s * rate_hz)) * (NS / rate_hz)).astype(np.int64) + 5 * NS
    delay_ns = 200_000 + rng.exponential(300_000, device_ns.size).astype(np.int64)
    host_ns = device_ns + offset_ns + (drift * (device_ns - device_ns[0])).astype(np.int64) + delay_ns
    return device_ns, host_ns


@pytest.mark.parametrize("drift", [0.0, 80e-6])
def test_offset_and_drift_from_the_lower_envelope(drift: float) -> None:
    device_ns, host_ns = _observations(np.random.default_rng(1), 20.0, 200.0, 1_700_000_000 * NS, drift)
    mapper = ClockMapper(bucket_s=0.5, window_s=30.0)
    stamps = np.array([mapper.update(int(d), int(h)) for d, h in zip(device_ns, host_ns, strict=True)])
    true_host_ns = device_ns + 1_700_000_000 * NS + drift * (device_ns - device_ns[0])
    assert mapper.drift == pytest.approx(drift, abs=2e-6)
    errors_ms = (stamps - true_host_ns)[len(stamps) // 4 :] / 1e6
    assert np.all(np.abs(errors_ms - 0.2) < 0.1)  # the stamps carry the minimum delay only


def test_a_late_start_cannot_bias_the_map() -> None:
    # The first second arrives in a burst read seconds late (a reader that started after the other devices
    # opened), and every packet of one later bucket is 12 ms late (the reader busy): neither may move the map.
    device_ns, host_ns = _observations(np.random.default_rng(2), 20.0, 1000.0, 3600 * NS, 0.0)
    host_ns = host_ns.copy()
    host_ns[:1000] = host_ns[1000] + 5 * NS
    host_ns[3000:3500] += 12_000_000
    mapper = ClockMapper(bucket_s=0.5, window_s=30.0)
    stamps = np.array([mapper.update(int(d), int(h)) for d, h in zip(device_ns, host_ns, strict=True)])
    assert abs(mapper.drift) < 2e-6
    assert mapper.offset_ns == pytest.approx(3600 * NS + 200_000, abs=100_000)
    errors_ms = (stamps - device_ns - 3600 * NS)[5000:] / 1e6
    assert np.all(np.abs(errors_ms - 0.2) < 0.1)


def test_few_buckets_give_the_least_delay_and_no_drift() -> None:
    mapper = ClockMapper(bucket_s=0.5, window_s=30.0)
    assert mapper.update(1 * NS, 3 * NS + 7) == 3 * NS + 7
    mapper.update(1 * NS + 1_000_000, 3 * NS + 1_000_005)
    assert mapper.offset_ns == 2 * NS + 5 and mapper.drift == 0.0


# -- the whole-recording fit (drivers.clock.fit_device_clock) ------------------------------------------------------


def _online_stamps(device_ns: np.ndarray, host_ns: np.ndarray) -> np.ndarray:
    mapper = ClockMapper(bucket_s=0.5, window_s=30.0)
    return np.array([mapper.update(int(d), int(h)) for d, h in zip(device_ns, host_ns, strict=True)])


def test_a_loaded_start_fools_the_online_map_but_not_the_whole_recording_fit() -> None:
    # A 2.5 s recording at 250 Hz whose first second was read late by a loaded host: the reader drained a
    # backlog, 3 ms late at first and on time after a second. The online map's first buckets then slope down
    # steeply (a spurious drift of ~-2000 ppm) and, extrapolated, stamp samples before they were measured.
    offset = 3600 * NS
    device_ns, host_ns = _observations(np.random.default_rng(3), 2.5, 250.0, offset, 0.0)
    host_ns = host_ns.copy()
    late = device_ns < device_ns[0] + NS
    host_ns[late] += np.linspace(3_000_000, 0, int(np.count_nonzero(late))).astype(np.int64)
    online_ms = (_online_stamps(device_ns, host_ns) - device_ns - offset) / 1e6
    assert online_ms.min() < 0.0  # before the device measured: the fault of the flaky station test
    fit = fit_device_clock(device_ns, host_ns)
    errors_ms = (fit.stamp_ns - device_ns - offset) / 1e6
    assert len(fit.segments) == 1 and abs(fit.segments[0].drift) < 20e-6
    assert np.all(np.abs(errors_ms - 0.2) < 0.03)  # the least delay, everywhere, from the first sample on


@pytest.mark.parametrize("drift", [80e-6, -80e-6])
def test_a_real_drift_is_fitted_over_the_whole_span(drift: float) -> None:
    # 80 ppm is 2.4 ms over 30 s: the fit follows it from the first sample (no warm-up) to the last.
    offset = 1_700_000_000 * NS
    device_ns, host_ns = _observations(np.random.default_rng(4), 30.0, 500.0, offset, drift)
    fit = fit_device_clock(device_ns, host_ns, min_delay_ns=150_000)
    true_ns = device_ns + offset + drift * (device_ns - device_ns[0])
    (seg,) = fit.segments
    assert seg.drift == pytest.approx(drift, abs=0.5e-6)
    errors_ms = (fit.stamp_ns - true_ns) / 1e6
    assert np.all(np.abs(errors_ms - (0.2 - 0.15)) < 0.02)  # the least delay, less the known minimum delay
    assert seg.delay_median_ns == pytest.approx(300_000 * np.log(2), rel=0.1)  # exponential delays' median


def test_late_samples_do_not_move_the_fit() -> None:
    # The first and the last sample 50 ms late (a connect, a last read), one in the middle 2 s late: the hull's
    # ends rest on them, the line over the middle of the recording does not.
    offset = 3600 * NS
    device_ns, host_ns = _observations(np.random.default_rng(5), 20.0, 200.0, offset, 0.0)
    clean = fit_device_clock(device_ns, host_ns)
    host_ns = host_ns.copy()
    host_ns[[0, -1]] += 50_000_000
    host_ns[2000] += 2 * NS
    fit = fit_device_clock(device_ns, host_ns)
    assert len(fit.segments) == 1
    np.testing.assert_array_equal(fit.stamp_ns, clean.stamp_ns)
    assert fit.segments[0].delay_max_ns > 2 * NS


def test_a_reset_device_clock_is_fitted_per_session() -> None:
    # The device restarted 10 s in: its clock starts again from 0 (a controller restart) and later jumps 40 s
    # ahead (a clock set by hand), each session with its own offset; a late stretch of 0.3 s is no new session.
    rng = np.random.default_rng(6)
    dev_a, host_a = _observations(rng, 10.0, 500.0, 3600 * NS, 0.0)
    dev_b, host_b = _observations(rng, 10.0, 500.0, 0, 0.0)
    dev_b = dev_b - dev_b[0]
    host_b = host_b - host_b[0] + host_a[-1] + NS
    dev_c, host_c = _observations(rng, 10.0, 500.0, 0, 0.0)
    dev_c = dev_c - dev_c[0] + dev_b[-1] + 40 * NS
    host_c = host_c - host_c[0] + host_b[-1] + 2_000_000
    host_b[1000:1150] += 300_000_000
    device_ns, host_ns = np.concatenate([dev_a, dev_b, dev_c]), np.concatenate([host_a, host_b, host_c])
    fit = fit_device_clock(device_ns, host_ns)
    assert [(s.start, s.stop) for s in fit.segments] == [(0, 5000), (5000, 10000), (10000, 15000)]
    for seg in fit.segments:
        rel = device_ns[seg.start : seg.stop]
        lower = np.sort(host_ns[seg.start : seg.stop] - rel)[0]
        assert seg.offset_ns == pytest.approx(lower, abs=100_000) and abs(seg.drift) < 2e-6


def test_the_whole_recording_fit_of_few_samples() -> None:
    one = fit_device_clock(np.array([5 * NS]), np.array([7 * NS + 3]), min_delay_ns=1)
    assert one.stamp_ns.tolist() == [7 * NS + 2] and one.segments[0].drift == 0.0
    empty = fit_device_clock(np.zeros(0, np.int64), np.zeros(0, np.int64))
    assert empty.segments == () and empty.stamp_ns.shape == (0,)
    with pytest.raises(ValueError, match=r"\(N,\) arrays"):
        fit_device_clock(np.zeros(3, np.int64), np.zeros(2, np.int64))


def test_a_drift_beyond_any_clock_is_the_delays_moving_and_is_held() -> None:
    # 2.5 s on a host whose load eased: the least delay fell by 2 ms over the recording (-800 ppm of apparent
    # drift, more than a crystal's). The drift is held at the limit, which the session's record says.
    offset = 3600 * NS
    device_ns, host_ns = _observations(np.random.default_rng(7), 2.5, 250.0, offset, 0.0)
    host_ns = host_ns + np.linspace(2_000_000, 0, len(host_ns)).astype(np.int64)
    (seg,) = fit_device_clock(device_ns, host_ns).segments
    assert seg.drift == -MAX_DRIFT and seg.to_dict()["drift_at_limit"]
    # a real drift within the limit is fitted as it is
    device_ns, host_ns = _observations(np.random.default_rng(8), 2.5, 250.0, offset, 150e-6)
    (seg,) = fit_device_clock(device_ns, host_ns).segments
    assert seg.drift == pytest.approx(150e-6, abs=10e-6) and not seg.to_dict()["drift_at_limit"]


def test_a_clock_step_near_the_end_is_a_session_of_its_own() -> None:
    # The device clock set 1 s ahead 0.2 s before the end of a 10 s recording: its last samples' least delay is
    # 1 s below the rest's. Fitted as one session, the line below both put the other 9.8 s 1 s early.
    offset = 3600 * NS
    device_ns, host_ns = _observations(np.random.default_rng(9), 10.0, 250.0, offset, 0.0)
    device_ns = device_ns.copy()
    device_ns[-50:] += NS
    fit = fit_device_clock(device_ns, host_ns)
    assert [(s.start, s.stop) for s in fit.segments] == [(0, 2450), (2450, 2500)]
    errors_ms = (fit.stamp_ns[:2450] - device_ns[:2450] - offset) / 1e6
    assert np.all(np.abs(errors_ms - 0.2) < 0.03)
    # the same step 0.2 s after the start cannot be told from a late start: those samples alone take it
    device_ns, host_ns = _observations(np.random.default_rng(9), 10.0, 250.0, offset, 0.0)
    device_ns = device_ns.copy()
    device_ns[50:] += NS
    fit = fit_device_clock(device_ns, host_ns)
    errors_ms = (fit.stamp_ns[50:] - device_ns[50:] + NS - offset) / 1e6
    assert len(fit.segments) == 1 and np.all(np.abs(errors_ms - 0.2) < 0.03)
