"""Log-odds mapper: known cells of a known scan, no-return and floor beams, growth; projection."""

from __future__ import annotations

import numpy as np
import pytest

from nav.msgs import LaserScan
from nav.slam.mapper import (
    _CHORD_STEPS,
    FLOOR_CEILING,
    INVALID,
    NO_RETURN,
    WALL,
    LogOddsMapper,
    MapHistory,
    MapperConfig,
    _incidence_sine,
    project_scan,
)

CFG = MapperConfig(resolution_m=0.1, no_return_clear_m=2.0)


def _cell(m: LogOddsMapper, x: float, y: float) -> float:
    c = np.floor((np.array([x, y]) - m.origin) / m.resolution).astype(int)
    return float(m.log_odds[c[1], c[0]]), bool(m.observed[c[1], c[0]])


def test_known_scan_gives_expected_cells() -> None:
    m = LogOddsMapper(CFG, origin_xy=(0.0, 0.0), size_m=(10.0, 10.0))
    # sensor at (1.05, 5.05) facing +x; three beams hitting a wall at x = 4.05
    ang = np.radians([-2.0, 0.0, 2.0])
    r = 3.0 / np.cos(ang)
    pts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    m.update(np.array([1.05, 5.05, 0.0]), pts)
    hit, miss = CFG.log_odds_hit, CFG.log_odds_miss
    assert _cell(m, 4.05, 5.05) == pytest.approx((hit, True))  # endpoint: occupied
    for x in (1.55, 2.05, 3.05, 3.85):  # along the ray: free, once
        assert _cell(m, x, 5.05) == pytest.approx((miss, True))
    for x in (4.35, 5.05, 8.05):  # beyond the wall: unknown
        assert _cell(m, x, 5.05) == (0.0, False)
    assert _cell(m, 2.05, 7.05) == (0.0, False)  # outside the beams' wedge
    grid = m.to_grid()
    p = grid.prob[int(5.05 / 0.1), int(4.05 / 0.1)]
    assert p == pytest.approx(1 / (1 + np.exp(-hit)), rel=1e-5)
    assert np.isnan(grid.prob[int(5.05 / 0.1), int(6.05 / 0.1)])
    # a second identical scan accumulates
    m.update(np.array([1.05, 5.05, 0.0]), pts)
    assert _cell(m, 4.05, 5.05)[0] == pytest.approx(2 * hit)
    assert _cell(m, 2.05, 5.05)[0] == pytest.approx(2 * miss)


def test_no_return_clears_to_the_limit_without_obstacle() -> None:
    m = LogOddsMapper(CFG, origin_xy=(0.0, 0.0), size_m=(10.0, 10.0))
    ang = np.radians([-1.0, 0.0, 1.0])
    pts = 30.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)  # far along the beam
    m.update(np.array([1.05, 5.05, 0.0]), pts, no_return_mask=np.ones(3, bool))
    assert np.all(m.log_odds <= 0.0)  # no obstacle anywhere
    assert _cell(m, 2.55, 5.05) == pytest.approx((CFG.log_odds_miss, True))
    assert _cell(m, 2.95, 5.05)[1]  # cleared up to 2 m from the sensor
    assert _cell(m, 3.35, 5.05) == (0.0, False)  # not beyond the limit
    assert m.log_odds.shape == (100, 100)  # a clipped beam does not grow the grid


def test_floor_hits_and_invalid_beams_add_no_obstacle() -> None:
    m = LogOddsMapper(CFG, origin_xy=(0.0, 0.0), size_m=(10.0, 10.0))
    pts = np.array([[1.5, 0.0], [1.5, 0.3], [0.0, 0.0]])
    m.update_kinds(
        np.array([5.05, 5.05, 0.0]), pts, np.array([FLOOR_CEILING, FLOOR_CEILING, INVALID])
    )
    assert np.all(m.log_odds <= 0.0)
    assert _cell(m, 6.05, 5.05) == pytest.approx((CFG.log_odds_miss, True))


def test_grid_grows_and_keeps_world_cells() -> None:
    m = LogOddsMapper(CFG, origin_xy=(0.0, 0.0), size_m=(4.0, 4.0))
    m.update(np.array([2.05, 2.05, 0.0]), np.array([[1.0, 0.0]]))
    before = _cell(m, 3.05, 2.05)
    m.update(np.array([2.05, 2.05, np.pi]), np.array([[6.0, 0.0]]))  # hits x = -3.95
    assert m.origin[0] < -3.95
    assert _cell(m, 3.05, 2.05) == pytest.approx(before)
    assert _cell(m, -3.95, 2.05) == pytest.approx((CFG.log_odds_hit, True))


