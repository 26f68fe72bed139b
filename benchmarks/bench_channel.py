"""Channel benchmark: how a device process hands its samples to the consumer (the recorder or the UI).

A producer process polls like the ur_rtde driver (a 0.5 ms sleep loop) and emits a robot-sized pose sample
every 2 ms (500 Hz) for ``--duration`` seconds; the consumer (this process) receives them while a busy thread
holds its GIL like a redrawing UI. Compared:

- ``batched-pipe``: what :mod:`station.capture.acquisition` does: the poller appends to a bounded outbox, a
  sender thread pickles what accumulated every 5 ms as one batch and writes it to a pipe;
- ``queue``: a ``multiprocessing.Queue(maxsize)``, ``put_nowait`` per sample (its feeder thread pickles and
  writes each sample);
- ``pipe``: ``Connection.send`` per sample from the polling loop itself (blocks the poller when the pipe is full).

Printed per option: samples received of those sent, latency (receive minus sample time) median / p99 / max, the
poller's longest loop interval and its p99.9 (what a late poll costs: a 500 Hz driver loses a packet when it is
later than ~2 ms), the CPU of producer and consumer.

    python benchmarks/bench_channel.py --duration 10
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import pickle
import queue
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

PERIOD_S = 0.002
POLL_S = 0.0005


def _sample(k: int) -> Any:
    from drivers.base import PosePayload, Sample

    extra = {"rotvec": (0.1, 0.2, 0.3), "controller_timestamp_s": k * PERIOD_S, "actual_q": (0.1,) * 6}
    return Sample(time.time_ns(), time.time_ns(), k * 2_000_000, k, "pose",
                  PosePayload("base", (0.4, 0.1, 0.3), (0.0, 0.0, 0.0, 1.0), extra))  # fmt: skip


class _BatchedPipe:
    """The acquisition's channel: a bounded outbox the poller appends to, a sender thread pickling batches."""

    def __init__(self, channel: Any) -> None:
        self.channel = channel
        self.outbox: deque[Any] = deque()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._send, daemon=True)
        self.thread.start()

    def _send(self) -> None:
        while not self.done.wait(0.005) or self.outbox:
            batch = [self.outbox.popleft() for _ in range(len(self.outbox))]
            if batch:
                self.channel.send_bytes(pickle.dumps(batch, pickle.HIGHEST_PROTOCOL))

    def put(self, s: Any) -> bool:
        if len(self.outbox) >= 5000:
            return False
        self.outbox.append(s)
        return True

    def finish(self) -> None:
        self.done.set()
        self.thread.join()
        self.channel.send_bytes(pickle.dumps(None))


class _QueuePut:
    """A ``multiprocessing.Queue``: ``put_nowait`` per sample."""

    def __init__(self, channel: Any) -> None:
        self.channel = channel

    def put(self, s: Any) -> bool:
        try:
            self.channel.put_nowait(s)
        except queue.Full:
            return False
        return True

    def finish(self) -> None:
        self.channel.put(None)
        self.channel.close()
        self.channel.join_thread()


class _PlainPipe:
    """A pipe write per sample from the poll loop (blocks when the consumer lags and the pipe is full)."""

    def __init__(self, channel: Any) -> None:
        self.channel = channel

    def put(self, s: Any) -> bool:
        self.channel.send(s)
        return True

    def finish(self) -> None:
        self.channel.send(None)


_CHANNELS = {"batched-pipe": _BatchedPipe, "queue": _QueuePut}


def _producer(option: str, channel: Any, duration_s: float, report: Any) -> None:
    gaps: list[float] = []
    out = _CHANNELS.get(option, _PlainPipe)(channel)
    dropped = 0
    t0 = last = time.monotonic()
    k = 0
    while True:
        now = time.monotonic()
        gaps.append(now - last)
        last = now
        if now - t0 >= duration_s:
            break
        if now >= t0 + k * PERIOD_S:
            dropped += not out.put(_sample(k))
            k += 1
        time.sleep(POLL_S)
    out.finish()
    g = np.asarray(gaps[1:]) * 1e3
    report.send((k, dropped, float(g.max()), float(np.percentile(g, 99.9)), time.process_time()))


def _busy(stop: threading.Event) -> None:
    """A UI-like load on the consumer: bursts of Python work holding the GIL (about a 20 ms redraw every 50 ms)."""
    while not stop.is_set():
        t = time.monotonic() + 0.02
        while time.monotonic() < t:
            sum(i * i for i in range(200))
        stop.wait(0.03)


def run(option: str, duration_s: float) -> dict[str, Any]:
    ctx = multiprocessing.get_context("fork")
    report_r, report_w = ctx.Pipe(duplex=False)
    if option == "queue":
        channel: Any = ctx.Queue(maxsize=5000)
        receive = channel
    else:
        receive, channel = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_producer, args=(option, channel, duration_s, report_w))
    stop = threading.Event()
    busy = threading.Thread(target=_busy, args=(stop,), daemon=True)
    cpu0 = time.process_time()
    proc.start()
    busy.start()
    latencies: list[int] = []
    count = 0
    while True:
        if option == "batched-pipe":
            batch = pickle.loads(receive.recv_bytes())
            if batch is None:
                break
        else:
            item = receive.get() if option == "queue" else receive.recv()
            if item is None:
                break
            batch = [item]
        now = time.time_ns()
        count += len(batch)
        latencies.extend(now - s.host_ns for s in batch)
    stop.set()
    busy.join()
    sent, dropped, gap_max, gap_p999, producer_cpu = report_r.recv()
    proc.join()
    lat = np.asarray(latencies) / 1e6
    return {
        "option": option, "sent": sent, "received": count, "dropped": dropped,
        "lat_median": float(np.median(lat)), "lat_p99": float(np.percentile(lat, 99)), "lat_max": float(lat.max()),
        "gap_max": gap_max, "gap_p999": gap_p999, "producer_cpu": producer_cpu,
        "consumer_cpu": time.process_time() - cpu0,
    }  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per option (default 10)")
    ap.add_argument("--options", nargs="+", default=["batched-pipe", "queue", "pipe"])
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores; "
          f"{args.duration:g} s per option, 500 Hz pose samples, a GIL-holding thread in the consumer")  # fmt: skip
    print(f"{'option':<13} {'sent':>6} {'received':>8} {'dropped':>7} {'lat med':>8} {'lat p99':>8} {'lat max':>8} "
          f"{'poll max':>9} {'poll p99.9':>10} {'prod CPU':>9} {'cons CPU':>9}")  # fmt: skip
    for option in args.options:
        r = run(option, args.duration)
        d = args.duration
        print(f"{r['option']:<13} {r['sent']:>6} {r['received']:>8} {r['dropped']:>7} {r['lat_median']:>6.2f}ms "
              f"{r['lat_p99']:>6.2f}ms {r['lat_max']:>6.1f}ms {r['gap_max']:>7.2f}ms {r['gap_p999']:>8.2f}ms "
              f"{100 * r['producer_cpu'] / d:>8.1f}% {100 * r['consumer_cpu'] / d:>8.1f}%")  # fmt: skip
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
