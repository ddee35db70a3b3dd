"""Planning: configuration space, exact segment checks, OMPL paths, unreachable goals."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from maps.errors import MissionError
from maps.grid import OccupancyGrid
from nav.planning import (
    MAX_BATCHES,
    ConfigurationSpace,
    Planner,
    UnreachableGoalError,
    _Budget,
    grid_shortest_path,
    path_length,
    window_cspace,
)

RES = 0.1  # [m/cell]
RADIUS = 0.2  # [m]
MARGIN = 0.15  # [m]


def two_rooms() -> OccupancyGrid:
    """12 m x 8 m: outer walls, a dividing wall at x = 6 m with a 1.2 m door at y in [1, 2.2],
    a pillar block in the left room, and a sealed 1.5 m box in the right room."""
    occ = np.zeros((80, 120), dtype=np.float32)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = 1.0
    occ[:, 59:61] = 1.0
    occ[10:22, 59:61] = 0.0  # door
    occ[30:50, 25:35] = 1.0  # block
    occ[55:72, 90:92] = occ[55:72, 105:107] = 1.0  # sealed box walls
    occ[55:57, 90:107] = occ[70:72, 90:107] = 1.0
    return OccupancyGrid(occ, RES)


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(two_rooms(), RADIUS, MARGIN, seed=3)


def dense_points_free(cs: ConfigurationSpace, path: np.ndarray, step_m: float) -> bool:
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(int(math.ceil(np.hypot(*(b - a)) / step_m)), 1)
        pts = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        if not cs.points_free(pts).all():
            return False
    return True


def test_inflation_blocks_cells_within_radius_plus_margin() -> None:
    cs = ConfigurationSpace(two_rooms(), RADIUS, MARGIN)
    # left outer wall occupies columns 0..1 (centres 0.05, 0.15 m): a cell centre at x is
    # blocked iff x - 0.15 <= 0.35
    row = 65  # away from the block and the dividing wall
    xs = (np.arange(2, 10) + 0.5) * RES
    expected = xs - 0.15 <= RADIUS + MARGIN + 1e-9
    np.testing.assert_array_equal(cs.blocked[row, 2:10], expected)


def test_unknown_space_is_blocked() -> None:
    g = two_rooms()
    g.prob[60:70, 10:20] = np.nan
    cs = ConfigurationSpace(g, RADIUS, MARGIN)
    assert cs.blocked[60:70, 10:20].all()
    # unknown cells are inflated like obstacles (column 22 is 0.3 m from column 19) ...
    assert cs.blocked[65, 22] and not cs.blocked[65, 25]
    # ... unless asked not to
    assert not ConfigurationSpace(g, RADIUS, MARGIN, inflate_unknown=False).blocked[65, 22]
    assert not ConfigurationSpace(g, RADIUS, MARGIN, unknown_is_free=True).blocked[65, 15]


def test_segment_check_is_exact_against_dense_sampling() -> None:
    cs = ConfigurationSpace(two_rooms(), RADIUS, MARGIN)
    rng = np.random.default_rng(1)
    free_cells = np.argwhere(~cs.blocked)
    disagreements = 0
    for _ in range(400):
        i, j = rng.integers(0, len(free_cells), 2)
        a = free_cells[i][::-1] + rng.uniform(0, 1, 2)
        b = free_cells[j][::-1] + rng.uniform(0, 1, 2)
        n = int(np.hypot(*(b - a)) / 0.002) + 2
        pts = a + np.linspace(0, 1, n)[:, None] * (b - a)
        c = np.floor(pts).astype(int)
        brute = bool(cs.cells_free(c[:, 0], c[:, 1]).all())
        disagreements += brute != cs.segment_is_free(a[0], a[1], b[0], b[1])
    assert disagreements == 0


def test_grid_reference_on_empty_map_matches_analytic_lengths() -> None:
    occ = np.zeros((50, 50), dtype=np.float32)
    cs = ConfigurationSpace(OccupancyGrid(occ, RES), 0.0, 0.0)
    a, b = np.array([0.55, 0.55]), np.array([4.05, 2.05])  # cell centres (5,5) -> (40,20)
    ref = grid_shortest_path(cs, a, b)
    assert ref.length_m == pytest.approx(math.hypot(3.5, 1.5), abs=1e-9)
    # octile distance on the 8-connected grid: 15 diagonal + 20 straight cells
    assert ref.length_8_m == pytest.approx((15 * math.sqrt(2) + 20) * RES, abs=1e-9)


def test_paths_stay_in_inflated_free_space(planner: Planner) -> None:
    queries = [((1.0, 1.0), (11.0, 7.0)), ((1.0, 6.5), (8.0, 1.0)), ((4.5, 0.8), (2.0, 6.0))]
    for start, goal in queries:
        res = planner.plan_detailed(np.array(start), np.array(goal), 1000)
        path = res.path_xy
        assert res.exact
        np.testing.assert_allclose(path[0], start)
        np.testing.assert_allclose(path[-1], goal)
        assert dense_points_free(planner.cspace, path, 0.1 * RES)
        assert not planner.path_is_blocked(path)


def test_path_length_within_ten_percent_of_grid_optimal(planner: Planner) -> None:
    start, goal = np.array([1.0, 6.5]), np.array([11.0, 7.0])
    ref = grid_shortest_path(planner.cspace, start, goal)
    res = planner.plan_detailed(start, goal, 1000)
    assert res.length_m / ref.length_m <= 1.10
    assert res.length_m / ref.length_16_m <= 1.10
    # and it did have to go around: through the door, much longer than the straight line
    assert ref.length_m > 1.2 * np.hypot(*(goal - start))


def test_a_path_checked_in_a_window_gets_the_whole_maps_answer() -> None:
    grid = two_rooms()
    grid.prob[60:75, 10:40] = np.nan  # an unknown patch: blocked and inflated too
    whole = ConfigurationSpace(grid, RADIUS, MARGIN)
    rng = np.random.default_rng(4)
    answers = []
    for _ in range(300):
        xy = rng.uniform([0.0, 0.0], [12.0, 8.0], (3, 2))
        xy[1:] = xy[0] + np.clip(xy[1:] - xy[0], -2.0, 2.0)  # short paths: small windows
        window, g = window_cspace(grid, xy, RADIUS, MARGIN)
        answers.append(whole.path_is_free(xy))
        assert window.grid_path_is_free(g) == answers[-1]
        assert window.width * window.height < whole.width * whole.height
    assert 30 < sum(answers) < 270  # both answers occur
    # through a grid corner, exactly (cell centres (1.5, 1.5) and (3.5, 3.5) of 0.1 m cells):
    # the window's coordinates are the map's shifted by whole cells, so the corner stays one
    corner = np.array([[2.05, 1.35], [2.35, 1.65]])
    window, g = window_cspace(grid, corner, RADIUS, MARGIN)
    g_whole = whole.to_grid(corner)
    np.testing.assert_array_equal(g - np.floor(g), g_whole - np.floor(g_whole))
    off_map = np.array([[20.0, 3.0], [21.0, 3.5]])  # beyond the 12 m map: blocked, no error
    window, g = window_cspace(grid, off_map, RADIUS, MARGIN)
    assert not window.grid_path_is_free(g) and not whole.path_is_free(off_map)


def test_a_query_out_of_iterations_returns_the_grid_path() -> None:
    """The iteration budget bounds a query's time; the grid any-angle path stands in."""
    start, goal = np.array([1.0, 6.5]), np.array([11.0, 7.0])  # through the door
    starved = Planner(two_rooms(), RADIUS, MARGIN, seed=3, max_iterations=1)
    res = starved.plan_detailed(start, goal, 1000)
    ref = grid_shortest_path(starved.cspace, start, goal)
    assert not res.exact
    assert res.length_m == pytest.approx(ref.length_m, rel=1e-9)
    # (the exact cell walk: this path runs through a cell corner, which dense sampling, whose
    # sample on the corner falls in the diagonal cell, would call blocked)
    assert not starved.path_is_blocked(res.path_xy)


