"""``station bench``: a quick mode of every experiment produces its tables and figures, and the methods rank as
the full runs say (with margins the quick runs meet reliably; every run is seeded, so this is deterministic)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from station.bench.document import render_markdown
from station.bench.experiments import EXPERIMENTS, METHODS
from station.bench.machine import machine_line
from station.bench.options import command_line
from station.bench.results import ExperimentResult
from station.bench.runner import Report, run_all
from station.cli import main

#: every experiment but the real data (``../shared``, tested apart where present)
SIMULATED_AND_SPEED = tuple(e for e in EXPERIMENTS if e != "real")
TIMEOUT_S = 300.0


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Report, str, Path]:
    figures = tmp_path_factory.mktemp("figures")
    report = run_all(SIMULATED_AND_SPEED, runs=2, quick=True, jobs=2, fig_dir=figures, command="station bench --quick")
    return report, render_markdown(report, machine_line()), figures


def _overall(res: ExperimentResult, method: str, metric: str) -> float:
    return float(np.nanmedian(res.medians(method, metric)))


def test_every_experiment_has_its_section_and_figure(quick: tuple[Report, str, Path]) -> None:
    report, text, figures = quick
    for name in SIMULATED_AND_SPEED:
        assert name in report.sections, name
    for title in ("Increasing noise", "Increasing time delay", "sampling interval", "time-delay estimate",
                  "faster motion", "Station rates", "Speed", "claims hold"):  # fmt: skip
        assert title in text
    for fig in (
        "exp_noise", "exp_delay", "exp_interval", "exp_delay_error", "exp_fast", "exp_realistic", "speed_scaling"
    ):  # fmt: skip
        path = figures / f"{fig}.png"
        assert path.is_file() and 5_000 < path.stat().st_size < 200_000, fig
        assert f"figures/{fig}.png" in text
    # the method tables: one row per setting, one column per method
    assert (
        "| noise [mm] / [deg] | chess | refined | chess-linear | batch | ethz | true-offset | chess-true "
        "| chess-linear-true |" in text
    )
    assert "fitted exponent" in text and "975 s" in text


def test_tables_hold_every_method_for_every_setting(quick: tuple[Report, str, Path]) -> None:
    report = quick[0]
    for name in ("noise", "delay", "interval", "fast", "realistic"):
        res = report.results[name]
        for m in METHODS:
            ok = sum(len(v) for v in res.values[m]["rot_deg"])
            failed = sum(res.failures[m])
            assert ok + failed == 2 * len(res.experiment.settings), (name, m)
            assert ok > 0, (name, m)


def test_realistic_rates_rank_as_in_the_full_runs(quick: tuple[Report, str, Path]) -> None:
    res = quick[0].results["realistic"]
    for metric in ("rot_deg", "trans_mm"):
        refined, linear = res.medians("refined", metric), res.medians("chess-linear", metric)
        assert np.all(refined < linear), metric  # the refinement beats linear interpolation at every rate pair
        assert _overall(res, "refined", metric) < 0.5 * _overall(res, "chess-linear", metric)
        # knowing the true offset helps little: the offset estimate is that good
        assert _overall(res, "true-offset", metric) <= 1.5 * _overall(res, "refined", metric)
        # the correspondence-free method is far off when the rates differ (the paper's point)
        assert np.all(res.medians("batch", metric) > 10 * res.medians("chess", metric))
        assert _overall(res, "ethz", metric) > 2 * _overall(res, "refined", metric)


def test_paper_experiments_rank_as_in_the_full_runs(quick: tuple[Report, str, Path]) -> None:
    report = quick[0]
    for name in ("noise", "delay", "interval"):
        res = report.results[name]
        for metric in ("rot_deg", "trans_mm"):
            assert _overall(res, "refined", metric) < 0.5 * _overall(res, "chess", metric), (name, metric)
            # The paper's claim is a ranking: linear interpolation beats Batch when the rates differ, in every
            # setting (the full runs show it by 30x and more; the quick run's 2 runs per setting are noisier).
            batch, linear = res.medians("batch", metric), res.medians("chess-linear", metric)
            assert np.all(np.asarray(batch) > np.asarray(linear)), (name, metric, batch, linear)
    # the time-offset estimate of the refinement is finer than the GCC peak of CHESS
    res = report.results["delay"]
    assert _overall(res, "refined", "offset_ms") < _overall(res, "chess", "offset_ms")


def test_fast_motion_ranks_as_in_the_full_runs(quick: tuple[Report, str, Path]) -> None:
    """Where the motion is fast for the sampling rates, the screw-constrained recovery gives a better X
    translation than linear interpolation, both at the true offset (the paper's claim, where it applies)."""
    res = quick[0].results["fast"]
    low = [i for i, s in enumerate(res.experiment.settings) if s.x <= 0.5]
    screw, linear = res.medians("chess-true", "trans_mm"), res.medians("chess-linear-true", "trans_mm")
    assert len(low) >= 2 and np.all(screw[low] < 0.5 * linear[low]), (screw, linear)


def test_claims_section_states_the_numbers(quick: tuple[Report, str, Path]) -> None:
    claims = quick[0].sections["claims"]
    assert "CHESS better than linear interpolation" in claims
    assert "Batch method when the rates differ" in claims
    assert "ratio of medians" in claims


def test_cli_writes_the_document(tmp_path: Path, shared_dir: Path) -> None:
    doc = tmp_path / "out" / "benchmarks.md"
    assert main(["bench", "--quick", "--only", "real", "--doc", str(doc), "--data", str(shared_dir / "data")]) == 0
    text = doc.read_text(encoding="utf-8")
    assert "## 6. Real data" in text and "station bench --quick --only real" in text
    assert "ethz_robot_arm_real" in text and "ethz_prime_sense_1" in text
    assert str(shared_dir) not in text  # the document names no folder of this machine


def test_real_data_without_the_data_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--quick", "--only", "real", "--data", str(tmp_path / "nothing")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("station bench: error: the real-data experiment needs") and err.count("\n") == 1
    assert "--data DIR" in err


# Run where the project is not on sys.path by folder (cwd is elsewhere): the command must import no module of
# benchmarks/, as an installed wheel has none.
NO_SCRIPTS = """
import sys
from station.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:  # --help
    rc = exc.code
loaded = sorted(n for n, m in sys.modules.items() if "benchmarks" in str(getattr(m, "__file__", None) or ""))
print("exit", rc, "loaded from benchmarks/:", loaded)
"""


def test_bench_runs_without_the_benchmark_scripts(tmp_path: Path) -> None:
    args = ["bench", "--quick", "--runs", "1", "--only", "delay", "--jobs", "2", "--figures", str(tmp_path)]
    proc = subprocess.run([sys.executable, "-c", NO_SCRIPTS, *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=TIMEOUT_S, check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "exit 0 loaded from benchmarks/: []" in proc.stdout
    assert "| delay [samples] | chess | refined |" in proc.stdout  # the tables, computed in worker processes
    assert (tmp_path / "exp_delay.png").is_file()


def test_bench_help_loads_no_benchmark_script(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", NO_SCRIPTS, "bench", "--help"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=TIMEOUT_S, check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "--data DIR" in proc.stdout and "exit 0 loaded from benchmarks/: []" in proc.stdout


def test_cli_rejects_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--runs", "0"]) == 1
    assert "--runs must be at least 1, got 0" in capsys.readouterr().err
    assert main(["bench", "--doc", str(tmp_path)]) == 1
    assert "is a directory" in capsys.readouterr().err


def test_the_recorded_command_names_no_data_folder() -> None:
    argv = ["--quick", "--data", "/x/data", "--only", "real", "--data=/y/data", "--jobs", "2"]
    assert command_line("python benchmarks/paper_experiments.py", argv) == (
        "python benchmarks/paper_experiments.py --quick --only real --jobs 2"
    )
