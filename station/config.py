"""Station configurations: TOML files read with :mod:`tomllib` into checked dataclasses.

A configuration has ``[station]`` (name, output directory, ``setup`` = ``"eye-in-hand"`` or ``"eye-to-hand"``),
``[target]`` (the calibration board as printed),
``[[devices]]`` (name, driver, role ``"hand"`` or ``"eye"``, driver ``options``), optional ``[recorder]``
(queue and crash-safety parameters) and, for a simulated station, ``[sim]`` (seed and the twins' latencies and
clock errors). Unknown keys are refused, so a typo never passes silently; every problem is a
:class:`~station.errors.ConfigError` whose message names the file and the key.

``overrides`` (``--set devices.camera.options.width=640``) change values after parsing: the path is dotted, a
device is addressed by its name, and the value is parsed as a TOML value (a bare word is a string). An override
that replaces a device's driver (``--set devices.robot.driver=kuka_udp``) drops the options the new driver does
not take (they were written for the old one; a warning names them), unless they are overridden too.
"""

from __future__ import annotations

import importlib
import inspect
import logging
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from station.errors import ConfigError

log = logging.getLogger(__name__)
#: drivers that only exist inside a simulated station (they need the simulated world)
SIM_ONLY_DRIVERS = frozenset({"sim_camera"})
ROLES = ("hand", "eye")

_DICTIONARIES = re.compile(r"^DICT_(4X4|5X5|6X6|7X7)_(50|100|250|1000)$|^DICT_ARUCO_ORIGINAL$|^DICT_APRILTAG_\w+$")


@dataclass(frozen=True)
class TargetConfig:
    """The calibration target: ``charuco`` (squares, marker length, OpenCV dictionary) or ``chessboard``."""

    type: str
    squares_x: int = 0
    squares_y: int = 0
    square_length_m: float = 0.0
    marker_length_m: float = 0.0
    dictionary: str = ""
    inner_corners_x: int = 0
    inner_corners_y: int = 0

    def as_metadata(self) -> dict[str, Any]:
        """The ``calibration_target`` metadata record (only the fields of this target type)."""
        keys: tuple[str, ...] = ("inner_corners_x", "inner_corners_y", "square_length_m")
        if self.type == "charuco":
            keys = ("squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary")
        return {"type": self.type, **{k: getattr(self, k) for k in keys}}

    @property
    def center_m(self) -> tuple[float, float, float]:
        """Centre of the board in the target frame (origin at the outer top-left corner), metres."""
        if self.type == "charuco":
            nx, ny = self.squares_x, self.squares_y
        else:
            nx, ny = self.inner_corners_x + 1, self.inner_corners_y + 1
        return (nx * self.square_length_m / 2.0, ny * self.square_length_m / 2.0, 0.0)


@dataclass(frozen=True)
class IntrinsicsConfig:
    """Known camera intrinsics: ``K`` (3, 3) in pixels, plumb_bob ``D`` (5,), image size."""

    K: tuple[tuple[float, float, float], ...]
    D: tuple[float, ...]
    width: int
    height: int


@dataclass(frozen=True)
class DeviceConfig:
    """One device: registry ``driver`` name, ``role``, driver ``options`` and recording details."""

    name: str
    driver: str
    role: str
    options: dict[str, Any] = field(default_factory=dict)
    namespace: str | None = None  # topic namespace; default from recording.default_namespace
    rate_hz: float | None = None  # nominal rate for the statistics; default from options frequency/fps
    intrinsics: IntrinsicsConfig | None = None

    @property
    def nominal_rate_hz(self) -> float | None:
        if self.rate_hz is not None:
            return self.rate_hz
        for key in ("frequency", "fps", "rate_hz"):
            value = self.options.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
                return float(value)
        return None


