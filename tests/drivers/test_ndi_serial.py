"""The NDI-style protocol codec, and the ndi_serial driver against its twin (drivers.sim.ndi_tracker) on a pty."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from calib import se3
from calib.simulation import World
from common.units import NS_PER_S
from drivers import ndi_protocol as proto
from drivers import registry
from drivers.base import Sample
from drivers.errors import DriverConnectionError, DriverIOError, DriverTimeoutError
from drivers.ndi_serial import NDISerialDriver
from drivers.sim.ndi_tracker import NDITracker
from drivers.sim.twin_process import TwinProcess
from drivers.sim.world import PoseAt, pose_at_ns, position_quat_from_pose
from tests.processes import process_gone

QUAT_TOL = 2e-4  # 4 decimals per component, then renormalised
POS_TOL_M = 0.005e-3 + 1e-12  # half a step of 0.01 mm


def _world_pose_at(seed: int) -> PoseAt:
    """The target (as the tracked tool) seen from the camera: metres, well inside NDI's number range."""
    world = World.random(np.random.default_rng(seed))

    def pose_at(t_ns: np.ndarray) -> np.ndarray:
        return se3.inv(world.target_T_eye((np.asarray(t_ns, dtype=np.int64) - world.epoch_ns) / NS_PER_S))

    return pose_at


@contextmanager
def _link(
    seed: int = 0, rate_hz: float = 60.0, driver_options: dict[str, Any] | None = None, **tracker_options: Any
) -> Iterator[tuple[NDISerialDriver, NDITracker]]:
    with NDITracker(_world_pose_at(seed), rate_hz=rate_hz, **tracker_options) as tracker:
        options: dict[str, Any] = {"port": tracker.port, "rate_hz": rate_hz}
        options.update(driver_options or {})
        driver = NDISerialDriver(**options)
        with driver:
            yield driver, tracker


def _read_n(driver: NDISerialDriver, n: int) -> list[Sample]:
    """The next ``n`` samples, each within 1 s (a count, not a duration: a loaded machine reads as many)."""
    return [driver.read(timeout_s=1.0) for _ in range(n)]


def _read_for(driver: NDISerialDriver, duration_s: float) -> list[Sample]:
    end = time.monotonic() + duration_s
    samples = []
    while time.monotonic() < end:
        samples.append(driver.read(timeout_s=1.0))
    return samples


def _assert_pose_equal(sample: Sample, tracker: NDITracker, pose_at: PoseAt) -> None:
    t_true_ns = tracker.frame_time_ns(sample.payload.extra["frame"])
    position, quat = position_quat_from_pose(pose_at_ns(pose_at, t_true_ns))
    np.testing.assert_allclose(sample.payload.position_m, position, rtol=0, atol=POS_TOL_M)
    got = np.asarray(sample.payload.quat_xyzw)
    sign = 1.0 if got @ quat >= 0 else -1.0
    np.testing.assert_allclose(sign * got, quat, rtol=0, atol=QUAT_TOL)


# -- codec -----------------------------------------------------------------------------------------------
def test_crc16_known_values() -> None:
    assert proto.crc16(b"123456789") == 0xBB3D  # CRC-16/ARC check value
    assert proto.crc16(b"RESET") == 0xBE6F  # NDI's documented reset reply "RESETBE6F"
    assert proto.encode_reply("OKAY") == b"OKAYA896\r"
    assert proto.encode_command("INIT") == b"INIT:E3A5\r"


@given(st.binary(max_size=200), st.binary(max_size=200))
def test_crc16_is_incremental(a: bytes, b: bytes) -> None:
    assert proto.crc16(a + b) == proto.crc16(b, proto.crc16(a))


@given(st.binary(min_size=1, max_size=200), st.data())
def test_crc16_detects_every_single_bit_error(data: bytes, draw: st.DataObject) -> None:
    bit = draw.draw(st.integers(0, 8 * len(data) - 1))
    flipped = bytearray(data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert proto.crc16(bytes(flipped)) != proto.crc16(data)


@given(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=120))
def test_reply_framing_round_trip(text: str) -> None:
    frame = proto.encode_reply(text)
    assert frame.endswith(b"\r")
    assert proto.decode_reply(frame) == text
    with pytest.raises(proto.NDICRCError):
        proto.decode_reply(frame[:-5] + f"{(proto.crc16(text.encode()) ^ 0x0100):04X}".encode() + b"\r")


