"""Fixtures of the station tests: one simulated calibration (computed once) for the report tests."""

from __future__ import annotations

import numpy as np
import pytest

from calib.pipeline import Calibration, calibrate
from calib.simulation import World, simulate_streams
from calib.validation import PredictionValidation, ReprojectionValidation
from tests.station.report_inputs import Simulation, validations_of


@pytest.fixture(scope="session")
def sim() -> Simulation:
    """15 s of the default world, hand at 250 Hz, eye 25 ms late; (hand, eye, truth, world)."""
    world = World()
    hand, eye, truth = simulate_streams(
        world, np.random.default_rng(11), duration_s=15.0, hand_rate_hz=250.0, time_offset_s=0.025
    )
    return hand, eye, truth, world


@pytest.fixture(scope="session")
def refined(sim: Simulation) -> Calibration:
    hand, eye, _, _ = sim
    return calibrate(hand, eye, "refined")


@pytest.fixture(scope="session")
def validations(refined: Calibration, sim: Simulation) -> tuple[PredictionValidation, ReprojectionValidation]:
    return validations_of(refined, sim)