@dataclass(frozen=True)
class RecorderConfig:
    """Recorder parameters (see :class:`station.capture.recorder.Recorder`)."""

    queue_size: int = 2048
    chunk_size_kib: int = 1024
    compression: str = "zstd"
    flush_interval_s: float = 0.4
    fsync_interval_s: float = 1.0
    read_timeout_s: float = 0.25
    stall_timeout_s: float = 5.0
    #: detect the board in the recorded frames while recording (station.capture.live_detection)
    detect: bool = True
    #: seconds the end of a recording waits for the detection of the frames still queued (the rest is left to
    #: ``station calibrate``)
    detect_catch_up_s: float = 2.0
    #: MiB of encoded frames that may wait for the detection worker; a frame beyond is skipped (and counted), left to
    #: ``station calibrate``
    detect_backlog_mib: float = 8.0


@dataclass(frozen=True)
class SimHandConfig:
    """The hand twin: poses are ``latency_s`` old when sent; the device clock reads ``clock_offset_s`` at start.

    ``rt_priority`` (1..99, 0: normal scheduling) runs the process of the simulated KUKA controller or tracker
    ``SCHED_FIFO``, as the real device is a hard real-time machine (needs the privilege; without it a warning).
    The fake UR controller takes the ``ur_rtde`` device's own ``rt_priority`` option instead.
    """

    latency_s: float = 0.004
    clock_offset_s: float = 3600.0
    rt_priority: int = 0


@dataclass(frozen=True)
class SimEyeConfig:
    """The eye twin.

    ``latency_s`` is exposure to host delivery; ``stamp_error_s`` is how much later than the true exposure the
    camera's stamps are (the error the calibration's time offset absorbs); ``clock_offset_s`` and
    ``drift_ppm`` describe the camera's own clock; ``K`` / ``D`` the simulated lens (default: 70 deg field of
    view, no distortion).
    """

    latency_s: float = 0.045
    stamp_error_s: float = 0.012
    clock_offset_s: float = 100.0
    drift_ppm: float = 15.0
    K: tuple[tuple[float, float, float], ...] | None = None
    D: tuple[float, ...] | None = None


@dataclass(frozen=True)
class SimConfig:
    """A simulated station: world seed and the twins' errors (``random_world``: random X and target pose)."""

    seed: int = 0
    random_world: bool = True
    hand: SimHandConfig = field(default_factory=SimHandConfig)
    eye: SimEyeConfig = field(default_factory=SimEyeConfig)


@dataclass(frozen=True)
class MotionConfig:
    """``[motion]``: what the motion planner (``station plan``) may do and knows of the rig (docs/motion.md).

    ``robot_model`` names the UR arm (``common.ur_kinematics.UR_MODELS``; empty: no kinematic limits, e.g. a
    KUKA); ``nominal_mount = "truth"`` (simulated stations) takes the rough X and target pose from the simulated
    world, else ``hand_T_eye`` / ``base_T_target`` (4x4) give them, else a bootstrap recording must. The limits
    mirror :class:`calib.motion.limits.MotionLimits`; ``corner_noise_px`` is the one-sigma of a detected board corner
    (:class:`calib.motion.limits.CornerNoise`), from which the planner weighs each frame; ``corner_shift_px`` (u, v)
    and ``frame_time_error_ms`` the rms of the errors that persist over seconds (a shift common to a frame's corners,
    an error of its time; ``CornerNoise.shift_px``, ``timing_s``), as ``benchmarks/bench_record_motion.py`` measures
    them on a recording of the station (None: the defaults, the camera twin's on a loaded machine).
    """

    robot_model: str = "UR5e"
    nominal_mount: str = ""
    hand_T_eye: tuple[tuple[float, ...], ...] | None = None
    base_T_target: tuple[tuple[float, ...], ...] | None = None
    start_q_deg: tuple[float, ...] | None = None
    duration_s: float = 30.0
    exposure_ms: float = 8.0
    corner_noise_px: float | None = None  # None: calib.motion.limits.CORNER_NOISE_PX, the camera twin's
    corner_shift_px: tuple[float, ...] | None = None  # None: calib.motion.limits.SHIFT_PX
    frame_time_error_ms: float | None = None  # None: calib.motion.limits.TIMING_S
    view_margin_px: float = 20.0
    max_view_angle_deg: float = 55.0
    min_standoff_m: float = 0.25
    max_standoff_m: float = 0.80
    workspace_half_extent_m: tuple[float, ...] = (0.40, 0.40, 0.30)
    max_speed_m_s: float = 0.5
    max_angular_speed_deg_s: float = 57.3
    max_acceleration_m_s2: float = 1.0
    max_angular_acceleration_deg_s2: float = 229.0
    stopping_distance_m: float = 0.05  # an abort stops the TCP within this distance (station record --motion)