def _polls_until_spent(budget: _Budget, checks_per_poll: int, batch_every: int,
                       solved_at_poll: int) -> int:  # fmt: skip
    """Poll ``budget`` as a planner would: ``checks_per_poll`` motion checks per iteration, a
    new batch every ``batch_every`` iterations, the best cost finite from ``solved_at_poll``;
    the iterations until it is spent."""
    state = {"batches": 0, "polls": 0}
    batches = lambda: state["batches"]  # noqa: E731
    best_cost = lambda: 1.0 if state["polls"] >= solved_at_poll else math.inf  # noqa: E731
    while not budget.spent(best_cost, batches):
        state["polls"] += 1
        budget.checks += checks_per_poll
        state["batches"] += state["polls"] % batch_every == 0
    return state["polls"]


def test_a_query_is_spent_by_effort_checks_iterations_or_batches() -> None:
    never = 10**9
    # effort: 500 checks after the first solution (found at poll 100, 2 checks a poll)
    assert _polls_until_spent(_Budget(500, never, never, never), 2, never, 100) == 350
    # no solution: 1000 checks, or 5000 iterations without a check
    assert _polls_until_spent(_Budget(500, 1000, never, never), 2, never, never) == 500
    assert _polls_until_spent(_Budget(500, never, 5000, never), 0, never, never) == 4999
    # a new batch at every iteration and hardly a check (a start in a pocket the samples
    # rarely reach, whole warehouse explore): BIT* stops at MAX_BATCHES, before its samples
    # grow past what its prune can take out
    polls = _polls_until_spent(_Budget(500, never, 5000, MAX_BATCHES), 0, 1, never)
    assert polls == MAX_BATCHES


