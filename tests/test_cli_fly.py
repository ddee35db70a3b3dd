"""``quadnav fly`` end to end on a shipped floorplan, and its bad inputs."""

from __future__ import annotations

import json
import platform

import numpy as np
import pytest

from sim.cli import main
from sim.trajectory import read_tum

CONTRACT_FILES = ("truth.tum", "estimate.tum", "map.yaml", "map.pgm", "metrics.json",
                  "report.png", "replay.npz")  # fmt: skip


@pytest.fixture(scope="module")
def short_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("fly") / "run"
    code = main(["fly", "office", "--start", "1.0,7.5,0", "--waypoints", "3.5,7.5,1.0",
                 "--out", str(out)])  # fmt: skip
    return code, out


def test_short_flight_finishes_at_its_last_waypoint(short_flight):
    code, out = short_flight
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] and m["collisions"] == 0
    final = np.array(m["final_position_m"])
    assert np.hypot(final[0] - 3.5, final[1] - 7.5) < 0.2
    assert m["ate_rmse_m"] < 0.05 and m["z_rmse_m"] < 0.05 and m["yaw_rmse_deg"] < 1.0
    assert m["ekf"]["pose"]["accepted"] > 50
    # the install that flew it: a release's rounding moves every later decision
    assert m["software"]["numpy"] == np.__version__
    assert m["software"]["python"] == platform.python_version()


def test_flight_writes_the_contract_files(short_flight):
    _, out = short_flight
    for name in CONTRACT_FILES:
        assert (out / name).stat().st_size > 0, name
    truth = read_tum(out / "truth.tum")
    assert np.all(np.diff(truth.t) <= 0.1 + 1e-9)  # at least 10 Hz
    assert truth.position[:, 2].max() == pytest.approx(1.0, abs=0.15)  # flew at 1 m
    assert not list(out.parent.glob(".*partial*"))  # no staging leftovers


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--waypoints", "0.0,0.0,1.0"], "waypoint 1"),  # in the outer wall
        (["--waypoints", "3,7.5"], "--waypoints"),  # two numbers
        (["--waypoints", "3,7.5,abc"], "--waypoints"),
        (["--waypoints", "3,7.5,9.0"], "z must lie"),  # above the ceiling
        (["--waypoints", "3,7.5,1", "--start", "0.05,0.05"], "--start"),  # start in a wall
        (["--waypoints", "3,7.5,1", "--lidar", "sick"], "--lidar"),
    ],
)
def test_bad_flight_input_exits_2_with_one_line(tmp_path, capsys, args, needle):
    argv = ["fly", "office", "--start", "1.0,7.5", "--out", str(tmp_path / "o")]
    if "--start" in args:
        argv = ["fly", "office", "--out", str(tmp_path / "o")]
    assert main(argv + args) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("goal", "code", "needle"),
    [
        ("18.7,13.1", 3, "not connected"),  # the server room's aisle: behind 0.6 m slots
        ("5.0,3.0", 3, "not in free space"),  # inside the wall between two south rooms
        ("2.0,7.5,5", 2, "z must lie between"),  # above the ceiling: a bad height, not a goal
    ],
)
def test_goto_an_unreachable_goal_exits_3_and_writes_nothing(tmp_path, capsys, goal, code, needle):
    out = tmp_path / "run"
    got = main(["goto", "office", "--start", "1.0,7.5", "--goal", goal, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert got == code and len(err) == 1 and needle in err[0], err
    assert not out.exists()
