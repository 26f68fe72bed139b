"""The real ur_rtde client and the URRTDEDriver against the fake UR controller (RTDE v2 on loopback).

Each test draws its own loopback address (``drivers.sim.free_loopback_address``: the fake controller's default), so
it never meets a real RTDE server on 127.0.0.1:30004 nor another test run's controller.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.simulation import World
from drivers import registry
from drivers.base import Driver, Sample
from drivers.errors import DriverConnectionError, DriverError, DriverTimeoutError
from drivers.sim import free_loopback_address
from drivers.sim.ur_controller import RTDE_PORT, Disconnect, FakeURController, Stall
from drivers.sim.world import poses_at, ur_pose_from_poses
from drivers.ur_rtde import URRTDEDriver
from station.sim.twins import base_T_flange_at
from station.sim.ur import start_fake_ur
from tests.processes import child_dies_with_killed_parent

rtde_receive = pytest.importorskip("rtde_receive")

RATE_HZ = 500.0


@pytest.fixture
def world() -> World:
    return World.random(np.random.default_rng(20260101))


@contextmanager
def real_client(host: str, *args: object) -> Iterator[Any]:
    client = rtde_receive.RTDEReceiveInterface(host, *args)
    try:
        yield client
    finally:
        client.disconnect()
        del client  # the C++ destructor frees the socket and joins the receive thread


def expected_poses(world: World, controller: FakeURController, timestamps_s: list[float]) -> np.ndarray:
    t_ns = [controller.host_ns_of(ts) for ts in timestamps_s]
    return ur_pose_from_poses(poses_at(base_T_flange_at(world), t_ns))


def read_until(driver: Driver, stop_ts_s: float, timeout_s: float, wall_s: float) -> tuple[list[Sample], int]:
    """Samples until one has controller time >= ``stop_ts_s``; also the number of read timeouts seen."""
    samples: list[Sample] = []
    timeouts = 0
    wall_end = time.monotonic() + wall_s
    while time.monotonic() < wall_end:
        try:
            sample = driver.read(timeout_s)
        except DriverTimeoutError:
            timeouts += 1
            continue
        samples.append(sample)
        if sample.payload.extra["controller_timestamp_s"] >= stop_ts_s:
            break
    return samples, timeouts


def controller_times(samples: list[Sample]) -> np.ndarray:
    return np.array([s.payload.extra["controller_timestamp_s"] for s in samples])


def test_real_client_reads_the_simulated_trajectory(world: World) -> None:
    origin_s = 86_400.25  # the controller has been up for a day
    with start_fake_ur(world, None, RATE_HZ, latency_s=0.004, timestamp_origin_s=origin_s) as controller:
        readings: list[tuple[float, list[float]]] = []
        with real_client(controller.address, RATE_HZ, ["timestamp", "actual_TCP_pose", "actual_q"]) as client:
            deadline = time.monotonic() + 20.0
            while len(readings) < 25 and time.monotonic() < deadline:
                ts, pose, ts_after = client.getTimestamp(), client.getActualTCPPose(), client.getTimestamp()
                if ts == ts_after and (not readings or ts != readings[-1][0]):
                    readings.append((ts, pose))
                time.sleep(0.007)
            assert client.getActualQ() == [0.0] * 6
        # The full default recipe (about 60 variables, status words, registers) parses with the right types.
        with real_client(controller.address) as client:
            assert client.getRobotMode() == 7
            assert client.getSafetyStatusBits() == 1
            assert client.getJointMode() == [253] * 6
            assert len(client.getActualTCPPose()) == 6
            assert client.getTimestamp() > origin_s
    assert len(readings) == 25
    timestamps = [ts for ts, _ in readings]
    steps = (np.array(timestamps) - origin_s) * RATE_HZ
    np.testing.assert_allclose(steps, np.rint(steps), atol=1e-6)
    assert np.all(np.diff(np.rint(steps)) >= 1)
    np.testing.assert_allclose(np.array([p for _, p in readings]), expected_poses(world, controller, timestamps),
                               rtol=0, atol=1e-12)  # fmt: skip


@pytest.mark.realtime
def test_driver_streams_at_500_hz_end_to_end(world: World) -> None:
    latency_s = 0.004
    with start_fake_ur(world, None, RATE_HZ, latency_s=latency_s) as controller:
        with URRTDEDriver(host=controller.address, frequency=RATE_HZ, frame_id="ur_base", client="ur_rtde") as driver:
            samples, timeouts = read_until(driver, stop_ts_s=2.0, timeout_s=1.0, wall_s=10.0)
            info = driver.describe()
    stats = driver.stats
    ts = controller_times(samples)
    assert timeouts == 0 and stats.timeouts == 0 and stats.reconnects == 0
    assert stats.samples == len(samples) > 0.5 * RATE_HZ * 2.0
    # ur_rtde keeps only the newest package, so a descheduled client thread loses some on a loaded host: how
    # many is load, not behaviour. Behaviour: every loss is counted, and emitted + dropped is the nominal rate.
    seq = np.array([s.seq for s in samples])
    assert np.all(np.diff(seq) >= 1)
    assert int(np.sum(np.diff(seq) - 1)) == stats.dropped
    assert int(np.count_nonzero(np.diff(seq) > 1)) == stats.gaps
    assert stats.rate_hz * (1 + stats.dropped / (stats.samples - 1)) == pytest.approx(RATE_HZ, rel=1e-6)
    np.testing.assert_array_equal(seq - seq[0], np.rint((ts - ts[0]) * RATE_HZ).astype(np.int64))
    assert [s.device_ns for s in samples] == [round(t * 1e9) for t in ts]
    truth = expected_poses(world, controller, list(ts))
    position = np.array([s.payload.position_m for s in samples])
    quat = np.array([s.payload.quat_xyzw for s in samples])
    np.testing.assert_allclose(position, truth[:, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(quat, Rotation.from_rotvec(truth[:, 3:]).as_quat(canonical=True), rtol=0, atol=1e-12)
    assert {s.payload.frame_id for s in samples} == {"ur_base"}
    # stamp_ns: controller time on the host clock = when the packet was sent, i.e. truth time + latency.
    sent_ns = np.array([controller.host_ns_of(t) for t in ts]) + round(latency_s * 1e9)
    assert np.median(np.abs(np.array([s.stamp_ns for s in samples]) - sent_ns)) < 5e6
    assert info["frequency_hz"] == RATE_HZ and "clock_offset_ns" in info
    # every gap is attributed once: to this poller being late, or to packets that never reached the client
    assert info["gaps_poller_late"] + info["gaps_upstream"] == stats.gaps
    assert info["poll_gap_max_ms"] > 0


def test_driver_at_125_hz_from_an_e_series_controller_survives_a_reconnect(world: World) -> None:
    # ur_rtde's reconnect() asks for the controller's full 500 Hz again; the driver keeps emitting at 125 Hz.
    faults = [Disconnect(at_s=0.3)]
    with (
        start_fake_ur(world, None, RATE_HZ, faults=faults) as controller,
        URRTDEDriver(host=controller.address, frequency=125.0, client="ur_rtde") as driver,
    ):
        samples, _ = read_until(driver, stop_ts_s=0.29, timeout_s=1.0, wall_s=5.0)
        while driver.stats.reconnects == 0 or controller_times(samples)[-1] < 0.3:
            samples.append(driver.read(2.0))
        samples += [driver.read(1.0) for _ in range(60)]
    assert driver.stats.reconnects == 1
    ts = controller_times(samples)
    assert ts[0] < 0.3 < ts[-1]
    steps = np.diff(ts) * 125.0  # in requested periods
    assert np.all(steps > 0.99)  # never faster than requested
    early = ts[1:] < 0.3  # every 4th tick of the 500 Hz controller: whole periods
    np.testing.assert_allclose(steps[early], np.rint(steps[early]), atol=1e-6)
    late = ts[:-1] > 0.3  # after the reconnect's gap, the client streams at 500 Hz
    assert np.count_nonzero(late) > 40
    # Thinned back to 125 Hz: whole ticks of the 500 Hz controller, about one requested period apart (a busy
    # host loses a packet now and then, which makes a step of 1.25 periods; the thinning must not halve the rate).
    np.testing.assert_allclose(steps[late] * 4, np.rint(steps[late] * 4), atol=1e-6)
    assert np.median(steps[late]) < 1.5
    seq = np.array([s.seq for s in samples])
    assert seq[0] == 0 and np.all(np.diff(seq) >= 1)
    assert int(np.sum(np.diff(seq) - 1)) == driver.stats.dropped


def test_stall_times_out_the_read_then_counts_one_gap(world: World) -> None:
    # 0.6 s without data: the read (0.25 s timeout) times out, the client stays connected (its own timeout is
    # 2.5 s), and when data resumes the 300 packages never sent are one gap.
    stall = Stall(at_s=1.0, duration_s=0.6)
    with (
        start_fake_ur(world, None, RATE_HZ, faults=[stall]) as controller,
        URRTDEDriver(host=controller.address, client="ur_rtde") as driver,
    ):
        samples, timeouts = read_until(driver, stop_ts_s=1.8, timeout_s=0.25, wall_s=8.0)
    ts = controller_times(samples)
    assert timeouts >= 1 and driver.stats.timeouts == timeouts
    assert driver.stats.reconnects == 0
    assert ts[-1] >= 1.8
    assert not np.any((ts >= 1.0 - 1e-9) & (ts < 1.6 - 1e-9))
    i = int(np.searchsorted(ts, 1.0))
    missed = round((ts[i] - ts[i - 1]) * RATE_HZ) - 1
    assert missed >= 300
    assert driver.stats.gaps >= 1 and driver.stats.dropped >= missed
    info = driver.describe()
    assert info["gaps_poller_late"] + info["gaps_upstream"] == driver.stats.gaps


def test_disconnect_reconnects_once_then_fails_when_the_controller_is_gone(world: World) -> None:
    fault = Disconnect(at_s=0.8)
    controller = start_fake_ur(world, None, RATE_HZ, faults=[fault])
    try:
        driver = URRTDEDriver(host=controller.address, reconnect_attempts=2, reconnect_interval_s=0.1, client="ur_rtde")
        with driver:
            before, _ = read_until(driver, stop_ts_s=0.75, timeout_s=1.0, wall_s=5.0)
            after: list[Sample] = []
            deadline = time.monotonic() + 8.0
            while (driver.stats.reconnects == 0 or len(after) < 100) and time.monotonic() < deadline:
                after.append(driver.read(1.0))
            assert driver.stats.reconnects == 1
            assert controller_times(after)[-1] > 0.8
            controller.stop()
            with pytest.raises(
                DriverConnectionError, match=rf"{re.escape(controller.address)}:30004 and 2 reconnects failed"
            ):
                read_until(driver, stop_ts_s=np.inf, timeout_s=1.0, wall_s=3.0)
    finally:
        controller.stop()
    assert controller.stats["disconnects"] == 1
    assert len(before) > 0 and driver.stats.gaps >= 1  # the packages missed while reconnecting


def test_connection_refused_names_the_host() -> None:
    host = free_loopback_address(tcp_ports=[RTDE_PORT])  # nobody listens there
    driver = URRTDEDriver(host=host, connect_timeout_s=1.0)
    with pytest.raises(DriverConnectionError, match=rf"{re.escape(host)}:30004"):
        driver.open()
    assert not driver.is_open
    driver.close()


def test_registry_and_option_checks() -> None:
    driver = registry.create("ur_rtde", host="127.0.0.48", frequency=125)
    assert isinstance(driver, URRTDEDriver) and driver.frequency == 125.0
    with pytest.raises(DriverError, match="frequency must be in"):
        URRTDEDriver(frequency=1000)
    with pytest.raises(DriverError, match=r"rt_priority must be in 0\.\.99, got 120"):
        URRTDEDriver(rt_priority=120)
    with pytest.raises(DriverError, match="read\\(\\) on a driver that is not open"):
        driver.read(0.1)


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("10.0.0.1", r"serves loopback only \(127\.0\.0\.0/8\), got '10\.0\.0\.1'"),
        ("0.0.0.0", r"serves loopback only \(127\.0\.0\.0/8\), got '0\.0\.0\.0'"),
        ("::1", r"serves loopback only \(127\.0\.0\.0/8\), got '::1'"),
        ("localhost", r"address 'localhost' is not an IP address"),
    ],
)
def test_fake_controller_serves_loopback_only(address: str, message: str) -> None:
    with pytest.raises(DriverConnectionError, match=message):
        FakeURController(address)


_ORPHAN = """
import time
from drivers.sim.ur_controller import FakeURController

