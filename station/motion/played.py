"""A plan file played by the simulated KUKA controller while the station records
(``station record --config sim_kuka --motion PLAN.json``).

A KUKA has no live link here (the FRI-like stream is monitoring only): on a real one the operator runs the plan's
KRL export (``station plan`` writes ``plan-exports/plan.src``) on the controller while ``station record`` records.
The simulated controller does the same: :class:`~station.sim.twins.PlayedPlan` makes its flange rest at the plan's
start, follow the plan's poses from :data:`PLAY_LEAD_S` after every stream of the recording delivers
(:class:`Player`; so the recording sees the robot at rest first, however long the devices took to start) and rest
at its end; the camera twin renders the board from that same motion, so the recording's ground truth holds as for
the scripted orbit. The recording ends :data:`TAIL_S` after the plan. The plan is checked before anything
opens: against the configuration's ``[motion]`` limits (:func:`station.motion.execute.check_plan`), and its start
against where the simulated robot stands (as the UR executor checks the actual pose).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from calib.motion.plan import MotionPlan
from common.units import NS_PER_S
from drivers.base import host_time_ns
from station.config import StationConfig
from station.errors import ConfigError, MotionError
from station.motion.recorded import READY_TIMEOUT_S, wait_for_streams
from station.recording.topics import META_MOTION_PLAYED

if TYPE_CHECKING:
    from station.sim.twins import PlayedPlan

#: the simulated controller starts the plan this long after every stream of the recording delivers
PLAY_LEAD_S = 1.0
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
        """How long the recording runs once every stream delivers: the lead before the plan, the plan, the rest
        after it."""
        return PLAY_LEAD_S + self.plan.duration_s + TAIL_S

    @property
    def longest_s(self) -> float:
        """The recording's bound: the streams' wait to deliver (:data:`READY_TIMEOUT_S`), then
        :attr:`recording_s`."""
        return READY_TIMEOUT_S + self.recording_s

    def metadata(self) -> dict[str, Any]:
        """The recording's ``station.motion`` metadata (as a UR's executed plan's); the instant the plan started is
        the ``motion_played`` record's, written at the end (:class:`Player`)."""
        predicted = self.plan.info.get("predicted")
        return {
            "plan_id": self.plan.plan_id,
            "kind": self.plan.kind,
            "source": self.source,
            "duration_s": float(self.plan.duration_s),
            "mode": "played",
            "host": PLAYER,
            "starts_after_s": PLAY_LEAD_S,
            "starts": "once every stream delivers",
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


class Player:
    """Start the station's :class:`~station.sim.twins.PlayedPlan` once every stream of the recording delivers
    (``ready()``), :data:`PLAY_LEAD_S` later, and stop the recording (``request_stop``) :data:`TAIL_S` after the plan
    ended; ``add_end_metadata`` writes the ``motion_played`` record (the start, host clock) when the recording ends.
    Streams that do not all deliver within :data:`READY_TIMEOUT_S` stop the recording, nothing played, and
    :meth:`finish` raises why."""

    def __init__(self, request: PlayRequest, played: PlayedPlan) -> None:
        self.request = request
        self.played = played
        self.starts_ns: int | None = None
        self.error: MotionError | None = None
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None

    @contextmanager
    def running(
        self,
        ready: Callable[[], bool],
        request_stop: Callable[[], None],
        add_end_metadata: Callable[[str, Mapping[str, Any]], None],
    ) -> Iterator[Player]:
        """The player's thread while the recording runs (entered around :meth:`Recorder.run`)."""

        def play() -> None:
            if not self._wait_ready(ready):
                request_stop()
                return
            plan = self.request.plan
            starts_ns = host_time_ns() + round(PLAY_LEAD_S * NS_PER_S)
            self.played.start.set(starts_ns)
            self.starts_ns = starts_ns
            add_end_metadata(META_MOTION_PLAYED, {
                "plan_id": plan.plan_id, "host": PLAYER, "starts_ns": starts_ns,
                "ends_ns": starts_ns + round(plan.duration_s * NS_PER_S),
            })  # fmt: skip
            if not self._cancel.wait(self.request.recording_s):
                request_stop()

        self._thread = threading.Thread(target=play, name="motion-play", daemon=True)
        self._thread.start()
        try:
            yield self
        finally:
            self._cancel.set()
            self._thread.join(timeout=5.0)

    def _wait_ready(self, ready: Callable[[], bool]) -> bool:
        why = wait_for_streams(ready, self._cancel, "the plan", READY_TIMEOUT_S)
        if why is not None:
            self.error = MotionError(f"{why}; the plan did not play")
        return why is None

    def finish(self) -> int:
        """After the recording: the host instant the plan started; raises why it did not play."""
        if self.error is not None:
            raise self.error
        if self.starts_ns is None:
            raise MotionError("the recording stopped before the plan started; it did not play")
        return self.starts_ns