@pytest.mark.parametrize(
    ("width", "decimals"),
    [(proto.QUAT_WIDTH, proto.QUAT_DECIMALS), (proto.TRANS_WIDTH, proto.TRANS_DECIMALS)],
    ids=["quaternion", "translation"],
)
@given(data=st.data())
def test_fixed_point_round_trip(width: int, decimals: int, data: st.DataObject) -> None:
    limit = (10 ** (width - 1) - 1) / 10**decimals
    value = data.draw(st.floats(-limit, limit, allow_nan=False))
    text = proto.format_fixed(value, width, decimals)
    assert len(text) == width and text[0] in "+-"
    assert abs(proto.parse_fixed(text, decimals) - value) <= 0.5 / 10**decimals * (1 + 1e-9)
    # exactly representable values survive unchanged, and the text is canonical
    steps = data.draw(st.integers(-(10 ** (width - 1) - 1), 10 ** (width - 1) - 1))
    exact = steps / 10**decimals
    assert proto.parse_fixed(proto.format_fixed(exact, width, decimals), decimals) == exact
    assert proto.format_fixed(proto.parse_fixed(text, decimals), width, decimals) == text


@given(st.floats(1.0, 1e6))
def test_fixed_point_overflow_raises(excess: float) -> None:
    with pytest.raises(proto.NDIProtocolError, match="does not fit"):
        proto.format_fixed(9.99995 + excess, proto.QUAT_WIDTH, proto.QUAT_DECIMALS)


def test_fixed_point_examples_and_rejects() -> None:
    assert proto.format_fixed(0.5897, 6, 4) == "+05897"
    assert proto.format_fixed(-6.78, 7, 2) == "-000678"
    assert proto.format_fixed(-0.00001, 6, 4) == "+00000"  # rounds to zero: no negative zero
    assert proto.parse_fixed("-000678", 2) == -6.78
    for bad in ["05897", "+05a97", "+", "", "+0589 ", "+\u0665\u0665"]:
        with pytest.raises(proto.NDIProtocolError):
            proto.parse_fixed(bad, 4)
    with pytest.raises(proto.NDIProtocolError, match="non-finite"):
        proto.format_fixed(float("nan"), 6, 4)


def _tx_example() -> proto.TXReply:
    ok = proto.HandleRecord(0x0A, "ok", (1.0, 0.0, 0.0, 0.0), (123.45, -6.78, 1500.0), 0.012, 0x31, 0x1A2B)
    gone = proto.HandleRecord(0x0B, "missing", None, None, None, 0x31, 0x1A2B)
    off = proto.HandleRecord(0x0C, "disabled", None, None, None, 0x01, 0x1A2B)
    return proto.TXReply(handles=(ok, gone, off), system_status=0)


def test_tx_reply_layout_and_round_trip() -> None:
    reply = _tx_example()
    text = proto.encode_tx(reply)
    assert text.startswith("030A+10000+00000+00000+00000+012345-000678+150000+001200000003100001A2B\n")
    assert "0BMISSING0000003100001A2B\n" in text and "0CDISABLED0000000100001A2B\n" in text
    assert text.endswith("\n0000")
    assert proto.parse_tx(text) == reply
    assert proto.parse_tx(text).find(0x0B) == reply.handles[1]


@pytest.mark.parametrize(
    "mangle",
    [
        lambda t: t[:-1],
        lambda t: t.replace("\n", "", 1),
        lambda t: t.replace("+012345", "+0123x5"),
        lambda t: t.replace("00001A2B", "0x001A2B", 1),
        lambda t: "04" + t[2:],
        lambda t: t[:20],
    ],
    ids=["short_status", "no_lf", "bad_digit", "bad_hex", "count", "truncated"],
)
def test_malformed_tx_rejected(mangle: Callable[[str], str]) -> None:
    with pytest.raises(proto.NDIProtocolError):
        proto.parse_tx(mangle(proto.encode_tx(_tx_example())))


def test_command_framing() -> None:
    frame = proto.encode_command("TX", "0001")
    assert frame == b"TX:0001" + f"{proto.crc16(b'TX:0001'):04X}".encode() + b"\r"
    assert proto.decode_command(frame) == ("TX", "0001")
    assert proto.decode_command(proto.encode_command("TSTART", with_crc=False)) == ("TSTART", "")
    with pytest.raises(proto.NDICRCError):
        proto.decode_command(b"TX:00010000\r")
    assert proto.error_code("ERROR0C") == 0x0C and proto.error_code("OKAY") is None
    assert "current operating mode" in str(proto.NDIErrorReply(0x0C, "TX"))