if __name__ == "__main__":
    controller = FakeURController().start()
    print(controller.pid, flush=True)
    time.sleep(60)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_fake_controller_dies_with_a_killed_parent() -> None:
    assert child_dies_with_killed_parent(_ORPHAN)


def _may_use_fifo() -> bool:
    try:
        os.sched_setscheduler(os.getpid(), os.sched_getscheduler(os.getpid()), os.sched_getparam(os.getpid()))
        return hasattr(os, "SCHED_FIFO") and os.geteuid() == 0
    except (OSError, AttributeError):
        return False


@pytest.mark.skipif(not _may_use_fifo(), reason="needs the privilege to set real-time priorities")
def test_rt_priority_raises_the_receive_threads_and_the_reader(world: World) -> None:
    result: dict[str, Any] = {}

    def reader() -> None:
        # A thread of its own: the real-time policy stays with the thread that reads, while the driver is open.
        result["reader_before"] = os.sched_getscheduler(0)
        with URRTDEDriver(host=host, frequency=RATE_HZ, rt_priority=7, client="ur_rtde") as driver:
            before = {int(t) for t in os.listdir("/proc/self/task")}
            driver.read(timeout_s=2.0)
            result["reader"] = os.sched_getscheduler(0)
            result["fifo_threads"] = [
                tid for tid in before if _scheduler_of(tid) == os.SCHED_FIFO and tid != threading.get_native_id()
            ]
        result["reader_after"] = os.sched_getscheduler(0)

    host = free_loopback_address(tcp_ports=[RTDE_PORT])
    with start_fake_ur(world, host, RATE_HZ):
        thread = threading.Thread(target=reader, name="rt-reader")
        thread.start()
        thread.join(30.0)
    assert result["reader"] == os.SCHED_FIFO
    assert result["fifo_threads"], "no ur_rtde receive thread was given SCHED_FIFO"
    # closed, the driver gives the thread back its own policy: a caller's thread left at SCHED_FIFO ran the rest
    # of a test suite, and every process it started, at real-time priority
    assert result["reader_after"] == result["reader_before"] != os.SCHED_FIFO
    assert os.sched_getscheduler(0) != os.SCHED_FIFO  # the test's own thread is untouched


