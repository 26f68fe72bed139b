"""Readers for recordings of every kind the station calibrates from.

- MCAP files: the station's own, and any other tool's with Foxglove protobuf schemas or ROS 2 (cdr) messages;
- ROS 2 bags (folders with ``metadata.yaml``; ``.db3`` or ``.mcap`` storage) and ROS 1 ``.bag`` files, read with
  rosbags (no ROS installation).

:func:`open_inputs` turns any of them into :class:`RecordingInputs` (hand pose stream, camera frames with
stamps, intrinsics, target), what :func:`station.calibration.calibrate.calibrate_recording` consumes. Topics are
discovered from the schemas when not given (:mod:`station.sources.discovery`); hand poses may come from a
transform tree (:mod:`station.sources.tf`).
"""

from station.sources.inputs import STAMPS, RecordingInputs, open_inputs

__all__ = ["STAMPS", "RecordingInputs", "open_inputs"]
