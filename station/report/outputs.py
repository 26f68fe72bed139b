"""Writing a recording's calibration to files: the JSON result, the HTML report, the exports."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from calib.setups import frames
from common.atomic import write_atomic
from station.report.exports import export_texts, write_exports

if TYPE_CHECKING:
    from station.calibration.calibrate import RecordingCalibration


@dataclass(frozen=True)
class WrittenOutputs:
    """What :func:`write_outputs` wrote (``None``: not asked for); ``refused``: the JSON result was not written
    because the result is unreliable and not forced."""

    report: Path | None
    exports: Path | None
    result: Path | None
    refused: bool


def write_outputs(
    result: RecordingCalibration,
    out: Path | None,
    report: Path | None,
    exports_dir: Path | None,
    force: bool,
    hand_frame: str | None = None,
    eye_frame: str = "camera_optical_frame",
    processes: int | None = None,
) -> WrittenOutputs:
    """Write the report (``report`` directory) and exports (``exports_dir``) always, the JSON result (``out``) only
    when the result is reliable or ``force``; ``hand_frame`` default: the result's own parent frame; the report's
    figures are drawn on up to ``processes`` processes (None: one per core), as the detection ran."""
    cal = result.calibration
    hand_frame = hand_frame or frames(cal.setup).x_parent_frame
    report_path = None
    if report is not None:
        from station.report.html import write_report

        texts = export_texts(cal.hand_T_eye, hand_frame, eye_frame, cal.setup)
        report_path = write_report(report, cal, exports=texts, processes=processes, **result.report_inputs())
    if exports_dir is not None:
        write_exports(exports_dir, cal.hand_T_eye, hand_frame, eye_frame, cal.setup)
    refused = bool(result.problems) and not force
    if out is not None and not refused:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(out, json.dumps(result.to_dict(), indent=2) + "\n")
    return WrittenOutputs(report_path, exports_dir, None if refused else out, refused)
