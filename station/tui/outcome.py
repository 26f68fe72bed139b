"""A calibration for the terminal UI: run the service on a recording, write its report, return the texts to show."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from calib.result import Calibration
    from station.calibration.ahead import Ahead
    from station.recording.reader import Recording

from common.atomic import write_atomic
from common.errors import OutputWriteError


# -- calibration ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationOutcome:
    """What the calibration worker hands the UI: texts to show and the files written."""

    path: Path
    summary: str
    problems: tuple[str, ...]
    comparison: str | None
    exports: tuple[str, ...]
    report: Path | None
    result_json: Path | None
    report_error: str | None
    #: the result in a few short lines (X, offset, their one-sigmas, the truth errors): shown first
    headline: tuple[str, ...] = ()
    #: verdict of the result: "OK" or "UNRELIABLE"
    verdict: str = "OK"
    #: the one-sigmas as numbers (:func:`achieved_sigmas`), None without an uncertainty
    sigmas: dict[str, Any] | None = None
    #: the result before its report: the report and result.json are still being written
    report_pending: bool = False


_NAN = re.compile(r"[+-]?\bnan\b(?: ?(?:px|ms|mm|deg|ppm)\b)?", re.IGNORECASE)


def unknown_for_nan(text: str) -> str:
    """``text`` with every number that is not one ("nan", "± nan px") said as "unknown" (no "nan" on screen)."""
    return _NAN.sub("unknown", text)


#: the modules :func:`calibrate_and_report` imports (tests/station/test_tui.py holds the two lists together)
SERVICE_MODULES = (
    "station.calibration.calibrate",
    "station.report.exports",
    "station.report.html",
    "station.report.scoring",
    "station.report.text",
)


def load_modules() -> None:
    """Import :data:`SERVICE_MODULES` (with numpy, SciPy, OpenCV and matplotlib: 2.3-3.1 s of CPU in a fresh
    interpreter, where refusing a 4 s live recording takes 0.25-0.47 s and calibrating an 8 s one 6 s), so that a
    caller pays this start-up before it lowers its priority (:mod:`station.tui.background`)."""
    import importlib

    for name in SERVICE_MODULES:
        importlib.import_module(name)


def calibrate_and_report(
    path: Path,
    out_dir: Path,
    *,
    processes: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    on_result: Callable[[CalibrationOutcome], None] | None = None,
    scanned: Recording | None = None,
    ahead: Ahead | None = None,
) -> CalibrationOutcome:
    """Calibrate the recording at ``path``, write its report to ``out_dir/report-<stem>/`` (and ``result.json``
    there when the result is reliable) and return the texts to show.

    ``on_result``: called with the outcome before the report is written (``report_pending``): its figures cost
    more than the calibration of a minute's recording, and the result need not wait for them. ``scanned``: the
    recording at ``path`` already scanned (read while it was written: :mod:`station.recording.follow`), ``ahead``: what
    was solved of it meanwhile (:mod:`station.calibration.ahead`).

    Raises the project's errors (:class:`StationError`, :class:`calib.errors.CalibrationError`) unchanged.
    """
    from station.calibration.calibrate import calibrate_recording
    from station.report.exports import export_texts
    from station.report.html import write_report
    from station.report.scoring import format_comparison_compact
    from station.report.text import format_calibration

    # the held-out folds' reprojection (result.json only) after the result is on screen
    result = calibrate_recording(path, processes=processes, progress=progress, heldout_later=on_result is not None,
                                 scanned=scanned, ahead=ahead)  # fmt: skip
    cal = result.calibration
    det = result.detections
    intr = result.intrinsics
    head = [
        f"recording  {path.name}  ({result.hand_topic}, {result.eye_topic})",
        f"detection  {det.summary()}, {det.frames_per_s:.1f} frames/s on {det.processes} processes",
        f"intrinsics {result.intrinsics_source}: fx {intr.fx:.1f} fy {intr.fy:.1f} px",
    ]
    if result.reprojection is not None:
        r = result.reprojection.summary()
        head.append(f"reprojection through the chain: rms {r['overall_rms_px']:.2f} px over {r['frames']} frames")
    summary = unknown_for_nan("\n".join([*head, format_calibration(cal)]))
    comparison = None
    if result.truth is not None:
        comparison = format_comparison_compact(cal.hand_T_eye, cal.time_offset_s, result.truth.hand_T_eye,
                                               result.truth.time_offset_s)  # fmt: skip
    texts = export_texts(cal.hand_T_eye)
    exports = tuple(texts[k] for k in ("ros2", "ur_tcp") if k in texts)
    truth = None if result.truth is None else (result.truth.hand_T_eye, result.truth.time_offset_s)
    headline = tuple(unknown_for_nan(line) for line in result_headline(cal, truth))
    outcome = CalibrationOutcome(path, summary, tuple(result.problems), comparison, exports, None, None, None,
                                 headline, "UNRELIABLE" if result.problems else "OK",
                                 achieved_sigmas(cal.uncertainty), report_pending=True)  # fmt: skip
    if on_result is not None:
        on_result(outcome)
        result = result.with_heldout()
    folder = out_dir / f"report-{path.stem}"
    report = result_json = None
    report_error = None
    try:
        report = write_report(folder, cal, exports=texts, processes=processes, **result.report_inputs())
        if not result.problems:
            result_json = folder / "result.json"
            write_atomic(result_json, json.dumps(result.to_dict(), indent=2) + "\n")
    except OutputWriteError as exc:  # a file of the report or the result: the previous one is kept
        report_error = str(exc)
    except OSError as exc:  # the folder itself
        report_error = f"cannot write the report to {folder}: {exc.strerror or exc}"
    return dataclasses.replace(
        outcome, report=report, result_json=result_json, report_error=report_error, report_pending=False
    )


def result_headline(cal: Calibration, truth: tuple[NDArray[np.float64], float] | None = None) -> list[str]:
    """X (translation mm, rotation vector deg) and the offset with their one-sigmas, and the errors against
    ``truth`` (``hand_T_eye``, offset s) when known, in lines of at most 70 characters: what an 80x24 terminal
    shows of a result without scrolling."""
    import numpy as np

    from calib import se3
    from calib.setups import frames

    def vec(v: NDArray[np.float64], digits: int = 3) -> str:
        return "[" + ", ".join(f"{x:7.{digits}f}" for x in v) + "]"

    def sig(v: NDArray[np.float64]) -> str:
        return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"

    x = cal.hand_T_eye
    u = cal.uncertainty
    name = frames(cal.setup).x_name
    t_line = f"{name:<11} t {vec(x[:3, 3] * 1e3)} mm"
    r_line = f"{'':<11} r {vec(np.rad2deg(se3.rotvec_from_matrix(x[:3, :3])))} deg"
    off = f"{'offset':<11} {cal.time_offset_s * 1e3:+.3f} ms"
    if u is not None:
        t_line += f"   ± {sig(u.translation_m * 1e3)}"
        r_line += f"  ± {sig(np.rad2deg(u.rotation_rad))}"
        if u.time_offset_s:
            off += f" ± {u.time_offset_s * 1e3:.3f} ms"
    lines = [t_line, r_line, off + "   (one sigma after ±)" if u is not None else off]
    if truth is not None:
        from station.report.scoring import score

        s = score(x, cal.time_offset_s, truth[0], truth[1])
        lines.append(f"{'vs truth':<11} error {s.translation_error_mm:.3f} mm, {s.rotation_error_deg:.4f} deg, "
                     f"{s.offset_error_ms:+.3f} ms")  # fmt: skip
    return lines


def achieved_sigmas(uncertainty: Any) -> dict[str, Any] | None:
    """A calibration's one-sigmas (:class:`calib.uncertainty` result with ``translation_m``, ``rotation_rad``,
    ``time_offset_s``) in the units of :attr:`station.tui.motion.MotionOffer.predicted`; None without one."""
    if uncertainty is None:
        return None
    offset = getattr(uncertainty, "time_offset_s", None)
    return {
        "translation_mm": [float(v) * 1e3 for v in uncertainty.translation_m],
        "rotation_deg": [math.degrees(float(v)) for v in uncertainty.rotation_rad],
        "offset_ms": None if offset is None else float(offset) * 1e3,
    }