def test_project_scan_level_and_pitched() -> None:
    ranges = np.array([2.0, np.nan, np.nan, 0.01])
    scan = LaserScan(0.0, -0.5, 0.5, 0.05, 30.0, ranges)  # beams at -0.5, 0, 0.5, 1.0 rad
    pts, kinds = project_scan(scan, 0.0, 0.0, 0.1, 0.0, 2.6, 1.0)
    a = scan.angles
    assert np.allclose(pts[0], 2.0 * np.array([np.cos(a[0]), np.sin(a[0])]))
    assert list(kinds) == [WALL, NO_RETURN, NO_RETURN, INVALID]
    # pitched nose-down by 0.2 rad at z = 1 m (laser at z + 0.1 m): the forward beam meets the
    # floor at range h / sin(pitch) (to first order in the mount lever arm)
    pitch = 0.2
    scan = LaserScan(0.0, 0.0, 0.0, 0.05, 30.0, np.array([1.1 / np.sin(pitch), 2.0]))
    pts, kinds = project_scan(scan, 0.0, pitch, 0.1, 0.0, 2.6, 1.0)
    assert kinds[0] == FLOOR_CEILING and kinds[1] == WALL
    assert pts[1, 0] == pytest.approx(0.1 * np.sin(pitch) + 2.0 * np.cos(pitch), rel=1e-9)
    # rolled: a beam to the left rises (roll > 0 lifts +y... with R_x(roll), y -> z = sin(roll))
    scan = LaserScan(0.0, np.pi / 2, 0.1, 0.05, 30.0, np.array([1.5 / np.sin(0.3) + 0.01]))
    _, kinds = project_scan(scan, 0.3, 0.0, 0.0, 0.0, 2.5, 1.0)
    assert kinds[0] == FLOOR_CEILING  # reaches the ceiling 1.5 m above


def test_isolated_no_return_between_wall_returns_is_a_dropout() -> None:
    ranges = np.array([2.0, np.nan, 2.1, 2.0, np.nan, np.nan, 2.2, np.nan])
    scan = LaserScan(0.0, -0.4, 0.1, 0.05, 30.0, ranges)
    _, kinds = project_scan(scan, 0.0, 0.0, 0.1, 0.0, 2.6, 1.0)
    # a lone gap between walls: dropout (no clearing); a run of no-returns or the scan's edge:
    # open space
    assert list(kinds) == [WALL, INVALID, WALL, WALL, NO_RETURN, NO_RETURN, WALL, NO_RETURN]


def test_incidence_sine_of_beams_along_a_wall() -> None:
    # a wall y = 1 m seen from the origin: the beam to (x, 1) meets it at sin = 1 / hypot(x, 1),
    # the surface's direction taken from the chord between the hits k beams either side
    k = _CHORD_STEPS
    x = np.concatenate([0.04 * np.arange(12), [2.0], 4.0 + 0.04 * np.arange(2 * k + 2)])
    q = np.stack([x, np.ones_like(x)], axis=1)
    hits = np.ones(len(x), bool)
    hits[-1] = False
    s = _incidence_sine(q, q, hits, 1.0 / 3.0)
    inner = np.arange(k, 12 - k)  # chords within the first run of hits
    np.testing.assert_allclose(s[inner], 1.0 / np.hypot(x[inner], 1.0), rtol=1e-12)
    assert (s[:k] == 1.0).all() and (s[-k:] == 1.0).all()  # fewer than k neighbours
    assert s[12] == 1.0  # the lone hit at 2 m: its chord spans 2 m, not one surface
    far = 12 + 1 + k  # at x = 4 m + k steps: 1 / hypot(4.1, 1) = 0.24, held at the floor
    assert s[far] == pytest.approx(1.0 / 3.0)
    assert s[len(x) - 1 - k] == 1.0  # its chord ends on a beam without a wall hit


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_hit_depth_puts_boundary_hits_in_the_wall_cell(direction: float) -> None:
    # a wall surface exactly on the cell boundary x = 4.0, seen from either side, with the
    # endpoints scattered +-2 cm around it: with half a cell of hit depth every hit lands in
    # the wall cell (beyond the surface), none in the free cell in front of it
    rng = np.random.default_rng(0)
    sensor_x = 4.0 - 2.0 * direction
    m0 = LogOddsMapper(CFG, origin_xy=(0.0, 0.0), size_m=(10.0, 10.0))
    md = LogOddsMapper(
        MapperConfig(resolution_m=0.1, no_return_clear_m=2.0, hit_depth_m=0.05,
                     subcell_planes=False),
        origin_xy=(0.0, 0.0), size_m=(10.0, 10.0),
    )  # fmt: skip
    for _ in range(20):
        r = 2.0 + rng.uniform(-0.02, 0.02, 5)
        pts = np.stack([direction * r, np.linspace(-0.02, 0.02, 5)], axis=1)
        for m in (m0, md):
            m.update(np.array([sensor_x, 5.05, 0.0]), pts)
    wall_x = 4.05 if direction > 0 else 3.95
    front_x = 3.95 if direction > 0 else 4.05
    assert _cell(md, wall_x, 5.05)[0] > 0.0 and _cell(md, front_x, 5.05)[0] <= 0.0
    assert _cell(m0, front_x, 5.05)[0] > 0.0  # without it the front cell collects hits too
    with pytest.raises(ValueError, match="wall lines"):  # matching needs the true endpoints
        LogOddsMapper(MapperConfig(hit_depth_m=0.05))


