"""``station demo``: the whole station on simulated hardware, scored against its ground truth.

Starts the simulated station of the bundled ``sim`` configuration (``station/configs/sim.toml``: a fake UR
controller process whose RTDE stream the ``ur_rtde`` driver reads, and a synthetic camera rendering a ChArUco
board), records about 20 s to a temporary MCAP, calibrates it (board detection, CHESS, refinement, validation),
writes the report, and prints estimate, ground truth and errors. ``--poses-only`` skips the devices and images:
it simulates the two pose streams directly and runs the ``calibrate-poses`` path. ``--setup eye-to-hand`` does the
same for a camera on a stand and the board on the flange (``sim_eye_to_hand``), scoring ``base_T_camera``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from station.commands.flags import add_overwrite

if TYPE_CHECKING:
    from station.config import StationConfig

#: the bundled simulated stations (``station/configs/``, read with importlib.resources: an installed wheel has them)
DEFAULT_CONFIG = Path("sim")
#: the simulated station of ``--setup eye-to-hand``: the camera on a stand, the board on the flange
EYE_TO_HAND_CONFIG = Path("sim_eye_to_hand")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from calib.options import SETUPS

    parser.add_argument("--duration", type=float, default=20.0, help="seconds to record (default 20)")
    parser.add_argument(
        "--config",
        type=Path,
        help="station configuration, a file or a bundled name (default sim; sim_eye_to_hand for eye-to-hand)",
    )
    parser.add_argument(
        "--setup",
        choices=SETUPS,
        default=SETUPS[0],
        help="eye-to-hand: a fixed camera and the board on the flange (result base_T_camera, flange_T_target)",
    )
    parser.add_argument("--report", type=Path, default=Path("demo-report"), help="report folder (default demo-report)")
    parser.add_argument(
        "--keep", type=Path, metavar="FILE|DIR", help="keep the recording here (--poses-only: the pose files, a folder)"
    )
    add_overwrite(parser, "the report's files and the kept recording (or pose files)")
    parser.add_argument("--poses-only", action="store_true", help="simulate pose streams only (no devices)")
    parser.add_argument("--seed", type=int, help="random seed of the simulated world (--poses-only)")
    parser.add_argument(
        "--motion",
        metavar="auto|PLAN.json",
        help="move the simulated robot by a plan instead of the scripted orbit: 'auto' plans it (bootstrap, plan, "
        "execute over ur_rtde's RTDEControlInterface, calibrate)",
    )


def run(args: argparse.Namespace) -> int:
    from station.commands import checks
    from station.errors import ConfigError

    if not 5.0 <= args.duration <= 600.0:
        raise ConfigError(f"--duration must be between 5 and 600 s, got {args.duration}")
    checks.non_negative("--seed", args.seed)
    checks.folder("--report", args.report)
    if args.poses_only:
        checks.new_files_in("--keep", args.keep, ("hand.tum", "eye.tum"), args.overwrite)
        return _poses_only(args)
    from station.report.html import REPORT_FILES

    checks.new_file("--keep", args.keep, args.overwrite)
    checks.new_files_in("--report", args.report, REPORT_FILES, args.overwrite)
    return _station(args)


def _station(args: argparse.Namespace) -> int:
    from calib.setups import Setup
    from station.calibration.calibrate import calibrate_recording
    from station.commands.calibrate import present
    from station.commands.progress import ProgressLine
    from station.commands.record_print import record_and_print
    from station.config import config_source, load_config
    from station.errors import ConfigError

    eye_to_hand = args.setup == Setup.EYE_TO_HAND
    if args.config is None:
        args.config = EYE_TO_HAND_CONFIG if eye_to_hand else DEFAULT_CONFIG
    config = load_config(args.config, [])
    if config.setup != args.setup and eye_to_hand:
        raise ConfigError(f"{args.config} is an {config.setup} station; give an eye-to-hand one or no --config")
    if config.sim is None:
        raise ConfigError(f"{args.config} has no [sim] section: the demo needs simulated devices")
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.keep or Path(tmp) / "demo.mcap"
        name = config_source(args.config).name
        if args.motion:
            request = _motion_request(config, args)
            print(f"1/2 recording the planned motion ({request.plan.t_s[-1]:.0f} s) from the simulated station "
                  f"({name}) ...", flush=True)  # fmt: skip
            record_and_print(config, path, None, force=args.overwrite, progress=_quiet, motion=request)
        else:
            print(f"1/2 recording {args.duration:.0f} s from the simulated station ({name}) ...", flush=True)
            record_and_print(config, path, args.duration, force=args.overwrite, progress=_quiet)
        recorded = time.perf_counter()
        print(f"2/2 calibrating {path.name if args.keep is None else path} ...", flush=True)
        result = calibrate_recording(path, progress=ProgressLine())
        print()
        code = present(result, None, args.report, None, accept_unreliable=True)
    print(f"\nrecorded in {recorded - started:.1f} s, calibrated in {time.perf_counter() - recorded:.1f} s")
    return code


def _motion_request(config: StationConfig, args: argparse.Namespace) -> Any:
    """``--motion`` in the simulation: the demo's flag is the confirmation; ``auto`` always starts with the
    bootstrap wiggle (the configuration's nominal mount is not used), so the demo runs the whole loop."""
    from station.commands.motion import describe, motion_request

    choice = argparse.Namespace(motion=args.motion, duration=args.duration, motion_mode="servoL", dry_run=False)
    request = motion_request(config, choice, confirm=lambda _request: True, bootstrap=True)
    describe(request)
    return request


def _quiet(elapsed_s: float, snapshot: object) -> None:
    return None


def _poses_only(args: argparse.Namespace) -> int:
    import numpy as np

    from calib.pipeline import calibrate
    from calib.posefile import read_pose_file, write_pose_file
    from calib.setups import Setup, frames
    from calib.simulation import World, simulate_streams
    from station.report.scoring import format_comparison
    from station.report.text import format_calibration

    seed = args.seed if args.seed is not None else int(np.random.default_rng().integers(2**31))
    rng = np.random.default_rng(seed)
    world = World.random(rng, setup=args.setup)
    offset = float(rng.uniform(-0.5, 0.5))
    print(f"simulating {args.duration:.0f} s {args.setup}: robot 500 Hz, camera poses 30 Hz, eye noise 0.2 deg / "
          f"0.5 mm, jitter 0.5 ms, seed {seed}")  # fmt: skip
    hand, eye, truth = simulate_streams(world, rng, duration_s=args.duration, time_offset_s=offset, eye_jitter_s=0.0005)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        write_pose_file(folder / "hand.tum", hand, "tum")
        write_pose_file(folder / "eye.tum", eye, "tum")
        started = time.perf_counter()
        hand_file, eye_file = read_pose_file(folder / "hand.tum").stream, read_pose_file(folder / "eye.tum").stream
        cal = calibrate(hand_file, eye_file, setup=Setup(args.setup))
        elapsed = time.perf_counter() - started
    print(format_calibration(cal))
    print()
    names = frames(args.setup)
    print(format_comparison(cal.hand_T_eye, cal.time_offset_s, truth.hand_T_eye, truth.time_offset_s, names.x_name))
    print(f"\ncalibrated in {elapsed:.2f} s" + (f"; pose files kept in {args.keep}" if args.keep else ""))
    return 0