@dataclass(frozen=True)
class StationConfig:
    """A whole station configuration as read from ``source``."""

    source: str
    name: str
    out_dir: str
    target: TargetConfig
    devices: tuple[DeviceConfig, ...]
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    sim: SimConfig | None = None
    raw: dict[str, Any] = field(default_factory=dict)
    setup: str = "eye-in-hand"  # or "eye-to-hand": camera fixed, board on the flange ([station] setup)
    motion: MotionConfig = field(default_factory=MotionConfig)

    def device(self, role: str) -> DeviceConfig:
        """The device with ``role`` (``"hand"`` or ``"eye"``)."""
        for d in self.devices:
            if d.role == role:
                return d
        raise ConfigError(f"{self.source}: no device with role '{role}'")


# -- reading ---------------------------------------------------------------------------------------------------
def bundled_configs() -> dict[str, Traversable]:
    """The ready configurations shipped in the package (``station/configs/*.toml``, their one copy in the
    checkout), by name without ``.toml``: ``sim``, ``sim_kuka``, ..."""
    folder = resources.files("station").joinpath("configs")
    return {f.name.removesuffix(".toml"): f for f in folder.iterdir() if f.name.endswith(".toml")}


def config_source(path: str | Path) -> Path | Traversable:
    """What ``--config path`` reads: the file at ``path`` when there is one; else, for a bare name without a folder
    (``sim`` or ``sim.toml``), the bundled configuration of that name; else ``path`` (which then does not exist)."""
    p = Path(path)
    if p.is_file() or len(p.parts) != 1:
        return p
    return bundled_configs().get(p.name.removesuffix(".toml"), p)


def _read_toml_text(path: str | Path, what: str) -> tuple[str, str]:
    """The text of :func:`config_source` of ``path`` and the name to cite it by; a :class:`ConfigError` naming the
    bundled configurations when there is no such file."""
    source = config_source(path)
    try:
        return source.read_text(encoding="utf-8"), str(source)
    except FileNotFoundError:
        names = ", ".join(sorted(bundled_configs()))
        raise ConfigError(f"no {what} file at {path} (bundled configurations, by name: {names})") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from None


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> StationConfig:
    """Read, override and validate the configuration at ``path``, or the bundled one that a bare name names
    (:func:`config_source`: ``"sim"``).

    Raises
    ------
    ConfigError
        Missing file, TOML syntax error, unknown key, wrong type or value, unknown driver, bad driver option.
    """
    text, source = _read_toml_text(path, "configuration")
    return parse_config(text, source, overrides)


def load_target(path: str | Path) -> TargetConfig:
    """The ``[target]`` table of a TOML file (a station configuration, or a file with only that table; a bare name
    is a bundled configuration, as for :func:`load_config`).

    Raises
    ------
    ConfigError
        Missing file, TOML syntax error, no ``[target]`` table, or a bad value in it.
    """
    text, p = _read_toml_text(path, "target")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    if "target" not in raw:
        raise ConfigError(f"{p}: no [target] table (write it as in station/configs/sim.toml)")
    return _target(_Table(raw["target"], "target", str(p)))


