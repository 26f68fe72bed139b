"""drivers.clock: the device clock mapped onto the host clock from the lower envelope of the delays."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.clock import ClockMapper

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
