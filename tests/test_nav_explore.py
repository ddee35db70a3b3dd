"""Exploration: frontier detection, goal choice, information gain, a full exploration loop."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from maps.grid import OccupancyGrid
from nav.explore import FrontierExplorer, coverage, visible_unknown_area
from nav.planning import ConfigurationSpace, Planner, UnreachableGoalError

RES = 0.1  # [m/cell]
U = np.nan  # unknown


def cells(m: float) -> int:
    return int(round(m / RES))


def test_frontiers_on_a_hand_made_grid() -> None:
    prob = np.zeros((20, 20), dtype=np.float32)
    prob[:, 10:] = U  # unknown right half: frontier = column 9, 20 cells
    prob[2:5, 2:5] = U  # 3 x 3 unknown pocket: a ring of 12 frontier cells around it
    prob[15, 4] = U  # 1-cell pocket: 4 frontier cells, below min_frontier_m
    prob[10:13, 3:6] = 1.0  # an obstacle is no frontier
    fr = FrontierExplorer(min_frontier_m=0.5).frontiers(OccupancyGrid(prob, RES))
    fr = sorted(fr, key=lambda f: f.size_cells)
    assert [f.size_cells for f in fr] == [12, 20]
    np.testing.assert_allclose(fr[0].centroid_xy, [0.35, 0.35], atol=1e-9)
    np.testing.assert_allclose(fr[1].centroid_xy, [0.95, 1.0], atol=1e-9)
    assert len(FrontierExplorer(min_frontier_m=0.1).frontiers(OccupancyGrid(prob, RES))) == 3


def test_long_frontiers_are_split_into_tiles() -> None:
    prob = np.zeros((60, 20), dtype=np.float32)
    prob[:, 10:] = U  # a 6 m frontier along column 9 -> three 2 m tiles
    fr = FrontierExplorer(max_frontier_m=2.0).frontiers(OccupancyGrid(prob, RES))
    assert sorted(f.size_cells for f in fr) == [20, 20, 20]
    ys = sorted(float(f.centroid_xy[1]) for f in fr)
    np.testing.assert_allclose(ys, [1.0, 3.0, 5.0], atol=1e-9)


def walled_room(size_m: tuple[float, float], lo: tuple[float, float], hi: tuple[float, float]):
    """(H, W) probabilities of a ``size_m`` (width, height) [m] unknown grid holding a known
    free room from ``lo`` to ``hi`` (x, y) [m], walled 0.2 m thick outside it."""
    prob = np.full((cells(size_m[1]), cells(size_m[0])), U, dtype=np.float32)
    (x0, y0), (x1, y1) = lo, hi
    prob[cells(y0 - 0.2) : cells(y1 + 0.2), cells(x0 - 0.2) : cells(x1 + 0.2)] = 1.0
    prob[cells(y0) : cells(y1), cells(x0) : cells(x1)] = 0.0
    return prob


def closet_and_hall() -> OccupancyGrid:
    """A known room x in [2, 12], y in [2, 8] m; a small closet behind a 1 m gap in its bottom
    wall near x = 3.5 m; a 1 m gap in its right wall at y = 5 m opening onto unknown space."""
    prob = walled_room((30, 10), (2, 2), (12, 8))
    prob[cells(1.8) : cells(2), cells(3) : cells(4)] = 0.0  # closet door
    prob[cells(4.5) : cells(5.5), cells(12) : cells(12.2)] = 0.0  # hall door
    # closet walls (interior y in [1.2, 1.8], x in [3, 4] stays unknown)
    prob[cells(1.0) : cells(1.2), cells(2.8) : cells(4.2)] = 1.0
    prob[cells(1.0) : cells(1.8), cells(2.8) : cells(3.0)] = 1.0
    prob[cells(1.0) : cells(1.8), cells(4.0) : cells(4.2)] = 1.0
    return OccupancyGrid(prob, RES)


def test_nearest_and_utility_choose_the_expected_frontier() -> None:
    grid = closet_and_hall()
    pos = np.array([3.5, 3.0])
    nearest = FrontierExplorer(strategy="nearest").next_goal(grid, pos)
    utility = FrontierExplorer(strategy="utility").next_goal(grid, pos)
    assert nearest is not None and utility is not None
    assert nearest.goal_xy[1] < 2.5 and abs(nearest.goal_xy[0] - 3.5) < 0.5  # the closet
    assert utility.goal_xy[0] > 11.5 and abs(utility.goal_xy[1] - 5.0) < 0.5  # the hall door
    assert nearest.cost_m == pytest.approx(1.1, abs=0.3)
    assert utility.cost_m > 8.0
    fr = FrontierExplorer(strategy="utility").frontiers(grid, pos)
    closet = min(fr, key=lambda f: np.hypot(*(f.centroid_xy - [3.5, 1.9])))
    assert closet.gain_m2 < 1.0 < 10.0 < utility.gain_m2  # closet 0.6 m^2, hall ~ half disc


def test_visible_unknown_area_of_an_open_disc() -> None:
    prob = np.full((101, 101), U, dtype=np.float32)
    prob[50, 50] = 0.0
    area = visible_unknown_area(OccupancyGrid(prob, RES), np.array([[5.05, 5.05]]), 3.0, 180)
    assert area[0] == pytest.approx(math.pi * 3.0**2, rel=0.02)
    prob[:, 60] = 1.0  # a wall 0.95 m to the east hides most of the eastern half-disc
    area_wall = visible_unknown_area(OccupancyGrid(prob, RES), np.array([[5.05, 5.05]]), 3.0)
    assert area_wall[0] < 0.75 * area[0]


def test_done_when_no_reachable_frontier_and_blacklist() -> None:
    grid = closet_and_hall()
    ex = FrontierExplorer(strategy="nearest")
    first = ex.next_goal(grid, np.array([3.5, 3.0]))
    ex.blacklist(first.goal_xy)
    second = ex.next_goal(grid, np.array([3.5, 3.0]))
    assert second is not None and np.hypot(*(second.goal_xy - first.goal_xy)) > 1.0
    known = grid.copy()
    known.prob[np.isnan(known.prob)] = 1.0
    assert FrontierExplorer().next_goal(known, np.array([3.5, 3.0])) is None
    # a frontier behind a door too narrow for the vehicle is unreachable: skipped
    narrow = grid.copy()
    narrow.prob[cells(4.5) : cells(5.5), cells(12) : cells(12.2)] = 1.0
    narrow.prob[cells(4.9) : cells(5.1), cells(12) : cells(12.2)] = 0.0
    ex2 = FrontierExplorer(strategy="utility")
    ex2.blacklist(np.array([3.5, 1.9]))  # and the closet is blacklisted
    assert ex2.next_goal(narrow, np.array([3.5, 3.0])) is None


def test_coverage_known_answer() -> None:
    ref = np.zeros((10, 10), dtype=bool)
    ref[:, :5] = True  # 50 reference free cells
    prob = np.full((10, 10), U, dtype=np.float32)
    prob[:4, :5] = 0.0  # 20 seen free
    prob[4, :5] = 1.0  # 5 seen occupied (not free)
    assert coverage(OccupancyGrid(prob, RES), ref) == pytest.approx(0.4)
    with pytest.raises(ValueError, match="shape"):
        coverage(OccupancyGrid(prob, RES), ref[:5])


# ---------------------------------------------------------------------------------------------
def two_room_truth() -> OccupancyGrid:
    """8 m x 6 m, two rooms joined by a 1.2 m door, a pillar block in one of them."""
    occ = np.zeros((cells(6), cells(8)), dtype=np.float32)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = 1.0
    occ[:, cells(4) : cells(4.2)] = 1.0
    occ[cells(3.5) : cells(4.7), cells(4) : cells(4.2)] = 0.0
    occ[cells(1.5) : cells(2.5), cells(1.5) : cells(2.2)] = 1.0
    return OccupancyGrid(occ, RES)


def reveal(truth_occ: np.ndarray, known: np.ndarray, xy: np.ndarray, range_m: float) -> None:
    """A perfect 360-degree sensor: cells along each ray are free up to the first occupied
    cell, which is marked occupied."""
    th = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)
    r = np.arange(0.0, range_m, 0.5 * RES)
    ix = np.floor((xy[0] + r * np.cos(th)[:, None]) / RES).astype(int)
    iy = np.floor((xy[1] + r * np.sin(th)[:, None]) / RES).astype(int)
    h, w = truth_occ.shape
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    ix, iy = np.clip(ix, 0, w - 1), np.clip(iy, 0, h - 1)
    hit = truth_occ[iy, ix] | ~inside
    before = np.cumsum(hit, axis=1)
    free = (before == 0) & inside
    first_hit = hit & inside & (before == 1) & (np.cumsum(before == 1, axis=1) == 1)
    known[iy[free], ix[free]] = 0.0
    known[iy[first_hit], ix[first_hit]] = 1.0


@pytest.mark.parametrize("strategy", ["utility", "nearest"])
def test_exploration_loop_reaches_full_coverage(strategy: str) -> None:
    truth = two_room_truth()
    occ = truth.occupied_mask()
    cs = ConfigurationSpace(truth, 0.25, 0.1)
    start = np.array([1.0, 1.0])
    comp = (cs.labels == cs.labels[cells(1.0), cells(1.0)]).astype(np.uint8)
    reach = cv2.dilate(comp, np.ones((9, 9), np.uint8)) > 0  # cells the vehicle can see free
    ref = reach & truth.free_mask()
    known = np.full(occ.shape, U, dtype=np.float32)
    ex = FrontierExplorer(strategy=strategy, sensor_range_m=3.0)
    pos = start
    reveal(occ, known, pos, 3.0)
    for _ in range(40):
        grid = OccupancyGrid(known, RES)
        goal = ex.next_goal(grid, pos)
        if goal is None:
            break
        try:
            path = Planner(grid, 0.25, 0.1, seed=0).plan(pos, goal.goal_xy, 100)
        except UnreachableGoalError:
            ex.blacklist(goal.goal_xy)
            continue
        assert cs.path_is_free(path)  # planned in the partial map, free in the true one
        for a, b in zip(path[:-1], path[1:], strict=True):
            n = max(int(np.hypot(*(b - a)) / 0.5), 1)
            for s in np.linspace(0.0, 1.0, n + 1)[1:]:
                reveal(occ, known, a + s * (b - a), 3.0)
        pos = path[-1]
    else:
        pytest.fail("exploration did not finish in 40 decisions")
    assert coverage(OccupancyGrid(known, RES), ref) > 0.95


def corridor_with_two_ends() -> OccupancyGrid:
    """A known corridor x in [1, 9], y in [1, 2] m, walled north and south, unknown beyond
    both ends (x < 1 and x > 9): two frontiers, 4.5 m west and 3.5 m east of x = 5.5."""
    prob = np.full((cells(3), cells(10)), U, dtype=np.float32)
    prob[cells(1) : cells(2), cells(1) : cells(9)] = 0.0
    prob[cells(0.8) : cells(1), cells(1) : cells(9)] = 1.0
    prob[cells(2) : cells(2.2), cells(1) : cells(9)] = 1.0
    return OccupancyGrid(prob, RES)


def test_utility_prefers_the_frontier_ahead_nearest_does_not() -> None:
    grid = corridor_with_two_ends()
    pos = np.array([4.5, 1.5])  # the west end is nearer
    east, west = np.array([1.0, 0.0]), np.array([-1.0, 0.0])
    near = FrontierExplorer(strategy="nearest")
    for heading in (None, east, west):
        g = near.next_goal(grid, pos, heading)
        assert g is not None and g.goal_xy[0] < 2.0  # nearest: always the west end
    util = FrontierExplorer(strategy="utility")
    assert util.next_goal(grid, pos, west).goal_xy[0] < 2.0
    assert util.next_goal(grid, pos, None).goal_xy[0] < 2.0  # at rest: the nearer end
    ahead = util.next_goal(grid, pos, east)
    assert ahead is not None and ahead.goal_xy[0] > 8.0  # moving east: the east end
    # the turn cost is turn_cost_m (1 - cos angle) / 2: known values
    assert util._turn_cost(pos, pos + [-2.0, 0.0], east) == pytest.approx(util.turn_cost_m)
    assert util._turn_cost(pos, pos + [0.0, 3.0], east) == pytest.approx(0.5 * util.turn_cost_m)
    assert util._turn_cost(pos, pos + [3.0, 0.0], east) == pytest.approx(0.0)


def test_utility_keeps_the_current_goal_unless_clearly_better() -> None:
    grid = corridor_with_two_ends()
    pos = np.array([5.5, 1.5])  # the east end is 1 m nearer
    ex = FrontierExplorer(strategy="utility", turn_cost_m=0.0)
    fr = {f.goal_xy[0] > 5.0: f for f in ex.frontiers(grid, pos) if f.reachable}
    west, east = fr[False], fr[True]
    # equal gains (symmetric ends): the ratio is exp(w (c_west - c_east)) = exp(0.15) < 1.3
    ratio = east.utility / west.utility
    assert east.gain_m2 == pytest.approx(west.gain_m2, rel=0.02)
    assert ratio == pytest.approx(math.exp(0.15 * (west.cost_m - east.cost_m)), rel=0.02)
    assert 1.0 < ratio < ex.keep_bonus
    assert ex.next_goal(grid, pos).goal_xy[0] > 5.0
    assert ex.next_goal(grid, pos, current=west).goal_xy[0] < 5.0
    ex.keep_bonus = 0.99 * ratio
    assert ex.next_goal(grid, pos, current=west).goal_xy[0] > 5.0


def test_explore_task_direction_and_blocked_path_hysteresis() -> None:
    from nav.mission import ExploreTask, PlanningConfig

    grid = corridor_with_two_ends()  # walls at y <= 1.0 and y >= 2.0 (cell faces)
    planning = PlanningConfig(margin_m=0.15, check_margin_m=0.05)
    task = ExploreTask(FrontierExplorer(margin_m=0.15), planning)  # sized as explore_task
    assert task.travel_direction(np.array([5.0, 1.5])) is None  # no path yet
    path = task.next_path(np.array([5.5, 1.5, 1.0]), grid)
    assert path is not None and task.decisions == 1 and path[-1, 0] > 8.0
    d = task.travel_direction(np.array([6.0, 1.52]))
    np.testing.assert_allclose(
        d, (path[1, :2] - path[0, :2]) / np.hypot(*(path[1, :2] - path[0, :2]))
    )
    assert task.travel_direction(path[-1, :2] + [0.3, 0.0]) is None  # at the end: at rest
    # the same goal again (e.g. after a blocked path) is a replan, not a new decision
    task.next_path(np.array([6.0, 1.5, 1.0]), grid)
    assert task.decisions == 1 and task.replans == 2
    # blocked check: planning inflation 0.25 + 0.15 = 0.4 m, check inflation 0.25 + 0.05 m.
    # The corridor centre line y = 1.5 is 0.45 m from the wall cell centres (y = 0.95, 2.05)
    centre = np.array([[2.0, 1.5, 1.0], [8.0, 1.5, 1.0]])
    assert not task.path_blocked(centre, grid)
    off = np.array([[2.0, 1.65, 1.0], [8.0, 1.65, 1.0]])  # 0.4 m: in the planning margin
    assert Planner(grid, 0.25, 0.15).path_is_blocked(off)
    assert not task.path_blocked(off, grid)
    near = np.array([[2.0, 1.5, 1.0], [5.0, 1.5, 1.0], [8.0, 1.85, 1.0]])  # 0.2 m: blocked
    assert task.path_blocked(near, grid)
    # a first vertex in blocked space (the plan escaped from there) does not count
    escape = np.array([[2.0, 1.85, 1.0], [2.5, 1.5, 1.0], [8.0, 1.5, 1.0]])
    assert not task.path_blocked(escape, grid)
    assert task.path_blocked(escape[[1, 0, 2]], grid)  # but anywhere else it does


def test_goal_is_stale_when_its_gain_was_seen_on_the_way() -> None:
    grid = corridor_with_two_ends()
    pos = np.array([6.0, 1.5])
    util = FrontierExplorer(strategy="utility", margin_m=0.15)
    near = FrontierExplorer(strategy="nearest", margin_m=0.15)
    goal = util.next_goal(grid, pos, np.array([1.0, 0.0]))
    assert goal is not None and goal.goal_xy[0] > 8.0 and goal.gain_m2 > 1.0
    assert not util.goal_is_stale(grid, goal)
    # the east end is seen: walls beyond x = 9 m, free to x = 9.8 m; a 0.2 m strip of the
    # corridor stays unknown, so a (1 m) frontier remains but almost no gain
    seen = grid.copy()
    seen.prob[:, cells(9) :] = 1.0
    seen.prob[cells(1) : cells(2), cells(9) : cells(9.8)] = 0.0
    seen.prob[cells(1) : cells(2), cells(9.8) :] = U
    assert util.still_frontier(seen, goal)
    left = visible_unknown_area(seen, goal.goal_xy[None, :], util.sensor_range_m)[0]
    assert left < util.stale_gain_fraction * goal.gain_m2
    assert util.goal_is_stale(seen, goal)
    assert not near.goal_is_stale(seen, goal)  # nearest: stale only when the frontier is gone
    gone = seen.copy()
    gone.prob[np.isnan(gone.prob)] = 0.0
    assert near.goal_is_stale(gone, goal) and util.goal_is_stale(gone, goal)


def test_a_pocket_seen_too_little_from_the_nearest_cell_gets_a_viewpoint() -> None:
    # a room with a 0.6 m gap in its bottom wall (narrower than the configuration space lets
    # through) over an unknown 0.6 m slot: the reachable cell nearest to the gap's frontier
    # sees 0.51 m^2 of it, below min_gain_m2; another viewpoint around it sees more
    prob = walled_room((12, 10), (2, 3), (10, 8))
    prob[cells(2.8) : cells(3), cells(5.4) : cells(6.0)] = 0.0  # the gap
    prob[cells(2.0) : cells(2.2), cells(1.8) : cells(6.2)] = 1.0  # the slot's floor
    prob[cells(2.0) : cells(2.8), cells(6.0) : cells(6.2)] = 1.0  # and its end
    grid = OccupancyGrid(prob, RES)
    here = np.array([8.0, 6.0])
    alone = FrontierExplorer(n_viewpoints=0, min_gain_m2=0.55)
    assert alone.next_goal(grid, here) is None  # explored, as far as the nearest cell sees
    goal = FrontierExplorer(min_gain_m2=0.55).next_goal(grid, here)
    assert goal is not None and goal.gain_m2 >= 0.55
    assert np.hypot(*(goal.centroid_xy - np.array([5.7, 2.85]))) < 0.1
    # the baseline keeps the nearest cell (Yamauchi's rule, no viewpoints)
    nearest = FrontierExplorer(strategy="nearest", min_gain_m2=0.55)
    assert nearest.next_goal(grid, here) is None


def test_a_pocket_behind_a_narrow_passage_is_explored_last_with_the_narrow_margin() -> None:
    from nav.mission import ExploreTask, PlanningConfig

    grid = closet_and_hall()
    p = grid.prob
    p[cells(4.5) : cells(5.5), cells(12) : cells(12.2)] = 1.0
    p[cells(4.6) : cells(5.4), cells(12) : cells(12.2)] = 0.0  # a 0.8 m door in the right wall
    # behind it a 0.8 m wide closet running up along the wall; its top (y 5.4 to 7.5 m, 1.7
    # m^2) is unknown and hidden from the room: through the door one sees its far wall
    p[cells(4.4) : cells(7.7), cells(12.2) : cells(13.2)] = 1.0
    p[cells(4.6) : cells(5.4), cells(12.2) : cells(13.0)] = 0.0
    p[cells(5.4) : cells(7.5), cells(12.2) : cells(13.0)] = U
    pos = np.array([3.5, 3.0])
    # margin 0.2: the door needs 2 (0.25 + 0.2) = 0.9 m; margin 0.1: 0.7 m
    wide = FrontierExplorer(margin_m=0.2)
    wide.blacklist(np.array([3.5, 1.9]))  # the closet below is done
    assert wide.next_goal(grid, pos) is None
    ex = FrontierExplorer(margin_m=0.2, narrow_margin_m=0.1, narrow_min_gain_m2=1.0,
                          blacklisted=list(wide.blacklisted))  # fmt: skip
    goal = ex.next_goal(grid, pos)
    assert goal is not None and goal.margin_m == 0.1 and goal.gain_m2 > 1.0
    # a pocket smaller than the second pass's minimum gain is not worth the tight flight
    small = FrontierExplorer(margin_m=0.2, narrow_margin_m=0.1, narrow_min_gain_m2=3.0,
                             blacklisted=list(wide.blacklisted))  # fmt: skip
    assert goal.gain_m2 < 3.0 and small.next_goal(grid, pos) is None
    assert 12.2 < goal.goal_xy[0] < 13.0 and 4.6 < goal.goal_xy[1] < 5.5  # in the closet
    # while a frontier is worth a trip with the wide margin, it goes first
    first = FrontierExplorer(margin_m=0.2, narrow_margin_m=0.1).next_goal(grid, pos)
    assert first is not None and first.margin_m == 0.2 and first.goal_xy[1] < 2.5
    # the task plans through the door with the narrow margin and checks with half of it
    task = ExploreTask(ex, PlanningConfig(margin_m=0.2, check_margin_m=0.1))
    path = task.next_path(np.array([*pos, 1.0]), grid)
    assert path is not None and path[-1, 0] > 12.2
    assert task._check_margin() == pytest.approx(0.05)
    assert not task.path_blocked(path, grid)
    assert Planner(grid, 0.25, 0.2).path_is_blocked(path)


def corridor_with_two_doors() -> OccupancyGrid:
    """A known corridor x in [1, 19], y in [1.5, 3.5] m, closed west, unknown beyond its east
    end; a door in the south wall at x = 7 and one in the north wall at x = 12.5, unknown
    behind both."""
    prob = np.full((cells(5), cells(21)), U, dtype=np.float32)
    prob[cells(1.5) : cells(3.5), cells(1) : cells(19)] = 0.0
    prob[cells(1.3) : cells(1.5), cells(0.8) : cells(19)] = 1.0
    prob[cells(3.5) : cells(3.7), cells(0.8) : cells(19)] = 1.0
    prob[cells(1.3) : cells(3.7), cells(0.8) : cells(1)] = 1.0
    prob[cells(1.3) : cells(1.5), cells(6.6) : cells(7.4)] = 0.0  # south door
    prob[cells(3.5) : cells(3.7), cells(12.1) : cells(12.9)] = 0.0  # north door
    return OccupancyGrid(prob, RES)


def test_approaching_a_goal_the_task_chooses_the_next_one_straight_ahead() -> None:
    from sim.mission_run import explore_task

    grid = corridor_with_two_doors()
    task = explore_task()
    path = task.next_path(np.array([2.0, 2.5, 1.0]), grid)
    assert path is not None and abs(path[-1, 0] - 7.0) < 0.5  # the south door first
    first = task.goal
    assert task.path_after_goal(np.array([4.0, 2.3, 1.0]), grid) is None  # 3 m away: not yet
    on = task.path_after_goal(np.array([6.0, 2.1, 1.0]), grid)  # 1 m before it
    assert on is not None and task.goal is not first and task.decisions == 2
    np.testing.assert_allclose(on[0, :2], path[-1, :2])  # on from the south door's goal
    assert on[-1, 0] > 11.5  # on east along the corridor (the north door or the end)
    assert np.isnan(on[:, 2]).all()
    assert task.travel_direction(np.array([6.5, 2.05]))[0] > 0.9  # still eastward


def test_the_next_goal_waits_while_the_vehicle_is_before_its_paths_start() -> None:
    from sim.mission_run import explore_task

    grid = corridor_with_two_doors()
    task = explore_task()
    path = task.next_path(np.array([5.9, 2.5, 1.0]), grid)  # planned from a braking point
    assert path is not None and abs(path[-1, 0] - 7.0) < 0.5  # the south door, ~1.3 m on
    # the vehicle still on its braking line, 0.41 m before the path's start: not yet
    before = np.array([6.0, 2.9, 1.0])
    assert task.path_after_goal(before, grid) is None
    assert task.decisions == 1  # not asked: asked again once the vehicle is on the path
    task.pass_start_m, task.pass_max_turn_rad = 0.5, math.pi / 2.0
    assert task.path_after_goal(before, grid) is not None and task.decisions == 2


def test_the_next_goal_waits_while_the_line_to_the_goal_cuts_through_the_wall() -> None:
    from sim.mission_run import explore_task

    grid = corridor_with_two_doors()
    task = explore_task()
    path = task.next_path(np.array([5.7, 2.0, 1.0]), grid)  # along the wall to its door
    assert path is not None and len(path) >= 3 and abs(path[-1, 0] - 7.0) < 0.5
    # at the start, the straight line to the door's goal cuts the door jamb's margin
    assert task.path_after_goal(np.array([5.7, 2.0, 1.0]), grid) is None
    assert task.decisions == 1
    at_turn = np.array([*path[-2, :2], 1.0])  # at the turn into the door: the line is free
    assert task.path_after_goal(at_turn, grid) is not None and task.decisions == 2


def test_a_goal_followed_by_a_turn_back_is_still_flown_to_and_asked_once() -> None:
    from nav.mission import ExploreTask

    grid = corridor_with_two_ends()
    task = ExploreTask(FrontierExplorer(margin_m=0.15))
    path = task.next_path(np.array([5.5, 1.5, 1.0]), grid)
    assert path is not None and path[-1, 0] > 8.0  # the east end
    goal = task.goal
    # the goal after it is the west end, behind: the vehicle stops at the east end
    near = np.array([path[-1, 0] - 1.0, 1.5, 1.0])
    assert task.path_after_goal(near, grid) is None
    assert task.goal is goal and task.decisions == 1
    assert task.path_after_goal(near, grid) is None  # asked once per goal
    task.pass_through_m = 0.0
    task.next_path(np.array([5.5, 1.5, 1.0]), grid)
    assert task.path_after_goal(near, grid) is None  # switched off


def _fly_explore(task: object, grid: OccupancyGrid, until_s: float) -> list[tuple[float, float]]:
    """Fly a mission of ``task`` on the fixed ``grid`` with an estimate that follows the
    setpoints (position, velocity, yaw), 3 mm high as an estimate's altitude may be;
    (x [m], speed [m/s]) at each 0.01 s tick in FLY mode."""
    from nav.mission import Mission, MissionConfig, Mode
    from nav.msgs import StateEstimate

    mission = Mission(task, MissionConfig(align_s=0.1))  # type: ignore[arg-type]
    pos, vel, yaw = np.array([2.0, 2.5, 0.1]), np.zeros(3), 0.0
    out: list[tuple[float, float]] = []
    t = 0.0
    while t < until_s and not mission.finished:
        q = np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])
        est = StateEstimate(t, pos + [0.0, 0.0, 0.003], vel.copy(), q, np.zeros(3))
        o = mission.update(t, est, grid)
        if o.armed:
            pos, vel, yaw = o.setpoint.position, o.setpoint.velocity, o.setpoint.yaw
        if o.mode == Mode.FLY:
            out.append((float(pos[0]), float(np.hypot(*vel[:2]))))
        t += 0.01
    return out


def test_the_mission_flies_through_a_goal_with_the_next_one_straight_ahead() -> None:
    from sim.mission_run import explore_task

    grid = corridor_with_two_doors()
    through = _fly_explore(explore_task(), grid, 25.0)
    stopping = explore_task()
    stopping.pass_through_m = 0.0
    stops = _fly_explore(stopping, grid, 25.0)
    for flight in (through, stops):
        assert max(x for x, _ in flight) > 11.5  # on to the north door
    slowest = min(v for x, v in through if 4.0 < x < 10.0)
    assert slowest > 0.1  # through the door's goal (0.15 m/s in its kink; 0 before the level snap)
    assert min(v for x, v in stops if 4.0 < x < 10.0) < 0.05  # at rest there
    t_through = next(i for i, (x, _) in enumerate(through) if x > 11.0)
    t_stops = next(i for i, (x, _) in enumerate(stops) if x > 11.0)
    assert t_through < t_stops - 100  # at least a second earlier at x = 11 (1.5 s)