def _scheduler_of(tid: int) -> int:
    try:
        return os.sched_getscheduler(tid)
    except OSError:
        return -1


def test_stream_client_gets_every_package_the_controller_sent(world: World) -> None:
    with start_fake_ur(world, None, RATE_HZ) as controller:
        with URRTDEDriver(host=controller.address, frequency=RATE_HZ) as driver:  # the default client
            first = driver.read(5.0)
            time.sleep(0.5)  # the reader is away: the kernel holds the packages meanwhile, nothing is lost
            samples, timeouts = read_until(driver, stop_ts_s=first.payload.extra["controller_timestamp_s"] + 2.0,
                                           timeout_s=1.0, wall_s=20.0)  # fmt: skip
            info = driver.describe()
    samples = [first, *samples]
    ts = controller_times(samples)
    seq = np.array([s.seq for s in samples])
    skipped = controller.stats["skipped_ticks"]
    assert timeouts == 0 and info["client"] == "stream"
    np.testing.assert_array_equal(seq - seq[0], np.rint((ts - ts[0]) * RATE_HZ).astype(np.int64))
    assert driver.stats.dropped <= skipped, (driver.stats.dropped, skipped)  # only what the controller skipped
    assert info["gaps_poller_late"] == 0
    host = np.array([s.host_ns for s in samples])
    assert np.all(np.diff(host) > 0)
    truth = expected_poses(world, controller, list(ts))
    np.testing.assert_allclose(np.array([s.payload.position_m for s in samples]), truth[:, :3], rtol=0, atol=1e-12)