def test_slam_localizer_does_not_map_a_diverged_filter_motion() -> None:
    from nav.navigator import SlamLocalizer

    # a room scan (walls 2 m around); the second prior jumps 500 km (a diverged filter)
    ang = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    r = 2.0 / np.maximum(np.abs(np.cos(ang)), np.abs(np.sin(ang)))
    pts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    kinds = np.full(len(ang), WALL, np.int8)
    loc = SlamLocalizer(np.array([0.0, 0.0, 0.0]))
    loc.localize(pts, kinds, np.array([0.0, 0.0, 0.0]), 0.0)
    shape = loc.mapper.log_odds.shape
    jump = np.array([5e5, 0.0, 0.0])
    assert loc.localize(pts, kinds, jump, 0.1, motion=jump) is None
    assert loc.mapper.log_odds.shape == shape and len(loc.slam.local) == 1
    # a physical step is still mapped and matched
    step = np.array([0.05, 0.0, 0.0])
    assert loc.localize(pts, kinds, step, 0.2, motion=step) is not None
    assert len(loc.slam.local) == 2


def _box_scan(x: float, half_m: float = 2.0, n: int = 360) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) body points and (n,) kinds of a level scan at (x, 0), yaw 0, inside the square
    room |x|, |y| <= ``half_m`` [m]."""
    ang = np.linspace(-np.pi, np.pi, n, endpoint=False)
    c, s = np.cos(ang), np.sin(ang)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(np.abs(c) > 1e-9, (np.sign(c) * half_m - x) / c, np.inf)
        ty = np.where(np.abs(s) > 1e-9, np.sign(s) * half_m / s, np.inf)
    r = np.minimum(tx, ty)
    return np.stack([r * c, r * s], axis=1), np.full(n, WALL, np.int8)


def _motion_x(xs: np.ndarray, k: int) -> np.ndarray | None:
    """(3,) odometry from scan k-1 to scan k of a flight along x through ``xs`` [m] at yaw 0
    (None for the first scan)."""
    return None if k == 0 else np.array([xs[k] - xs[k - 1], 0.0, 0.0])


def test_slam_localizer_puts_compass_headings_on_its_nodes() -> None:
    from nav.navigator import SlamLocalizer

    # flying back and forth in a square room whose scans say yaw 0, with a compass that reads
    # 0.05 rad: every node gets the heading prior and every 5th one optimizes the graph. The
    # room never leaves the first submap, whose anchor is the fixed start (yaw 0): each node
    # is held there by its submap edge (0.005 rad) against its prior (0.03 rad), so its yaw
    # is at most the weighted mean 0.05 w_h / (w_h + w_e), less with the chain edges
    loc = SlamLocalizer(np.array([0.0, 0.0, 0.0]))
    assert loc.heading_std == 0.03  # [rad] the default
    loc.slam.config.optimize_every_headings = 5
    xs = np.concatenate([np.arange(0.0, 1.5, 0.35), np.arange(1.4, -1.5, -0.35)])
    for k, x in enumerate(xs):
        loc.add_heading(0.1 * k, 0.05)
        pts, kinds = _box_scan(float(x))
        loc.localize(pts, kinds, np.array([x, 0.0, 0.0]), 0.1 * k, _motion_x(xs, k))
    g = loc.slam.graph
    # every node but the first scan's (no motion, no predicted heading to check against)
    assert len(g.headings) == len(loc.slam.node_ids) - 1 >= 10
    assert loc.slam.n_optimizations >= 2
    yaw = np.array(g.poses)[loc.slam.node_ids[-1], 2]
    w_h, w_e = 1.0 / loc.heading_std**2, 1.0 / loc.slam.config.local_sigma[2] ** 2
    assert 0.0003 < yaw < 1.05 * 0.05 * w_h / (w_h + w_e)
    # a heading older than heading_max_age_s is not used
    n = len(g.headings)
    loc.add_heading(0.0, 0.05)
    pts, kinds = _box_scan(1.2)
    loc.localize(pts, kinds, np.array([1.2, 0.0, 0.0]), 0.1 * len(xs) + 1.0,
                 np.array([1.2 - xs[-1], 0.0, 0.0]))  # fmt: skip
    assert len(g.headings) == n
    # off: heading_std None
    off = SlamLocalizer(np.array([0.0, 0.0, 0.0]))
    off.heading_std = None
    for k, x in enumerate(xs):
        off.add_heading(0.1 * k, 0.05)
        pts, kinds = _box_scan(float(x))
        off.localize(pts, kinds, np.array([x, 0.0, 0.0]), 0.1 * k, _motion_x(xs, k))
    assert len(off.slam.node_ids) >= 10 and off.slam.graph.headings == []


def test_the_global_map_is_rebuilt_only_when_an_optimization_moves_its_scans() -> None:
    from nav.navigator import SlamLocalizer

    loc = SlamLocalizer(np.array([0.0, 0.0, 0.0]), max_range_m=5.6)
    xs = np.concatenate([np.arange(0.0, 1.5, 0.35), np.arange(1.4, -1.5, -0.35)])
    for k, x in enumerate(xs):
        loc.localize(*_box_scan(float(x)), np.array([x, 0.0, 0.0]), 0.1 * k, _motion_x(xs, k))
    mapper, n = loc.mapper, loc.mapper.n_updates
    loc.slam.optimize()  # nothing to correct: the scans stay where the map has them
    loc.localize(*_box_scan(-1.4), np.array([-1.4, 0.0, 0.0]), 0.1 * len(xs),
                 np.array([-1.4 - xs[-1], 0.0, 0.0]))  # fmt: skip
    assert loc.mapper is mapper and mapper.n_updates == n + 1  # not rebuilt, scan inserted
    # a compass 0.3 rad off turns the nodes by some 0.05 rad (see the test above): at 5.6 m
    # more than half a cell, so the map is rebuilt from the optimized poses
    loc.heading_std = 0.01  # [rad]
    loc.slam.config.optimize_every_headings = 5
    for k, x in enumerate(xs):
        loc.add_heading(0.1 * (k + 20), 0.3)
        motion = _motion_x(xs, k) if k else np.array([x + 1.4, 0.0, 0.0])
        loc.localize(*_box_scan(float(x)), np.array([x, 0.0, 0.0]), 0.1 * (k + 20), motion)
    assert loc.slam.n_optimizations >= 3 and loc.mapper is not mapper
    poses = loc.slam.poses()
    held = np.array(loc._map_poses)
    assert np.abs(poses[:, 2]).max() > 0.025 / 5.6  # turned by more than the tolerance
    assert len(held) == len(loc.slam.scans)  # every scan in the map once (10 Hz, 0.1 s)
    # every scan is in the map within the tolerance of its optimized pose
    shift = np.hypot(*(held[:, :2] - poses[:, :2]).T) + 5.6 * np.abs(held[:, 2] - poses[:, 2])
    assert shift.max() <= loc.map_rebuild_tolerance_m + 1e-9


def test_a_map_goes_on_from_its_history_as_if_built_whole() -> None:
    scans = [(np.array([0.1 * k, 0.05 * k, 0.02 * k]), *_box_scan(0.1 * k)) for k in range(12)]
    whole = LogOddsMapper(CFG)
    history = MapHistory(every=4)
    for k, (pose, pts, kinds) in enumerate(scans):
        whole.update_kinds(pose, pts, kinds)
        history.record(k + 1, whole)
    kept, mapper = history.restore(10)  # copies after 4 and 8 scans: the one of 8
    assert kept == 8 and mapper is not None and mapper.n_updates == 8
    for pose, pts, kinds in scans[kept:]:
        mapper.update_kinds(pose, pts, kinds)
    np.testing.assert_array_equal(mapper.log_odds, whole.log_odds)
    np.testing.assert_array_equal(mapper.observed, whole.observed)
    np.testing.assert_array_equal(mapper.moments, whole.moments)
    # the copy handed out is the caller's to change; later copies are gone
    assert history.restore(9)[0] == 8 and history.restore(3) == (0, None)


def test_map_history_keeps_recent_copies_dense_and_old_ones_sparse() -> None:
    mapper = LogOddsMapper(CFG)
    history = MapHistory(every=1, max_bytes=8 * mapper.nbytes)
    for n in range(1, 41):
        history.record(n, mapper)
    kept = [n for n, _ in history._copies]
    assert len(kept) <= 8 and history.nbytes <= history.max_bytes and kept[-1] == 40
    steps = np.diff(kept)
    assert steps[-1] == 1 and steps[0] > 1 and (np.diff(steps) <= 0).all()


def test_a_rebuild_goes_on_from_the_last_copy_before_the_first_moved_scan(monkeypatch) -> None:
    from nav.navigator import SlamLocalizer

    loc = SlamLocalizer(np.array([0.0, 0.0, 0.0]), max_range_m=5.6)
    loc._history = MapHistory(every=5)
    xs = np.concatenate([np.arange(0.0, 1.5, 0.1), np.arange(1.4, -1.5, -0.1)])
    for k, x in enumerate(xs):
        loc.localize(*_box_scan(float(x)), np.array([x, 0.0, 0.0]), 0.1 * k, _motion_x(xs, k))
    held = np.array(loc._map_poses)
    # the last node moves 10 cm: its scans (and only they) move by more than the tolerance
    slam = loc.slam
    slam.graph.poses[slam.node_ids[-1]] = slam.graph.poses[slam.node_ids[-1]] + [0.1, 0.0, 0.0]
    first = slam.node_scan[-1]
    inserted = []
    update = LogOddsMapper.update_kinds

    def counted(self: LogOddsMapper, pose: np.ndarray, *scan: np.ndarray) -> None:
        inserted.append(pose)
        update(self, pose, *scan)

    monkeypatch.setattr(LogOddsMapper, "update_kinds", counted)
    assert loc._rebuild_map()
    kept = first // 5 * 5  # the last copy before it
    assert len(inserted) == len(xs) - kept
    new = np.array(loc._map_poses)
    np.testing.assert_array_equal(new[:kept], held[:kept])  # kept as they went in
    np.testing.assert_allclose(new[first:, 0], held[first:, 0] + 0.1, atol=1e-9)
    # landed: the map of record is built whole from the final poses
    n_scans = len(loc.slam.scans)
    loc.finish()
    assert loc.mapper.n_updates == n_scans
    np.testing.assert_allclose(np.array(loc._map_poses), loc.slam.poses())


def test_a_scan_with_no_wall_return_keeps_the_prior_pose() -> None:
    from nav.navigator import SlamLocalizer

    # out of the room into a hall wider than the laser's range: every beam a no-return. The
    # poor match (no inliers) asks for the recovery search, which has no point to search with
    loc = SlamLocalizer(np.array([0.0, 0.0, 0.0]))
    loc.localize(*_box_scan(0.0), np.zeros(3), 0.0)
    pts, _ = _box_scan(0.1)
    prior = np.array([0.1, 0.0, 0.0])
    match = loc.localize(pts, np.full(len(pts), NO_RETURN, np.int8), prior, 0.1, prior)
    assert match is None and loc.slam.n_failures == 1
    assert np.allclose(loc.slam.local[-1], prior)


@pytest.mark.parametrize("unknown_is_free", [False, True])
def test_matching_target_treats_never_observed_space_as_no_match(unknown_is_free: bool) -> None:
    # a wall at y = 5.05 seen from (1.05, 3.05) between x = 2.05 and 4.05 only
    cfg = MapperConfig(resolution_m=0.1, unknown_is_free=unknown_is_free)
    m = LogOddsMapper(cfg, origin_xy=(0.0, 0.0), size_m=(10.0, 10.0))
    sensor = np.array([1.05, 3.05, 0.0])
    ends = np.stack([np.linspace(2.05, 4.05, 41), np.full(41, 5.05)], axis=1)
    m.update(sensor, ends - sensor[:2])
    dmap = m.distance_map(threshold=0.0)

    def dist(x: float, y: float) -> float:
        c = np.floor((np.array([x, y]) - m.origin) / m.resolution).astype(int)
        return float(dmap.distance[c[1], c[0]])

    assert dist(3.05, 5.05) == 0.0  # on the wall
    assert dist(3.05, 4.55) == pytest.approx(0.5)  # seen free space: distance to the wall
    assert dist(3.05, 5.15) == pytest.approx(0.1)  # behind the wall, next to it
    # 0.4 m beyond the seen end of the wall, where no beam went
    expected = pytest.approx(0.4) if unknown_is_free else cfg.distance_max_m
    assert dist(4.45, 5.05) == expected


@pytest.mark.parametrize("lattice", [(0.0, 0.0), (0.025, 0.025)])
def test_the_global_map_shares_its_cells_with_the_lattice_it_is_given(lattice) -> None:
    from maps.grid import FREE, OCCUPIED
    from nav.navigator import SlamLocalizer

    # start at a cell centre of the floorplan's lattice (origin (0, 0), 0.05 m cells), as
    # quadnav's starts are: the map's corner is the start minus 10 m, half a cell off the
    # lattice, until it is moved onto the lattice given; the room's walls lie on cell edges
    start = np.array([0.125, 0.075, 0.0])
    loc = SlamLocalizer(start, max_range_m=5.6, map_lattice_xy=lattice)
    pts, kinds = _box_scan(0.0)
    pts = pts - start[:2]  # the scan of the room |x|, |y| <= 2 from the start
    for k in range(8):  # enough scans to mark free and occupied cells
        loc.localize(pts, kinds, start, 0.1 * k, None if k == 0 else np.zeros(3))
    loc.finish()  # the whole map rebuilt from the optimized poses
    grid = loc.map()
    corner = (np.array(grid.origin[:2]) - lattice) / 0.05
    np.testing.assert_allclose(corner, np.round(corner), atol=1e-9)
    # each wall's own cells and the free cells in front of it, looked up at cell centres of
    # the lattice: on it, the wall is exactly one cell thick and the cell in front is free
    inside = np.array([[1.975, 0.525], [-1.975, 0.525], [0.525, 1.975], [0.525, -1.975]])
    wall = inside * (2.025 / 1.975)
    if lattice == (0.0, 0.0):
        assert (grid.state_at(inside) == FREE).all()
        assert (grid.state_at(wall) == OCCUPIED).all()
    else:  # half a cell off: the cells straddle each wall surface
        assert not (grid.state_at(inside) == FREE).all()


def _log_odds_at(m: LogOddsMapper, x: float, y: float) -> float:
    """The log-odds of the cell holding (x, y) [m]."""
    c = np.floor((np.array([x, y]) - m.origin) / m.resolution).astype(int)
    return float(m.log_odds[c[1], c[0]])


def test_log_odds_are_clamped_to_the_configured_bounds() -> None:
    """20 identical scans: the endpoint cell would sum to 20 * 0.85 = 17 and a traversed cell
    to 20 * -0.4 = -8; both must stop at the clamp [log_odds_min, log_odds_max] = [-4, 4].
    The point of the clamp: one contradicting observation afterwards moves a saturated cell
    by exactly one update (4 - 0.4 = 3.6), not from 17."""
    m = LogOddsMapper(CFG, origin_xy=(0.0, 0.0), size_m=(10.0, 10.0))
    ang = np.radians([-2.0, 0.0, 2.0])
    r = 3.0 / np.cos(ang)
    pts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)  # a wall at x = 4.05
    pose = np.array([1.05, 5.05, 0.0])
    for _ in range(20):
        m.update(pose, pts)
    assert _log_odds_at(m, 4.05, 5.05) == pytest.approx(CFG.log_odds_max)
    assert _log_odds_at(m, 2.05, 5.05) == pytest.approx(CFG.log_odds_min)
    assert m.log_odds.max() <= CFG.log_odds_max and m.log_odds.min() >= CFG.log_odds_min
    # the wall cell is now seen through (a beam to x = 5.05 passes it): one miss off the clamp
    far = 4.0 / np.cos(ang)
    m.update(pose, np.stack([far * np.cos(ang), far * np.sin(ang)], axis=1))
    assert _log_odds_at(m, 4.05, 5.05) == pytest.approx(CFG.log_odds_max + CFG.log_odds_miss)
