"""The methods compared and the simulated experiments: one :class:`Setting` per point on an experiment's axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

METHODS = ("chess", "refined", "chess-linear", "batch", "ethz", "true-offset", "chess-true", "chess-linear-true")
EXPERIMENTS = ("noise", "delay", "interval", "delay-error", "fast", "realistic", "real", "speed")
#: the simulated experiments, in the order they run
SIMULATED = ("noise", "delay", "interval", "fast", "realistic")
#: the paper's own experiments (figs. 5-7), whose runs also give fig. 8 (``delay-error``)
PAPER = ("noise", "delay", "interval")
#: motion speed of the ``fast`` experiment, in multiples of the simulated world's default speed
FAST_SPEED = 10.0
#: every method searches the same offset range (s); the simulated world is quasi-periodic, so keep it finite
MAX_OFFSET_S = 2.0
BASE_RATE_HZ = 100.0
#: Batch gets the relative motions between samples this many steps apart in each stream: the same motions when
#: the rates are equal (as [23] needs); single steps are swamped by the paper's noise levels (0.5 deg per pose
#: against about 1.5 deg of motion per 33 Hz step), which would make the comparison pointless
BATCH_STEP = 10


@dataclass(frozen=True)
class Setting:
    """One simulated configuration; ``x`` is its value on the experiment's axis."""

    x: float
    label: str
    hand_rate_hz: float
    eye_rate_hz: float
    duration_s: float
    offset_s: float | tuple[float, float]  # fixed, or a uniform range drawn per run
    hand_noise: tuple[float, float]  # (rad, m), eq. (17)
    eye_noise: tuple[float, float]
    hand_jitter_s: float = 0.0
    eye_jitter_s: float = 0.0
    clock_drift: float = 0.0
    speed: float = 1.0  # motion speed, multiples of the world's default (:meth:`World.with_speed`)


def paper_setting(
    x: float,
    *,
    noise_mm: float = 0.5,
    noise_deg: float = 0.5,
    delay_samples: int = 30,
    hand_interval: int = 4,
    eye_interval: int = 3,
    duration_s: float = 30.0,
    speed: float = 1.0,
) -> Setting:
    """The paper's simulation: a 100 Hz base trajectory; the camera keeps every ``eye_interval``-th sample, the
    robot every ``hand_interval``-th; the camera is delayed by ``delay_samples`` base samples; eq. (17) noise of
    the same size on both streams."""
    noise = (float(np.deg2rad(noise_deg)), noise_mm * 1e-3)
    return Setting(
        x=x,
        label=f"{x:g}",
        hand_rate_hz=BASE_RATE_HZ / hand_interval,
        eye_rate_hz=BASE_RATE_HZ / eye_interval,
        duration_s=duration_s,
        offset_s=-delay_samples / BASE_RATE_HZ,  # eye stamps late: an eye stamp t was taken at hand time t - delay
        hand_noise=noise,
        eye_noise=noise,
        speed=speed,
    )


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    xlabel: str
    settings: tuple[Setting, ...]
    categorical: bool = False


def _realistic_settings(duration_s: float) -> tuple[Setting, ...]:
    """Station rates with offsets drawn in U(-1, 1) s, timestamp jitter and 50 ppm clock drift."""
    tracker = (float(np.deg2rad(0.05)), 0.00025)
    robot = (float(np.deg2rad(0.01)), 0.00005)
    camera = (float(np.deg2rad(0.2)), 0.0005)
    d = duration_s
    return (
        Setting(0, "robot 500 Hz / camera 30 Hz", 500, 30, d, (-1.0, 1.0), robot, camera, 1e-4, 5e-4, 5e-5),
        Setting(1, "tracker 100 Hz / camera 30 Hz", 100, 30, d, (-1.0, 1.0), tracker, camera, 2e-4, 5e-4, 5e-5),
        Setting(2, "tracker 20 Hz / camera 60 Hz", 20, 60, d, (-1.0, 1.0), tracker, camera, 5e-4, 5e-4, 5e-5),
    )


def build_experiments(quick: bool) -> dict[str, Experiment]:
    """The simulated experiments by name; ``quick``: fewer settings and shorter records."""
    dur = 20.0 if quick else 30.0
    noise = (0.0, 0.5, 1.0) if quick else (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    delay = (0, 60) if quick else (0, 15, 30, 45, 60, 90)
    interval = (3, 8, 16) if quick else (3, 4, 6, 8, 10, 12, 14, 16)
    return {
        "noise": Experiment(
            "noise",
            "Fig. 5: noise sigma_t [mm] = sigma_r [deg] on both streams; delay 30 samples; intervals 3 (camera) / 4",
            "noise [mm] / [deg]",
            tuple(paper_setting(n, noise_mm=n, noise_deg=n, duration_s=dur) for n in noise),
        ),
        "delay": Experiment(
            "delay",
            "Fig. 6: camera delay [base samples at 100 Hz]; noise 0.5 mm / 0.5 deg; intervals 3 / 4",
            "delay [samples]",
            tuple(paper_setting(d, delay_samples=d, duration_s=dur) for d in delay),
        ),
        "interval": Experiment(
            "interval",
            "Fig. 7: robot sampling interval (camera 3); delay 30 samples; noise 0.5 mm / 0.5 deg",
            "robot sampling interval [base samples]",
            tuple(paper_setting(i, hand_interval=i, duration_s=dur) for i in interval),
        ),
        "fast": Experiment(
            "fast",
            f"Fig. 5 at {FAST_SPEED:g}x the motion speed: noise sigma_t [mm] = sigma_r [deg] on both streams; delay "
            "30 samples; intervals 3 / 4",
            "noise [mm] / [deg]",
            tuple(paper_setting(n, noise_mm=n, noise_deg=n, duration_s=dur, speed=FAST_SPEED) for n in noise),
        ),
        "realistic": Experiment(
            "realistic",
            "Station rates: offsets U(-1, 1) s, timestamp jitter, 50 ppm clock drift",
            "configuration",
            _realistic_settings(20.0 if quick else 60.0),
            categorical=True,
        ),
    }
