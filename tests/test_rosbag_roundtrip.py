"""Round trip: a simulated flight (SLAM localization) in a 6 m x 4 m box room, recorded with
BagRecorder, read back with read_scan_log and mapped offline with run_bag_slam, gives a map
matching the run's own map and the room."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from maps.grid import OccupancyGrid
from maps.io import read_map, write_map
from nav.mission import WaypointTask
from nav.slam.offline import SlamConfig, align_se2
from sim.bag_recorder import BagRecorder
from sim.rosbag_io import read_scan_log, run_bag_slam
from sim.scenario import build_simulation, load_config
from sim.telemetry import ReplayWriter

ROOM = (6.0, 4.0)  # [m] free interior x in [0, 6], y in [0, 4]


def _box_map(path: Path) -> Path:
    """A map_server map of the room: 0.2 m walls around it, unknown outside (0.05 m cells)."""
    res, margin, wall = 0.05, 10, 4  # [m/cell], [cells], [cells]
    w, h = int(ROOM[0] / res) + 2 * margin, int(ROOM[1] / res) + 2 * margin
    states = np.full((h, w), -1, dtype=np.int8)
    states[margin - wall : h - margin + wall, margin - wall : w - margin + wall] = 100
    states[margin : h - margin, margin : w - margin] = 0
    grid = OccupancyGrid.from_states(states, res, (-margin * res, -margin * res, 0.0))
    write_map(path, grid)
    return path


def _occupied_xy(grid: OccupancyGrid) -> np.ndarray:
    iy, ix = np.nonzero(grid.occupied_mask())
    return (np.column_stack([ix, iy]) + 0.5) * grid.resolution + np.array(grid.origin[:2])


def _wall_distance(xy: np.ndarray) -> np.ndarray:
    return np.minimum.reduce([np.abs(xy[:, 0]), np.abs(xy[:, 0] - ROOM[0]),
                              np.abs(xy[:, 1]), np.abs(xy[:, 1] - ROOM[1])])  # fmt: skip


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("rt")
    map_file = read_map(_box_map(d / "box.yaml"))
    cfg = load_config(None, {"localization": "slam", "seed": 1})
    cfg.mission = dataclasses.replace(cfg.mission, cruise_z_m=1.0)
    task = WaypointTask(np.array([[4.5, 2.0, 1.0], [4.5, 1.2, 1.0]]))
    sim = build_simulation(map_file, (1.2, 2.0, 0.0), task, cfg, subscribers=[ReplayWriter()])
    rec = BagRecorder.for_simulation(d / "bag", sim)
    record = sim.run(40.0)
    rec.close()
    assert record.completed, record.failure
    return sim, rec


def test_recorded_run_has_every_stream(recorded_run) -> None:
    sim, rec = recorded_run
    t = sim.time_s
    c = rec.counts
    assert c["/imu"] == pytest.approx(200 * t, abs=2) and c["/scan"] == pytest.approx(10 * t, abs=2)
    assert c["/magnetic_field"] == c["/altitude"] == pytest.approx(50 * t, abs=2)
    assert c["/tf"] == c["/odometry/filtered"] == len(sim.record.t)
    assert 2 <= c["/map"] <= t + 1  # when it changes, at most 1 Hz
    assert c["/plan"] >= 1 and c["/tf_static"] == 1


def test_bag_maps_like_the_run(recorded_run) -> None:
    sim, rec = recorded_run
    log = read_scan_log(rec.path)
    assert len(log) == rec.counts["/scan"] and log.has_imu() and log.has_reference()
    assert log.scan_topic == "/scan" and log.imu_topic == "/imu"
    assert log.n_out_of_order == 0 and log.n_duplicates == 0
    res = run_bag_slam(log, SlamConfig(max_range_m=5.6), use_imu=True)
    # the offline trajectory against the truth the bag carries (map -> base_link_truth)
    rot, t = align_se2(res.poses[:, :2], log.poses[:, :2])
    err = np.linalg.norm(res.poses[:, :2] @ rot.T + t - log.poses[:, :2], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.1
    # the offline map, in the world frame, against the run's own map and the room
    bag_xy = _occupied_xy(res.grid) @ rot.T + t
    run_xy = _occupied_xy(sim.navigator.map())
    assert len(bag_xy) > 300 and len(run_xy) > 300
    d_bag_to_run = cKDTree(run_xy).query(bag_xy)[0]
    d_run_to_bag = cKDTree(bag_xy).query(run_xy)[0]
    assert np.median(d_bag_to_run) < 0.06 and np.median(d_run_to_bag) < 0.06
    assert np.mean(d_bag_to_run < 0.15) > 0.85 and np.mean(d_run_to_bag < 0.15) > 0.85
    # (0.857 before output-map hits went half a cell behind the surface across grazing
    # beams too, 0.842 after: the wall band of this laser-only run is 0-0.2 m either way)
    assert np.mean(_wall_distance(bag_xy) < 0.1) > 0.8
