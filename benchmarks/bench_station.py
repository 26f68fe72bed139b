"""The whole station on simulated hardware: record, calibrate, score against the ground truth.

    python benchmarks/bench_station.py [--duration 60] [--runs 4] [--seed 0] [--config sim ...]
    python benchmarks/bench_station.py --config sim sim_kuka sim_ndi

Each run records ``--duration`` s from each ``--config``, a file or a bundled name (default ``sim``, i.e.
``station/configs/sim.toml``: 500 Hz UR robot through the fake controller, its RTDE stream read by the configured
client; ``sim_kuka``: 1 kHz FRI-like UDP; ``sim_ndi``: 60 Hz tracker on a pseudo-terminal; each with a 30 fps
1280x720 camera rendering a ChArUco board), with the camera's latency drawn uniformly in 0-200 ms: frames are
stamped on delivery, so the latency is all time offset. Then ``station calibrate``'s service runs on the file.
Prints per run: latency, true offset, the errors of offset and hand_T_eye, detection throughput and the end-to-end
time of the calibration; then the medians and maxima.

``link ms`` is how much later the recorded hand stamps are than the ground truth says, measured against the
simulated world: the least delay of the link (UDP datagram, TX poll over the pty, RTDE), which a driver cannot
see and the ground truth does not contain. The calibration finds the offset of the stamps as recorded, so its
offset error against the ground truth is about this; ``vs stamps`` is the error once it is taken out.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scipy.optimize import minimize_scalar  # noqa: E402

from calib import se3  # noqa: E402
from calib.errors import CalibrationError  # noqa: E402
from calib.simulation import World  # noqa: E402
from station.calibration.calibrate import calibrate_recording  # noqa: E402
from station.capture.headless import record_session  # noqa: E402
from station.config import load_config  # noqa: E402
from station.errors import StationError  # noqa: E402
from station.recording.clock import fitted_pose_stream  # noqa: E402
from station.recording.reader import open_recording  # noqa: E402
from station.recording.truth import recorded_truth  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", type=Path, nargs="+", default=[ROOT / "station" / "configs" / "sim.toml"])
    args = parser.parse_args()
    summaries = [_bench_config(path, args) for path in args.config]
    if len(summaries) > 1:
        print(f"\n{'station':<16} {'|off err| ms':>12} {'vs stamps':>9} {'rot deg':>8} {'trans mm':>8}   (medians)")
        for line in summaries:
            print(line)


def _bench_config(path: Path, args: argparse.Namespace) -> str:
    rng = np.random.default_rng(args.seed)
    print(f"== {path.name}: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; {args.duration:.0f} s "
          f"per run\n")  # fmt: skip
    header = (f"{'run':>3} {'latency ms':>10} {'true off ms':>11} {'off err ms':>10} {'rot err deg':>11} "
              f"{'trans err mm':>12} {'frames':>6} {'used':>5} {'detect fps':>10} {'calibrate s':>11} "
              f"{'robot %':>7} {'link ms':>7} {'vs stamps':>9}")  # fmt: skip
    print(header)
    print("-" * len(header))
    rows = []
    failures = 0
    for run in range(args.runs):
        latency = float(rng.uniform(0.0, 0.2))
        overrides = [f"sim.eye.latency_s={latency}", f"sim.eye.stamp_error_s={latency}", f"sim.seed={run + 1}"]
        config = load_config(path, overrides)
        with tempfile.TemporaryDirectory() as tmp:
            mcap = Path(tmp) / "run.mcap"
            rec = record_session(config, mcap, args.duration)
            if rec.error is not None:
                raise StationError(rec.error)
            started = time.perf_counter()
            try:
                result = calibrate_recording(mcap)
            except CalibrationError as exc:  # a failed run is a result too: count it, say why, go on
                hand = next(iter(rec.streams.values())).get("rate_pct_of_nominal", float("nan"))
                print(f"{run:>3} {latency * 1e3:>10.1f} FAILED ({hand:.1f} % of the hand samples): {exc}")
                failures += 1
                continue
            elapsed = time.perf_counter() - started
            link_ms = _hand_link_delay_s(mcap) * 1e3
        cal, truth, det = result.calibration, result.truth, result.detections
        if truth is None:
            raise SystemExit("the recording has no ground truth: use a [sim] configuration")
        off_err = (cal.time_offset_s - truth.time_offset_s) * 1e3
        rot = float(np.rad2deg(se3.rotation_error_rad(cal.hand_T_eye, truth.hand_T_eye)))
        trans = float(se3.translation_error(cal.hand_T_eye, truth.hand_T_eye) * 1e3)
        robot = next(iter(rec.streams.values())).get("rate_pct_of_nominal", float("nan"))
        rows.append((abs(off_err), rot, trans, det.frames_per_s, elapsed, abs(off_err - link_ms)))
        print(f"{run:>3} {latency * 1e3:>10.1f} {truth.time_offset_s * 1e3:>11.2f} {off_err:>+10.3f} {rot:>11.4f} "
              f"{trans:>12.3f} {det.frames_total:>6} {len(det):>5} {det.frames_per_s:>10.1f} {elapsed:>11.1f} "
              f"{robot:>7.1f} {link_ms:>7.3f} {off_err - link_ms:>+9.3f}")  # fmt: skip
    if not rows:
        return f"{path.name:<16} all {failures} runs failed"
    arr = np.array(rows)
    print(f"\nmedian: |offset error| {np.median(arr[:, 0]):.3f} ms, rotation {np.median(arr[:, 1]):.4f} deg, "
          f"translation {np.median(arr[:, 2]):.3f} mm, detection {np.median(arr[:, 3]):.0f} frames/s, "
          f"calibrate {np.median(arr[:, 4]):.1f} s")  # fmt: skip
    print(f"max:    |offset error| {arr[:, 0].max():.3f} ms, rotation {arr[:, 1].max():.4f} deg, "
          f"translation {arr[:, 2].max():.3f} mm   (targets: 0.5 ms, 0.1 deg, 1 mm)")  # fmt: skip
    print(f"|offset error| against the recorded hand stamps (link delay taken out): median "
          f"{np.median(arr[:, 5]):.3f} ms, max {arr[:, 5].max():.3f} ms\n")  # fmt: skip
    med = np.median(arr, axis=0)
    failed = f"   ({failures} of {args.runs} runs failed)" if failures else ""
    return f"{path.name:<16} {med[0]:>12.3f} {med[5]:>9.3f} {med[1]:>8.4f} {med[2]:>8.3f}{failed}"


def _hand_link_delay_s(path: Path) -> float:
    """How much later than ``e_h`` the recorded hand stamps are: the shift that best aligns them with the world."""
    rec = open_recording(path)
    truth = recorded_truth(rec)
    assert truth is not None and rec.hand_topic is not None
    world = World.from_params(truth.values["world"])
    hand = fitted_pose_stream(rec, rec.hand_topic)  # the stamps a calibration reads, as e_h is measured on them
    keep = slice(0, None, max(1, len(hand.t_ns) // 4000))
    t_s, poses = (hand.t_ns[keep] - world.epoch_ns) / 1e9, hand.poses[keep]

    def cost(shift_s: float) -> float:
        ref = world.base_T_hand(t_s - shift_s)
        return float(np.mean(se3.rotation_error_rad(ref, poses) ** 2))

    e_h = float(truth.values["hand_stamp_error_s"])
    found = minimize_scalar(cost, bounds=(e_h - 0.005, e_h + 0.01), method="bounded", options={"xatol": 1e-6})
    return float(found.x) - e_h


if __name__ == "__main__":
    main()
