"""Headless recording: the configured station into one MCAP file, for a duration or until stopped.

The service behind ``station record``, ``station demo`` and the recording benchmarks: open the station (drivers and
simulated twins, :func:`station.devices.open_station`), read each device in a process of its own
(:class:`~.acquisition.Acquisition`), and write what arrives through a :class:`~.recorder.Recorder`. It prints
nothing; the callers report through its callbacks.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

from station.capture.acquisition import Acquisition
from station.capture.recorder import Recorder, RecordingResult, open_writer
from station.config import StationConfig
from station.devices import Station, open_station
from station.errors import ConfigError, HandEyeError
from station.recording.topics import META_STATION

if TYPE_CHECKING:
    from station.motion.played import Player, PlayRequest
    from station.motion.recorded import MotionRequest, RecordedMotion


def record_session(
    config: StationConfig,
    out: Path,
    duration_s: float | None,
    *,
    force: bool = False,
    progress: Callable[[float, dict[str, dict[str, Any]]], None] | None = None,
    on_start: Callable[[Sequence[str]], None] | None = None,
    stop_on: Callable[[Callable[[], None]], AbstractContextManager[Any]] | None = None,
    motion: MotionRequest | None = None,
    motion_done: Callable[[RecordedMotion], None] | None = None,
    played: PlayRequest | None = None,
    played_done: Callable[[Player], None] | None = None,
) -> RecordingResult:
    """Record the configured station into ``out`` until ``duration_s`` (``None``: until stopped).

    ``on_start(topics)`` is called once the devices stream, just before the recording starts; ``progress`` about
    once a second; ``stop_on(request_stop)`` is entered around the recording (``station record`` stops on
    SIGINT / SIGTERM with it). Returns the recorder's result, whose ``error`` says whether a device failed (the
    file keeps what was recorded). Raises a :class:`HandEyeError` when nothing could be recorded (no file is left
    behind then).

    With ``motion`` the robot executes the plan while recording (:mod:`station.motion.recorded`; a simulated
    station's robot then moves only as commanded): the recording ends after the motion, or at ``duration_s``,
    whichever comes first; ``motion_done(recorded)`` gets the motion after the recording (its
    :meth:`~station.motion.recorded.RecordedMotion.finish` raises a failed motion's error). With ``played`` a
    simulated KUKA controller plays the plan once every stream delivers (:class:`~station.motion.played.Player`)
    and the recording lasts the plan, the lead before it and the rest after it; ``played_done(player)`` gets the
    player after the recording (its :meth:`~station.motion.played.Player.finish` raises why the plan did not
    play).
    """
    if out.is_dir():
        raise ConfigError(f"--out {out} is a directory; give a file name")
    out.parent.mkdir(parents=True, exist_ok=True)
    target = out
    if force and out.exists():
        out = replacement_path(target)  # the old recording is kept until the new one ended with something in it
    rc = config.recorder
    duration_s = _recording_s(duration_s, motion, played)
    writer = open_writer(out, rc, force=force)
    try:
        station = _open(config, motion, played)
    except BaseException:  # also Ctrl-C: the file is not left behind
        writer.close()
        out.unlink(missing_ok=True)  # nothing was recorded: leave no empty file behind
        raise
    with station:
        recorded = None
        if motion is not None:
            from station.motion.recorded import RecordedMotion

            recorded = RecordedMotion.on(station, motion)
        # each device reads in a process of its own (station.capture.acquisition); started from this thread, which
        # outlives them, so they die with this process even after kill -9
        try:
            acquisition = Acquisition(station.streams, read_timeout_s=rc.read_timeout_s).start()
        except BaseException:  # also Ctrl-C: the file is not left behind
            writer.close()
            out.unlink(missing_ok=True)
            raise
        with acquisition:
            recorder = Recorder(acquisition, writer, station.metadata, config=rc)
            if on_start is not None:
                on_start([s.topics.main for s in station.streams])
            stopping = stop_on(recorder.request_stop) if stop_on is not None else nullcontext()
            moving = _moving(station, recorder, recorded, motion_done, played, played_done)
            with stopping, moving:
                try:
                    result = recorder.run(duration_s, progress=progress)
                except HandEyeError:  # a device that did not open, the output that could not be written
                    if writer.messages == 0:
                        out.unlink(missing_ok=True)
                    raise
    if out != target:
        if result.messages == 0:
            out.unlink(missing_ok=True)
            return result
        os.replace(out, target)
        # the file is the target now: an error that named where it was written names where it is
        error = None if result.error is None else result.error.replace(str(out), str(target))
        result = dataclasses.replace(result, path=str(target), error=error)
    return result


def _recording_s(duration_s: float | None, motion: MotionRequest | None, played: PlayRequest | None) -> float | None:
    """How long to record: a motion's plan (checked here, before anything opens) bounds it, a played plan sets it."""
    if played is not None:
        return played.longest_s  # the player stops it once the plan played
    if motion is None:
        return duration_s
    from station.motion.recorded import recording_duration

    return recording_duration(motion, duration_s)


def _open(config: StationConfig, motion: MotionRequest | None, played: PlayRequest | None) -> Station:
    """The station, its robot commanded (a simulated one with a motion) or playing ``played``."""
    if played is None:
        return open_station(config, commanded=motion is not None and config.sim is not None)
    station = open_station(config, played=played.plan)
    station.metadata.setdefault(META_STATION, {})["motion"] = played.metadata()
    return station


def _moving(
    station: Station,
    recorder: Recorder,
    recorded: RecordedMotion | None,
    motion_done: Callable[[RecordedMotion], None] | None,
    played: PlayRequest | None,
    played_done: Callable[[Player], None] | None,
) -> AbstractContextManager[Any]:
    """What moves the robot while recording: a motion executed, a plan played, or nothing."""
    if recorded is not None:
        return recorded.running(recorder.request_stop, motion_done, ready=_all_delivering(recorder))
    if played is not None:
        return _playing(station, played, recorder, played_done)
    return nullcontext()


@contextmanager
def _playing(
    station: Station, request: PlayRequest, recorder: Recorder, done: Callable[[Player], None] | None
) -> Iterator[Player]:
    """The station's played plan started once every stream delivers, the recording stopped after it."""
    from station.motion.played import Player

    assert station.played is not None  # open_station(played=...) made it
    player = Player(request, station.played)
    with player.running(_all_delivering(recorder), recorder.request_stop, recorder.add_end_metadata):
        yield player
    if done is not None:
        done(player)


def replacement_path(path: Path) -> Path:
    """Where a recording that replaces ``path`` is written until it ends (``run.replacing.mcap``): a device that
    does not open, a failure before the first message or a kill leave the old file as it was."""
    return path.with_name(f"{path.stem}.replacing{path.suffix}")


def _all_delivering(recorder: Recorder) -> Callable[[], bool]:
    """True once every stream of ``recorder`` has recorded a sample: the robot may move, the file sees it."""

    def ready() -> bool:
        snapshot = recorder.snapshot()
        return bool(snapshot) and all(s.get("samples", 0) > 0 for s in snapshot.values())

    return ready
