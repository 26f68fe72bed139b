"""The planner's inputs from a station configuration: the rig (:class:`calib.motion.limits.PlanningProblem`) and
the options (:class:`calib.motion.planner.PlanOptions`).

The rough X and target pose come from a bootstrap calibration when one is given, else from the configuration
(``[motion] nominal_mount = "truth"`` on a simulated station, or ``[motion] hand_T_eye`` / ``base_T_target``).
The start pose is the simulated world's at time 0 (where the simulated robot rests before it moves), or the last
hand pose of the bootstrap recording, or ``[motion] start_q_deg`` through the UR kinematics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from calib.motion.limits import CornerNoise, MotionLimits, PlanningProblem
from calib.motion.planner import PlanOptions
from calib.setups import Setup
from calib.vision.board import BoardSpec
from common import ur_kinematics as urk
from station.config import MotionConfig, StationConfig
from station.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RoughRig:
    """What a bootstrap calibration (or the configuration) says of the rig, for planning."""

    hand_T_eye: FloatArray
    base_T_target: FloatArray
    base_T_flange_start: FloatArray
    K: FloatArray
    width_px: int
    height_px: int
    source: str  # "nominal mount (simulated truth)", "bootstrap run.mcap", ...


def motion_limits(m: MotionConfig) -> MotionLimits:
    """The configuration's ``[motion]`` limits as the planner's."""
    return MotionLimits(
        view_margin_px=m.view_margin_px,
        max_view_angle_rad=math.radians(m.max_view_angle_deg),
        min_standoff_m=m.min_standoff_m,
        max_standoff_m=m.max_standoff_m,
        exposure_s=m.exposure_ms / 1e3,
        workspace_half_extent_m=_three(m.workspace_half_extent_m),
        max_speed_m_s=m.max_speed_m_s,
        max_angular_speed_rad_s=math.radians(m.max_angular_speed_deg_s),
        max_acceleration_m_s2=m.max_acceleration_m_s2,
        max_angular_acceleration_rad_s2=math.radians(m.max_angular_acceleration_deg_s2),
    )


def _three(v: tuple[float, ...]) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def plan_options(config: StationConfig, duration_s: float | None, n_stops: int, seed: int = 0) -> PlanOptions:
    return PlanOptions(
        duration_s=config.motion.duration_s if duration_s is None else duration_s,
        n_stops=n_stops,
        limits=motion_limits(config.motion),
        seed=seed,
    )


def board_spec(config: StationConfig) -> BoardSpec:
    return BoardSpec.from_metadata(config.target.as_metadata())


def camera_geometry(config: StationConfig) -> tuple[FloatArray, int, int]:
    """K (3, 3), width, height of the eye: configured intrinsics, else the simulated lens, else refused."""
    eye = config.device("eye")
    if eye.intrinsics is not None:
        i = eye.intrinsics
        return np.array(i.K, dtype=np.float64), i.width, i.height
    width = int(eye.options.get("width", 1280))
    height = int(eye.options.get("height", 720))
    if config.sim is not None:
        if config.sim.eye.K is not None:
            return np.array(config.sim.eye.K, dtype=np.float64), width, height
        f = 0.5 * width / math.tan(math.radians(70.0) / 2.0)  # the simulated camera's default lens
        return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]]), width, height
    raise ConfigError(
        f"{config.source}: the planner needs the camera's intrinsics: give the eye device's [intrinsics] or plan "
        "from a bootstrap recording (station plan --bootstrap RUN.mcap)"
    )


def sim_start_pose(config: StationConfig) -> FloatArray:
    """Where the simulated robot rests before it moves: the simulated world's flange pose at time 0."""
    from station.sim.world import build_world

    world = build_world(config, epoch_ns=0)
    return np.asarray(world.base_T_flange(np.array([0.0]))[0], dtype=np.float64)


def nominal_rig(config: StationConfig) -> RoughRig:
    """The rough rig from the configuration alone (no bootstrap recording)."""
    m = config.motion
    k, width, height = camera_geometry(config)
    if m.nominal_mount == "truth":
        from station.sim.world import build_world

        world = build_world(config, epoch_ns=0)
        start = np.asarray(world.base_T_flange(np.array([0.0]))[0], dtype=np.float64)
        return RoughRig(world.X, world.target_pose, start, k, width, height, "nominal mount (the simulated truth)")
    if m.hand_T_eye is None or m.base_T_target is None:
        raise ConfigError(
            f"{config.source}: [motion] gives no nominal mount (hand_T_eye and base_T_target): plan from a "
            "bootstrap recording (station plan --bootstrap RUN.mcap)"
        )
    if config.sim is not None:
        start = sim_start_pose(config)
    elif m.start_q_deg is not None and m.robot_model:
        start = urk.forward(m.robot_model, np.radians(np.asarray(m.start_q_deg)))
    else:
        raise ConfigError(
            f"{config.source}: [motion] needs start_q_deg (the arm's joints where the motion starts) to plan without "
            "a bootstrap recording"
        )
    return RoughRig(np.array(m.hand_T_eye), np.array(m.base_T_target), start, k, width, height, "nominal mount")


def planning_problem(config: StationConfig, rig: RoughRig) -> PlanningProblem:
    """The planner's view of the rig: rough X and target pose, camera, board, noise and the arm."""
    if config.setup != Setup.EYE_IN_HAND:
        raise ConfigError(
            f"{config.source}: the motion planner plans eye-in-hand stations only (this is {config.setup})"
        )
    board = board_spec(config)
    points = np.asarray(board.object_points(), dtype=np.float64)
    m = config.motion
    eye_rate = float(config.device("eye").options.get("fps", 30.0))
    q_start = None
    if m.start_q_deg is not None and m.robot_model:
        q_start = np.radians(np.asarray(m.start_q_deg, dtype=np.float64))
    return PlanningProblem(
        hand_T_eye=np.asarray(rig.hand_T_eye, dtype=np.float64),
        base_T_target=np.asarray(rig.base_T_target, dtype=np.float64),
        base_T_flange_start=np.asarray(rig.base_T_flange_start, dtype=np.float64),
        K=rig.K,
        width_px=rig.width_px,
        height_px=rig.height_px,
        board_points=points,
        board_center=np.array(config.target.center_m, dtype=np.float64),
        eye_rate_hz=eye_rate,
        robot_model=m.robot_model or None,
        q_start=q_start,
        corners=corner_noise(m),
    )


def corner_noise(m: MotionConfig) -> CornerNoise:
    """The planner's noise model from ``[motion]``: each key given replaces its default."""
    noise = CornerNoise()
    if m.corner_noise_px is not None:
        noise = replace(noise, pixel_px=m.corner_noise_px)
    if m.corner_shift_px is not None:
        noise = replace(noise, shift_px=(float(m.corner_shift_px[0]), float(m.corner_shift_px[1])))
    if m.frame_time_error_ms is not None:
        noise = replace(noise, timing_s=m.frame_time_error_ms * 1e-3)
    return noise
