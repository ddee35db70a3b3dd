"""``quadnav scan``: analytic ranges from a map file, JSON shape, and bad input -> exit 2."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from maps.environment import Environment
from maps.grid import OccupancyGrid
from maps.io import write_map
from sim.cli import main

RES = 0.05  # [m/cell]


@pytest.fixture
def room_map(tmp_path: Path) -> Path:
    """An 8 x 6 m room (inner faces at 0.05 and 7.95 / 5.95 m), floor 0, ceiling 2.5 m."""
    occ = np.zeros((120, 160), dtype=np.float32)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = 1.0
    yaml_path, _ = write_map(
        tmp_path / "room.yaml", OccupancyGrid(occ, RES), environment=Environment(0.0, 2.5)
    )
    return yaml_path


def scan(room_map: Path, out: Path, *extra: str) -> dict:
    code = main(["scan", str(room_map), "--out", str(out), *extra])
    assert code == 0
    return json.loads(out.read_text())


def test_noiseless_scan_matches_the_room(room_map: Path, tmp_path: Path) -> None:
    doc = scan(room_map, tmp_path / "s.json", "--pose", "4", "3", "0", "--noiseless")
    angles, ranges = np.array(doc["angles"]), doc["ranges"]
    assert len(angles) == len(ranges) == 683
    i0 = int(np.argmin(np.abs(angles)))
    i90 = int(np.argmin(np.abs(angles - math.pi / 2)))
    assert ranges[i0] == pytest.approx(3.95, abs=1e-9)  # to the +x face at 7.95 m
    assert ranges[i90] == pytest.approx(2.95 / math.sin(angles[i90]), abs=1e-9)
    assert all(r is not None for r in ranges)  # every wall point lies within 5.6 m
    far = scan(room_map, tmp_path / "f.json", "--pose", "1.5", "3", "0", "--noiseless")
    assert far["ranges"][i0] is None  # the +x face is 6.45 m away: no return
    assert far["ranges"][i90] == pytest.approx(ranges[i90], abs=1e-9)


def test_utm_pitched_scan_hits_the_floor(room_map: Path, tmp_path: Path) -> None:
    pitch = 0.5
    doc = scan(
        room_map, tmp_path / "u.json", "--pose", "2", "3", "0", "--z", "1.2",
        "--pitch", str(pitch), "--lidar", "utm-30lx", "--noiseless",
    )  # fmt: skip
    assert len(doc["ranges"]) == 1081
    assert doc["ranges"][540] == pytest.approx(1.2 / math.sin(pitch), abs=1e-9)


def test_noisy_scans_repeat_with_the_seed(room_map: Path, tmp_path: Path) -> None:
    a = scan(room_map, tmp_path / "a.json", "--pose", "3", "2", "0.4", "--seed", "5")
    b = scan(room_map, tmp_path / "b.json", "--pose", "3", "2", "0.4", "--seed", "5")
    c = scan(room_map, tmp_path / "c.json", "--pose", "3", "2", "0.4", "--seed", "6")
    assert a["ranges"] == b["ranges"] != c["ranges"]


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--pose", "4", "3", "0", "--z", "3.0"], "--z"),
        (["--pose", "0.01", "3", "0"], "--pose"),
        (["--pose", "4", "3", "nan"], "--pose"),
        (["--pose", "4", "3", "0", "--lidar", "sick"], "--lidar"),
        (["--pose", "4", "3"], "--pose"),
    ],
)
def test_bad_flags_exit_2(room_map: Path, tmp_path: Path, capsys, args, needle) -> None:
    out = tmp_path / "bad.json"
    assert run_cli(["scan", str(room_map), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def run_cli(argv: list[str]) -> int:
    """The exit code of ``quadnav`` (argparse usage errors exit through SystemExit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def test_missing_map_exits_2(tmp_path: Path, capsys) -> None:
    missing = tmp_path / "nope.yaml"
    code = main(["scan", str(missing), "--pose", "0", "0", "0", "--out", str(tmp_path / "o.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert "nope.yaml" in err and len(err.strip().splitlines()) == 1


def test_a_shipped_map_is_taken_by_its_name(tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    assert main(["scan", "office", "--pose", "1", "7.5", "0", "--out", str(out)]) == 0
    scan = json.loads(out.read_text())
    assert len(scan["ranges"]) > 600
    # written under a temporary name, then given a plain file's permissions (not mkstemp's 0600)
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask
