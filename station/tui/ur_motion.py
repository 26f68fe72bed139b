"""The TUI's ``m`` key on a UR station: :class:`URMotionDriver` is the :class:`station.tui.motion.MotionDriver` that
plans like ``station record --motion auto`` and executes over ur_rtde's ``RTDEControlInterface`` while the app
records (:class:`~station.motion.recorded.RecordedMotion`).

A simulated station's robot obeys the commands only when it was opened commanded: give the app
:func:`station_factory` (``StationApp(config, ..., station_factory=station_factory, motion=URMotionDriver(config))``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from station.config import StationConfig
from station.errors import MotionError

if TYPE_CHECKING:
    from station.devices import Station
    from station.motion.recorded import MotionRequest, RecordedMotion
    from station.motion.setup import RoughRig
    from station.tui.motion import MotionEnd, MotionOffer


def station_factory(config: StationConfig) -> Station:
    """:func:`~station.devices.open_station`, a simulated one commanded (its robot stands still until moved)."""
    from station.devices import open_station

    return open_station(config, commanded=config.sim is not None)


def offer_of(request: MotionRequest) -> MotionOffer:
    """What the confirmation screen shows of ``request``."""
    from station.tui.motion import MotionOffer

    predicted = dict(request.predicted) if request.predicted else None
    binding = tuple(str(b) for b in (predicted or {}).pop("binding", ()) or ())
    return MotionOffer(
        plan_id=str(request.plan.plan_id),
        kind=request.kind,
        duration_s=float(request.plan.t_s[-1]),
        source=request.source,
        predicted=predicted,
        binding=binding,
        request=request,
    )


def plan_after_bootstrap(
    config: StationConfig, path: Path, duration_s: float | None, mode: str, source: str
) -> MotionRequest:
    """The plan from the rough rig of the bootstrap recording at ``path`` (``station record --motion auto`` and the
    TUI's ``m`` after the wiggle); a calibration that fails says that the plan starts from it."""
    from common.errors import HandEyeError
    from station.motion import request as rq

    try:
        rig = bootstrap_rig(path)
    except HandEyeError as exc:  # the plan needs the wiggle's rough X: say which stage failed
        raise exc.within("the bootstrap wiggle's recording did not calibrate (the plan starts from it)") from None
    return rq.planned_request(config, duration_s, mode, rig, source)


def bootstrap_rig(path: Path) -> RoughRig:
    """The rough rig of a bootstrap recording (``station plan --bootstrap``, ``station record --motion auto`` and the
    TUI's ``m`` after the wiggle): its calibration (not strict: the wiggle is short and periodic), intrinsics and
    last hand pose (where the robot stands, where the plan starts)."""
    import numpy as np

    from calib.options import CalibrationOptions
    from station.calibration.calibrate import calibrate_recording
    from station.calibration.options import RecordingOptions
    from station.motion.setup import RoughRig

    result = calibrate_recording(path, RecordingOptions(CalibrationOptions(strict=False)))
    cal = result.calibration
    if cal.hand is None:
        raise MotionError(f"the bootstrap recording {path.name} calibrated without its hand stream; plan from a file")
    width, height = result.intrinsics.image_size
    return RoughRig(
        np.asarray(cal.hand_T_eye), np.asarray(cal.base_T_target), np.asarray(cal.hand.poses[-1]),
        np.asarray(result.intrinsics.K), int(width), int(height), f"bootstrap recording {path.name}",
    )  # fmt: skip


class URMotionRun:
    """:class:`station.tui.motion.MotionRun` over a :class:`~station.motion.recorded.RecordedMotion`."""

    def __init__(self, motion: RecordedMotion) -> None:
        self.motion = motion
        self._started = False

    def start(self, request_stop: Callable[[], None]) -> None:
        self._started = True
        self.motion.start(request_stop)

    @property
    def plan_t(self) -> float | None:
        return self.motion.plan_t if self._started else None

    def abort(self) -> None:
        if self._started:
            self.motion.abort()

    def finish(self) -> MotionEnd:
        from station.tui.motion import MotionEnd

        try:
            report = self.motion.finish()
        except MotionError as exc:
            executed = getattr(exc, "report", None)
            return MotionEnd("failed", str(exc), getattr(executed, "ended_at_plan_s", None) or None)
        return MotionEnd(report.outcome, report.reason, report.ended_at_plan_s, report.stop_distance_m)

    def cancel(self) -> None:
        """Nothing moved: release the motion (and the station's motion metadata)."""
        self.motion.finish_unstarted()


class URMotionDriver:
    """Plans on ``config`` (``duration_s``: the plan's, default the configuration's) and runs by ``mode``.

    Without a nominal mount the first offer is the bootstrap wiggle; once it completed into a recording
    (:meth:`recorded`, the app calls it), the next offer is the plan from that recording's rough calibration.
    """

    def __init__(self, config: StationConfig, duration_s: float | None = None, mode: str = "servoL") -> None:
        self.config = config
        self.duration_s = duration_s
        self.mode = mode
        self.bootstrap: Path | None = None  # the completed bootstrap recording the next plan starts from

    def recorded(self, offer: MotionOffer, path: Path) -> None:
        """The app's hook after a completed motion: a bootstrap's recording is what the next plan starts from."""
        if offer.source == "bootstrap":
            self.bootstrap = Path(path)

    def prepare(self) -> MotionOffer:
        """After a completed bootstrap: calibrate its recording and plan from that rough rig; else the plan from
        the nominal mount, or (no mount known) the bootstrap wiggle about where the robot stands."""
        from station.motion import request as rq

        if self.bootstrap is not None:
            path, self.bootstrap = self.bootstrap, None  # a plan from it is offered; refused or run, the next m
            source = f"auto (after the bootstrap {path.name})"  # starts afresh
            return offer_of(plan_after_bootstrap(self.config, path, self.duration_s, self.mode, source))
        return offer_of(rq.auto_request(self.config, self.duration_s, self.mode))

    def begin(self, station: Any, offer: MotionOffer) -> URMotionRun:
        """The run of ``offer`` on ``station`` (checked against the limits: a :class:`MotionError`, nothing moves)."""
        from station.motion.recorded import MotionRequest, RecordedMotion

        request = offer.request
        if not isinstance(request, MotionRequest):
            raise MotionError(f"motion {offer.plan_id} was not planned by this driver; nothing moved")
        if self.config.sim is not None and getattr(station, "ring", None) is None:
            raise MotionError(
                "the simulated station was not opened commanded (station.tui.ur_motion.station_factory): its robot "
                "would not follow the commands; nothing moved"
            )
        return URMotionRun(RecordedMotion.on(station, request))
