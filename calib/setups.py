"""Mounting set-ups: eye-in-hand (camera on the flange) and eye-to-hand (camera fixed, board on the flange).

The pipeline solves the eye-in-hand form ``base_T_hand(t) @ X = Y @ target_T_eye(t)`` with X = ``hand_T_eye``
and Y = ``base_T_target``. An eye-to-hand station measures ``base_T_flange(t)`` and ``camera_T_target(t)`` (as
``solvePnP`` returns it) and its unknowns are ``base_T_camera`` and ``flange_T_target``:
``base_T_flange(t) @ flange_T_target = base_T_camera @ camera_T_target(t)``. Multiplying by the inverses,

    inv(base_T_flange(t)) @ base_T_camera = flange_T_target @ inv(camera_T_target(t)),

which is the eye-in-hand form with hand' = ``flange_T_base(t)``, eye' = ``target_T_camera(t)``, X' =
``base_T_camera`` and Y' = ``flange_T_target``. So an eye-to-hand calibration inverts both input streams here,
at the boundary, and runs the unchanged pipeline. What carries over:

* time offset: inverting a pose keeps its time stamp, and the screw invariants (angle, pitch) of a relative
  motion are those of its inverse up to conjugation, so the offset, its convention and its sigma are unchanged;
* uncertainty of X': one-sigma rotation / translation along the axes of X's parent frame, which is the robot
  base frame for ``base_T_camera`` (the hand frame for ``hand_T_eye``).

Every file and stream here follows ``fixed_T_moving``: eye-in-hand eye files are ``target_T_eye`` (the camera
moves in the target frame), eye-to-hand eye files ``camera_T_target`` (the board moves in the camera frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from calib import se3
from calib.errors import CalibrationError
from calib.options import SETUPS
from calib.streams import PoseStream


class Setup(StrEnum):
    """Where the camera is: on the flange (``EYE_IN_HAND``) or fixed, the board on the flange (``EYE_TO_HAND``).

    A :class:`str` (its value is the command line's and the result JSON's spelling, ``"eye-in-hand"``)."""

    EYE_IN_HAND = "eye-in-hand"
    EYE_TO_HAND = "eye-to-hand"

    @property
    def frames(self) -> SetupFrames:
        """What X, Y and the input streams are called in this set-up."""
        return FRAMES[self]

    @property
    def long_hand_eye(self) -> bool:
        """The solver's X is expected to be the longer transform (``base_T_camera``, eye-to-hand), which turns
        the convention check's size test for swapped roles round (:mod:`calib.convention`)."""
        return self is Setup.EYE_TO_HAND

    def solver_poses(self, poses: NDArray[np.float64]) -> NDArray[np.float64]:
        """Measured poses ``(..., 4, 4)`` in the pipeline's eye-in-hand form: unchanged, or inverted (eye-to-hand)."""
        return poses if self is Setup.EYE_IN_HAND else se3.inv(poses)

    def solver_hand(self, hand: PoseStream) -> PoseStream:
        """The measured hand stream (``base_T_hand`` / ``base_T_flange``) in the solver's form."""
        if self is Setup.EYE_IN_HAND:
            return hand
        return inverted(hand, hand.name, "inverted to flange_T_base (eye-to-hand)")

    def solver_eye(self, eye: PoseStream) -> PoseStream:
        """The measured eye stream (``target_T_eye`` / ``camera_T_target``) in the solver's form. A board
        detection gives ``target_T_camera``, the solver's form in both set-ups already."""
        if self is Setup.EYE_IN_HAND:
            return eye
        return inverted(eye, eye.name, "inverted to target_T_camera (eye-to-hand)")


EYE_IN_HAND = Setup.EYE_IN_HAND
EYE_TO_HAND = Setup.EYE_TO_HAND


@dataclass(frozen=True)
class SetupFrames:
    """What the pipeline's X, Y and input streams are called in one set-up."""

    setup: Setup
    x_name: str  # name of X in results and exports
    y_name: str
    x_meaning: str
    y_meaning: str
    hand_input: str  # what the hand file / stream holds
    eye_input: str
    x_parent: str  # the frame X's uncertainty axes belong to
    x_parent_frame: str  # default tf frame names of X's parent and child in exports
    x_child_frame: str


FRAMES = {
    Setup.EYE_IN_HAND: SetupFrames(
        Setup.EYE_IN_HAND, "hand_T_eye", "base_T_target", "pose of the eye (camera) in the hand frame",
        "pose of the target in the hand stream's fixed frame", "base_T_hand", "target_T_eye", "hand",
        "tool0", "camera_optical_frame",
    ),
    Setup.EYE_TO_HAND: SetupFrames(
        Setup.EYE_TO_HAND, "base_T_camera", "flange_T_target", "pose of the fixed camera in the robot base frame",
        "pose of the target (board) in the flange frame", "base_T_flange", "camera_T_target", "base",
        "base_link", "camera_optical_frame",
    ),
}  # fmt: skip


def parse_setup(setup: str | Setup) -> Setup:
    """The set-up a name spells; a :class:`CalibrationError` for an unknown one."""
    try:
        return Setup(setup)
    except ValueError:
        raise CalibrationError(f"unknown set-up {setup!r}; choose one of {', '.join(SETUPS)}") from None


def frames(setup: str | Setup) -> SetupFrames:
    """The names of one set-up; a :class:`CalibrationError` for an unknown one."""
    return parse_setup(setup).frames


def inverted(stream: PoseStream, name: str, note: str) -> PoseStream:
    """The stream with every pose inverted (``a_T_b`` -> ``b_T_a``), same time stamps."""
    return PoseStream(stream.t_ns, se3.inv(stream.poses), name, (*stream.notes, note))


def solver_streams(hand: PoseStream, eye: PoseStream, setup: str | Setup) -> tuple[PoseStream, PoseStream]:
    """The eye-in-hand form of a set-up's measured streams.

    Parameters
    ----------
    hand : ``base_T_hand`` (eye-in-hand) or ``base_T_flange`` (eye-to-hand) stream.
    eye : ``target_T_eye`` (eye-in-hand) or ``camera_T_target`` (eye-to-hand) stream.

    Returns the streams unchanged for eye-in-hand, ``(flange_T_base, target_T_camera)`` for eye-to-hand.
    """
    s = parse_setup(setup)
    return s.solver_hand(hand), s.solver_eye(eye)
