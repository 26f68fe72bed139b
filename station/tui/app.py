"""The terminal UI for guided capture: live streams, record, calibrate (``station tui``).

A thin layer over the services the headless commands use: :func:`station.devices.open_station` builds the
devices, :class:`station.capture.recorder.Recorder` records them through
:class:`~station.recording.writer.RecordingWriter`, :func:`station.calibration.calibrate.calibrate_recording`
calibrates and :func:`station.report.html.write_report` writes the report.

Processes (``docs/architecture.md``): every device reads in a process of its own (:mod:`station.capture.acquisition`);
this process holds the UI, the recorder's writer and the coach, and reads live numbers and thinned hand poses
from the acquisition's channel, never from a driver. :class:`CaptureSession` keeps the streams running from the
start to the end of the app; ``r`` starts writing them to an MCAP file at once (nothing is reopened) and ``r``
again stops writing. ``c`` calibrates in a niced process of its own (:mod:`~station.tui.background`), so
the streams and a recording go on meanwhile. ``m`` (with a motion driver, :mod:`station.tui.motion`) plans the
excitation motion, shows it with its predicted one-sigmas, and on ``y`` records while the robot executes it (any
key aborts), then calibrates and shows the achieved one-sigmas beside the predicted ones. The session posts small
event dataclasses through a callback the app turns into Textual messages, and the app's timers read the counters
and redraw at 5 Hz (stream panel) and 1 Hz (coach). The app routes: the coach, the result and the messages panels
(:mod:`.widgets`) own their state in ``reactive`` attributes and draw themselves when it changes.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

from rich.text import Text
from textual import work
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical, VerticalScroll
from textual.widgets import Footer, Header, Static
from textual.worker import Worker, WorkerState, get_current_worker

from drivers.base import ImagePayload
from station.capture.session import (
    CaptureSession,
    RecorderStarted,
    RecordingFinished,
    SessionEvent,
    SessionProblem,
    recording_path,
)
from station.config import StationConfig
from station.devices import Station
from station.errors import StationError
from station.tui.coach import (
    HAND_HELD_DRIVERS,
    hand_held_next_rotation,
    motion_blur_px,
    motion_coverage,
)
from station.tui.messages import (
    CalibrationFinished,
    CalibrationProgress,
    CoachUpdate,
    LogLine,
    MotionEnded,
    MotionPrepared,
    SessionMessage,
    StationOpened,
)
from station.tui.motion import (
    ConfirmMotionScreen,
    MotionDriver,
    MotionEnd,
    MotionOffer,
    MotionRun,
    MotionRunningScreen,
)
from station.tui.outcome import CalibrationOutcome
from station.tui.widgets import CalibrationRow, CoachPanel, MessagesPanel, ResultPanel, StreamPanel, stream_row

log = logging.getLogger(__name__)


#: redraw rate of the stream panel and the progress bar (Hz): high-rate counters are merged, never drawn per sample.
#: (The drivers read in processes of their own: a redraw delays only the hand-over of already buffered samples.)
REDRAW_HZ = 5.0
#: the coach (pose coverage, one board detection) runs this often (s)
COACH_INTERVAL_S = 1.0


class _UILogHandler(logging.Handler):
    """Sends WARNING+ records to the app (not the app's own: those are shown already)."""

    def __init__(self, app: App[Any]) -> None:
        super().__init__(logging.WARNING)
        self.app = app
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        self.addFilter(lambda record: record.name != __name__)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.app.post_message(LogLine(record.levelno, self.format(record)))
        except Exception:  # logging must never raise into the code that logs
            self.handleError(record)


def _writes_to_terminal(handler: logging.Handler) -> bool:
    stream = getattr(handler, "stream", None)
    return type(handler) is logging.StreamHandler and stream in (sys.stderr, sys.stdout, sys.__stderr__, sys.__stdout__)


@dataclasses.dataclass
class _MotionUnderWay:
    """The motion of the recording under way (``m``): its run, its offer, its recording's path, whether it started."""

    run: MotionRun
    offer: MotionOffer
    path: Path
    started: bool = False


class StationApp(App[int]):
    """Guided capture: live stream statistics, a coach, record (``r``), calibrate (``c``), quit (``q``).

    Parameters
    ----------
    config : the station configuration (:func:`station.config.load_config`).
    out_dir : where recordings (``<name>-<time>.mcap``) and reports (``report-<recording>/``) go.
    processes : worker processes of the board detection and of the report's figures (default: all cores).
    preview : stream the devices between recordings (into a discarding sink) so the panels are live.
    station_factory : builds the station from ``config`` (default :func:`station.devices.open_station`).
    motion : plans and runs the ``m`` key's motion (:class:`station.tui.motion.MotionDriver`); None: no ``m`` key.
    """

    TITLE = "hand-eye station"
    CSS_PATH = "app.tcss"
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("r", "toggle_record", "record / stop"),
        Binding("c", "calibrate", "calibrate last recording"),
        Binding("m", "motion", "plan & move"),
        Binding("q", "quit", "quit"),
    ]

    def __init__(
        self,
        config: StationConfig,
        out_dir: Path,
        *,
        processes: int | None = None,
        preview: bool = True,
        station_factory: Callable[[StationConfig], Station] | None = None,
        motion: MotionDriver | None = None,
    ) -> None:
        super().__init__()
        self.station_factory = station_factory
        self.motion_driver = motion
        #: the motion of the recording under way (``m``)
        self._motion: _MotionUnderWay | None = None
        #: the motions of recordings, for their calibration: predicted beside achieved one-sigmas
        self.motions: dict[Path, tuple[MotionOffer, MotionEnd]] = {}
        self.config = config
        self.out_dir = Path(out_dir)
        self.processes = processes
        self.preview = preview
        self.session: CaptureSession | None = None
        self.last_recording: Path | None = None
        self.outcome: CalibrationOutcome | None = None
        self.errors: list[str] = []
        self._station: Station | None = None
        self._station_lock = threading.Lock()
        self._quitting = False
        self._jobs: dict[str, Worker[Any]] = {}
        #: the calibration process started with a recording (station.tui.background.WarmCalibration)
        self._warm: Any = None
        self._warm_lock = threading.Lock()
        self._coach_busy = False
        self._detector: Any = None
        self._frames_recorded = 0
        self.sub_title = f"{config.name} ({config.source})"
        self._log_handler = _UILogHandler(self)
        self._muted: list[logging.Handler] = []
        # Textual replaces sys.stderr by an object without a file descriptor while it runs, and multiprocessing
        # hands sys.stderr's descriptor to its resource tracker when it first starts one (the fake controller,
        # the camera's render worker, the detection pool): start it now, while stderr is still the real one.
        from multiprocessing import resource_tracker

        resource_tracker.ensure_running()

    # -- layout -----------------------------------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        yield Header()
        yield Static("starting the station...", id="status")
        # one scrolling body: on a short terminal the result is read by scrolling, nothing is squeezed
        with VerticalScroll(id="body"):
            yield StreamPanel(id="streams")
            yield CoachPanel(id="coach")
            yield CalibrationRow(id="calib_row")
            with Vertical(id="result_box"):
                yield ResultPanel("no calibration yet", id="result")
        yield MessagesPanel(id="errors")
        yield Footer()

    def on_mount(self) -> None:
        # log records would be written over the screen: while the app runs, warnings go to the messages panel
        root = logging.getLogger()
        self._muted = [h for h in root.handlers if _writes_to_terminal(h)]
        for h in self._muted:
            root.removeHandler(h)
        root.addHandler(self._log_handler)
        self.query_one("#streams", StreamPanel).border_title = "streams"
        self.query_one("#coach", CoachPanel).border_title = "capture coach"
        self.query_one("#result_box").border_title = "calibration"
        self.query_one("#errors").border_title = "messages"
        self.set_interval(1.0 / REDRAW_HZ, self._redraw)
        self.set_interval(COACH_INTERVAL_S, self._tick_coach)
        self._jobs["open"] = self._open_station()

    # -- errors: shown, never swallowed ---------------------------------------------------------------------------
    def show_error(self, message: str) -> None:
        """One line in the messages panel (the newest few are kept) and a notification."""
        log.error("%s", message)
        self.errors.append(message)
        self.query_one("#errors", MessagesPanel).add(Text(message, style="bold red"))
        self.notify(message, severity="error", timeout=8)

    # -- the station and the session ------------------------------------------------------------------------------
    @work(thread=True, group="open", exit_on_error=True)
    def _open_station(self) -> None:
        from common.errors import HandEyeError
        from station.devices import open_station

        try:
            station = (self.station_factory or open_station)(self.config)
        except HandEyeError as exc:
            self.post_message(StationOpened(None, str(exc)))
            return
        with self._station_lock:
            if self._quitting:  # quit while it opened: close it here, nobody else will
                station.close()
                return
            self._station = station
        self.post_message(StationOpened(station, None))

    def on_station_opened(self, message: StationOpened) -> None:
        if message.station is None:
            self._set_status(Text(f"the station did not open: {message.error}", style="bold red"))
            self.show_error(f"the station did not open: {message.error}")
            return
        if self._quitting:
            return
        self.session = CaptureSession(message.station, self.post_session_event, preview=self.preview)
        self._jobs["session"] = self._run_session(self.session)

    def post_session_event(self, event: SessionEvent) -> None:
        """The session's callback (its own thread): hand the event to the UI thread."""
        self.post_message(SessionMessage(event))

    @work(thread=True, group="session", exit_on_error=True)
    def _run_session(self, session: CaptureSession) -> None:
        session.run()

    def on_session_message(self, message: SessionMessage) -> None:
        event = message.event
        if isinstance(event, SessionProblem):
            self.show_error(event.message)
        elif isinstance(event, RecorderStarted):
            if event.mode == "recording":
                self.query_one("#coach", CoachPanel).new_recording()
                self.notify(f"recording to {event.path}")
                if event.path is not None:
                    self._warm_calibration(event.path)
                self._start_motion(event.path)
        elif isinstance(event, RecordingFinished):
            r = event.result
            if event.kept:
                self.last_recording = event.path
                eye = self.session.eye_topic if self.session is not None else None
                self._frames_recorded = int(r.streams.get(eye, {}).get("samples", 0)) if r and eye else 0
            if event.error is not None:
                kept = f"; {event.path} kept ({r.messages if r else 0} messages)" if event.kept else ""
                self.show_error(f"recording stopped: {event.error}{kept}")
            elif r is not None:
                self.notify(f"recorded {r.duration_s:.1f} s, {r.messages} messages to {event.path.name}")
            self._tick_coach()  # the final coverage of this recording
            if self._motion is not None and event.path == self._motion.path:
                self._end_motion(event.path, event.kept)

    # -- key bindings -------------------------------------------------------------------------------------------
    def action_toggle_record(self) -> None:
        session = self.session
        if session is None or self._quitting:
            self.notify("the station is not open yet", severity="warning")
            return
        if session.recording_path is not None or session.mode == "recording":
            session.stop_recording()
            self._set_status("stopping the recording: finalising the file...")
            return
        try:
            session.start_recording(recording_path(self.out_dir, self.config.name))
        except StationError as exc:
            self.show_error(str(exc))

    def action_calibrate(self) -> None:
        if self.last_recording is None:
            self.notify("nothing recorded yet: press r to record", severity="warning")
            return
        running = self._jobs.get("calibrate")
        if running is not None and running.state in (WorkerState.PENDING, WorkerState.RUNNING):
            self.notify("the calibration is still running", severity="warning")
            return
        path = self.last_recording
        self.query_one("#calib_row", CalibrationRow).start()
        self.query_one("#result", ResultPanel).show_text(Text(f"calibrating {path.name}...", style="italic"))
        self._jobs["calibrate"] = self._calibrate(path)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "motion" and self.motion_driver is None:
            return False  # no motion on this station: the key is neither shown nor bound
        return True

    # -- the motion (m) ---------------------------------------------------------------------------------------------
    def action_motion(self) -> None:
        session = self.session
        if self.motion_driver is None:
            return
        if session is None or self._quitting:
            self.notify("the station is not open yet", severity="warning")
            return
        if session.recording_path is not None or session.mode == "recording" or self._motion is not None:
            self.notify("a recording is under way: press r to stop it first", severity="warning")
            return
        if self._planning():
            self.notify("the motion is being planned", severity="warning")
            return
        self.notify("planning the motion (nothing moves before you confirm)")
        self._jobs["motion"] = self._prepare_motion(self.motion_driver)

    def _planning(self) -> bool:
        job = self._jobs.get("motion")
        return job is not None and job.state in (WorkerState.PENDING, WorkerState.RUNNING)

    @work(thread=True, group="motion", exit_on_error=True)
    def _prepare_motion(self, driver: MotionDriver) -> None:
        from common.errors import HandEyeError

        try:
            offer = driver.prepare()
        except HandEyeError as exc:
            self.post_message(MotionPrepared(None, str(exc)))
            return
        self.post_message(MotionPrepared(offer, None))

    def on_motion_prepared(self, message: MotionPrepared) -> None:
        if self._quitting:
            return
        if message.offer is None:
            self.show_error(f"no motion: {message.error}")
            return
        offer = message.offer
        self.push_screen(ConfirmMotionScreen(offer), lambda ok: self._motion_confirmed(offer, bool(ok)))

    def _motion_confirmed(self, offer: MotionOffer, confirmed: bool) -> None:
        session, driver = self.session, self.motion_driver
        if not confirmed:
            self.notify("motion cancelled: nothing moved")
            return
        if session is None or driver is None or self._quitting:
            return
        if session.recording_path is not None or session.mode == "recording":
            self.show_error("motion not started: a recording is under way (press r to stop it, then m)")
            return
        try:
            run = driver.begin(session.station, offer)
        except StationError as exc:
            self.show_error(f"motion refused, nothing moved: {exc}")
            return
        path = recording_path(self.out_dir, self.config.name)
        self._motion = _MotionUnderWay(run, offer, path)
        try:
            session.start_recording(path)
        except StationError as exc:
            self._motion = None
            run.cancel()
            self.show_error(f"motion not started, nothing moved: {exc}")
            return
        self.push_screen(MotionRunningScreen(offer, lambda: run.plan_t, run.abort))

    def _start_motion(self, path: Path | None) -> None:
        """The recording of a confirmed motion writes: the robot may move."""
        motion, session = self._motion, self.session
        if motion is None or motion.started or path != motion.path or session is None:
            return
        motion.started = True
        try:
            motion.run.start(session.stop_recording)
        except StationError as exc:
            self.show_error(f"the motion did not start: {exc}")
            session.stop_recording()

    def _end_motion(self, path: Path, kept: bool) -> None:
        motion, self._motion = self._motion, None
        assert motion is not None
        run, offer = motion.run, motion.offer
        if not motion.started:
            run.cancel()
            self.post_message(MotionEnded(offer, MotionEnd("failed", "the recording did not start"), path, kept))
            return
        self._jobs["motion_end"] = self._finish_motion(run, offer, path, kept)

    @work(thread=True, group="motion_end", exit_on_error=True)
    def _finish_motion(self, run: MotionRun, offer: MotionOffer, path: Path, kept: bool) -> None:
        self.post_message(MotionEnded(offer, run.finish(), path, kept))

    def on_motion_ended(self, message: MotionEnded) -> None:
        if isinstance(self.screen, MotionRunningScreen):
            self.pop_screen()
        end, offer = message.end, message.offer
        text = end.describe(offer)
        if end.outcome == "failed":
            self.show_error(text + ("; the recording is kept" if message.kept else ""))
        else:
            self.query_one("#errors", MessagesPanel).add(
                Text(text, style="bold green" if end.outcome == "completed" else "bold yellow")
            )
        if message.path is None or not message.kept:
            return
        self.motions[message.path] = (offer, end)
        recorded = getattr(self.motion_driver, "recorded", None)  # a driver may plan from this recording next
        if end.outcome == "completed" and callable(recorded):
            recorded(offer, message.path)
        if end.outcome == "completed" and not self._quitting:
            self.last_recording = message.path
            self.action_calibrate()
        else:
            self.notify(f"{message.path.name} kept: press c to calibrate it")

    async def action_quit(self) -> None:
        """Stop a recording cleanly (the file is finalised), stop the workers, close the station, exit."""
        if self._quitting:
            return
        with self._station_lock:
            self._quitting = True
        if self._motion is not None:
            self._motion.run.abort()  # the robot stops before the recording and the devices end
        self._set_status("quitting: finalising and closing the devices...")
        if self.session is not None:
            self.session.shutdown()
        calibrating = self._jobs.get("calibrate")
        if calibrating is not None:
            calibrating.cancel()
        await asyncio.to_thread(self._close_warm)
        for worker in list(self._jobs.values()):
            try:
                await worker.wait()
            except Exception as exc:  # a failed worker was reported when it failed
                log.debug("worker %s: %s", worker.name, exc)
        await asyncio.to_thread(self._close_station)
        self.exit(0)

    def _close_warm(self) -> None:
        with self._warm_lock:
            self._quitting = True  # no new one
        warm = self._take_warm()
        if warm is not None:
            warm.close()

    def _close_station(self) -> None:
        if self.session is not None and not self.session.wait(15.0):
            log.error("the recording session did not stop within 15 s")
        with self._station_lock:
            self._quitting = True
            station, self._station = self._station, None
        if station is not None:
            station.close()

    def on_unmount(self) -> None:
        # however the app ends (q, an error, the test harness): no motion, recording, device or twin outlives it
        motion, self._motion = self._motion, None
        if motion is not None:
            motion.run.abort()
            if motion.started:
                motion.run.finish()
            else:
                motion.run.cancel()
        if self.session is not None:
            self.session.shutdown()
        self._close_warm()
        self._close_station()
        root = logging.getLogger()
        root.removeHandler(self._log_handler)
        for h in self._muted:
            root.addHandler(h)
        self._muted = []

    def on_log_line(self, message: LogLine) -> None:
        style = "bold red" if message.level >= logging.ERROR else "yellow"
        self.query_one("#errors", MessagesPanel).add(Text(message.text, style=style))

    # -- calibration ----------------------------------------------------------------------------------------------
    def _warm_calibration(self, path: Path) -> None:
        """Start the next calibration's process now, beside the recording to ``path`` (from this thread, which
        outlives it), so that its start-up is over when the recording ends; it reads the file as it is written."""
        from station.tui.background import WarmCalibration

        with self._warm_lock:
            if self._warm is None and not self._quitting:
                self._warm = WarmCalibration()
            if self._warm is not None:
                self._warm.follow(path)

    def _take_warm(self) -> Any:
        with self._warm_lock:
            warm, self._warm = self._warm, None
        return warm

    @work(thread=True, group="calibrate", exit_on_error=True)
    def _calibrate(self, path: Path) -> None:
        from common.errors import HandEyeError
        from station.tui.background import CalibrationCancelled, calibrate_in_background

        worker = get_current_worker()
        posted = [0.0]  # when the last progress message was posted

        def progress(stage: str, done: int, total: int) -> None:
            now = time.monotonic()
            if now - posted[0] >= 0.05 or done >= total > 0:  # merged: at most 20 messages a second
                posted[0] = now
                self.post_message(CalibrationProgress(stage, done, total))

        def early(outcome: Any) -> None:  # the result before its report is written: on screen at once
            self.post_message(CalibrationFinished(path, outcome, None))

        def recording() -> bool:  # the calibration runs niced only beside a recording (station.tui.background)
            session = self.session
            return session is not None and session.mode == "recording"

        try:
            outcome = calibrate_in_background(path, self.out_dir, processes=self.processes, progress=progress,
                                              cancelled=lambda: worker.is_cancelled, warm=self._take_warm(),
                                              on_result=early, recording=recording)  # fmt: skip
        except CalibrationCancelled:
            return
        except HandEyeError as exc:
            self.post_message(CalibrationFinished(path, None, str(exc)))
            return
        self.post_message(CalibrationFinished(path, outcome, None))

    def on_calibration_progress(self, message: CalibrationProgress) -> None:
        # the detection reads the frames lazily and does not know their number: the recorder does
        progress = (message.stage, message.done, message.total or self._frames_recorded)
        self.query_one("#calib_row", CalibrationRow).progress = progress

    def on_calibration_finished(self, message: CalibrationFinished) -> None:
        panel = self.query_one("#result", ResultPanel)
        row = self.query_one("#calib_row", CalibrationRow)
        if message.outcome is None:
            row.finish(Text(f"calibration of {message.path.name} refused", style="bold red"))
            panel.refusal = message.error
            self.show_error(f"calibration of {message.path.name}: {message.error}")
            self._show_result()  # the refusal too is on screen at 80x24
            return
        o = message.outcome
        self.outcome = o
        row.finish(Text(f"calibrated {o.path.name}", style="bold green" if not o.problems else "bold yellow"))
        if o.report_error is not None:
            self.show_error(o.report_error)
        panel.motion = self.motions.get(o.path)
        panel.outcome = o
        self._show_result()

    def _show_result(self) -> None:
        """Scroll the body so the calibration's label (which recording) and its box start at the top (on a short
        terminal the streams and the coach are above them): the verdict and the numbers are on screen without the
        operator scrolling."""
        row = self.query_one("#calib_row")
        self.call_after_refresh(self.query_one("#body", VerticalScroll).scroll_to_widget, row, top=True,
                                animate=False)  # fmt: skip

    # -- the coach ------------------------------------------------------------------------------------------------
    def _tick_coach(self) -> None:
        session = self.session
        if session is None or self._coach_busy or self._quitting:
            return
        self._coach_busy = True
        last_frame = self.query_one("#coach", CoachPanel).last_frame
        self._jobs["coach"] = self._coach(session, session.mode == "recording", last_frame)

    @work(thread=True, group="coach", exit_on_error=True)
    def _coach(self, session: CaptureSession, recording: bool, last_frame: int | None) -> None:
        from calib.errors import CalibrationError

        try:
            motion = None
            guide = None
            blur = None
            if session.hand_topic is not None:
                t_ns, poses = session.taps[session.hand_topic].hand_poses()
                motion = motion_coverage(t_ns, poses) if len(t_ns) else None
                if recording and self.config.device("hand").driver in HAND_HELD_DRIVERS:
                    guide = hand_held_next_rotation(t_ns, poses)
                if recording and len(t_ns):
                    blur = self._estimate_blur_px(session, t_ns, poses)
            corners = frame_id = None
            latest = session.taps[session.eye_topic].latest_image() if session.eye_topic else None
            if latest is not None and latest[0] != last_frame:
                frame_id = latest[0]
                corners = self._detect(session, latest[1])
            self.post_message(CoachUpdate(motion, corners, frame_id, next_rotation=guide, blur_px=blur))
        except CalibrationError as exc:
            self.post_message(CoachUpdate(None, None, None, f"coach: {exc}"))

    def _estimate_blur_px(self, session: CaptureSession, t_ns: Any, poses: Any) -> float | None:
        """The coach's motion blur estimate, when the eye camera's exposure (its ``exposure_ms`` option) and focal
        length (its intrinsics) are known; else None."""
        eye = next((d for d in self.config.devices if d.role == "eye"), None)
        exposure_ms = None if eye is None else eye.options.get("exposure_ms")
        spec = next((s for s in session.station.streams if s.topics.main == session.eye_topic), None)
        k = None if spec is None else spec.intrinsics
        if not isinstance(exposure_ms, int | float) or k is None:
            return None
        return motion_blur_px(t_ns, poses, float(k.K[0, 0]), float(exposure_ms) / 1e3)

    def _detect(self, session: CaptureSession, image: ImagePayload) -> int:
        """Corners of the board found in one frame (0 when it is not usable)."""
        if self._detector is None:
            from calib.vision.board import BoardSpec
            from calib.vision.target import TargetDetector

            spec = next(s for s in session.station.streams if s.topics.main == session.eye_topic)
            k = spec.intrinsics
            self._detector = TargetDetector(BoardSpec.from_metadata(self.config.target.as_metadata()),
                                            None if k is None else k.K, None if k is None else k.D)  # fmt: skip
        det = self._detector.detect(image.data)
        return det.n_corners if det.ok else 0

    def on_coach_update(self, message: CoachUpdate) -> None:
        self._coach_busy = False
        if message.error is not None:
            self.show_error(message.error)
            return
        session = self.session
        recording = session is not None and session.mode == "recording"
        frames = None
        if recording and session is not None and session.eye_topic is not None:
            frames = int(session.snapshot().get(session.eye_topic, {}).get("samples", 0))
        self.query_one("#coach", CoachPanel).observe(message, recording, frames)

    # -- the redraw -----------------------------------------------------------------------------------------
    def _set_status(self, text: str | Text) -> None:
        self.query_one("#status", Static).update(text, layout=False)  # one line, always

    def _redraw(self) -> None:
        self.query_one("#calib_row", CalibrationRow).draw()
        session = self.session
        if session is None or self._quitting:
            return
        snap = session.snapshot()
        rows = []
        for spec in session.station.streams:
            topic = spec.topics.main
            tap = session.taps[topic]
            rows.append(stream_row(topic, snap.get(topic, {"device": spec.name}), tap.live(), tap.nominal_rate_hz))
        mode = session.mode
        panel = self.query_one("#streams", StreamPanel)
        panel.show(rows)
        title = f"streams: {mode}" + (" (live, not recorded)" if mode == "preview" else "")
        if panel.border_title != title:
            panel.border_title = title
        if mode == "recording":
            path = session.recording_path
            status = Text("● REC ", style="bold red")
            status.append(f"{session.elapsed_s():6.1f} s  {path}   ", style="bold")
            status.append("r: stop", style="dim")
        elif mode == "preview" and self._planning():
            status = Text("planning the motion: nothing moves before you confirm it", style="bold yellow")
        elif mode == "preview":
            status = Text("preview (not recording)  ", style="bold green")
            last = f"last recording {self.last_recording.name}   " if self.last_recording else ""
            move = "m: plan & move  " if self.motion_driver is not None else ""
            status.append(f"{last}r: record  c: calibrate  {move}q: quit   out: {self.out_dir}", style="dim")
        else:
            status = Text(mode, style="bold yellow")
            if self.errors:
                status.append(f"  {self.errors[-1]}", style="red")
        self._set_status(status)
