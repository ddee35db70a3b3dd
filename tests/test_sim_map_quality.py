"""Map quality against the truth: known answers, and the coverage a mapper can reach."""

from __future__ import annotations

import numpy as np
import pytest

from maps.floorplans import resolve_map
from maps.grid import OccupancyGrid
from maps.io import read_map
from nav.slam.mapper import LogOddsMapper, MapperConfig
from sim.map_quality import MapScorer
from sim.raycast import RayCaster


def test_scores_of_a_hand_made_map() -> None:
    truth = np.zeros((10, 10))
    truth[:, 0] = truth[:, -1] = truth[0, :] = truth[-1, :] = 100  # 8 x 8 free cells inside
    t = OccupancyGrid.from_states(truth, 0.1)
    built = np.full((10, 10), -1.0)
    built[1:9, 1:5] = 0  # the left half seen free
    built[1:9, 0] = 100  # its wall mapped
    built[5, 7] = 100  # one wrong obstacle in the middle of the free space
    q = MapScorer(t, np.array([0.25, 0.25])).score(OccupancyGrid.from_states(built, 0.1))
    assert q.coverage == pytest.approx(32 / 64)
    assert q.map_precision == pytest.approx(8 / 9)


@pytest.mark.parametrize(
    "origin",
    [(0.3, -0.2, 0.0), (-0.5, 0.7, 0.0), (2.0, 1.6, 0.0), (0.33, 0.02, 0.0), (0.3, 0.2, 0.1)],
)
def test_states_at_true_cells_equal_a_lookup_of_every_centre(origin) -> None:
    """Same lattice (the slice, the built map overlapping the truth's corner, its middle, or
    beyond it), off the lattice and turned (the lookup): the same states at every centre."""
    from sim.map_quality import _states_at_true_cells

    rng = np.random.default_rng(1)
    truth = OccupancyGrid.from_states(np.zeros((20, 30)), 0.1, (0.0, 0.0, 0.0))
    built = OccupancyGrid.from_states(rng.choice([-1, 0, 100], size=(12, 9)), 0.1, origin)
    iy, ix = np.mgrid[0:20, 0:30]
    expected = built.state_at(truth.cell_to_world(np.stack([ix, iy], axis=-1)))
    assert np.array_equal(_states_at_true_cells(built, truth), expected)


@pytest.fixture(scope="module")
def office_scans():
    """600 URG-04LX-like scans (683 beams, 240 deg, 5.6 m, 1 % range noise) from random known
    poses in the office's reachable free space."""
    truth = read_map(resolve_map("office")).grid
    scorer = MapScorer(truth, np.array([1.0, 7.5]))
    caster = RayCaster.from_grid(truth)
    ang = np.linspace(-2.09, 2.09, 683)
    rng = np.random.default_rng(0)
    free = np.argwhere(scorer.reachable)
    scans = []
    for _ in range(600):
        iy, ix = free[rng.integers(len(free))]
        xy = truth.cell_to_world(np.array([ix, iy])) + rng.uniform(-0.02, 0.02, 2)
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        r = caster.cast_scan(np.array([xy[0], xy[1], 1.0]), rot, np.cos(ang), np.sin(ang), 5.6)
        none = ~np.isfinite(r)
        r = np.where(none, 5.6, r)
        r = np.where(none, r, r + rng.normal(0.0, 0.01, r.size) * np.maximum(r, 1.0))
        pts = np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
        scans.append((np.array([xy[0], xy[1], yaw]), pts, none))
    return scorer, scans


@pytest.mark.parametrize(
    ("depth", "factor", "lo", "hi"),
    [(0.0, 1.0, 0.85, 0.94), (0.025, 1.0, 0.95, 0.975), (0.025, 3.0, 0.975, 1.0)],
)
def test_hit_depth_lifts_the_coverage_of_known_pose_mapping(office_scans, depth, factor, lo, hi):
    # the office's walls lie on cell boundaries: without the half-cell hit depth the walls
    # grow a cell into the free space and the band in front of them stays unknown; measured
    # along the beam, the depth is less than half a cell across a wall the beam grazes
    # (measured: 0.930, 0.966, 0.979)
    scorer, scans = office_scans
    cfg = MapperConfig(subcell_planes=False, hit_depth_m=depth, hit_depth_max_factor=factor)
    m = LogOddsMapper(cfg, (-1, -1), (25, 20))
    for pose, pts, none in scans:
        m.update(pose, pts, no_return_mask=none)
    q = scorer.score(m.to_grid())
    assert lo < q.coverage < hi
    assert q.map_precision > 0.99 and q.map_recall > 0.99