def test_what_waited_before_reading_began_is_recorded_and_stamped_on_time(world: World) -> None:
    # The recorder opens the robot, then the other devices (a camera's renderer takes seconds), then reads: what
    # the controller sent meanwhile arrives in one burst, received late. Fed to the clock mapping in order, the
    # burst was stamped up to its length late (a 2.3 s burst put a station run's offset 38 ms off).
    with start_fake_ur(world, None, RATE_HZ) as controller:
        with URRTDEDriver(host=controller.address, frequency=RATE_HZ) as driver:
            time.sleep(1.0)  # the fault: the other devices open for a second before reading begins
            begin_ns = time.time_ns()
            first = driver.read(5.0)
            samples, _ = read_until(driver, stop_ts_s=controller_times([first])[0] + 1.5, timeout_s=1.0, wall_s=20.0)
    samples = [first, *samples]
    ts = controller_times(samples)
    true_ns = np.array([controller.host_ns_of(t) for t in ts])
    assert begin_ns - true_ns[0] > 0.9e9  # the second before reading began is there,
    np.testing.assert_array_equal(np.diff([s.seq for s in samples]), np.rint(np.diff(ts) * RATE_HZ))  # all of it
    late_ms = (np.array([s.stamp_ns for s in samples]) - true_ns) / 1e6
    assert np.all(np.abs(late_ms) < 20.0), (late_ms.min(), late_ms.max())  # and stamped when it was sent


