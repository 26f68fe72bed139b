"""A recording read while it is written (station.recording.follow, the TUI's warm calibration process): the same
recording as read when finished, decoded as it grows, and the same calibration; anything doubtful read again."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calib.simulation import World
from station.calibration.ahead import Ahead
from station.calibration.calibrate import calibrate_recording
from station.errors import RecordingFormatError
from station.recording.detections import detections_part, read_detections
from station.recording.follow import RecordingFollower
from station.recording.reader import Recording, open_recording, pose_arrays_part, raw_clock_rows
from station.recording.topics import CAMERA_IMAGE, ROBOT_POSE
from station.sources.readers import McapSource
from tests.station.support.synthetic_recording import write_synthetic_recording
from tests.waiting import wait_until


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recording with every kind the follower decodes: poses, raw samples with device times, detections; of a
    rolling-shutter camera (its poses are solved again: station.calibration.ahead)."""
    path = tmp_path_factory.mktemp("follow") / "source.mcap"
    delays = np.random.default_rng(5).exponential(1e6, size=800).astype(np.int64)
    camera = {"shutter": "rolling", "line_delay_us": 20.0, "exposure_ms": 2.0, "timestamp_source": "start_of_exposure"}
    write_synthetic_recording(path, World.random(np.random.default_rng(31)), detected=1.0, hand_delays_ns=delays,
                              camera=camera)  # fmt: skip
    return path


