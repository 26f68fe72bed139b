"""``station record --motion auto|PLAN.json [--dry-run] [--yes]``: plan (or load), check, confirm, execute while
recording (docs/motion.md). Nothing moves without ``--yes`` or a typed ``y``; ``--dry-run`` prints the program."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

from station.commands.record_print import record_and_print
from station.config import StationConfig


def motion_request(config: StationConfig, args: argparse.Namespace, *, confirm: Any, bootstrap: bool = False) -> Any:
    """The request for ``--motion``: ``auto`` bootstraps first when the configuration knows no mount, or when
    ``bootstrap`` (recording and calibrating the wiggle, which needs its own confirmation), then plans. A dry run
    or a refused confirmation returns the bootstrap's request (``source == "bootstrap"``)."""
    from station.motion import request as rq

    if args.motion != "auto":
        return rq.file_request(config, Path(args.motion), args.motion_mode)
    if not bootstrap and not rq.needs_bootstrap(config):
        from station.motion.setup import nominal_rig

        rig = nominal_rig(config)
        return rq.planned_request(config, args.duration, args.motion_mode, rig, f"auto ({rig.source})")
    boot = rq.bootstrap_request(config, rq.current_start(config), args.motion_mode)
    describe(boot)
    if args.dry_run or not confirm(boot):
        return boot
    return _bootstrap_then_plan(config, args, boot)


def _bootstrap_then_plan(config: StationConfig, args: argparse.Namespace, boot: Any) -> Any:
    from station.tui.ur_motion import plan_after_bootstrap

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bootstrap.mcap"
        print("stage 1: the bootstrap wiggle", flush=True)
        record_and_print(config, path, None, force=True, progress=None, motion=boot)
        print("stage 2: the plan", flush=True)
        return plan_after_bootstrap(config, path, args.duration, args.motion_mode, "auto (after a bootstrap)")


def describe(request: Any) -> None:
    """The plan, its peaks against the limits, and its predicted sigmas."""
    from station.motion.execute import check_plan

    plan = request.plan
    check = check_plan(plan.t_s, plan.base_T_flanges, request.limits)
    lim = request.limits
    print(f"motion    plan {plan.plan_id} ({request.kind}, {request.source}), {check.duration_s:.1f} s on "
          f"{request.options.host} by {request.options.mode}")  # fmt: skip
    print(f"  peaks   {check.max_speed_m_s:.3f} m/s (limit {lim.tcp_speed_m_s:.3f}), "
          f"{check.max_rot_speed_rad_s:.3f} rad/s ({lim.tcp_rot_speed_rad_s:.3f}), "
          f"{check.max_accel_m_s2:.2f} m/s^2 ({lim.tcp_accel_m_s2:.2f}); abort stops within "
          f"{1000 * lim.stopping_distance_m:.0f} mm")  # fmt: skip
    p = request.predicted
    if p:
        t = ", ".join(f"{v:.4f}" for v in p.get("translation_mm", []))
        r = ", ".join(f"{v:.5f}" for v in p.get("rotation_deg", []))
        off = p.get("offset_ms")
        print(f"  predicted one-sigma: X translation {t} mm, rotation {r} deg, offset "
              f"{'not estimated' if off is None else f'{off:.4f} ms'}")  # fmt: skip


def _ask(question: str) -> bool:
    """``question [y/N]`` on the terminal; no terminal (or not ``y``): not confirmed."""
    if not sys.stdin.isatty():
        print("not confirmed (no terminal to ask; give --yes): nothing moved", file=sys.stderr)
        return False
    return input(f"{question} [y/N] ").strip().lower() in ("y", "yes")


def record_with_motion(config: StationConfig, out: Path, args: argparse.Namespace, *, progress: Any) -> int:
    from station.motion.exports import urscript_servoj

    if config.device("hand").driver == "kuka_udp":
        return _record_played(config, out, args, progress=progress)

    def confirm(request: Any) -> bool:
        return bool(args.yes) or _ask(f"move the robot at {request.options.host} through this plan now?")

    request = motion_request(config, args, confirm=confirm)
    if request.source != "bootstrap":
        describe(request)
    if args.dry_run:
        print("--dry-run: the program (URScript), nothing moves:")
        print(urscript_servoj(request.plan))
        return 0
    if request.source == "bootstrap" or not confirm(request):
        return 1
    # --duration is the plan's; the recording ends with the motion
    record_and_print(config, out, None, force=args.overwrite, progress=progress, motion=request)
    return 0


def _record_played(config: StationConfig, out: Path, args: argparse.Namespace, *, progress: Any) -> int:
    """A KUKA station: the simulated controller plays the plan file while recording (:mod:`station.motion.played`);
    ``--dry-run`` prints its KRL program."""
    from station.errors import ConfigError
    from station.motion.exports import krl_program
    from station.motion.played import PLAYER, play_request

    if args.motion == "auto":
        raise ConfigError(
            f"{config.source}: --motion auto plans and drives a UR; for a KUKA give a plan file "
            f"(station plan --config {config.source} --out plan.json)"
        )
    request = play_request(config, Path(args.motion))
    plan = request.plan
    print(f"motion    plan {plan.plan_id} ({plan.kind}, {request.source}), {plan.duration_s:.1f} s, played by {PLAYER}")
    if args.dry_run:
        print("--dry-run: the program (KUKA KRL), nothing moves:")
        print(krl_program(plan))
        return 0
    if not (args.yes or _ask(f"play this plan on {PLAYER} now?")):
        return 1
    record_and_print(config, out, None, force=args.overwrite, progress=progress, played=request)
    return 0
