"""The TUI's calibration after the second ``r``, per stage, in CPU seconds: what its warm process computes between
the request and the result on screen (imports done), with the recording read after it was written ("after") and
read while it was written ("while": a copy of the recording written in ``--pieces`` appends over ``--seconds``
while a :class:`station.recording.follow.RecordingFollower` follows it, the rolling-shutter poses solved ahead by
:class:`station.calibration.ahead.Ahead`), as the warm process does since the 2026-12-25 late-morning round.

Each stage is ``time.process_time`` around the named call (all of this process's threads: the rolling-shutter
correction's too), so the figures hold on a shared machine better than wall time. The two result JSONs are
compared: equal but for the timings and the file's path, or the differing fields are printed.

    python benchmarks/bench_followed.py run60.mcap [--seconds 10] [--pieces 60]
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from common.threads import limit_blas_threads  # noqa: E402

limit_blas_threads()  # as the calibration process does, before numpy loads

#: (module, function, label): where the stages are timed, in the order printed
STAGES = (
    ("station.calibration.reading", "open_inputs", "opening the inputs (scan, clock fit, poses)"),
    ("station.sources.inputs", "open_source", "  the scan"),
    ("station.sources.readers", "fit_recorded_clock", "  the clock fit (raw clocks decoded)"),
    ("station.sources.inputs", "_hand_stream", "  the hand stream (poses decoded, restamped)"),
    ("station.calibration.reading", "detect_recording", "detections (read; frames left detected)"),
    ("station.calibration.recorded", "read_detections", "  the recorded ones decoded"),
    ("station.calibration.calibrate", "correct_rolling_shutter", "rolling-shutter correction"),
    ("station.calibration.calibrate", "calibrate_solver_form", "pose-level pipeline"),
    ("station.calibration.calibrate", "refine_on_corners", "corner-level refinement"),
    ("station.calibration.calibrate", "_validate", "validation (eq. 18, reprojection)"),
)


def _timed(spent: dict[str, float]) -> Callable[[], None]:
    """Wrap every :data:`STAGES` call to add its CPU seconds to ``spent``; returns the undo."""
    undo = []
    for module_name, name, label in STAGES:
        module = importlib.import_module(module_name)
        f = getattr(module, name)

        def timed(*a: Any, _f: Any = f, _label: str = label, **k: Any) -> Any:
            t = time.process_time()
            try:
                return _f(*a, **k)
            finally:
                spent[_label] = spent.get(_label, 0.0) + time.process_time() - t

        setattr(module, name, timed)
        undo.append((module, name, f))
    return lambda: [setattr(m, n, f) for m, n, f in undo]  # type: ignore[func-returns-value]


def _written_while_followed(source: Path, target: Path, seconds: float, pieces: int) -> tuple[Any, Any, float]:
    """``source`` copied to ``target`` in ``pieces`` appends over ``seconds`` while followed; (the recording, what
    was solved ahead, the CPU s spent meanwhile)."""
    from station.calibration.ahead import Ahead
    from station.recording.follow import RecordingFollower

    data = source.read_bytes()
    ahead = Ahead()
    t0 = time.process_time()
    follower = RecordingFollower(target, on_idle=ahead.step)
    with open(target, "wb") as f:
        for k in range(pieces):
            f.write(data[k * len(data) // pieces : (k + 1) * len(data) // pieces])
            f.flush()
            time.sleep(seconds / pieces)
    spent = time.process_time() - t0
    return follower.finish(), ahead, spent


def _run(path: Path, out: Path, scanned: Any = None, ahead: Any = None) -> tuple[dict[str, float], float, Any]:
    """The warm process's calibration of ``path`` up to the result: (CPU s per stage, in all, the result JSON)."""
    from station.tui.outcome import calibrate_and_report

    spent: dict[str, float] = {}
    undo = _timed(spent)
    got: dict[str, float] = {}

    def shown(_: Any) -> None:
        got["cpu"] = time.process_time() - t0

    t0 = time.process_time()
    try:
        outcome = calibrate_and_report(path, out, scanned=scanned, ahead=ahead, on_result=shown)
    finally:
        undo()
    doc = json.loads(outcome.result_json.read_text()) if outcome.result_json else None
    return spent, got["cpu"], doc


def _untimed(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _untimed(v) for k, v in doc.items() if k not in ("elapsed_s", "throughput_fps", "file")}
    return [_untimed(v) for v in doc] if isinstance(doc, list) else doc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", type=Path, help="a finished recording (station record, the TUI)")
    ap.add_argument("--seconds", type=float, default=10.0, help="how long its copy takes to write (default 10)")
    ap.add_argument("--pieces", type=int, default=60, help="in how many appends (default 60)")
    args = ap.parse_args()
    from station.tui.outcome import load_modules

    load_modules()  # the warm process's imports, done before the second r
    with tempfile.TemporaryDirectory() as tmp:
        after, after_cpu, after_doc = _run(args.recording, Path(tmp) / "after")
        target = Path(tmp) / args.recording.name
        scanned, ahead, meanwhile = _written_while_followed(args.recording, target, args.seconds, args.pieces)
        if scanned is None:
            print("the followed recording was not usable: read again (a bug, or the file changed)")
            return 1
        while_, while_cpu, while_doc = _run(target, Path(tmp) / "while", scanned, ahead)
    print("| CPU s | read after | read while written |\n| --- | --- | --- |")
    for _, _, label in STAGES:
        print(f"| {label} | {after.get(label, 0.0):.3f} | {while_.get(label, 0.0):.3f} |")
    print(f"| **to the result on screen** | **{after_cpu:.3f}** | **{while_cpu:.3f}** |")
    print(f"while written: {meanwhile:.2f} CPU s (the scan, the decoding, {len(ahead.rolling_shutter)} rolling-shutter "
          f"solves ahead{'; ' + ahead.failed if ahead.failed else ''})")  # fmt: skip
    same = json.dumps(_untimed(after_doc), sort_keys=True) == json.dumps(_untimed(while_doc), sort_keys=True)
    print("result JSON: " + ("the same (but the timings and the path)" if same else "DIFFERENT"))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
