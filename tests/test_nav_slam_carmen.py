"""CARMEN reader: a small log written here (FLASER, ODOM, PARAM, NEFF, comments), gzip, errors."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from maps.errors import BadInputError
from nav.slam.carmen import CarmenLog, read_carmen

LOG = """\
# CARMEN Logfile
# message formats defined: PARAM SYNC ODOM FLASER RLASER
PARAM robot_frontlaser_offset 0.0 nohost 0
ODOM 0.5 0.25 0.1 0.2 0.01 0 1.000 host 1.001
FLASER 5 1.0 1.5 2.0 2.5 81.91 0.5 0.25 0.1 0.5 0.25 0.1 1.050 host 1.051
NEFF 10
ODOM 0.6 0.25 0.12 0.2 0.01 0 1.200 host 1.201

FLASER 5 1.1 1.6 2.1 2.6 3.1 0.6 0.3 0.12 0.6 0.3 0.12 1.250 host 1.251
SYNC foo
"""


def _write(tmp_path: Path, text: str, name: str = "t.log") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_reads_flaser_odom_and_skips_the_rest(tmp_path: Path) -> None:
    log = read_carmen(_write(tmp_path, LOG))
    assert len(log) == 2
    assert np.allclose(log.ranges[0], [1.0, 1.5, 2.0, 2.5, 81.91])
    assert np.allclose(log.poses, [[0.5, 0.25, 0.1], [0.6, 0.3, 0.12]])
    assert np.allclose(log.stamps, [1.05, 1.25])
    assert np.allclose(log.odom, [[1.0, 0.5, 0.25, 0.1], [1.2, 0.6, 0.25, 0.12]])
    assert log.has_reference() and log.has_odometry()
    scan = log.scan(0, range_max_m=80.0)
    assert np.isnan(scan.ranges[4]) and scan.ranges[0] == pytest.approx(1.0)
    assert scan.angles[0] == pytest.approx(-np.pi / 2) and scan.angles[-1] == pytest.approx(
        np.pi / 2
    )
    assert np.allclose(CarmenLog.beam_angles(181)[[0, 90, 180]], [-np.pi / 2, 0.0, np.pi / 2])


def test_reads_gzip_by_content(tmp_path: Path) -> None:
    p = tmp_path / "t.clf.gz"
    with gzip.open(p, "wt") as f:
        f.write(LOG)
    log = read_carmen(p)
    assert len(log) == 2 and np.allclose(log.ranges[1][-1], 3.1)


@pytest.mark.parametrize(
    ("bad", "line"),
    [
        ("FLASER 5 1.0 1.5 2.0 0.5 0.25 0.1 0.5 0.25 0.1 1.050 host 1.051", 6),  # short
        ("FLASER five 1.0 1.5 2.0 2.5 3.0 0.5 0.25 0.1 0.5 0.25 0.1 1.0 host 1.0", 6),
        ("FLASER 2 1.0 x 0 0 0 0 0 0 1.0 host 1.0", 6),
        ("FLASER 2 1.0 -2.0 0 0 0 0 0 0 1.0 host 1.0", 6),  # negative range
        ("ODOM 0.5 zero 0.1 0 0 0 1.0 host 1.0", 6),
        ("ODOM 0.5", 6),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path: Path, bad: str, line: int) -> None:
    lines = LOG.splitlines()
    lines.insert(line - 1, bad)
    p = _write(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(BadInputError) as exc:
        read_carmen(p)
    assert exc.value.field == f"line {line}"
    assert str(p) in str(exc.value)


# the newer logger: each scan as RAWLASER1 and ROBOTLASER1 (and FLASER); a 270-deg Hokuyo
# of 5 beams (start -135 deg, 67.5 deg apart, 30 m), 2 remissions, the laser 0.1 m ahead
NEW_LOG = """\
# message formats defined: PARAM SYNC ODOM RAWLASER1 ROBOTLASER1 FLASER
RAWLASER1 2 -2.356194 4.712389 1.178097 30.0 0.01 0 5 1.0 1.5 30.0 2.5 3.0 2 7 8 1.050 h 1.051
ROBOTLASER1 2 -2.356194 4.712389 1.178097 30.0 0.01 0 5 1.0 1.5 30.0 2.5 3.0 2 7 8 \
0.6 0.25 0.1 0.5 0.25 0.1 0.2 0.01 0.5 0.3 0.1 1.050 h 1.051
FLASER 5 1.0 1.5 30.0 2.5 3.0 0.5 0.25 0.1 0.5 0.25 0.1 1.050 h 1.051
RAWLASER1 2 -2.356194 4.712389 1.178097 30.0 0.01 0 5 1.1 1.6 2.1 2.6 3.1 0 1.250 h 1.251
ROBOTLASER1 2 -2.356194 4.712389 1.178097 30.0 0.01 0 5 1.1 1.6 2.1 2.6 3.1 0 \
0.7 0.3 0.12 0.6 0.3 0.12 0.2 0.01 0.5 0.3 0.1 1.250 h 1.251
FLASER 5 1.1 1.6 2.1 2.6 3.1 0.6 0.3 0.12 0.6 0.3 0.12 1.250 h 1.251
"""


def test_robotlaser1_scans_have_their_own_geometry_and_the_laser_pose(tmp_path: Path) -> None:
    log = read_carmen(_write(tmp_path, NEW_LOG))
    assert log.kind == "ROBOTLASER1" and len(log) == 2  # not 4 or 6: one kind of message
    assert np.allclose(log.angles(0), np.radians([-135.0, -67.5, 0.0, 67.5, 135.0]), atol=1e-6)
    assert np.allclose(log.poses, [[0.6, 0.25, 0.1], [0.7, 0.3, 0.12]])  # the laser's
    assert np.allclose(log.odom_poses, [[0.5, 0.25, 0.1], [0.6, 0.3, 0.12]])  # the robot's
    assert np.allclose(log.stamps, [1.05, 1.25]) and np.all(log.range_max == 30.0)
    scan = log.scan(0)
    assert np.isnan(scan.ranges[2]) and scan.ranges[1] == pytest.approx(1.5)  # 30 m: none
    assert scan.angles[-1] == pytest.approx(np.radians(135.0), abs=1e-6)


def test_rawlaser1_alone_gives_scans_without_a_reference(tmp_path: Path) -> None:
    raw = "\n".join(ln for ln in NEW_LOG.splitlines() if ln.startswith(("#", "RAWLASER1")))
    log = read_carmen(_write(tmp_path, raw + "\n"))
    assert log.kind == "RAWLASER1" and len(log) == 2 and not log.has_reference()
    assert np.allclose(log.ranges[1], [1.1, 1.6, 2.1, 2.6, 3.1])
    flaser = "\n".join(ln for ln in NEW_LOG.splitlines() if not ln.startswith("ROBOTLASER1"))
    assert read_carmen(_write(tmp_path, flaser + "\n", "f.log")).kind == "FLASER"


@pytest.mark.parametrize(
    ("bad", "what"),
    [
        ("ROBOTLASER1 2 -2.3 4.7 1.17 30 0.01 0 5 1 2 3 4 5 0 0.6 0.25 0.1 0.5 1.0 h 1", "fields"),
        ("ROBOTLASER1 2 -2.3 4.7 0 30 0.01 0 2 1 2 0 0 0 0 0 0 0 0 0 0 0 0 1.0 h 1", "resolution"),
        ("RAWLASER1 2 -2.3 4.7 1.17 30 0.01 0 3 1 2 3 -1 1.0 h 1", "remission"),
        ("RAWLASER1 2 -2.3 4.7 1.17 30 0.01 0 3 1 -2 3 0 1.0 h 1", "negative range"),
        ("RAWLASER1 2 -2.3 4.7 1.17 30 0.01 0 3 1 2 nan 0 1.0 h 1", "non-finite"),
    ],
)
def test_malformed_laser1_lines_name_the_line(tmp_path: Path, bad: str, what: str) -> None:
    p = _write(tmp_path, "# log\n" + bad + "\n")
    with pytest.raises(BadInputError, match=what) as exc:
        read_carmen(p)
    assert exc.value.field == "line 2"


def test_missing_file_and_no_scans(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="no such file"):
        read_carmen(tmp_path / "nope.log")
    with pytest.raises(BadInputError, match="no laser scan"):
        read_carmen(_write(tmp_path, "# empty\nPARAM a 1 host 0\n"))
    bad_gz = tmp_path / "broken.gz"
    bad_gz.write_bytes(b"\x1f\x8b\x08\x00garbage")
    with pytest.raises(BadInputError):
        read_carmen(bad_gz)


def test_flaser_reference_pose_and_odometry_pose_are_not_swapped(tmp_path: Path) -> None:
    """``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_ts host logger_ts``: the
    first pose is the reference (poses), the second the odometry (odom_poses). The module's
    own test log gives both the same values, so it cannot tell them apart."""
    p = tmp_path / "f.log"
    p.write_text(
        "FLASER 3 1.0 2.0 3.0 10.0 20.0 0.5 -1.0 -2.0 -0.25 7.5 host 7.6\n"
        "FLASER 3 1.1 2.1 3.1 11.0 21.0 0.6 -1.5 -2.5 -0.35 7.7 host 7.8\n"
    )
    log = read_carmen(p)
    assert log.kind == "FLASER"
    assert np.allclose(log.poses, [[10.0, 20.0, 0.5], [11.0, 21.0, 0.6]])
    assert np.allclose(log.odom_poses, [[-1.0, -2.0, -0.25], [-1.5, -2.5, -0.35]])
    assert np.allclose(log.stamps, [7.5, 7.7])  # the ipc timestamp, not the logger's


def test_rawlaser1_stamp_is_the_ipc_timestamp(tmp_path: Path) -> None:
    """``RAWLASER1 ... m v_1..v_m ipc_timestamp hostname logger_timestamp``: the scan's stamp
    is the ipc timestamp, as for FLASER and ROBOTLASER1 (10 ms earlier than the logger's
    here), with remissions (m = 2) and without (m = 0) before it."""
    p = tmp_path / "r.log"
    p.write_text(
        "RAWLASER1 2 -2.356194 4.712389 1.178097 30.0 0.01 0 5 1.0 1.5 3.0 2.5 3.0 2 7 8"
        " 1.050 h 1.060\n"
        "RAWLASER1 2 -2.356194 4.712389 1.178097 30.0 0.01 0 5 1.1 1.6 2.1 2.6 3.1 0"
        " 1.250 h 1.260\n"
    )
    log = read_carmen(p)
    assert log.kind == "RAWLASER1"
    assert np.allclose(log.stamps, [1.05, 1.25])
