"""OccupancyGrid: map_server classification, frames with origin yaw, distance field, inflation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid


def test_states_use_strict_thresholds_like_map_server() -> None:
    # map_server: occupied if occ > occupied_thresh, free if occ < free_thresh (both strict)
    prob = np.array([[0.0, 0.25, 0.5, 0.75, 1.0, np.nan]], dtype=np.float32)
    g = OccupancyGrid(prob, 0.1, occupied_thresh=0.75, free_thresh=0.25)
    assert g.states().tolist() == [[FREE, UNKNOWN, UNKNOWN, UNKNOWN, OCCUPIED, UNKNOWN]]
    assert g.free_mask().tolist() == [[True, False, False, False, False, False]]
    assert g.occupied_mask().tolist() == [[False, False, False, False, True, False]]
    assert g.unknown_mask().sum() == 4


def test_from_states_round_trips() -> None:
    states = np.array([[FREE, OCCUPIED], [UNKNOWN, FREE]], dtype=np.int8)
    g = OccupancyGrid.from_states(states, 0.05)
    np.testing.assert_array_equal(g.states(), states)
    assert np.isnan(g.prob[1, 0])


def test_world_to_cell_with_origin_yaw() -> None:
    # origin at (2, 1) rotated by +90 deg: the grid's x axis points north (world +y),
    # its y axis west (world -x).
    g = OccupancyGrid.empty(10, 10, 0.5, origin=(2.0, 1.0, math.pi / 2))
    # a point 1.25 m north and 0.75 m west of the origin: grid (x, y) = (1.25, 0.75) m
    cell = g.world_to_cell(np.array([2.0 - 0.75, 1.0 + 1.25]))
    assert cell.tolist() == [2, 1]
    centre = g.cell_to_world(np.array([2, 1]))
    np.testing.assert_allclose(centre, [2.0 - 0.75, 1.0 + 1.25], atol=1e-12)
    # grid_to_world and world_to_grid are inverse
    pts = np.random.default_rng(0).uniform(-5, 5, size=(50, 2))
    np.testing.assert_allclose(g.grid_to_world(g.world_to_grid(pts)), pts, atol=1e-9)


def test_state_at_outside_is_unknown() -> None:
    g = OccupancyGrid.from_states(np.zeros((4, 4), np.int8), 1.0)
    assert g.state_at(np.array([[0.5, 0.5], [-0.1, 0.5], [4.5, 1.0]])).tolist() == [
        FREE,
        UNKNOWN,
        UNKNOWN,
    ]


def test_distance_field_and_inflate_known_values() -> None:
    states = np.zeros((21, 21), np.int8)
    states[10, 10] = OCCUPIED
    g = OccupancyGrid.from_states(states, 0.1)
    d = g.distance_field()
    assert d[10, 10] == 0.0
    assert d[10, 15] == pytest.approx(0.5, abs=1e-4)
    assert d[13, 14] == pytest.approx(0.5, abs=1e-4)  # 3-4-5 triangle in cells
    infl = g.inflate(0.3)
    assert infl[10, 13] and not infl[10, 14]
    assert infl.sum() == np.count_nonzero(d <= 0.3)


def test_distance_field_without_obstacles_is_inf() -> None:
    g = OccupancyGrid.from_states(np.zeros((3, 3), np.int8), 0.1)
    assert np.isinf(g.distance_field()).all()


def test_bad_construction_raises() -> None:
    with pytest.raises(ValueError):
        OccupancyGrid(np.zeros((0, 3)), 0.1)
    with pytest.raises(ValueError):
        OccupancyGrid(np.zeros((2, 3)), 0.0)


def test_a_window_is_the_same_cells_in_the_same_place() -> None:
    # origin yaw 30 deg: the window's cells sit where the map's do, clipped at the map's edge
    prob = np.random.default_rng(0).uniform(0.0, 1.0, (20, 30))
    g = OccupancyGrid(prob, 0.1, (1.0, -2.0, math.radians(30.0)))
    w = g.window(25, -4, 40, 6)  # columns 25..29, rows 0..5 after clipping
    assert (w.width, w.height) == (5, 6)
    np.testing.assert_array_equal(w.prob, g.prob[0:6, 25:30])
    cells = np.array([[0, 0], [4, 5], [2, 3]])
    np.testing.assert_allclose(w.cell_to_world(cells), g.cell_to_world(cells + [25, 0]))


def test_a_region_is_the_same_cells_in_the_same_place_and_unknown_beyond_the_map() -> None:
    prob = np.random.default_rng(1).uniform(0.0, 1.0, (20, 30))
    g = OccupancyGrid(prob, 0.1, (1.0, -2.0, math.radians(30.0)))
    r = g.region(25, -4, 40, 6)  # columns 25..39, rows -4..5: 5 x 10 cells on the map
    assert (r.width, r.height) == (15, 10)
    np.testing.assert_array_equal(r.prob[4:, :5], g.prob[0:6, 25:30])
    assert np.isnan(r.prob[:4]).all() and np.isnan(r.prob[:, 5:]).all()
    cells = np.array([[0, 0], [14, 9], [2, 7]])
    np.testing.assert_allclose(r.cell_to_world(cells), g.cell_to_world(cells + [25, -4]))
    off = g.region(-10, -10, -5, -5)  # wholly off the map
    assert off.prob.shape == (5, 5) and off.unknown_mask().all()
    r.prob[5, 0] = 0.25  # a copy: the map is not changed
    assert g.prob[1, 25] != np.float32(0.25)
    with pytest.raises(ValueError, match="empty region"):
        g.region(3, 3, 3, 5)
