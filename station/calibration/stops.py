"""Static stops from files: the service behind ``station calibrate-poses --stops HAND EYE``.

The hand is a stop table or per-stop ViSP pose vectors (:mod:`calib.stopfile`); the eye the same, or the stops'
images, in which the board is detected (:class:`calib.vision.target.TargetDetector`, intrinsics from
``--intrinsics``, the board from ``--target``). Per-stop files pair by the number in their names; a table pairs
by row order.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np

from calib.errors import PoseDataError
from calib.options import CalibrationOptions
from calib.result import Calibration
from calib.setups import Setup
from calib.stopfile import IMAGE_SUFFIXES, StopPoses, expand, label_of, read_stop_poses
from calib.stops import Stops, calibrate_stops
from station.errors import ConfigError

log = logging.getLogger(__name__)


def _is_images(spec: Path) -> bool:
    try:
        files = expand(spec, IMAGE_SUFFIXES)
    except PoseDataError:
        return False
    return all(f.suffix.lower() in IMAGE_SUFFIXES for f in files)


def detect_stop_images(spec: Path, intrinsics: Path | None, target: Path | None) -> tuple[StopPoses, list[str]]:
    """``target_T_camera`` of every image where the board is found; the images where it is not, with why."""
    from calib.vision.board import BoardSpec
    from calib.vision.intrinsics import load_intrinsics
    from calib.vision.target import TargetDetector
    from station.config import load_target

    if intrinsics is None or target is None:
        raise ConfigError("the eye stops are images: give the camera's --intrinsics FILE and the board's --target TOML")
    intr = load_intrinsics(intrinsics)
    detector = TargetDetector(BoardSpec.from_metadata(load_target(target).as_metadata()), intr.K, intr.D)
    files = expand(spec, IMAGE_SUFFIXES)
    poses, labels, used, missed = [], [], [], []
    for f in files:
        det = detector.detect(f.read_bytes())
        if not det.ok or det.target_T_eye is None:
            missed.append(f"{f.name}: {det.reason}")
            continue
        poses.append(det.target_T_eye)
        labels.append(label_of(f))
        used.append(f)
    if not poses:
        raise PoseDataError(f"the board was found in none of the {len(files)} images of {spec}: {missed[0]}")
    return StopPoses(np.array(poses), tuple(labels), "images", tuple(used)), missed


def pair_stops(hand: StopPoses, eye: StopPoses, notes: list[str]) -> Stops:
    """Pair by the numbers in the file names when both are per-stop files, else by order."""
    if hand.format != "table" and eye.format != "table":
        common = [label for label in hand.labels if label in set(eye.labels)]
        lonely = sorted(set(hand.labels) ^ set(eye.labels), key=lambda s: (len(s), s))
        if lonely:
            which = "hand" if lonely[0] in hand.labels else "eye"
            notes.append(f"stops without a partner skipped: {', '.join(lonely)} (only a {which} pose)")
        if len(set(hand.labels)) != len(hand.labels) or len(set(eye.labels)) != len(eye.labels):
            raise PoseDataError("two stop files carry the same number in their names: cannot pair them")
        h = hand.poses[[hand.labels.index(label) for label in common]]
        e = eye.poses[[eye.labels.index(label) for label in common]]
        return Stops(h, e, np.arange(1.0, len(common) + 1.0), tuple(common), tuple(notes))
    if len(hand.poses) != len(eye.poses):
        raise PoseDataError(
            f"the hand has {len(hand.poses)} stops and the eye {len(eye.poses)}: one pose of each per stop, "
            "in the same order"
        )
    return Stops(hand.poses, eye.poses, np.arange(1.0, len(hand.poses) + 1.0), hand.labels, tuple(notes))


def calibrate_stop_files(
    hand_spec: Path,
    eye_spec: Path,
    setup: Setup,
    options: CalibrationOptions,
    *,
    intrinsics: Path | None = None,
    target: Path | None = None,
) -> Calibration:
    """Read the hand and eye stops, pair them and calibrate (:func:`calib.stops.calibrate_stops`).

    ``setup`` eye-to-hand: the hand file holds ``base_T_flange`` and the eye ``camera_T_target`` (or images); the
    stops are turned into the solver's form as for streams (:mod:`calib.setups`).
    """
    hand = read_stop_poses(hand_spec)
    notes = [f"hand: {len(hand.poses)} stops ({hand.format})"]
    images = _is_images(eye_spec)
    if images:
        eye, missed = detect_stop_images(eye_spec, intrinsics, target)
        notes.append(f"eye: board found in {len(eye.poses)} of {len(eye.poses) + len(missed)} images")
        notes += [f"no board: {m}" for m in missed]
        if missed and hand.format == "table":
            raise PoseDataError(
                f"the board was not found in {len(missed)} image(s) ({missed[0]}) and the hand table pairs by "
                "order: give the hand as per-stop files, or remove those rows and images"
            )
    else:
        eye = read_stop_poses(eye_spec)
        notes.append(f"eye: {len(eye.poses)} stops ({eye.format})")
    stops = pair_stops(hand, eye, notes)
    # the solver's form (calib.setups); the images give target_T_camera, the solver's eye in both set-ups
    stops = dataclasses.replace(
        stops, base_T_hands=setup.solver_poses(stops.base_T_hands),
        target_T_eyes=stops.target_T_eyes if images else setup.solver_poses(stops.target_T_eyes),
    )  # fmt: skip
    return calibrate_stops(stops, options, setup=setup)
