"""Pose files: format detection and each defect of real data handled deliberately."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib import se3
from calib.errors import PoseDataError
from calib.posefile import read_pose_file, write_pose_file
from calib.streams import PoseStream
from tests.calib.strategies import random_poses


def _rows(n: int = 20, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pos, quat = se3.pos_quat_from_matrix(random_poses(rng, n))
    t = 1_491_754_390.0 + np.arange(n) * 0.01
    return np.column_stack([t, pos, quat])


def _write(path: Path, rows: np.ndarray, sep: str = ",", header: str | None = None) -> Path:
    lines = [] if header is None else [header]
    lines += [sep.join(repr(float(v)) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(
    ("sep", "header", "fmt"),
    [(",", None, "csv"), (",", "t,x,y,z,qx,qy,qz,qw", "csv"), (" ", "# timestamp tx ty tz qx qy qz qw", "tum")],
)
def test_formats_detected(tmp_path: Path, sep: str, header: str | None, fmt: str) -> None:
    rows = _rows()
    pf = read_pose_file(_write(tmp_path / "p.txt", rows, sep, header))
    assert pf.format == fmt and len(pf.stream) == 20
    assert all("sign flips" in n for n in pf.notes)  # random rotations flip sign; nothing else to report
    np.testing.assert_allclose(pf.stream.positions, rows[:, 1:4])
    np.testing.assert_array_equal(pf.stream.t_ns, 1_491_754_390_000_000_000 + np.arange(20) * 10_000_000)


def test_round_trip_tum_and_csv(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    s = PoseStream(1_700_000_000_123_456_789 + np.arange(30) * 3_333_333, random_poses(rng, 30), "x")
    for fmt in ("tum", "csv"):
        write_pose_file(tmp_path / f"s.{fmt}", s, fmt)
        back = read_pose_file(tmp_path / f"s.{fmt}").stream
        np.testing.assert_array_equal(back.t_ns, s.t_ns)  # decimal seconds are read back exactly
        np.testing.assert_allclose(back.poses, s.poses, atol=1e-9)


def test_defects_are_handled_and_reported(tmp_path: Path) -> None:
    rows = _rows(30)
    rows[3, 4:8] *= -1  # sign flip
    rows[5, 2] = np.nan  # NaN row
    rows[7, 4:8] *= 1.001  # slightly off unit
    rows[[10, 11]] = rows[[11, 10]]  # out of order
    rows[20, 0] = rows[19, 0]  # duplicate timestamp
    rows = np.delete(rows, range(24, 28), axis=0)  # a gap
    pf = read_pose_file(_write(tmp_path / "bad.csv", rows))
    notes = " | ".join(pf.notes)
    for expected in ("NaN", "normalised 1", "sign flips", "sorted by time", "duplicate timestamp", "gaps"):
        assert expected in notes, notes
    assert len(pf.stream) == len(rows) - 2
    assert np.all(np.diff(pf.stream.t_ns) > 0)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "no pose rows"),
        ("1,2,3\n" * 20, "expected 8 columns"),
        ("1,0,0,0,0,0,0,1\n2,0,0,0,0,0,0,x\n", "f.csv:2: not a number"),
        ("\n".join(f"{i},0,0,0,0,0,0,1" for i in range(3)), "only 3 valid poses"),
        ("\n".join(f"{1.7e18 + i * 1e7:.0f},0,0,0,0,0,0,1" for i in range(20)), "look like nanoseconds"),
        ("\n".join(f"{i},0,0,0,1,0,0,1" for i in range(20)), "far from unit length"),
    ],
)
def test_bad_files_refused(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "f.csv"
    path.write_text(content)
    with pytest.raises(PoseDataError, match=message):
        read_pose_file(path)


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(PoseDataError, match="no such file"):
        read_pose_file(tmp_path / "nope.csv")
    (tmp_path / "b.bin").write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(PoseDataError, match="not a text file"):
        read_pose_file(tmp_path / "b.bin")


def test_real_eth_files_load(shared_dir: Path) -> None:
    vicon = read_pose_file(shared_dir / "data/ethz_prime_sense_1/2017-04-09-18-13-10_vicon_prime_sense.csv")
    assert vicon.format == "csv" and abs(vicon.stream.rate_hz - 100) < 1
    assert any("duplicate" in n or "sorted" in n for n in vicon.notes)
    cam = read_pose_file(shared_dir / "data/ethz_prime_sense_1/2017-04-09-18-13-10_W_camera_rgb_image_raw.csv")
    assert any("gaps" in n for n in cam.notes)
