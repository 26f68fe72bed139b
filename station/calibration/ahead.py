"""What a calibration can solve of a recording while it is written (the TUI's warm calibration process, beside
the recording, niced): the rolling-shutter poses of the frames the recorder detected so far.

Each frame's rolling-shutter solve depends only on its corners, its and its neighbours' poses and stamps, the
camera timing, K and D (:func:`calib.vision.exposure.correct_rolling_shutter`'s ``solved_before``). :class:`Ahead`
solves the frames as their detections are written, a window at a time, into a table keyed by all of that; the
calibration at the recording's end takes a frame from the table only where every input is the same, and solves
the others (the last frames, any frame whose neighbours changed): the same poses as solving them all then. What is
solved ahead is a guess of the calibration's inputs from the recording so far (its detections and camera record);
a wrong guess only solves nothing ahead.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from calib.vision.detection import assemble_detections
from calib.vision.exposure import correct_rolling_shutter, leave_out_blurred, to_mid_exposure
from calib.vision.target import Detection
from station.calibration.recorded import to_detection
from station.calibration.timing import CameraTimingOptions, resolve_camera_timing
from station.recording.detections import read_detections
from station.recording.reader import Recording

log = logging.getLogger(__name__)

#: frames detected since the last window before the next is solved (3 s at 30 fps)
STEP_FRAMES = 90
#: frames of the previous window solved again at the start of the next (their neighbours were not all there)
OVERLAP_FRAMES = 8
#: at most this many solves are kept (two per frame, 2-3 kB each: 5 minutes at 30 fps); a longer recording's
#: later frames are solved at its end
MAX_SOLVES = 20_000


@dataclass
class Ahead:
    """What was solved of a recording while it was written; :meth:`step` solves more (never raises: a failure
    ends the solving ahead, the calibration then solves everything itself)."""

    #: the rolling-shutter poses solved so far (``solved_before`` of correct_rolling_shutter)
    rolling_shutter: dict[bytes, NDArray[np.float64]] = field(default_factory=dict)
    #: frames detected since the last window before the next is solved
    step_frames: int = STEP_FRAMES
    #: why solving ahead stopped ("" while it goes on)
    failed: str = ""
    _times: list[int] = field(default_factory=list, repr=False)
    _dets: list[Detection] = field(default_factory=list, repr=False)
    _solved_upto: int = 0

    def step(self, rec: Recording) -> None:
        """Solve the frames of ``rec`` (a recording being scanned as it is written: between its records) detected
        since the last window, once there are :attr:`step_frames` of them."""
        if self.failed:
            return
        try:
            self._step(rec)
        except Exception as exc:  # a guess that does not hold: nothing more is solved ahead
            self.failed = f"{type(exc).__name__}: {exc}"
            log.debug("%s: solving ahead stopped (%s)", rec.path, self.failed)

    def _step(self, rec: Recording) -> None:
        eye = rec.eye_topic
        found = None if eye is None else read_detections(rec, eye)
        if found is None:
            return
        for r in found.detections[len(self._dets) :]:
            self._times.append(r.frame_stamp_ns)  # the header stamps, as a calibration takes them by default
            self._dets.append(to_detection(r))
        hi = len(self._dets)
        if hi - self._solved_upto < self.step_frames:
            return
        lo = max(0, self._solved_upto - OVERLAP_FRAMES)
        det = assemble_detections(self._times[lo:hi], self._dets[lo:hi], True, 0.0, 1)
        if det.image_size is None or len(det) < 2:
            self._solved_upto = hi
            return
        options = CameraTimingOptions()  # a calibration's default
        timing = resolve_camera_timing(rec.camera_metadata(), options, det.image_size[1]).timing
        if timing.line_delay_s > 0:
            det = to_mid_exposure(det, timing)
            det, _ = leave_out_blurred(det, found.K, timing.exposure_s, options.blur_limit_px)
            correct_rolling_shutter(det, timing, found.K, found.D, threads=1, solved_before=self.rolling_shutter)
        self._solved_upto = hi
        if len(self.rolling_shutter) >= MAX_SOLVES:
            self.failed = f"{MAX_SOLVES} solves kept: the later frames are solved at the end"