# -- driver against the twin -----------------------------------------------------------------------------
@pytest.mark.parametrize("rate_hz", [20.0, 60.0])
def test_stream_matches_pose_at_and_rate(rate_hz: float) -> None:
    pose_at = _world_pose_at(seed=3)
    with _link(seed=3, rate_hz=rate_hz, latency_s=0.004, driver_options={"latency_s": 0.004}) as (driver, tracker):
        samples = _read_n(driver, round(1.2 * rate_hz))
        info = driver.describe()
        stats = driver.stats
        for sample in samples:
            _assert_pose_equal(sample, tracker, pose_at)
        true_ns = np.array([tracker.frame_time_ns(s.payload.extra["frame"]) for s in samples])
    n, dropped = len(samples), stats.dropped
    frames = [s.seq for s in samples]
    assert frames == sorted(set(frames))  # one sample per frame: repeated polls deduplicated
    assert frames[-1] - frames[0] + 1 == n + dropped  # every frame is either emitted or counted lost
    # the rate from the device clock is exact: every frame is one period
    assert stats.rate_hz * (n - 1 + dropped) / (n - 1) == pytest.approx(rate_hz, rel=1e-9)
    assert info["repeat_polls"] > 0 and info["missing"] == 0 and stats.malformed == 0
    errors_s = (np.array([s.stamp_ns for s in samples]) - true_ns) / 1e9
    assert np.median(np.abs(errors_s)) < 1.0 / rate_hz  # device clock mapped onto host, within a frame
    assert all(s.host_ns > t for s, t in zip(samples, true_ns, strict=True))
    assert all(s.payload.frame_id == "tracker" for s in samples)
    assert samples[0].payload.extra["rms_mm"] == pytest.approx(0.012)


def test_bad_crc_counted_and_recovered() -> None:
    with _link() as (driver, tracker):
        _read_for(driver, 0.2)
        tracker.corrupt_next(2)
        _read_n(driver, 11)  # the stream goes on
        assert tracker.stats.corrupted == 2
    assert driver.stats.malformed == 2


def test_bad_crc_during_setup_is_retried() -> None:
    with NDITracker(_world_pose_at(0)) as tracker:
        tracker.corrupt_reply(1)
        with NDISerialDriver(port=tracker.port) as driver:
            driver.read(timeout_s=1.0)
            assert driver.stats.malformed == 1
            assert tracker.stats.commands >= 2  # INIT was sent again


def test_consecutive_bad_crcs_raise_io_error() -> None:
    with _link(driver_options={"max_bad_replies": 3}) as (driver, tracker):
        driver.read(timeout_s=1.0)
        tracker.corrupt_next(10)
        with pytest.raises(DriverIOError, match="3 consecutive bad replies"):
            _read_for(driver, 1.0)
        assert driver.stats.malformed == 3


def test_missing_tool_skipped_and_counted() -> None:
    pose_at = _world_pose_at(0)
    with _link() as (driver, tracker):
        anchor = _read_for(driver, 0.2)[-1]
        missing_before, dropped_before = driver.missing, driver.stats.dropped
        hidden_from = time.time_ns()
        tracker.hide_tool(0.3)
        samples = _read_for(driver, 0.7)
        for sample in samples:
            _assert_pose_equal(sample, tracker, pose_at)
        shown_ns = [tracker.frame_time_ns(s.payload.extra["frame"]) for s in samples]
    in_hiding = [t for t in shown_ns if hidden_from <= t < hidden_from + 0.3e9 - 1e6]
    assert in_hiding == []
    missing = driver.missing - missing_before
    assert missing >= 3  # ~18 frames at 60 Hz, each counted once however often it was polled
    assert driver.missing <= tracker.stats.missing_replies
    # every frame after the anchor was emitted, seen missing, or counted lost: out of view is not lost
    dropped = driver.stats.dropped - dropped_before
    assert samples[-1].seq - anchor.seq == len(samples) + missing + dropped


def test_stall_times_out_then_recovers() -> None:
    with _link(driver_options={"reply_timeout_s": 0.1}) as (driver, tracker):
        driver.read(timeout_s=1.0)
        tracker.stall(0.5)
        with pytest.raises(DriverTimeoutError, match=r"0\.200 s"):
            driver.read(timeout_s=0.2)
        assert driver.stats.timeouts == 1
        after = driver.read(timeout_s=2.0)  # the device answers again
        assert driver.stats.gaps >= 1 and after.seq > 0
        assert tracker.stats.stalled_commands >= 1


def test_dead_device_times_out_and_closes() -> None:
    with _link(driver_options={"reply_timeout_s": 0.1}) as (driver, tracker):
        driver.read(timeout_s=1.0)
        tracker.stall()
        with pytest.raises(DriverTimeoutError):
            driver.read(timeout_s=0.3)
        started = time.monotonic()
        driver.close()
        assert time.monotonic() - started < 1.0  # TSTOP on close is best effort, not another long wait
        driver.close()


