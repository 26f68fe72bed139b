"""Reading a recording ahead in a forked process (station.calibration.reading.ReadAhead), while ``station calibrate``
imports the pipeline: what it reads is what reading in the caller gives, nothing is left behind, a failed read is
redone (and said) in the caller, and nothing is forked beside another thread (a fork beside OpenCV's pool
deadlocks in OpenCV). The forking cases run in a fresh interpreter started as the command starts (one thread)."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

from calib.simulation import World
from station.calibration.options import RecordingOptions
from station.calibration.reading import ReadAhead

FRESH = """
import os, sys
import station.cli  # as the command starts: one BLAS thread, so this process has one thread
import numpy as np
from pathlib import Path
from station.calibration.options import RecordingOptions
from station.calibration.reading import ReadAhead, read_recording

path, bad = Path(sys.argv[1]), Path(sys.argv[2])
ahead = ReadAhead(path, RecordingOptions(), processes=1)
pid = ahead._pid
got = ahead.result()
unused = ReadAhead(path, RecordingOptions(), processes=1)
upid = unused._pid
unused.close()  # the command failed before it took the reading
try:
    os.waitpid(upid, os.WNOHANG)
    ended = False
except ChildProcessError:
    ended = True
unused.close()
print("closed", upid > 0 and ended and unused.result() is None)
print("failed", ReadAhead(bad, RecordingOptions(), processes=1).result() is None)
here = read_recording(path, RecordingOptions(), processes=1)  # last: it may start threads (then no more forks)
try:
    os.waitpid(pid, os.WNOHANG)
    reaped = False
except ChildProcessError:
    reaped = True
a, b = got.framed.detections, here.framed.detections
same = (got.inputs.source is None and here.inputs.source is not None
        and np.array_equal(got.inputs.hand.t_ns, here.inputs.hand.t_ns)
        and np.array_equal(got.inputs.hand.poses, here.inputs.hand.poses)
        and got.inputs.notes == here.inputs.notes and got.intrinsics_source == here.intrinsics_source
        and np.array_equal(got.intrinsics.K, here.intrinsics.K)
        and np.array_equal(a.t_ns, b.t_ns) and len(a) == len(b) and a.reasons == b.reasons
        and all(np.array_equal(x, y) for x, y in zip(a.image_points, b.image_points))
        and got.framed.from_recording == here.framed.from_recording)
print("forked", pid > 0, "reaped", reaped, "same", same, "again", ahead.result() is None)
"""


def test_read_ahead_in_a_fresh_command(good_recording: tuple[Path, World], tmp_path: Path) -> None:
    path, _ = good_recording
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"not an mcap file")
    out = subprocess.run([sys.executable, "-c", FRESH, str(path), str(bad)], capture_output=True, text=True,
                         timeout=300, check=True).stdout.split()  # fmt: skip
    # read ahead = read here, the child reaped, taken once; one not taken is ended; a failed one leaves it here
    assert out == ["closed", "True", "failed", "True", "forked", "True", "reaped", "True", "same", "True", "again",
                   "True"], out  # fmt: skip


def test_nothing_is_forked_beside_another_thread(good_recording: tuple[Path, World]) -> None:
    path, _ = good_recording
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        ahead = ReadAhead(path, RecordingOptions(), processes=1)
        assert ahead._pid == 0 and ahead.result() is None  # the caller reads it itself
    finally:
        stop.set()
        other.join()
