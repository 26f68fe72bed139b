"""Reading a recording ahead in a forked process (station.calibration.reading.ReadAhead), while ``station calibrate``
imports the pipeline: what it reads is what reading in the caller gives, and a failed read is redone (and said) in
the caller."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from calib.simulation import World
from station.calibration.options import RecordingOptions
from station.calibration.reading import ReadAhead, read_recording
from station.errors import RecordingFormatError


def test_read_ahead_gives_what_reading_here_gives(good_recording: tuple[Path, World]) -> None:
    path, _ = good_recording
    here = read_recording(path, RecordingOptions(), processes=1)
    ahead = ReadAhead(path, RecordingOptions(), processes=1)
    pid = ahead._pid
    got = ahead.result()
    assert pid > 0 and got is not None
    with pytest.raises(ChildProcessError):  # reaped: no process left behind
        os.waitpid(pid, os.WNOHANG)
    assert got.inputs.source is None and here.inputs.source is not None
    assert np.array_equal(got.inputs.hand.t_ns, here.inputs.hand.t_ns)
    assert np.array_equal(got.inputs.hand.poses, here.inputs.hand.poses)
    assert got.inputs.notes == here.inputs.notes and got.intrinsics_source == here.intrinsics_source
    assert np.array_equal(got.intrinsics.K, here.intrinsics.K)
    a, b = got.framed.detections, here.framed.detections
    assert np.array_equal(a.t_ns, b.t_ns) and len(a) == len(b) and a.reasons == b.reasons
    assert all(np.array_equal(x, y) for x, y in zip(a.image_points, b.image_points, strict=True))
    assert got.framed.from_recording == here.framed.from_recording
    assert ahead.result() is None  # taken once


def test_a_failed_read_ahead_leaves_the_reading_to_the_caller(tmp_path: Path) -> None:
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"not an mcap file")
    ahead = ReadAhead(bad, RecordingOptions(), processes=1)
    assert ahead.result() is None
    with pytest.raises(RecordingFormatError, match="not an MCAP file"):
        read_recording(bad, RecordingOptions(), processes=1)