def test_frame_counter_restart_starts_over() -> None:
    pose_at = _world_pose_at(0)
    with _link(first_frame=100_000) as (driver, tracker):
        before = _read_n(driver, 18)
        tracker.restart_frame_counter()
        after = _read_n(driver, 24)
        for sample in after[5:]:
            _assert_pose_equal(sample, tracker, pose_at)
        true_ns = np.array([tracker.frame_time_ns(s.payload.extra["frame"]) for s in after[5:]])
    assert before[-1].seq > 100_000 > after[-1].seq
    assert driver.stats.reconnects == 1 and driver.stats.reordered == 0
    errors_s = (np.array([s.stamp_ns for s in after[5:]]) - true_ns) / 1e9
    assert np.median(np.abs(errors_s)) < 1.0 / 60.0  # the clock map started over too


def test_missing_port_raises_connection_error() -> None:
    path = "/dev/does-not-exist-ndi0"
    with pytest.raises(DriverConnectionError, match=path):
        NDISerialDriver(port=path).open()
    with pytest.raises(DriverConnectionError, match="'port'"):
        NDISerialDriver()


def test_silent_device_raises_connection_error() -> None:
    with NDITracker(_world_pose_at(0)) as tracker:
        tracker.stall()
        driver = NDISerialDriver(port=tracker.port, setup_timeout_s=0.15)
        with pytest.raises(DriverConnectionError, match="no reply to INIT from " + tracker.port):
            driver.open()
        assert not driver.is_open


def test_unknown_handle_raises_connection_error() -> None:
    with NDITracker(_world_pose_at(0), handle=0x0A) as tracker:
        with pytest.raises(DriverConnectionError, match="handle 0B not enabled"):
            NDISerialDriver(port=tracker.port, handle=0x0B).open()


def test_twin_protocol_errors() -> None:
    """The twin speaks the protocol on its own: a raw client sees the documented replies."""
    with NDITracker(_world_pose_at(0)) as tracker:
        with serial.Serial(tracker.port, 9600, timeout=1.0) as raw:

            def ask(frame: bytes) -> str:
                raw.write(frame)
                return proto.decode_reply(raw.read_until(b"\r"))

            assert ask(proto.encode_command("TX", "0001")) == "ERROR0C"  # not tracking yet
            assert ask(b"INIT:0000\r") == "ERROR04"  # bad command CRC
            assert ask(proto.encode_command("INIT")) == "OKAY"
            assert ask(proto.encode_command("FOO")) == "ERROR01"
            assert ask(proto.encode_command("PHSR", "02")) == "010A001"
            assert ask(proto.encode_command("PENA", "0AD")) == "ERROR14"  # not initialised
            assert ask(proto.encode_command("TSTART", with_crc=False)) == "OKAY"
            tx = proto.parse_tx(ask(proto.encode_command("TX", "0001")))
            assert tx.handles[0].status == "disabled"


def test_registry_creates_the_driver() -> None:
    with NDITracker(_world_pose_at(0), rate_hz=30.0) as tracker:
        driver = registry.create("ndi_serial", port=tracker.port, rate_hz=30.0, frame_id="polaris")
        assert isinstance(driver, NDISerialDriver)
        with driver:
            sample = driver.read(timeout_s=1.0)
            info = driver.describe()
    assert sample.payload.frame_id == "polaris"
    assert info["handle"] == "0A" and info["firmware"].startswith("NDI-STYLE")


def test_the_twin_in_its_own_process_serves_its_pseudo_terminal() -> None:
    options = {"world_args": {"position_m": (0.1, -0.2, 1.5)}, "rate_hz": 60.0}
    with TwinProcess("drivers.sim.twin_process:ndi_tracker", options, name="tracker twin") as twin:
        pid = twin.pid
        with NDISerialDriver(port=twin.reach, rate_hz=60.0) as driver:
            samples = _read_n(driver, 30)
    assert pid is not None and process_gone(pid)
    assert samples[-1].payload.position_m == pytest.approx((0.1, -0.2, 1.5), abs=1e-5)
    assert twin.stats["replies"] >= len(samples) and twin.stats["errors"] == 0


@pytest.mark.parametrize("rate_hz", [0.0, 0.5, 501.0, float("nan")])
def test_a_frame_rate_out_of_range_is_refused_before_it_is_used(rate_hz: float) -> None:
    with pytest.raises(ValueError, match=r"need rate_hz in \[1, 500\]"):
        NDISerialDriver(port="/dev/null", rate_hz=rate_hz)