@pytest.mark.parametrize(
    ("goal", "why"),
    [
        ((6.0, 5.0), "obstacle"),  # inside the dividing wall
        ((9.8, 6.3), "not connected"),  # inside the sealed box
        ((6.3, 5.0), "safety zone"),  # free but within radius + margin of the wall
        ((20.0, 5.0), "outside"),
    ],
)
def test_unreachable_goals_are_reported_fast(planner: Planner, goal: tuple, why: str) -> None:
    t0 = time.perf_counter()
    with pytest.raises(UnreachableGoalError, match=why) as info:
        planner.plan(np.array([1.0, 1.0]), np.array(goal))
    assert time.perf_counter() - t0 < 0.05
    assert isinstance(info.value, MissionError)  # the CLI maps it to exit code 3


def test_goal_in_unknown_space_is_unreachable() -> None:
    g = two_rooms()
    g.prob[60:75, 10:20] = np.nan
    with pytest.raises(UnreachableGoalError, match="unknown"):
        Planner(g, RADIUS, MARGIN).plan(np.array([1.0, 1.0]), np.array([1.5, 6.7]))


def test_blocked_start_escapes_to_nearest_free_cell(planner: Planner) -> None:
    start = np.array([0.3, 4.0])  # within the safety zone of the left wall
    assert not planner.cspace.points_free(start)
    path = planner.plan(start, np.array([3.0, 6.5]))
    np.testing.assert_allclose(path[0], start)
    assert planner.cspace.points_free(path[1])
    assert dense_points_free(planner.cspace, path[1:], 0.1 * RES)
    strict = Planner(two_rooms(), RADIUS, MARGIN, allow_blocked_start_m=0.0)
    with pytest.raises(UnreachableGoalError, match="start"):
        strict.plan(start, np.array([3.0, 6.5]))


def test_path_is_blocked_after_the_map_changes(planner: Planner) -> None:
    path = planner.plan(np.array([1.0, 1.0]), np.array([11.0, 1.5]))
    assert not planner.path_is_blocked(path)
    changed = two_rooms()
    changed.prob[10:22, 59:61] = 1.0  # the door closes
    assert planner.path_is_blocked(path, changed)
    with pytest.raises(UnreachableGoalError, match="not connected"):
        Planner(changed, RADIUS, MARGIN).plan(np.array([1.0, 1.0]), np.array([11.0, 1.5]))


def test_straight_line_when_visible(planner: Planner) -> None:
    path = planner.plan(np.array([1.0, 1.0]), np.array([4.0, 1.5]))
    assert path.shape == (2, 2)
    assert path_length(path) == pytest.approx(math.hypot(3.0, 0.5))


def test_segment_check_at_grid_corners() -> None:
    occ = np.zeros((20, 20), np.float32)
    occ[10, 10] = 1.0  # one blocked cell, no inflation: cells (col, row) = (10, 10)
    cs = ConfigurationSpace(OccupancyGrid(occ, RES), 0.0, 0.0)
    # through the cell's corner (10, 10) diagonally (one shared point, as dense sampling sees it)
    assert cs.segment_is_free(8.5, 11.5, 11.5, 8.5)
    # cell centres to cell centres diagonally, passing the corner (10, 11) of the blocked cell
    assert cs.segment_is_free(8.5, 9.5, 11.5, 12.5)
    assert not cs.segment_is_free(8.5, 8.5, 11.5, 11.5)  # the other diagonal crosses the cell
    assert cs.segment_is_free(9.5, 12.5, 11.0, 11.0)  # ends on the corner (11, 11) from above
    assert cs.segment_is_free(10.0, 2.0, 10.0, 9.999)  # along the grid line x = 10, below it
    assert not cs.segment_is_free(5.5, 10.5, 15.5, 10.5)  # straight through it


@pytest.mark.parametrize("unknown_is_free", [False, True])
def test_a_cell_exactly_at_the_inflation_radius_is_blocked(unknown_is_free: bool) -> None:
    """One occupied cell in a known free grid, 0.125 m cells (exact in binary), radius
    0.25 m = 2 cells, no margin. "Within robot_radius_m + margin_m of an occupied cell" is
    blocked, as grid.inflate (distance <= radius) has it: the cell centres (i, j) cells away
    with i^2 + j^2 <= 4 are 13 (the centre, 4 at 1, 4 diagonal at sqrt 2, 4 at 2); the
    default path (unknown inflated too) must agree with the unknown_is_free path."""
    prob = np.zeros((11, 11), dtype=np.float32)
    prob[5, 5] = 1.0
    cs = ConfigurationSpace(OccupancyGrid(prob, 0.125), 0.25, 0.0, unknown_is_free=unknown_is_free)
    assert int(cs.blocked.sum()) == 13
    assert cs.blocked[5, 7] and cs.blocked[3, 5] and not cs.blocked[6, 7]
