"""The limits a planned motion keeps, and what the planner knows of the rig (:class:`PlanningProblem`).

Every limit is a named field of :class:`MotionLimits`; the constraints (:mod:`calib.motion.constraints`) read
them and nothing else, so "which constraint binds" names one of these fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from calib.camera_timing import BLUR_LIMIT_PX
from calib.detection_bias import DETECTION_BIAS_FLOOR_PX

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MotionLimits:
    """Limits of a planned flange motion (SI units: m, rad, s, px).

    The defaults are conservative values for a collaborative arm carrying a camera a few tens of centimetres
    from a printed board; a station configuration's ``[motion]`` table overrides them.
    """

    #: the board's outer corners stay this far inside the image (px)
    view_margin_px: float = 20.0
    #: the board is seen at most this far from face-on (angle between its normal and the line of sight)
    max_view_angle_rad: float = float(np.deg2rad(55.0))
    #: camera to board-centre distance
    min_standoff_m: float = 0.25
    max_standoff_m: float = 0.80
    #: the fastest board corner moves at most this far during one exposure (px)
    blur_limit_px: float = BLUR_LIMIT_PX
    exposure_s: float = 0.008
    #: the flange origin stays within this distance of its start position, per base axis (a box)
    workspace_half_extent_m: tuple[float, float, float] = (0.40, 0.40, 0.30)
    #: flange speed and acceleration limits (origin linear, body angular)
    max_speed_m_s: float = 0.5
    max_angular_speed_rad_s: float = 1.0
    max_acceleration_m_s2: float = 1.0
    max_angular_acceleration_rad_s2: float = 4.0
    #: joint limits are the model's; these keep the arm away from its singularities (UR kinematics)
    min_wrist_sin: float = 0.15
    min_elbow_sin: float = 0.15
    min_shoulder_m: float = 0.05
    #: fraction of each model's joint speed limit a plan may use
    joint_speed_fraction: float = 0.5

    @property
    def max_blur_speed_px_s(self) -> float:
        """Image-space corner speed that blurs by exactly ``blur_limit_px`` in one exposure (inf: no exposure)."""
        return self.blur_limit_px / self.exposure_s if self.exposure_s > 0 else float("inf")


@dataclass(frozen=True)
class NoiseModel:
    """One-sigma noise of a camera pose from the board at ``reference_standoff_m``; it grows with the distance
    (rotation linearly, translation with its square, as a planar target's pose from corners does)."""

    rotation_rad: float = float(np.deg2rad(0.1))
    translation_m: float = 0.0005
    reference_standoff_m: float = 0.45
    hand_rotation_rad: float = 0.0
    hand_translation_m: float = 0.0


#: one-sigma of a detected corner (px, per axis) on the station's rendered camera twin at 640x480: the rms of the
#: corner-level refinement's residuals (``quality.corner_refinement.rms_px`` / sqrt(2)), within a few percent of the
#: scale its information divides by (its Huber-weighted residual variance,
#: :func:`calib.motion.executed.information_noise_px`; its robust MAD estimate, ``noise_px``, is 0.057-0.061 px: the
#: residuals' tails are heavier). At 320x240 the twin's corners measure 0.096 px; at 1280x720 0.051 px.
CORNER_NOISE_PX = 0.062
#: the twin's frame-common corner shift and frame-time error that persist (rms), and their correlation time
#: (docs/motion.md, "The noise defaults (measured)"). The shift: the autocovariance of the per-frame residual shift
#: of planned live recordings (0.2-2 s lags) at 1280x720, the still board's frames counted once
#: (:func:`calib.refine_corners.still_stretches`): 0-0.0010 / 0.0004 px (u / v). Counted per frame, those frames
#: (identical renders before and after the motion) repeated one error and it was 0.0067-0.0116 / 0.0038-0.0075 px,
#: the default before. The frame time: since the hand stamps are fitted over the whole recording, none (below the
#: estimator's 0.005 ms on a quiet 925-frame run; 0-0.004 ms with the still frames once); the 0.066 ms of before
#: was measured under load with the online clock mapping. What is left is the fit's own wander, up to 4.7 us rms on
#: a loaded start (``benchmarks/bench_clock_fit.py``): that floor
SHIFT_PX = (0.001, 0.0004)
TIMING_S = 0.005e-3
CORRELATION_S = 2.5


@dataclass(frozen=True)
class CornerNoise:
    """What the corner-level refinement (the default for recordings) sees of a frame.

    - each detected corner off by ``pixel_px`` (white, per axis);
    - all corners of a frame shifted together by ``bias_floor_px`` per unit of board tilt
      (:data:`calib.refine_corners.DETECTION_BIAS_FLOOR_PX`, which the calibration propagates as a systematic
      error: its floor);
    - errors that persist over seconds, which the calibration's sandwich covariance sees and white noise does
      not: a shift common to a frame's corners of ``shift_px`` (along the image's u and v), and an error of the
      frame's time of ``timing_s``, each correlated over time as ``exp(-|dt| / corr_s)``. The defaults are what
      the station's camera twin shows (:data:`SHIFT_PX`, :data:`TIMING_S`, :data:`CORRELATION_S`; docs/motion.md).

    A frame's pose noise follows from its corners: it grows with the distance, the obliquity and the focal length
    in pixels (the camera's resolution).
    """

    pixel_px: float = CORNER_NOISE_PX
    bias_floor_px: float = DETECTION_BIAS_FLOOR_PX
    shift_px: tuple[float, float] = SHIFT_PX
    timing_s: float = TIMING_S
    corr_s: float = CORRELATION_S


@dataclass(frozen=True)
class PlanningProblem:
    """What the planner knows of the rig: the rough calibration, the camera, the board and the robot at start.

    Attributes
    ----------
    hand_T_eye, base_T_target : (4, 4) rough X and target pose (bootstrap calibration or nominal mount).
    base_T_flange_start : (4, 4) the flange where the motion starts (and ends).
    K : (3, 3) camera intrinsics; ``width_px``, ``height_px`` the image size.
    board_points : (M, 3) the board's corners in the target frame (its outline is taken from them).
    board_center : (3,) the board's centre in the target frame.
    eye_rate_hz : frame rate of the camera (the samples the information counts).
    robot_model : UR model for the kinematic limits (a key of ``common.ur_kinematics.UR_MODELS``), or None.
    q_start : (6,) the arm's joints at the start (None: solved from the start pose).
    corners : the detection noise of the board's corners, from which each frame's information follows.
    """

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    base_T_flange_start: FloatArray
    K: FloatArray
    width_px: int
    height_px: int
    board_points: FloatArray
    board_center: FloatArray
    eye_rate_hz: float = 30.0
    robot_model: str | None = None
    q_start: FloatArray | None = None
    corners: CornerNoise = field(default_factory=CornerNoise)

    def board_outline(self) -> FloatArray:
        """(4, 3) the corners of the board's corner grid's bounding rectangle, target frame."""
        lo = self.board_points.min(axis=0)
        hi = self.board_points.max(axis=0)
        return np.array([[lo[0], lo[1], 0.0], [hi[0], lo[1], 0.0], [hi[0], hi[1], 0.0], [lo[0], hi[1], 0.0]])
