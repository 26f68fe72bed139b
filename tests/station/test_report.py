"""The HTML calibration report: every section present, figures embedded and saved, with and without options."""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import re
from collections import Counter
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from calib.options import CalibrationOptions
from calib.pipeline import calibrate
from calib.result import Calibration
from calib.simulation import GroundTruth, World
from calib.streams import PoseStream
from calib.validation import (
    PredictionValidation,
    ReprojectionValidation,
)
from common.errors import OutputWriteError
from station.report.exports import export_texts
from station.report.html import SECTIONS, write_report
from tests.diskfull import fill_disk_for_results
from tests.station.support.report_inputs import D, K

FIGURE_SECTIONS = ("sync", "correlation", "recovery", "residuals", "prediction", "coverage")


def _sections(page: str) -> dict[str, str]:
    found = dict(re.findall(r'<section id="([a-z]+)">(.*?)</section>', page, flags=re.S))
    assert list(found) == list(SECTIONS)
    return found


def _check_png(data: bytes) -> None:
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    img = matplotlib.image.imread(io.BytesIO(data), format="png")
    assert img.shape[0] > 200 and img.shape[1] > 800
    assert float(np.std(img)) > 0.01  # not a blank canvas


def _embedded(body: str) -> bytes | None:
    m = re.search(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', body)
    return None if m is None else base64.b64decode(m.group(1))


def _self_contained(page: str) -> None:
    for ref in re.findall(r'(?:src|href)="([^"]*)"', page):
        assert ref.startswith(("data:image/png;base64,", "#")), ref
    assert "http://" not in page and "https://" not in page and "<link" not in page


def test_full_report_has_every_section_figure_and_export(
    tmp_path: Path,
    refined: Calibration,
    sim: tuple[PoseStream, PoseStream, GroundTruth, World],
    validations: tuple[PredictionValidation, ReprojectionValidation],
) -> None:
    pred, rep = validations
    exports = export_texts(refined.hand_T_eye, "flange", "cam")
    detections = {"frames_total": 450, "frames_ok": 431, "reasons": Counter({"board not found": 15, "blur": 4}),
                  "throughput_fps": 61.5}  # fmt: skip
    index = write_report(
        tmp_path / "rep", refined, detections=detections, intrinsics={"K": K, "D": D, "rms": 0.27},
        prediction=pred, reprojection=rep, truth=sim[2], exports=exports,
    )  # fmt: skip
    assert index == tmp_path / "rep" / "index.html"
    page = index.read_text(encoding="utf-8")
    _self_contained(page)
    sections = _sections(page)
    for key in FIGURE_SECTIONS:
        data = _embedded(sections[key])
        assert data is not None, f"section {key} has no figure: {sections[key][:300]}"
        _check_png(data)
        assert (tmp_path / "rep" / f"fig_{key}.png").read_bytes() == data
    for text in exports.values():
        assert f"<pre>{html.escape(text)}</pre>" in sections["exports"]
    result = sections["result"]
    assert "Errors against the ground truth" in result and "Reprojection through the chain" in result
    assert "board not found" in result and "0.270 px" in result and "431 of 450" in result
    assert "Camera-pose prediction, eq. (18)" in result
    for row in ("observability (one-sigma)", "translation weakest along hand", "pose convention", "eye fixed frame"):
        assert row in result, row
    assert '<header class="ok">' in page and ">OK<" in page  # clean simulated data: no warnings


def test_minimal_report_says_what_is_missing(tmp_path: Path, refined: Calibration) -> None:
    page = write_report(tmp_path, refined).read_text(encoding="utf-8")
    _self_contained(page)
    sections = _sections(page)
    assert _embedded(sections["prediction"]) is None and "not computed" in sections["prediction"]
    for key in ("sync", "correlation", "recovery", "residuals", "coverage"):
        assert _embedded(sections[key]) is not None, key
    assert not (tmp_path / "fig_prediction.png").exists()
    assert "ros2 run tf2_ros static_transform_publisher" in sections["exports"]  # default exports
    assert "ground truth" not in sections["result"]


def test_classic_and_fixed_offset_results(
    tmp_path: Path, sim: tuple[PoseStream, PoseStream, GroundTruth, World]
) -> None:
    hand, eye, truth, _ = sim
    classic = calibrate(hand, eye, CalibrationOptions(method="tsai"))
    sections = _sections(write_report(tmp_path / "tsai", classic, truth=truth).read_text(encoding="utf-8"))
    assert "does not recover" in sections["recovery"] and _embedded(sections["recovery"]) is None
    for key in ("sync", "correlation", "residuals", "coverage"):
        assert _embedded(sections[key]) is not None, key
    fixed = calibrate(hand, eye, CalibrationOptions(method="chess", time_offset_s=truth.time_offset_s))
    assert fixed.offset_estimate is None and fixed.refinement is None
    sections = _sections(write_report(tmp_path / "fixed", fixed).read_text(encoding="utf-8"))
    assert "kept fixed" in sections["correlation"] and _embedded(sections["correlation"]) is None
    for key in ("sync", "recovery", "residuals", "coverage"):  # sync from the streams themselves
        assert _embedded(sections[key]) is not None, key
    assert "(given, not estimated)" in sections["result"]


def test_warnings_are_prominent(
    tmp_path: Path, refined: Calibration, validations: tuple[PredictionValidation, ReprojectionValidation]
) -> None:
    quality = dataclasses.replace(refined.quality, warnings=("the hand's rotation axes span only 3.0 deg",))
    cal = dataclasses.replace(refined, quality=quality)
    _, rep = validations
    bad = dataclasses.replace(rep, overall_rms_px=3.5)
    page = write_report(tmp_path, cal, reprojection=bad, detections={"frames_total": 100, "frames_ok": 20}).read_text(
        encoding="utf-8"
    )
    assert '<header class="warn">' in page and "3 warnings" in page
    box = re.search(r'<div class="warnings">(.*?)</div>', page, flags=re.S)
    assert box is not None
    assert "span only 3.0 deg" in box.group(1) and "3.50 px RMS" in box.group(1) and "20 of 100" in box.group(1)
    assert "intrinsics" not in box.group(1)


def test_result_without_streams_still_reports(tmp_path: Path, refined: Calibration) -> None:
    bare = dataclasses.replace(refined, hand=None, eye=None, offset_estimate=None, recovered=None, refinement=None)
    page = write_report(tmp_path, bare).read_text(encoding="utf-8")
    sections = _sections(page)
    for key in ("sync", "recovery", "coverage", "correlation"):
        assert _embedded(sections[key]) is None and '<p class="note">' in sections[key], key
    assert _embedded(sections["residuals"]) is not None


def test_a_full_disk_leaves_the_previous_report_whole(
    tmp_path: Path, refined: Calibration, monkeypatch: pytest.MonkeyPatch
) -> None:
    index = write_report(tmp_path, refined)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    fill_disk_for_results(monkeypatch, limit=1000)
    with pytest.raises(OutputWriteError, match="No space left on device"):
        write_report(tmp_path, refined)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert index.read_text(encoding="utf-8").rstrip().endswith("</html>")


def test_the_figures_drawn_in_parallel_are_those_drawn_in_one_process(
    refined: Calibration, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import os
    import threading

    from station.report import charts

    alone = charts.render_figures(refined, None, None, processes=1)
    # each figure notes the process that drew it (the forked workers append to the same file)
    drawn_by = tmp_path / "pids"
    render = charts.render

    def noted(*spec: object) -> object:
        with open(drawn_by, "a") as f:
            f.write(f"{os.getpid()}\n")
        return render(*spec)  # type: ignore[arg-type]

    monkeypatch.setattr(charts, "render", noted)
    others = [t.name for t in threading.enumerate() if t is not threading.current_thread()]
    assert not others, f"threads alive in the test process, so the figures are not forked: {others}"
    parallel = charts.render_figures(refined, None, None, processes=2)
    pids = [int(p) for p in drawn_by.read_text().split()]
    assert len(pids) == len(parallel) and os.getpid() not in pids, "a figure was drawn in the test's process"
    assert [f.key for f in parallel] == [f.key for f in alone]
    assert sum(f.png is not None for f in alone) >= 5
    for a, b in zip(alone, parallel, strict=True):
        assert (a.title, a.note) == (b.title, b.note)
        assert a.png == b.png, f"figure {a.key} differs when drawn in a worker"


def test_the_figures_are_drawn_here_while_another_thread_runs(
    refined: Calibration, monkeypatch: pytest.MonkeyPatch
) -> None:
    import threading

    from station.report import charts

    def no_fork(*args: object, **kwargs: object) -> None:
        raise AssertionError("forked while another thread ran")

    monkeypatch.setattr(charts.multiprocessing, "get_context", no_fork)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        drawn = charts.render_figures(refined, None, None, processes=2)
    finally:
        stop.set()
        other.join()
    assert sum(f.png is not None for f in drawn) >= 5