def _grow(source: Path, target: Path, follower: RecordingFollower, pieces: int, upto: float = 1.0) -> None:
    """Write ``source`` to ``target`` as a recorder does, in ``pieces`` appends (of its first ``upto``), each but
    the file's end waited for: the follower has read and decoded all of it (at the end it waits no more)."""
    data = source.read_bytes()
    end = int(len(data) * upto)
    with open(target, "ab") as f:
        for k in range(pieces):
            f.write(data[k * end // pieces : (k + 1) * end // pieces])
            f.flush()
            if (k + 1) * end // pieces == len(data):
                break
            seen = follower.waits
            wait_until(lambda: follower.waits > seen, 30.0, "the follower to read what was written")  # noqa: B023


def _untimed(doc: Any) -> Any:
    """A result JSON without what the clock says (seconds taken, frames per second)."""
    if isinstance(doc, dict):
        return {k: _untimed(v) for k, v in doc.items() if k not in ("elapsed_s", "throughput_fps")}
    return [_untimed(v) for v in doc] if isinstance(doc, list) else doc


def _state(rec: Recording) -> dict[str, Any]:
    return {
        "library": rec.library, "metadata": rec.metadata, "recovery": rec.recovery, "topics": rec.topics,
        "chunks": rec._chunks, "kept": [(m.channel_id, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                                        for m in rec._kept],
    }  # fmt: skip


def _followed_and_cold(written: Path, tmp_path: Path) -> tuple[Recording, Recording]:
    """``written`` followed while it is written in 6 pieces (the recording ``finish`` gives), and read after."""
    target = tmp_path / "rec.mcap"
    follower = RecordingFollower(target)
    _grow(written, target, follower, pieces=6)
    got = follower.finish()
    assert got is not None
    return got, open_recording(target)


def test_a_recording_read_while_written_is_the_recording_read_after(written: Path, tmp_path: Path) -> None:
    got, cold = _followed_and_cold(written, tmp_path)
    assert _state(got) == _state(cold)
    # decoded as it grew (in more than one part), the same as decoded at once
    assert len(got.decoded(ROBOT_POSE, pose_arrays_part) or []) > 1
    assert len(got.decoded("/robot/raw", raw_clock_rows) or []) > 1
    followed, read_after = McapSource(got.path, False, got), McapSource(got.path, False)
    for a, b in zip(followed.pose_arrays(ROBOT_POSE) or (), read_after.pose_arrays(ROBOT_POSE) or (), strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert np.array_equal(got.raw_clock_table("/robot/raw"), cold.raw_clock_table("/robot/raw"))
    ours, theirs = read_detections(got, CAMERA_IMAGE), read_detections(cold, CAMERA_IMAGE)
    assert ours is not None and theirs is not None and len(ours.detections) == len(theirs.detections) > 0
    for d, e in zip(ours.detections, theirs.detections, strict=True):
        assert (d.frame_stamp_ns, d.ok, d.reason, d.rms_px) == (e.frame_stamp_ns, e.ok, e.reason, e.rms_px)
        assert np.array_equal(d.image_points, e.image_points) and np.array_equal(d.corner_ids, e.corner_ids)
    assert got.decoded("/camera/detections", detections_part)


def test_the_calibration_of_a_recording_read_while_written_is_the_calibration_after(
    written: Path, tmp_path: Path
) -> None:
    target = tmp_path / "rec.mcap"
    ahead = Ahead(step_frames=20)  # as the TUI's warm process: the rolling-shutter poses solved as frames come
    follower = RecordingFollower(target, on_idle=ahead.step)
    _grow(written, target, follower, pieces=80)  # the detections (at the file's end here) in several pieces
    scanned = follower.finish()
    assert scanned is not None and not ahead.failed
    solved = len(ahead.rolling_shutter)
    assert solved > 0
    warm = calibrate_recording(target, processes=1, scanned=scanned, ahead=ahead)
    cold = calibrate_recording(target, processes=1)  # what `station calibrate` computes
    corrected = cold.camera["rolling_shutter"]["frames_corrected"]
    assert corrected > 0  # two solves each; those solved ahead were not solved again
    assert len(ahead.rolling_shutter) - solved <= 2 * corrected - solved + 2 * 3 * (corrected // 20)
    assert json.dumps(_untimed(warm.to_dict()), sort_keys=True) == json.dumps(_untimed(cold.to_dict()), sort_keys=True)


def test_a_recording_that_ends_without_its_footer_is_read_again(written: Path, tmp_path: Path) -> None:
    target = tmp_path / "cut.mcap"
    follower = RecordingFollower(target)
    _grow(written, target, follower, pieces=2, upto=0.7)  # the recorder was killed
    assert follower.finish() is None  # read again: the error is said there
    with pytest.raises(RecordingFormatError, match="is incomplete"):
        open_recording(target)


def test_a_file_replaced_at_the_path_is_read_again(written: Path, tmp_path: Path) -> None:
    target = tmp_path / "rec.mcap"
    follower = RecordingFollower(target)
    _grow(written, target, follower, pieces=2)
    shutil.copy(written, tmp_path / "other.mcap")
    os.replace(tmp_path / "other.mcap", target)
    assert follower.finish() is None


def test_following_a_file_that_never_comes_or_is_not_used_ends_its_thread(tmp_path: Path) -> None:
    never = RecordingFollower(tmp_path / "never.mcap")
    assert never.finish() is None
    unused = RecordingFollower(tmp_path / "unused.mcap")
    (tmp_path / "unused.mcap").write_bytes(b"\x89MCAP0\r\n")
    unused.close()  # the recording is not calibrated from there; no thread is left (the no_leaks fixture)


def test_a_file_created_after_following_began_and_complete_at_once_is_read(written: Path, tmp_path: Path) -> None:
    target = tmp_path / "late.mcap"
    follower = RecordingFollower(target)
    wait_until(lambda: follower.looked_for > 0, 10.0, "the follower to look for the file")
    shutil.copy(written, target)  # written whole before the calibration asks for it
    got = follower.finish()
    assert got is not None and _state(got) == _state(open_recording(target))


def test_a_channel_too_big_to_keep_while_followed_is_read_from_the_file(
    written: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from station.recording import reader

    monkeypatch.setattr(reader, "KEEP_CHANNEL_BYTES", 20_000)  # the poses outgrow it as the file grows
    got, cold = _followed_and_cold(written, tmp_path)
    assert _state(got) == _state(cold) and got.decoded(ROBOT_POSE, pose_arrays_part) is None
    for a, b in zip(got.pose_arrays(ROBOT_POSE), cold.pose_arrays(ROBOT_POSE), strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(got.raw_clock_table("/robot/raw"), cold.raw_clock_table("/robot/raw"))


def test_solving_ahead_keeps_a_bounded_number_of_solves(
    written: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from station.calibration import ahead as ahead_module

    monkeypatch.setattr(ahead_module, "MAX_SOLVES", 30)
    target = tmp_path / "rec.mcap"
    ahead = Ahead(step_frames=20)
    follower = RecordingFollower(target, on_idle=ahead.step)
    _grow(written, target, follower, pieces=80)
    got = follower.finish()
    assert got is not None
    assert "solves kept" in ahead.failed  # the later frames are solved at the end
    frames = len(read_detections(got, CAMERA_IMAGE).detections)  # type: ignore[union-attr]
    assert 30 <= len(ahead.rolling_shutter) < 2 * frames  # no window after the one that reached the bound
