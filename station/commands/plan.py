"""``station plan``: the excitation motion of a calibration, planned before moving (docs/motion.md).

Plans a smooth flange trajectory of ``--duration`` seconds (or, with ``--stops N``, a stop-and-go one) that
best determines hand_T_eye and the time offset within the ``[motion]`` limits of the configuration, from a
rough rig: a bootstrap recording (``--bootstrap RUN.mcap``: the short wiggle of ``--bootstrap-plan`` recorded
and calibrated) or the configuration's nominal mount. Writes the plan (JSON), its page (HTML) and programs for
robots without a live link (URScript, KRL, CSV), and prints the predicted one-sigmas and the binding limits.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from station.commands.flags import add_overwrite

if TYPE_CHECKING:
    from calib.motion.information import PredictedSigmas
    from calib.motion.limits import PlanningProblem
    from calib.motion.planner import PlanOutcome
    from station.config import StationConfig

DEFAULT_CONFIG = Path("sim")  # the bundled configuration (station.config.config_source)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help="station configuration, a file or a bundled name (default sim)",
    )
    parser.add_argument("--duration", type=float, help="seconds of motion (default: [motion] duration_s, 30)")
    parser.add_argument("--stops", type=int, default=0, metavar="N", help="plan N stops (stop-and-go; default 0)")
    parser.add_argument("--out", type=Path, default=Path("plan.json"), help="plan file (default plan.json)")
    parser.add_argument("--report", type=Path, help="plan page folder (default: beside --out, <stem>-report)")
    parser.add_argument("--exports", type=Path, help="programs folder (default: beside --out, <stem>-exports)")
    parser.add_argument("--bootstrap", type=Path, metavar="RUN", help="a recording of the bootstrap wiggle")
    parser.add_argument(
        "--bootstrap-plan", action="store_true", help="write stage 1, the short safe wiggle, instead of a plan"
    )
    parser.add_argument(
        "--check", type=Path, metavar="PLAN", help="check a plan file against the configuration's limits, plan nothing"
    )
    parser.add_argument("--seed", type=int, default=0, help="the optimiser's starting phases (default 0)")
    add_overwrite(parser, "the plan file, the page's and the programs' files", old_force=True)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")


def run(args: argparse.Namespace) -> int:
    from station.commands import checks
    from station.config import load_config
    from station.errors import ConfigError
    from station.motion.setup import nominal_rig, plan_options, planning_problem
    from station.tui.ur_motion import bootstrap_rig

    checks.non_negative("--seed", args.seed)
    if args.stops < 0:
        raise ConfigError(f"--stops must be >= 0, got {args.stops}")
    config = load_config(args.config, args.set)
    if args.check is not None:
        return _check(config, args.check)
    _check_outputs(args)
    rig = bootstrap_rig(args.bootstrap) if args.bootstrap else nominal_rig(config)
    problem = planning_problem(config, rig)
    if args.bootstrap_plan:
        return _write_bootstrap(args, config, problem)
    options = plan_options(config, args.duration, args.stops, args.seed)
    from calib.motion.planner import plan_excitation

    print(f"planning {options.duration_s:g} s{f' with {args.stops} stops' if args.stops else ''} from {rig.source} ...")
    outcome = plan_excitation(problem, options)
    compare = _orbit_comparison(config, problem, options.duration_s)
    written = _write_outputs(args, outcome)
    _print_outcome(outcome, compare)
    # the page last: its figures (matplotlib) take seconds, the plan and its numbers are already out
    _write_page(args, outcome, written, rig.source, compare)
    return 0


def _check_outputs(args: argparse.Namespace) -> None:
    """Before planning: the plan file new (or ``--overwrite``), the page and programs folders without the files
    they would get (``--bootstrap-plan`` writes no page)."""
    from station.commands import checks
    from station.motion.exports import EXPORT_FILES
    from station.report.plan_page import PLAN_PAGE_FILES

    checks.new_file("--out", args.out, args.overwrite, inputs=[p for p in (args.bootstrap,) if p is not None])
    exports_dir = args.exports or args.out.with_name(args.out.stem + "-exports")
    checks.new_files_in("--exports", exports_dir, EXPORT_FILES, args.overwrite)
    if not args.bootstrap_plan:
        report_dir = args.report or args.out.with_name(args.out.stem + "-report")
        checks.new_files_in("--report", report_dir, PLAN_PAGE_FILES, args.overwrite)


def _check(config: StationConfig, path: Path) -> int:
    """``--check``: the plan file read (format) and held against the ``[motion]`` limits (and the rig's camera
    when the configuration knows it); one error naming the first limit crossed, else one line."""
    from calib.motion.checks import check_plan
    from station.errors import ConfigError, StationError
    from station.motion.planfile import load_plan
    from station.motion.setup import motion_limits, nominal_rig, planning_problem

    plan = load_plan(path)
    try:
        problem = planning_problem(config, nominal_rig(config))
    except StationError:
        problem = None  # no rig known: the flange and joint limits only
    if problem is not None and problem.robot_model and plan.robot_model and plan.robot_model != problem.robot_model:
        raise ConfigError(f"{path}: planned for a {plan.robot_model}, the configuration has a {problem.robot_model}")
    check_plan(plan, motion_limits(config.motion), problem)
    checked = "flange, joint and camera" if problem is not None else "flange and joint"
    print(f"plan {plan.plan_id} ({path}) keeps every {checked} limit of {config.source}")
    return 0


def _orbit_comparison(
    config: StationConfig, problem: PlanningProblem, duration_s: float
) -> list[tuple[str, PredictedSigmas]]:
    """The scripted orbit of ``station demo`` over the same duration, predicted with the same noise model."""
    import numpy as np

    from calib.motion.planner import scripted_information_sigmas
    from station.sim.world import build_world

    if config.sim is None:
        return []
    world = build_world(config, epoch_ns=0)
    t = np.arange(0.0, duration_s, 1.0 / problem.eye_rate_hz)
    return [("scripted orbit (station demo)", scripted_information_sigmas(problem, world.base_T_flange(t), t))]


def _write_outputs(args: argparse.Namespace, outcome: PlanOutcome) -> dict[str, Path]:
    """The plan file and the programs (the files written, by name)."""
    from station.motion.exports import write_exports
    from station.motion.planfile import save_plan

    plan = outcome.plan
    save_plan(args.out, plan)
    written = write_exports(plan, _exports_dir(args))
    print(f"plan      {args.out}  (id {plan.plan_id}, {plan.kind}, {plan.duration_s:.1f} s, {len(plan)} samples)")
    print(f"programs  {_exports_dir(args)}/ ({', '.join(sorted(written))})")
    return written


def _write_page(
    args: argparse.Namespace,
    outcome: PlanOutcome,
    written: dict[str, Path],
    source: str,
    compare: list[tuple[str, PredictedSigmas]],
) -> None:
    from station.report.plan_page import write_plan_report

    texts = {name: path.read_text() for name, path in written.items()}
    report_dir = args.report or args.out.with_name(args.out.stem + "-report")
    index = write_plan_report(report_dir, outcome, source=source, compare=compare, exports=texts)
    print(f"page      {index}")


def _exports_dir(args: argparse.Namespace) -> Path:
    return Path(args.exports or args.out.with_name(args.out.stem + "-exports"))


def _write_bootstrap(args: argparse.Namespace, config: StationConfig, problem: PlanningProblem) -> int:
    from calib.motion.planner import bootstrap_plan
    from station.motion.exports import write_exports
    from station.motion.planfile import save_plan

    plan = bootstrap_plan(
        problem.base_T_flange_start, robot_model=problem.robot_model, q_start=problem.q_start,
    )  # fmt: skip
    save_plan(args.out, plan)
    exports_dir = args.exports or args.out.with_name(args.out.stem + "-exports")
    written = write_exports(plan, exports_dir)
    print(f"bootstrap {args.out}  (id {plan.plan_id}, {plan.duration_s:.1f} s: +-{plan.info['angle_deg']:.0f} deg, "
          f"+-{plan.info['shift_mm']:.0f} mm about each flange axis)")  # fmt: skip
    print(f"programs  {exports_dir}/ ({', '.join(sorted(written))})")
    return 0


def _print_outcome(o: PlanOutcome, compare: list[tuple[str, PredictedSigmas]]) -> None:
    import numpy as np

    rows = [("this plan", o.predicted), *compare]
    print(f"{'predicted one-sigma':<32}{'X translation (mm)':<26}{'X rotation (deg)':<28}offset (ms)")
    for name, p in rows:
        t = ", ".join(f"{s * 1e3:.4f}" for s in p.translation_m)
        r = ", ".join(f"{np.degrees(s):.5f}" for s in p.rotation_rad)
        off = "not estimated" if p.offset_s is None else f"{p.offset_s * 1e3:.4f}"
        print(f"  {name:<30}{t:<26}{r:<28}{off}")
    binding = ", ".join(o.binding) or "none within 5 %"
    print(f"binding   {binding}; motion scaled to {o.scale:.2f} of the optimum")
    print(f"planned   in {o.plan_time_s:.1f} s ({o.plan_cpu_s:.1f} s CPU)")
