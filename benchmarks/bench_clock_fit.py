"""Clock-mapping benchmark: the driver's online mapping (``drivers.clock.ClockMapper``) against the whole-recording
fit the calibration uses (``drivers.clock.fit_device_clock``), on synthetic (device, host) pairs and on recordings.

Synthetic scenarios, each over ``--seeds`` seeds (delays: 0.2 ms least plus an exponential of 0.3 ms mean):

- ``quiet``: 30 s at 500 Hz, no drift;
- ``drift 80 ppm``: the same with the device clock 80 ppm fast;
- ``loaded start``: the flaky station test's shape, 2.5 s at 250 Hz whose first second was read late by a busy
  host (a backlog drained, 3 ms late at first);
- ``moving floor``: 30 s at 1 kHz whose least delay moves by +-30 us with the host's load (a 20 s period);
- ``late stretch``: 30 s at 500 Hz with 0.5 s of samples 12 ms late in the middle.

Printed per scenario and mapping: the stamp error (stamp minus the true instant minus the least delay) rms and max
over all samples and seeds, its earliest value (negative: stamped before the device measured), and the error's
wander about each seed's median (what a time offset cannot absorb).

With recordings (``--recording run.mcap``, simulated: their ground truth knows the hand clock), the same numbers of
the recorded (online) stamps and of the fit against the truth (``hand_true_minus_device_ns``).

    python benchmarks/bench_clock_fit.py --seeds 20 [--recording run.mcap ...]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drivers.clock import ClockMapper, fit_device_clock  # noqa: E402

NS = 1_000_000_000
LEAST_NS = 200_000

Scenario = Callable[[np.random.Generator], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _pairs(
    rng: np.random.Generator, duration_s: float, rate_hz: float, drift: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(device_ns, host_ns, true host instant of each sample) with the least delay LEAST_NS."""
    device = (np.arange(int(duration_s * rate_hz)) * (NS / rate_hz)).astype(np.int64) + 5 * NS
    true = device + 3600 * NS + (drift * (device - device[0])).astype(np.int64)
    host = true + LEAST_NS + rng.exponential(300_000, device.size).astype(np.int64)
    return device, host, true


def _loaded_start(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    device, host, true = _pairs(rng, 2.5, 250.0)
    late = device < device[0] + NS
    host[late] += np.linspace(3_000_000, 0, int(np.count_nonzero(late))).astype(np.int64)
    return device, host, true


def _moving_floor(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    device, host, true = _pairs(rng, 30.0, 1000.0)
    phase = rng.uniform(0, 2 * np.pi)
    host += (30_000 * (1 + np.sin(2 * np.pi * (device - device[0]) / (20 * NS) + phase))).astype(np.int64)
    return device, host, true


def _late_stretch(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    device, host, true = _pairs(rng, 30.0, 500.0)
    host[7000:7250] += 12_000_000
    return device, host, true


SCENARIOS: dict[str, Scenario] = {
    "quiet": lambda rng: _pairs(rng, 30.0, 500.0),
    "drift 80 ppm": lambda rng: _pairs(rng, 30.0, 500.0, 80e-6),
    "loaded start": _loaded_start,
    "moving floor": _moving_floor,
    "late stretch": _late_stretch,
}


def _online(device: np.ndarray, host: np.ndarray) -> np.ndarray:
    mapper = ClockMapper()
    return np.array([mapper.update(int(d), int(h)) for d, h in zip(device, host, strict=True)], dtype=np.int64)


def _row(name: str, mapping: str, errors_us: list[np.ndarray]) -> str:
    allv = np.concatenate(errors_us)
    wander = np.concatenate([e - np.median(e) for e in errors_us])
    return (f"{name:<16} {mapping:<9} {np.sqrt(np.mean(allv**2)):>9.1f} {np.max(np.abs(allv)):>9.1f} "
            f"{allv.min():>10.1f} {np.sqrt(np.mean(wander**2)):>10.1f} {np.max(np.abs(wander)):>10.1f}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--recording", type=Path, action="append", default=[], help="a simulated recording")
    args = parser.parse_args()
    print(f"{'scenario':<16} {'mapping':<9} {'rms us':>9} {'max us':>9} {'earliest':>10} {'wander rms':>10} "
          f"{'wander max':>10}")  # fmt: skip
    for name, make in SCENARIOS.items():
        online, fitted = [], []
        for seed in range(args.seeds):
            device, host, true = make(np.random.default_rng(seed))
            online.append((_online(device, host) - true - LEAST_NS) / 1e3)
            fitted.append((fit_device_clock(device, host).stamp_ns - true - LEAST_NS) / 1e3)
        print(_row(name, "online", online))
        print(_row(name, "fitted", fitted))
    for path in args.recording:
        from station.recording.clock import fit_recorded_clock
        from station.recording.reader import open_recording
        from station.recording.topics import META_GROUND_TRUTH

        rec = open_recording(path)
        truth = rec.metadata_json(META_GROUND_TRUTH)
        clock = fit_recorded_clock(rec, rec.hand_topic or "")
        if clock is None or "hand_true_minus_device_ns" not in truth:
            print(f"{path}: no hand clock or no clock truth")
            continue
        true = clock.device_ns + int(truth["hand_true_minus_device_ns"]) + round(truth["hand_stamp_error_s"] * NS)
        label = path.name[:16]
        print(_row(label, "recorded", [(clock.recorded_ns - true) / 1e3]))
        print(_row(label, "fitted", [(clock.fitted_ns - true) / 1e3]))
        print(f"{'':<16} (recordings: the error includes the link's least delay; drift "
              f"{', '.join(f'{s.drift * 1e6:+.2f} ppm' for s in clock.fit.segments)})")  # fmt: skip


if __name__ == "__main__":
    main()
