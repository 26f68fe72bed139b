"""Where the camera saw the flange and where the robot reported it, frame by frame (recordings of a planned
motion: the camera twin must render the motion the robot made)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib import se3
from station.recording.reader import open_recording
from station.recording.truth import recorded_truth


def flange_seen_and_recorded(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Flange positions (F, 3) from each detected frame (``base_T_target @ target_T_camera @ inv(X)``, the
    truth's) and the recorded hand's, interpolated at the frame's true instant (its stamp plus the true offset).
    Independent of the gaps a loaded machine leaves in the streams (a calibration is not: a 500 Hz hand stream
    with a gap every few hundred ms leaves the offset's correlation no valid span)."""
    from calib.vision.detection import detect_stream
    from station.sources import open_inputs
    from station.sources.intrinsics import resolve_intrinsics

    inputs = open_inputs(path)
    spec = inputs.board()
    intr, _, _ = resolve_intrinsics(inputs, None, spec, 1, None)
    eye = detect_stream(inputs.frames(), spec, intr.K, intr.D, processes=1).to_stream(inputs.eye_topic)
    truth = recorded_truth(open_recording(path))
    assert truth is not None
    seen = (np.asarray(truth.base_T_target) @ eye.poses @ se3.inv(np.asarray(truth.hand_T_eye)))[:, :3, 3]
    hand = inputs.hand
    t = eye.t_ns.astype(np.float64) + truth.time_offset_s * 1e9
    at = np.stack([np.interp(t, hand.t_ns.astype(np.float64), hand.poses[:, k, 3]) for k in range(3)], axis=1)
    return seen, at