def test_stream_client_reconnects_after_a_disconnect(world: World) -> None:
    with start_fake_ur(world, None, RATE_HZ, faults=[Disconnect(at_s=0.8)]) as controller:
        with URRTDEDriver(host=controller.address, client="stream", reconnect_interval_s=0.1) as driver:
            samples, _ = read_until(driver, stop_ts_s=1.5, timeout_s=1.0, wall_s=15.0)
    assert driver.stats.reconnects == 1 and controller_times(samples)[-1] >= 1.5


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP")
def test_a_late_controller_sends_what_it_owes_and_the_default_client_records_every_package(world: World) -> None:
    # A real controller is a hard real-time machine: when the simulated one is descheduled (here: stopped for
    # 0.15 s), it sends the ticks it owes at once, late, rather than skipping them; only a controller more than a
    # second behind (stopped for 1.3 s) skips, and counts what it skipped.
    with start_fake_ur(world, None, RATE_HZ) as controller, URRTDEDriver(host=controller.address) as driver:
        assert controller.pid is not None
        samples = [driver.read(5.0)]
        for pause_s in (0.15, 1.3):
            os.kill(controller.pid, signal.SIGSTOP)
            time.sleep(pause_s)  # the fault: the controller is not scheduled for this long
            os.kill(controller.pid, signal.SIGCONT)
            stop_ts = controller_times(samples)[-1] + pause_s + 0.2
            more, _ = read_until(driver, stop_ts_s=stop_ts, timeout_s=2.0, wall_s=20.0)
            samples += more
    stats = controller.stats
    assert stats["burst_ticks"] >= 0.1 * RATE_HZ and stats["skipped_ticks"] >= 1.2 * RATE_HZ, stats
    seq = np.array([s.seq for s in samples])
    ts = controller_times(samples)
    np.testing.assert_array_equal(seq - seq[0], np.rint((ts - ts[0]) * RATE_HZ).astype(np.int64))
    assert driver.stats.dropped == stats["skipped_ticks"] and driver.stats.gaps == 1  # the skip only