def parse_config(text: str, source: str = "<config>", overrides: Sequence[str] = ()) -> StationConfig:
    """Parse configuration ``text`` (see :func:`load_config`)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    drivers_before = _device_drivers(raw)
    for item in overrides:
        _apply_override(raw, item, source)
    _drop_options_of_replaced_drivers(raw, drivers_before, overrides)
    return _build(raw, source)


def _device_drivers(raw: dict[str, Any]) -> dict[Any, Any]:
    """``{device name: driver}`` of the raw ``[[devices]]`` named by a string (the rest is checked later)."""
    devices = raw.get("devices")
    if not isinstance(devices, list):
        return {}
    return {d["name"]: d.get("driver") for d in devices if isinstance(d, dict) and isinstance(d.get("name"), str)}


def _drop_options_of_replaced_drivers(
    raw: dict[str, Any], drivers_before: dict[str, Any], overrides: Sequence[str]
) -> None:
    """After ``--set devices.NAME.driver=NEW``: remove the options NEW does not document, unless set by an override."""
    for name, driver in _device_drivers(raw).items():
        if name not in drivers_before or driver == drivers_before[name] or not isinstance(driver, str):
            continue
        device = next(d for d in raw["devices"] if isinstance(d, dict) and d.get("name") == name)
        options = device.get("options")
        documented = documented_options(driver)
        if not isinstance(options, dict) or documented is None:
            continue
        prefix = f"devices.{name}.options."
        explicit = {o.partition("=")[0].strip()[len(prefix) :] for o in overrides if o.strip().startswith(prefix)}
        dropped = sorted(k for k in options if k not in documented and k not in explicit)
        for key in dropped:
            del options[key]
        if dropped:
            log.warning(
                "device '%s': driver %s replaced by %s; dropped the options %s does not take: %s (it takes: %s)",
                name, drivers_before[name], driver, driver, ", ".join(dropped), ", ".join(sorted(documented)),
            )  # fmt: skip


def _apply_override(raw: dict[str, Any], item: str, source: str) -> None:
    key, sep, value_text = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {item!r} must look like section.key=value")
    try:
        value = tomllib.loads(f"v = {value_text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = value_text.strip()  # a bare word is a string
    parts = key.strip().split(".")
    node: Any = raw
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):  # [[devices]] addressed by device name
            match = [d for d in node if isinstance(d, dict) and d.get("name") == part]
            if not match:
                names = [d.get("name") for d in node if isinstance(d, dict)]
                raise ConfigError(f"override {item!r}: no device named '{part}' in {source} (devices: {names})")
            node = match[0]
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):
            raise ConfigError(f"override {item!r}: {'.'.join(parts[: i + 1])} is not a table")
    if not isinstance(node, dict):
        raise ConfigError(f"override {item!r}: {'.'.join(parts[:-1])} is not a table")
    node[parts[-1]] = value


class _Table:
    """Typed access to one TOML table that remembers which keys were used, to refuse the others."""

    def __init__(self, data: Any, where: str, source: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: [{where}] must be a table, got {type(data).__name__}")
        self.data, self.where, self.source = data, where, source
        self.used: set[str] = set()

    def _err(self, key: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.source}: [{self.where}] {key}: {msg}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = None, *, required: bool = False) -> Any:
        self.used.add(key)
        if key not in self.data:
            if required:
                raise ConfigError(f"{self.source}: [{self.where}] needs '{key}'")
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            names = " or ".join(k.__name__ for k in kinds)
            raise self._err(key, f"expected {names}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise self._err(key, f"must be finite, got {value}")
        return value

    def number(self, key: str, default: float, lo: float, hi: float) -> float:
        value = float(self.get(key, float, default))
        if not lo <= value <= hi:
            raise self._err(key, f"must be in [{lo}, {hi}], got {value}")
        return value

    def integer(self, key: str, default: int, lo: int, hi: int, *, required: bool = False) -> int:
        value = int(self.get(key, int, default, required=required))
        if not lo <= value <= hi:
            raise self._err(key, f"must be in [{lo}, {hi}], got {value}")
        return value

    def table(self, key: str) -> _Table:
        self.used.add(key)
        return _Table(self.data.get(key, {}), f"{self.where}.{key}", self.source)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used))
            raise ConfigError(f"{self.source}: [{self.where}] unknown key '{unknown[0]}' (known: {known})")


def _build(raw: dict[str, Any], source: str) -> StationConfig:
    root = _Table(raw, "root", source)
    station = root.table("station")
    name = station.get("name", str, "station")
    out_dir = station.get("out_dir", str, "recordings")
    from calib.options import SETUPS

    setup = station.get("setup", str, SETUPS[0])
    if setup not in SETUPS:
        raise ConfigError(f"{source}: [station] setup: must be one of {', '.join(SETUPS)}, got {setup!r}")
    station.done()
    target = _target(root.table("target"))
    devices_raw = root.get("devices", list, [])
    devices = tuple(_device(d, i, source) for i, d in enumerate(devices_raw))
    recorder = _recorder(root.table("recorder"))
    sim = _sim(root.table("sim")) if "sim" in raw else None
    root.used.add("sim")
    motion = _motion(root.table("motion"), sim is not None)
    root.done()
    _check_devices(devices, sim, source)
    return StationConfig(source, name, out_dir, target, devices, recorder, sim, raw, setup, motion)


def _motion(t: _Table, simulated: bool) -> MotionConfig:
    from common.ur_kinematics import UR_MODELS

    d = MotionConfig()
    model = t.get("robot_model", str, d.robot_model)
    if model and model not in UR_MODELS:
        raise t._err("robot_model", f"must be one of {', '.join(UR_MODELS)} (or empty), got {model!r}")
    mount = t.get("nominal_mount", str, "")
    if mount not in ("", "truth"):
        raise t._err("nominal_mount", f"must be 'truth' (simulated stations) or absent, got {mount!r}")
    if mount == "truth" and not simulated:
        raise t._err("nominal_mount", "'truth' needs a simulated station ([sim])")
    extent = _floats(t, "workspace_half_extent_m", (3,)) or d.workspace_half_extent_m
    if not all(0.01 <= v <= 2.0 for v in extent):
        raise t._err("workspace_half_extent_m", f"each must be in [0.01, 2] m, got {list(extent)}")
    start_q = _floats(t, "start_q_deg", (6,))
    shift = _floats(t, "corner_shift_px", (2,))
    if shift is not None and not all(0.0 <= v <= 1.0 for v in shift):
        raise t._err("corner_shift_px", f"each must be in [0, 1] px, got {list(shift)}")
    if start_q is not None and not all(abs(v) <= 360.0 for v in start_q):
        raise t._err("start_q_deg", f"each joint must be within +-360 deg, got {list(start_q)}")
    out = MotionConfig(
        robot_model=model,
        nominal_mount=mount,
        hand_T_eye=_matrix44(t, "hand_T_eye"),
        base_T_target=_matrix44(t, "base_T_target"),
        start_q_deg=start_q,
        duration_s=t.number("duration_s", d.duration_s, 4.0, 600.0),
        exposure_ms=t.number("exposure_ms", d.exposure_ms, 0.0, 100.0),
        corner_noise_px=t.number("corner_noise_px", 0.0, 1e-3, 10.0) if "corner_noise_px" in t.data else None,
        corner_shift_px=shift,
        frame_time_error_ms=(
            t.number("frame_time_error_ms", 0.0, 0.0, 10.0) if "frame_time_error_ms" in t.data else None
        ),
        view_margin_px=t.number("view_margin_px", d.view_margin_px, 0.0, 500.0),
        max_view_angle_deg=t.number("max_view_angle_deg", d.max_view_angle_deg, 5.0, 85.0),
        min_standoff_m=t.number("min_standoff_m", d.min_standoff_m, 0.01, 10.0),
        max_standoff_m=t.number("max_standoff_m", d.max_standoff_m, 0.02, 20.0),
        workspace_half_extent_m=extent,
        max_speed_m_s=t.number("max_speed_m_s", d.max_speed_m_s, 0.001, 3.0),
        max_angular_speed_deg_s=t.number("max_angular_speed_deg_s", d.max_angular_speed_deg_s, 0.1, 720.0),
        max_acceleration_m_s2=t.number("max_acceleration_m_s2", d.max_acceleration_m_s2, 0.001, 20.0),
        max_angular_acceleration_deg_s2=t.number(
            "max_angular_acceleration_deg_s2", d.max_angular_acceleration_deg_s2, 0.1, 5000.0
        ),
        stopping_distance_m=t.number("stopping_distance_m", d.stopping_distance_m, 0.001, 1.0),
    )
    if out.min_standoff_m >= out.max_standoff_m:
        raise t._err("min_standoff_m", f"must be below max_standoff_m ({out.max_standoff_m}), got {out.min_standoff_m}")
    t.done()
    return out


def _matrix44(t: _Table, key: str) -> tuple[tuple[float, ...], ...] | None:
    value = t.get(key, list, None)
    if value is None:
        return None
    try:
        rows = tuple(tuple(float(v) for v in row) for row in value)
    except (TypeError, ValueError):
        raise t._err(key, f"expected a 4x4 array of numbers, got {value!r}") from None
    if len(rows) != 4 or any(len(r) != 4 for r in rows) or not all(math.isfinite(v) for r in rows for v in r):
        raise t._err(key, f"expected a finite 4x4 array, got {value!r}")
    import numpy as np

    m = np.asarray(rows)
    rot = m[:3, :3]
    if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-6 or np.linalg.det(rot) < 0 or rows[3] != (0.0, 0.0, 0.0, 1.0):
        raise t._err(key, "expected a rigid transform: an orthonormal rotation and a last row [0, 0, 0, 1]")
    return rows


def _target(t: _Table) -> TargetConfig:
    kind = t.get("type", str, required=True)
    if kind == "charuco":
        sx = t.integer("squares_x", 0, 2, 100, required=True)
        sy = t.integer("squares_y", 0, 2, 100, required=True)
        square = t.number("square_length_m", 0.0, 1e-4, 1.0)
        marker = t.number("marker_length_m", 0.0, 1e-4, 1.0)
        dictionary = t.get("dictionary", str, required=True)
        if not marker < square:
            raise t._err("marker_length_m", f"must be below square_length_m ({square}), got {marker}")
        if not _DICTIONARIES.match(dictionary):
            raise t._err(
                "dictionary", f"expected an OpenCV ArUco dictionary name like DICT_5X5_100, got {dictionary!r}"
            )
        t.done()
        return TargetConfig("charuco", sx, sy, square, marker, dictionary)
    if kind == "chessboard":
        cx = t.integer("inner_corners_x", 0, 2, 100, required=True)
        cy = t.integer("inner_corners_y", 0, 2, 100, required=True)
        square = t.number("square_length_m", 0.0, 1e-4, 1.0)
        t.done()
        return TargetConfig("chessboard", square_length_m=square, inner_corners_x=cx, inner_corners_y=cy)
    raise t._err("type", f"must be 'charuco' or 'chessboard', got {kind!r}")


def _intrinsics(t: _Table) -> IntrinsicsConfig:
    K = _matrix33(t, "K", required=True)
    D = _floats(t, "D", (4, 5, 8)) or (0.0,) * 5
    width = t.integer("width", 0, 1, 100_000, required=True)
    height = t.integer("height", 0, 1, 100_000, required=True)
    t.done()
    assert K is not None  # required above
    return IntrinsicsConfig(K, D, width, height)


def _matrix33(t: _Table, key: str, *, required: bool = False) -> tuple[tuple[float, float, float], ...] | None:
    value = t.get(key, list, None, required=required)
    if value is None:
        return None
    try:
        rows = tuple(tuple(float(v) for v in row) for row in value)
    except (TypeError, ValueError):
        raise t._err(key, f"expected a 3x3 array of numbers, got {value!r}") from None
    if len(rows) != 3 or any(len(r) != 3 for r in rows) or not all(math.isfinite(v) for r in rows for v in r):
        raise t._err(key, f"expected a finite 3x3 array, got {value!r}")
    if rows[0][0] <= 0 or rows[1][1] <= 0 or rows[2] != (0.0, 0.0, 1.0):
        raise t._err(
            key, f"expected a camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {value}"
        )
    return rows  # type: ignore[return-value]


def _floats(t: _Table, key: str, sizes: tuple[int, ...]) -> tuple[float, ...] | None:
    value = t.get(key, list, None)
    if value is None:
        return None
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise t._err(key, f"expected numbers, got {value!r}") from None
    if len(out) not in sizes or not all(math.isfinite(v) for v in out):
        raise t._err(key, f"expected {' or '.join(map(str, sizes))} finite numbers, got {value!r}")
    return out


def _device(data: Any, index: int, source: str) -> DeviceConfig:
    label = data.get("name", f"#{index + 1}") if isinstance(data, dict) else f"#{index + 1}"
    t = _Table(data, f"devices.{label}", source)
    name = t.get("name", str, required=True)
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_-]{0,31}", name):
        raise t._err("name", f"must be a short identifier (letters, digits, _ or -), got {name!r}")
    driver = t.get("driver", str, required=True)
    role = t.get("role", str, required=True)
    if role not in ROLES:
        raise t._err("role", f"must be 'hand' or 'eye', got {role!r}")
    options = dict(t.get("options", dict, {}))
    namespace = t.get("namespace", str, None)
    rate = t.get("rate_hz", float, None)
    if rate is not None and not 0 < rate <= 100_000:
        raise t._err("rate_hz", f"must be in (0, 100000], got {rate}")
    intrinsics = _intrinsics(t.table("intrinsics")) if "intrinsics" in data else None
    t.used.add("intrinsics")
    t.done()
    return DeviceConfig(name, driver, role, options, namespace, rate, intrinsics)


def _recorder(t: _Table) -> RecorderConfig:
    d = RecorderConfig()
    cfg = RecorderConfig(
        queue_size=t.integer("queue_size", d.queue_size, 16, 1_000_000),
        chunk_size_kib=t.integer("chunk_size_kib", d.chunk_size_kib, 4, 65536),
        compression=t.get("compression", str, d.compression),
        flush_interval_s=t.number("flush_interval_s", d.flush_interval_s, 0.05, 1.0),
        fsync_interval_s=t.number("fsync_interval_s", d.fsync_interval_s, 0.05, 60.0),
        read_timeout_s=t.number("read_timeout_s", d.read_timeout_s, 0.01, 5.0),
        stall_timeout_s=t.number("stall_timeout_s", d.stall_timeout_s, 0.1, 600.0),
        detect=t.get("detect", bool, d.detect),
        detect_catch_up_s=t.number("detect_catch_up_s", d.detect_catch_up_s, 0.0, 600.0),
        detect_backlog_mib=t.number("detect_backlog_mib", d.detect_backlog_mib, 1.0, 4096.0),
    )
    if cfg.compression not in ("zstd", "lz4", "none"):
        raise t._err("compression", f"must be zstd, lz4 or none, got {cfg.compression!r}")
    t.done()
    return cfg


def _sim(t: _Table) -> SimConfig:
    seed = t.integer("seed", 0, 0, 2**63 - 1)
    random_world = t.get("random_world", bool, True)
    h = t.table("hand")
    dh = SimHandConfig()
    hand = SimHandConfig(
        latency_s=h.number("latency_s", dh.latency_s, 0.0, 1.0),
        clock_offset_s=h.number("clock_offset_s", dh.clock_offset_s, 0.0, 1e9),
        rt_priority=h.integer("rt_priority", dh.rt_priority, 0, 99),
    )
    h.done()
    e = t.table("eye")
    de = SimEyeConfig()
    eye = SimEyeConfig(
        latency_s=e.number("latency_s", de.latency_s, 0.0, 1.0),
        stamp_error_s=e.number("stamp_error_s", de.stamp_error_s, -1.0, 1.0),
        clock_offset_s=e.number("clock_offset_s", de.clock_offset_s, 0.0, 1e9),
        drift_ppm=e.number("drift_ppm", de.drift_ppm, -1000.0, 1000.0),
        K=_matrix33(e, "K"),
        D=_floats(e, "D", (4, 5, 8)),
    )
    e.done()
    t.done()
    return SimConfig(seed, random_world, hand, eye)


def _check_devices(devices: tuple[DeviceConfig, ...], sim: SimConfig | None, source: str) -> None:
    from drivers import registry

    known = {e.name for e in registry.entries()}
    names = [d.name for d in devices]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: device names must be unique, got {names}")
    for role in ROLES:
        n = sum(d.role == role for d in devices)
        if n != 1:
            raise ConfigError(f"{source}: need exactly one device with role '{role}', got {n}")
    for d in devices:
        if d.driver not in known:
            raise ConfigError(
                f"{source}: device '{d.name}': unknown driver '{d.driver}' (known: {', '.join(sorted(known))})"
            )
        if d.driver in SIM_ONLY_DRIVERS and sim is None:
            raise ConfigError(f"{source}: device '{d.name}': driver '{d.driver}' needs a [sim] section")
        _check_options(d, source)


def documented_options(driver: str) -> set[str] | None:
    """Option names a driver documents in its class docstring's ``Options`` section, or None when unknown.

    Importing the driver class is cheap (the registry imports vendor packages only in ``open``); when it fails
    (vendor package missing) the options cannot be checked here and None is returned.
    """
    from drivers import registry
    from drivers.errors import DriverUnavailableError

    entry = next((e for e in registry.entries() if e.name == driver), None)
    if entry is None:
        return None
    module_name, cls_name = entry.target.split(":")
    try:
        cls = getattr(importlib.import_module(module_name), cls_name)
    except (ImportError, DriverUnavailableError):  # vendor package missing: checked when the driver is created
        return None
    doc = inspect.getdoc(cls) or ""
    match = re.search(r"^Options\n-+\n(.*?)(?:\n\n(?=\S)|\Z)", doc, re.S | re.M)
    if match is None:
        return None
    names: set[str] = set()
    for line in match.group(1).splitlines():
        head, sep, _ = line.partition(" : ")
        if sep and not line.startswith(" "):
            names.update(n.strip() for n in head.split(","))
    return names or None


def _check_options(d: DeviceConfig, source: str) -> None:
    documented = documented_options(d.driver)
    if documented is None:
        return
    unknown = sorted(set(d.options) - documented)
    if unknown:
        raise ConfigError(
            f"{source}: device '{d.name}': driver {d.driver} has no option '{unknown[0]}'{_owners(unknown[0], d)} "
            f"(options of {d.driver}: {', '.join(sorted(documented))})"
        )


def _owners(option: str, d: DeviceConfig) -> str:
    """`` ("frequency" is an option of ur_rtde)`` when other drivers take ``option``: a config for another driver."""
    from drivers import registry

    others = [e.name for e in registry.entries() if e.name != d.driver and option in (documented_options(e.name) or ())]
    return f" ('{option}' is an option of {', '.join(others)})" if others else ""
