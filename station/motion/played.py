"""A plan file played by the simulated KUKA controller while the station records
(``station record --config sim_kuka --motion PLAN.json``).

A KUKA has no live link here (the FRI-like stream is monitoring only): on a real one the operator runs the plan's
KRL export (``station plan`` writes ``plan-exports/plan.src``) on the controller while ``station record`` records.
The simulated controller does the same: :class:`~station.sim.twins.PlayedPlan` makes its flange rest at the plan's
start, follow the plan's poses from :data:`PLAY_AFTER_S` after the station opened (the devices stream by then, so
the recording sees the robot at rest first) and rest at its end; the camera twin renders the board from that same
motion, so the recording's ground truth holds as for the scripted orbit. The plan is checked before anything
opens: against the configuration's ``[motion]`` limits (:func:`station.motion.execute.check_plan`), and its start
against where the simulated robot stands (as the UR executor checks the actual pose).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from calib.motion.plan import MotionPlan
from station.config import StationConfig
from station.errors import ConfigError, MotionError

#: the simulated controller starts the plan this long after the station opened
PLAY_AFTER_S = 4.0
#: the recording goes on this long after the plan ended, the robot at rest
TAIL_S = 2.0
#: what the recording's ``station.motion`` metadata says ran the plan
PLAYER = "the simulated KUKA controller"


@dataclass(frozen=True)
class PlayRequest:
    """A checked plan file for the simulated KUKA controller to play."""

    path: Path
    plan: MotionPlan

    @property
    def source(self) -> str:
        return f"plan file {self.path}"

    @property
    def recording_s(self) -> float:
        """How long the recording runs: the lead before the plan, the plan, the rest after it."""
        return PLAY_AFTER_S + self.plan.duration_s + TAIL_S

    def metadata(self, starts_ns: int) -> dict[str, Any]:
        """The recording's ``station.motion`` metadata (as a UR's executed plan's), the plan started at host
        instant ``starts_ns``."""
        predicted = self.plan.info.get("predicted")
        return {
            "plan_id": self.plan.plan_id,
            "kind": self.plan.kind,
            "source": self.source,
            "duration_s": float(self.plan.duration_s),
            "mode": "played",
            "host": PLAYER,
            "starts_after_s": PLAY_AFTER_S,
            "starts_ns": int(starts_ns),
            "predicted": predicted if isinstance(predicted, dict) else {},
        }


def play_request(config: StationConfig, path: Path) -> PlayRequest:
    """The plan file ``path`` checked for the simulated KUKA of ``config``; one clear error otherwise."""
    from station.motion.execute import check_plan, start_offset
    from station.motion.planfile import load_plan
    from station.motion.request import execute_limits
    from station.motion.setup import sim_start_pose

    hand = config.device("hand")
    if config.sim is None:
        raise ConfigError(
            f"{config.source}: --motion drives a UR over ur_rtde; a {hand.driver} robot has no live link here: run "
            "the plan's KRL program (station plan writes plan-exports/plan.src) on the controller while "
            "`station record` records"
        )
    plan = load_plan(path)
    limits = execute_limits(config, plan.base_T_flanges[0])
    check_plan(plan.t_s, plan.base_T_flanges, limits)
    # where the simulated robot stands, held to the UR executor's start tolerance
    dist, angle = start_offset(sim_start_pose(config), plan.base_T_flanges[0])
    if dist > limits.max_start_offset_m or angle > limits.max_start_offset_deg:
        raise MotionError(
            f"the plan starts {1000 * dist:.0f} mm / {angle:.1f} deg from where the simulated robot stands (at "
            f"most {1000 * limits.max_start_offset_m:.0f} mm / {limits.max_start_offset_deg:g} deg): plan it for "
            f"this configuration (station plan --config {config.source})"
        )
    return PlayRequest(path, plan)
