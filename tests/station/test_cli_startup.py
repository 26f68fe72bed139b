"""The command line's start-up: a subcommand's parser (``--help``, the choices of its flags) is built from the
light modules (:mod:`calib.options`), without numpy, SciPy or OpenCV; ``calib``'s public names still resolve."""

from __future__ import annotations

import subprocess
import sys

import pytest

import calib
from calib import classic, setups
from calib.options import CLASSIC_METHODS, METHODS, SETUPS

HEAVY = ("numpy", "scipy", "cv2", "calib.pipeline", "calib.corner_pipeline", "calib.setups")


def _modules_after(code: str) -> set[str]:
    """The modules of :data:`HEAVY` loaded by ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport sys\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return set(proc.stdout.split())


@pytest.mark.parametrize("command", ["calibrate", "calibrate-poses", "calibrate-many", "demo"])
def test_a_subcommands_parser_imports_no_numerics(command: str) -> None:
    code = f"from station.cli import build_parser\nbuild_parser([{command!r}, 'x'])"
    assert _modules_after(code) == set()


def test_importing_calib_loads_no_numerics_until_a_heavy_name_is_used() -> None:
    assert _modules_after("import calib\nfrom calib import CalibrationOptions, METHODS") == set()
    assert {"numpy", "calib.pipeline"} <= _modules_after("from calib import calibrate")


def test_the_lazy_names_are_the_modules_own() -> None:
    from calib.pipeline import calibrate
    from calib.result import Calibration
    from calib.streams import PoseStream

    assert (calib.calibrate, calib.Calibration, calib.Setup, calib.PoseStream) == (
        calibrate, Calibration, setups.Setup, PoseStream,
    )  # fmt: skip
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        calib.nothing  # noqa: B018


def test_the_light_choices_name_what_the_modules_take() -> None:
    assert tuple(s.value for s in setups.Setup) == SETUPS
    assert set(CLASSIC_METHODS) == set(classic._HAND_EYE) | set(classic._ROBOT_WORLD)
    assert len(set(METHODS)) == len(METHODS)
