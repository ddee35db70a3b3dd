"""A whole explore mission on a small floorplan: SLAM, frontiers, OMPL, return home, land."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from floorplan_helpers import write_walled_map

from maps.io import read_map


def _two_rooms(path):  # noqa: ANN001, ANN202
    """Two 4 x 4 m rooms side by side at 5 cm/cell, 0.2 m walls, a 1 m door between them,
    and a 0.4 x 0.4 m pillar in the far room (hidden from the start)."""
    s = np.zeros((88, 168))
    s[:, 82:86] = 100  # the dividing wall ...
    s[34:54, 82:86] = 0  # ... with its door
    s[40:48, 120:128] = 100
    return write_walled_map(path, s)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("explore")
    m = _two_rooms(d / "two_rooms.yaml")
    # one process per run: OMPL's random generator is process-wide and seeded once
    args = ["explore", str(m), "--start", "1.5,2.2,0", "--seed", "2", "--out"]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "sim.cli", *args, str(d / k)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        for k in ("a", "b")
    ]
    return [p.wait(timeout=600) for p in procs], d / "a", d / "b"


def test_explore_completes_above_a_coverage_bound_without_collision(runs) -> None:
    codes, a, _ = runs
    assert codes == [0, 0]
    m = json.loads((a / "metrics.json").read_text())
    assert m["completed"] and m["collisions"] == 0
    # the far room (behind the door) was explored, not just the start room (~50 %)
    assert m["coverage"] > 0.9
    assert m["map_precision"] > 0.9 and m["map_recall"] > 0.9
    assert m["ate_rmse_m"] < 0.08
    assert 0.0 < m["slam_ate_rmse_m"] < 0.08  # the SLAM's final trajectory
    cov = np.array(m["coverage_over_time"])
    assert np.all(np.diff(cov[:, 0]) > 0) and cov[-1, 1] == m["coverage"]
    # it came home: the last estimated pose is near the start
    last = np.loadtxt(a / "estimate.tum")[-1]
    assert np.hypot(last[1] - 1.5, last[2] - 2.2) < 0.3
    # the map written out shares the input map's cells (its corner on the input's lattice)
    built, given = read_map(a / "map.yaml").grid, read_map(a.parent / "two_rooms.yaml").grid
    cells = (np.array(built.origin[:2]) - given.origin[:2]) / given.resolution
    assert built.resolution == given.resolution
    np.testing.assert_allclose(cells, np.round(cells), atol=1e-6)


def test_explore_is_reproducible(runs) -> None:
    # OMPL's budget is counted in motion checks, not seconds: the same seed, the same flight
    _, a, b = runs
    assert (a / "truth.tum").read_bytes() == (b / "truth.tum").read_bytes()