def test_reachable_area_is_what_the_vehicle_body_reaches() -> None:
    # a 3 x 2 m room (0.05 m cells) with a 0.3 m wide, 0.5 m deep slot in its top wall: free,
    # 4-connected to the start, but too narrow for a 0.25 m radius vehicle
    s = np.zeros((52, 72))
    s[:2, :] = s[-12:, :] = 100
    s[:, :2] = s[:, -2:] = 100
    s[-12:-2, 30:36] = 0  # the slot: rows 40..49, columns 30..35
    t = OccupancyGrid.from_states(s, 0.05)
    everything = MapScorer(t, np.array([0.5, 0.5]))
    body = MapScorer(t, np.array([0.5, 0.5]), robot_radius_m=0.25)
    assert everything.reachable[45, 32] and not body.reachable[45, 32]
    assert everything.n_reachable == 68 * 38 + 10 * 6
    # the room itself is reached up to its walls, corners aside (disc sweep: 4 (1 - pi/4) r^2)
    corners = 4 * (1 - np.pi / 4) * 0.25**2 / 0.05**2
    assert body.n_reachable == pytest.approx(68 * 38 - corners, abs=12)


def test_an_even_hit_weight_keeps_walls_thin_under_pose_noise(office_scans) -> None:
    # the same scans at poses off by 3 cm (per scan, per axis): a wall's hits spread over
    # two or three cells. At 0.85 per hit against 0.4 per miss a cell becomes a wall where a
    # third of the scans put a hit, at 0.4 where half do (measured: 0.946, 0.975)
    from nav.slam.offline import SlamConfig, SubmapSlam

    scorer, scans = office_scans
    err = np.random.default_rng(1).normal(0.0, 0.03, (len(scans), 2))
    quality = {}
    for hit in (0.85, 0.4):
        slam = SubmapSlam(SlamConfig(map_log_odds_hit=hit), np.zeros(3))
        m = slam.map_mapper((-1, -1), (25, 20))
        assert m.config.log_odds_hit == hit and m.config.hit_depth_m == 0.025
        for k, (pose, pts, none) in enumerate(scans):
            m.update(pose + [err[k, 0], err[k, 1], 0.0], pts, no_return_mask=none)
        quality[hit] = scorer.score(m.to_grid())
    assert 0.93 < quality[0.85].coverage < 0.96
    assert quality[0.4].coverage > quality[0.85].coverage + 0.02
    assert all(q.map_precision > 0.99 and q.map_recall > 0.99 for q in quality.values())


def test_recall_of_a_hand_made_map_counts_only_observed_walls() -> None:
    """The hand-made map of test_scores_of_a_hand_made_map: a 10 x 10 room, its 8 x 8 free
    inside reachable; the built map saw the left half (columns 1-4) free, mapped the left
    wall (column 0, rows 1-8) and one wrong obstacle at (row 5, column 7).

    Boundary walls: the 36 wall cells but the 4 corners (the corners touch the free area only
    diagonally) = 32. Observed (within one cell of a known built cell): columns 0-5 of every
    row, and rows 4-6 of columns 6-8 (around the wrong obstacle); of the boundary walls that
    is the left wall (8) and columns 1-5 of the top and bottom rows (5 + 5): 18. Mapped
    occupied within one cell: the left wall (8) and column 1 of the top and bottom rows (2):
    10. Recall = 10 / 18; the 14 walls nobody looked at do not count against it."""
    truth = np.zeros((10, 10))
    truth[:, 0] = truth[:, -1] = truth[0, :] = truth[-1, :] = 100
    t = OccupancyGrid.from_states(truth, 0.1)
    built = np.full((10, 10), -1.0)
    built[1:9, 1:5] = 0
    built[1:9, 0] = 100
    built[5, 7] = 100
    q = MapScorer(t, np.array([0.25, 0.25])).score(OccupancyGrid.from_states(built, 0.1))
    assert q.map_recall == pytest.approx(10 / 18)
