"""Frontier-based exploration: where to fly next to see the unknown.

A *frontier* cell is a free cell of the map with an unknown 4-neighbour (Yamauchi 1997).
Frontier cells are grouped with OpenCV's connected components (8-connectivity); groups shorter
than ``min_frontier_m`` are dropped and longer ones split into ``max_frontier_m`` tiles.
One decision:

1. configuration space of the map (:class:`nav.planning.ConfigurationSpace`: inflated
   obstacles, unknown blocked), cropped to the known part of the map;
2. cost-to-go from the vehicle to every cell, one 8-connected Dijkstra per decision;
3. for each frontier a goal: the reachable configuration-space cell nearest to the frontier's
   centroid (among the frontier's own cells first, else within ``goal_search_m``); frontiers
   with no reachable goal are skipped (unreachable *now*; a frontier can become reachable as
   the map grows), goals the mission failed to reach are blacklisted for good (a frontier
   whose nearest cell is blacklisted, with all its viewpoints). When the nearest cell does
   not see ``min_gain_m2`` of unknown area, the utility strategy weighs ``n_viewpoints``
   other reachable cells around the centroid (the nearest one in each of as many sectors,
   within ``viewpoint_radius_m``) and takes the best gain against cost among those that do:
   the nearest cell to an unknown pocket behind a gap narrower than the configuration space
   lets through often looks past it, and the pocket stayed unseen;
4. choose: ``strategy="nearest"`` takes the lowest path cost (Yamauchi's rule, as ROS
   explore_lite's baseline); ``strategy="utility"`` maximises
   ``gain * exp(-cost_weight * cost)`` (González-Baños & Latombe's gain/cost trade-off),
   where ``gain`` is the unknown area visible from the goal within ``sensor_range_m``,
   estimated by casting ``n_gain_rays`` rays through the map (unknown cells transparent,
   occupied cells opaque) and integrating the polar area element ``r dr dtheta`` over the
   unknown samples.

Exploration is done when :meth:`FrontierExplorer.next_goal` returns None: no reachable,
non-blacklisted frontier remains whose goal sees at least ``min_gain_m2`` of unknown area (both
strategies; without it the vehicle chased the specks a noisy map leaves along walls until the
battery ran low: docs/planning.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from maps.grid import OccupancyGrid
from nav.planning import ConfigurationSpace, UnreachableGoalError

STRATEGIES = ("utility", "nearest")


@dataclass(frozen=True)
class Frontier:
    """One group of frontier cells and the goal chosen for it."""

    size_cells: int  # number of frontier cells [cells]
    centroid_xy: np.ndarray  # (2,) centroid of the frontier cells in W [m]
    goal_xy: np.ndarray | None = None  # (2,) reachable free-space goal in W [m]; None: none
    cost_m: float = math.inf  # [m] path cost from the vehicle to goal_xy (8-connected grid)
    gain_m2: float = 0.0  # [m^2] unknown area visible from goal_xy within sensor range
    utility: float = 0.0  # [-] strategy score (higher is better)
    margin_m: float = math.nan  # [m] safety margin the goal was found reachable with

    @property
    def reachable(self) -> bool:
        """True when a goal was found and it can be reached."""
        return self.goal_xy is not None and math.isfinite(self.cost_m)


def crop_grid(grid: OccupancyGrid, mask: np.ndarray, pad: int) -> tuple[OccupancyGrid, int, int]:
    """The sub-grid covering the bounding box of ``mask`` (H, W) bool, padded by ``pad``
    cells; returns (sub-grid, column offset, row offset). The whole grid when mask is empty."""
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return grid, 0, 0
    x0 = max(int(xs.min()) - pad, 0)
    y0 = max(int(ys.min()) - pad, 0)
    return grid.window(x0, y0, int(xs.max()) + pad + 1, int(ys.max()) + pad + 1), x0, y0


def frontier_mask(grid: OccupancyGrid) -> np.ndarray:
    """(H, W) bool: free cells with at least one unknown 4-neighbour (cells outside the grid
    do not count as unknown; 4- rather than 8-neighbours, so that a free cell touching the
    unobservable inside of a wall only at a corner is not a frontier)."""
    unknown = grid.unknown_mask().astype(np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    near_unknown = cv2.dilate(unknown, cross, borderValue=0) > 0
    return grid.free_mask() & near_unknown


def visible_unknown_area(
    grid: OccupancyGrid,
    goals_xy: np.ndarray,
    sensor_range_m: float,
    n_rays: int = 72,
) -> np.ndarray:
    """Unknown area a 360-degree range sensor would see from each goal [m^2].

    Rays are marched at one-cell steps; a ray stops at the first occupied cell or the grid
    edge. Each unknown sample at range ``r`` stands for the polar area element
    ``r * dr * dtheta``, so a goal surrounded by unknown space scores ``pi * range^2``.

    Parameters
    ----------
    grid
        The map.
    goals_xy
        (k, 2) sensor positions in W [m].
    sensor_range_m
        Maximum range [m].
    n_rays
        Number of rays over 360 degrees.

    Returns
    -------
    (k,) visible unknown area [m^2].
    """
    goals_xy = np.asarray(goals_xy, dtype=float).reshape(-1, 2)
    if goals_xy.shape[0] == 0:
        return np.zeros(0)
    dr = grid.resolution  # [m]
    r = np.arange(0.5 * dr, sensor_range_m, dr)  # (s,) sample ranges [m]
    th = np.arange(n_rays) * (2.0 * math.pi / n_rays)
    dirs = np.stack([np.cos(th), np.sin(th)], axis=1)  # (n, 2)
    pts = goals_xy[:, None, None, :] + r[None, None, :, None] * dirs[None, :, None, :]
    cells = np.floor(grid.world_to_grid(pts)).astype(np.int64)  # (k, n, s, 2)
    inside = grid.in_bounds(cells)
    states = grid.states()
    cx = np.clip(cells[..., 0], 0, grid.width - 1)
    cy = np.clip(cells[..., 1], 0, grid.height - 1)
    st = states[cy, cx]
    blocked = (st == 100) | ~inside
    alive = np.cumsum(blocked, axis=2) == 0  # before the first obstacle on the ray
    unknown = alive & (st == -1)
    dtheta = 2.0 * math.pi / n_rays
    return (unknown * (r * dr * dtheta)[None, None, :]).sum(axis=(1, 2))


def _window_cells(mask: np.ndarray, cx: int, cy: int, r: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) of the set cells of ``mask`` (H, W) in the square of half-width ``r``
    cells around column ``cx``, row ``cy``."""
    x0, y0 = max(cx - r, 0), max(cy - r, 0)
    yy, xx = np.nonzero(mask[y0 : cy + r + 1, x0 : cx + r + 1])
    return yy + y0, xx + x0


@dataclass
class FrontierExplorer:
    """Chooses exploration goals from the map.

    Parameters
    ----------
    robot_radius_m
        Vehicle radius [m] (configuration-space inflation, with ``margin_m``).
    margin_m
        Safety margin [m].
    strategy
        ``"utility"`` (information gain against path cost) or ``"nearest"`` (Yamauchi).
    sensor_range_m
        Range used for the information-gain estimate [m].
    min_frontier_m
        Frontiers with fewer than ``min_frontier_m / resolution`` cells are dropped [m].
    max_frontier_m
        Longer frontiers are split into square tiles of this size [m].
    goal_search_m
        Radius around a frontier's centroid searched for a reachable goal [m].
    cost_weight_per_m
        Decay of the utility with path cost [1/m]: utility = gain * exp(-w * cost).
    blacklist_radius_m
        Frontiers whose goal lies within this distance of a blacklisted goal are ignored [m].
    n_gain_rays
        Rays per goal in the gain estimate.
    reached_m
        When the best frontier's goal is within this path cost of the vehicle, the vehicle
        has been there without clearing it; the goal is blacklisted [m].
    turn_cost_m
        Utility only: path cost added for turning back, ``turn_cost_m * (1 - cos(angle)) / 2``
        with ``angle`` between the direction of travel and the straight line to the goal
        (a turn costs time and leaves the frontiers ahead for later) [m].
    keep_bonus
        Utility only: the current goal's utility is multiplied by this when it is compared
        with the others again (hysteresis: switch only to a clearly better goal) [-].
    stale_gain_fraction
        Utility only: a goal whose visible unknown area has dropped below this fraction of
        its value when chosen is stale (seen on the way): choose again [-].
    min_gain_m2
        Both strategies: a frontier whose goal sees less unknown area than this is not worth
        a trip (the unknown specks a noisy map leaves along walls and behind furniture); when
        only such frontiers remain, exploration is complete [m^2].
    n_viewpoints
        Utility only: reachable cells around a frontier's centroid, one per angular sector,
        weighed as its goal when the nearest cell sees too little (0: the nearest cell
        only) [-].
    viewpoint_radius_m
        Utility only: the viewpoints lie within this distance of the centroid [m].
    narrow_margin_m
        Both strategies: when no frontier is worth a trip with ``margin_m``, the frontiers
        are evaluated again with this thinner margin: the pockets behind passages narrower
        than the vehicle plus twice ``margin_m`` (the slot between a desk and a wall) are
        explored last, with the goal's ``margin_m`` telling the planner (None: no second
        pass) [m].
    narrow_min_gain_m2
        Both strategies: a second-pass goal must see at least this much unknown area (the
        strip behind a desk): a flight along obstacles with the thinner margin is worth it
        for a pocket, not for the specks ``min_gain_m2`` lets through. At 4 m^2 the office's
        3 m^2 strip behind the south desk was left unseen in 4 of 20 explores that 2.5 m^2
        takes past 95 % coverage (docs/planning.md, "Session 31") [m^2].
    """

    robot_radius_m: float = 0.25  # [m]
    margin_m: float = 0.1  # [m]
    strategy: str = "utility"
    sensor_range_m: float = 4.0  # [m]
    min_frontier_m: float = 0.3  # [m]
    max_frontier_m: float = 2.0  # [m]
    goal_search_m: float = 1.0  # [m]
    cost_weight_per_m: float = 0.15  # [1/m]
    blacklist_radius_m: float = 0.5  # [m]
    n_gain_rays: int = 72  # [-]
    reached_m: float = 0.3  # [m] a frontier whose goal is this close persists: blacklisted
    turn_cost_m: float = 4.0  # [m] utility: path-cost equivalent of turning back
    keep_bonus: float = 1.3  # [-] utility: factor on the current goal's utility
    stale_gain_fraction: float = 0.3  # [-] utility: remaining gain below this: stale goal
    min_gain_m2: float = 0.5  # [m^2] frontiers seeing less unknown area are explored
    n_viewpoints: int = 8  # [-]
    viewpoint_radius_m: float = 1.5  # [m]
    narrow_margin_m: float | None = None  # [m] second pass's margin (None: no second pass)
    narrow_min_gain_m2: float = 2.5  # [m^2] a second-pass goal sees at least this much
    blacklisted: list[np.ndarray] = field(default_factory=list)  # (2,) goals in W [m]

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {self.strategy!r}")

    # ------------------------------------------------------------------ frontiers
    def frontiers(
        self,
        grid: OccupancyGrid,
        position_xy: np.ndarray | None = None,
        heading_xy: np.ndarray | None = None,
        current: Frontier | None = None,
        margin_m: float | None = None,
    ) -> list[Frontier]:
        """Frontiers of ``grid``; with ``position_xy`` (2,) [m] each one gets a goal, its path
        cost, gain and utility (unreachable ones keep ``goal_xy=None`` or ``cost_m=inf``) in
        the configuration space of ``margin_m`` [m] (None: the explorer's ``margin_m``).
        ``heading_xy`` (2,) is the direction of travel (None: at rest) and ``current`` the
        goal being flown to; both only change the utility strategy's scores."""
        labels, keep, base = self._tiles(grid)
        if position_xy is None or not base:
            return base
        pos = np.asarray(position_xy, dtype=float)
        margin = self.margin_m if margin_m is None else margin_m
        return self._evaluate(grid, labels, keep, base, pos, margin, heading_xy, current)

    def _tiles(self, grid: OccupancyGrid) -> tuple[np.ndarray, list[int], list[Frontier]]:
        """The frontiers of ``grid`` before any goal (they do not depend on the margin):
        (H, W) int32 tile labels (0: none), the labels ``keep`` of the tiles large enough,
        and their Frontier (size and centroid) in the same order."""
        fmask = frontier_mask(grid)
        min_cells = max(int(math.ceil(self.min_frontier_m / grid.resolution)), 1)
        n, cc, stats, _ = cv2.connectedComponentsWithStats(
            fmask.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S
        )
        labels = np.asarray(cc, dtype=np.int32)
        small = np.zeros(n, dtype=bool)
        small[1:] = stats[1:, cv2.CC_STAT_AREA] < min_cells
        # split long frontiers into square tiles of max_frontier_m: the centroid of a long or
        # ring-shaped frontier can lie far from any of its cells
        ys, xs = np.nonzero((labels > 0) & ~small[labels])
        if ys.size == 0:
            return labels, [], []
        tile = max(int(round(self.max_frontier_m / grid.resolution)), 1)
        ntx = grid.width // tile + 1
        nty = grid.height // tile + 1
        key = (labels[ys, xs].astype(np.int64) * nty + ys // tile) * ntx + xs // tile
        _, inv = np.unique(key, return_inverse=True)
        sizes = np.bincount(inv)
        cx = np.bincount(inv, weights=xs) / sizes + 0.5
        cy = np.bincount(inv, weights=ys) / sizes + 0.5
        chunk = np.zeros(labels.shape, dtype=np.int32)
        chunk[ys, xs] = inv + 1
        keep = [k + 1 for k in range(sizes.size) if sizes[k] >= min_cells]
        base = [
            Frontier(int(sizes[k - 1]), grid.grid_to_world(np.array([cx[k - 1], cy[k - 1]])))
            for k in keep
        ]
        return chunk, keep, base

    def _evaluate(
        self,
        grid: OccupancyGrid,
        labels: np.ndarray,
        keep: list[int],
        base: list[Frontier],
        position_xy: np.ndarray,
        margin_m: float,
        heading_xy: np.ndarray | None = None,
        current: Frontier | None = None,
    ) -> list[Frontier]:
        res = grid.resolution
        pad = int(math.ceil((self.robot_radius_m + margin_m) / res)) + 2
        sub, x0, y0 = crop_grid(grid, ~grid.unknown_mask(), pad)
        cs = ConfigurationSpace(sub, self.robot_radius_m, margin_m)
        cost = self._cost_to_go(cs, position_xy)
        reach = np.isfinite(cost)
        labels = labels[y0 : y0 + sub.height, x0 : x0 + sub.width]
        # the reachable cells of each frontier, in row-major order, grouped by label
        fy, fx = np.nonzero((labels > 0) & reach)
        order = np.argsort(labels[fy, fx], kind="stable")
        fy, fx = fy[order], fx[order]
        lab = labels[fy, fx]
        starts = np.searchsorted(lab, keep, side="left")
        ends = np.searchsorted(lab, keep, side="right")
        views = self.n_viewpoints if self.strategy == "utility" else 0
        options: list[list[tuple[np.ndarray, float]]] = []  # per frontier: (goal, cost [m])
        for a, b, fr in zip(starts, ends, base, strict=True):
            c = sub.world_to_grid(fr.centroid_xy)
            cells = self._goal_cells((fy[a:b], fx[a:b]), reach, c, fr.size_cells, views, res)
            opts = [(sub.cell_to_world(np.array([x, y])), float(cost[y, x]) * res)
                    for x, y in cells]  # fmt: skip
            if opts and self._is_blacklisted(opts[0][0]):
                opts = []  # the frontier's own goal failed: none of its viewpoints either
            options.append([o for o in opts if not self._is_blacklisted(o[0])])
        goals: list[np.ndarray | None] = [o[0][0] if o else None for o in options]
        costs = [o[0][1] if o else math.inf for o in options]
        gains = np.zeros(len(base))
        ok = [i for i, o in enumerate(options) if o]
        if ok:
            pts = np.array([options[i][0][0] for i in ok])
            gains[ok] = visible_unknown_area(grid, pts, self.sensor_range_m, self.n_gain_rays)
        for i in ok:
            if gains[i] < self.min_gain_m2 and len(options[i]) > 1:
                # the nearest cell does not see enough (the pocket behind a narrow gap): the
                # viewpoint of the best gain against cost among those that do
                view, view_cost, gain = self._best_viewpoint(grid, options[i][1:])
                if gain >= self.min_gain_m2:
                    goals[i], costs[i], gains[i] = view, view_cost, gain
        out = []
        for i, fr in enumerate(base):
            gi = goals[i]
            if gi is None or gains[i] < self.min_gain_m2:
                out.append(fr)  # no goal, or nothing worth the trip: not reachable as a goal
                continue
            if self.strategy == "nearest":
                util = -costs[i]
            else:
                eff = costs[i] + self._turn_cost(position_xy, gi, heading_xy)
                util = float(gains[i]) * math.exp(-self.cost_weight_per_m * eff)
                if current is not None and current.goal_xy is not None:
                    if self.same_goal(gi, current.goal_xy):
                        util *= self.keep_bonus
            out.append(
                Frontier(fr.size_cells, fr.centroid_xy, gi, costs[i], gains[i], util, margin_m)
            )
        return out

    def _best_viewpoint(
        self, grid: OccupancyGrid, options: list[tuple[np.ndarray, float]]
    ) -> tuple[np.ndarray, float, float]:
        """The (goal (2,) [m], path cost [m], gain [m^2]) of the ``options`` (goal, cost) that
        sees at least ``min_gain_m2`` with the best ``gain * exp(-cost_weight * cost)`` (the
        first one when none does)."""
        pts = np.array([g for g, _ in options])
        cost = np.array([c for _, c in options])
        gain = visible_unknown_area(grid, pts, self.sensor_range_m, self.n_gain_rays)
        worth = np.where(
            gain >= self.min_gain_m2, gain * np.exp(-self.cost_weight_per_m * cost), -1.0
        )
        j = int(np.argmax(worth))
        return options[j][0], float(cost[j]), float(gain[j])

    def _goal_cells(
        self,
        frontier: tuple[np.ndarray, np.ndarray],
        reach: np.ndarray,
        centroid: np.ndarray,
        size_cells: int,
        n_views: int,
        res: float,
    ) -> list[tuple[int, int]]:
        """Candidate goal cells (column, row) of one frontier: the reachable cell nearest to
        the ``centroid`` (2,) [grid coords] among the frontier's own reachable cells
        ``frontier`` (rows (n,), columns (n,), in row-major order), else within
        ``goal_search_m`` (none when farther than that plus half the frontier's
        ``size_cells``); then, for ``n_views`` > 0, the reachable cell nearest to the centroid
        in each of ``n_views`` angular sectors around it, within ``viewpoint_radius_m``.
        ``reach`` (H, W) bool marks the reachable configuration-space cells; ``res`` is the
        cell size [m]."""
        search = self.goal_search_m / res
        cx, cy = int(centroid[0]), int(centroid[1])
        yy, xx = frontier
        if yy.size == 0:
            yy, xx = _window_cells(reach, cx, cy, int(math.ceil(search)))
        d2 = (xx + 0.5 - centroid[0]) ** 2 + (yy + 0.5 - centroid[1]) ** 2
        if yy.size == 0 or d2.min() > search**2 + (size_cells / 2.0) ** 2:
            return []
        j = int(np.argmin(d2))
        cells = [(int(xx[j]), int(yy[j]))]
        if n_views <= 0:
            return cells
        r = self.viewpoint_radius_m / res
        vy, vx = _window_cells(reach, cx, cy, int(math.ceil(r)))
        dx, dy = vx + 0.5 - centroid[0], vy + 0.5 - centroid[1]
        near = dx * dx + dy * dy <= r * r
        vx, vy, dx, dy = vx[near], vy[near], dx[near], dy[near]
        if vx.size == 0:
            return cells
        sector = np.floor((np.arctan2(dy, dx) + math.pi) / (2.0 * math.pi) * n_views)
        order = np.lexsort((dx * dx + dy * dy, sector))  # by sector, then distance
        first = order[np.r_[True, np.diff(sector[order]) != 0]]
        cells += [(int(vx[m]), int(vy[m])) for m in first if (vx[m], vy[m]) != cells[0]]
        return cells

    def _turn_cost(
        self, position_xy: np.ndarray, goal_xy: np.ndarray, heading_xy: np.ndarray | None
    ) -> float:
        """``turn_cost_m * (1 - cos(angle)) / 2`` [m], angle between ``heading_xy`` and the
        line to the goal; 0 at rest or at the goal."""
        if heading_xy is None:
            return 0.0
        h = np.asarray(heading_xy, dtype=float)
        d = goal_xy - position_xy
        nh, nd = float(np.hypot(*h)), float(np.hypot(*d))
        if nh < 1e-9 or nd < 1e-9:
            return 0.0
        return self.turn_cost_m * 0.5 * (1.0 - float(h @ d) / (nh * nd))

    @staticmethod
    def _cost_to_go(cs: ConfigurationSpace, position_xy: np.ndarray) -> np.ndarray:
        """(H, W) path cost [cells] from the vehicle's cell (or the nearest free cell when the
        vehicle sits inside the safety margin) to every configuration-space cell."""
        g = cs.to_grid(position_xy)
        cell = (int(math.floor(g[0])), int(math.floor(g[1])))
        inside = 0 <= cell[0] < cs.width and 0 <= cell[1] < cs.height
        if not inside or cs.blocked[cell[1], cell[0]]:
            try:
                cell = cs.nearest_free_cell(cell, cs.inflation_m / cs.grid.resolution + 2)
            except UnreachableGoalError:
                return np.full(cs.blocked.shape, np.inf)
        return cs.cost_to_go(cell, connectivity=8)

    # ------------------------------------------------------------------ decisions
    def next_goal(
        self,
        grid: OccupancyGrid,
        position_xy: np.ndarray,
        heading_xy: np.ndarray | None = None,
        current: Frontier | None = None,
        skip: Frontier | None = None,
    ) -> Frontier | None:
        """The frontier to fly to next (its ``goal_xy`` is the target, its ``margin_m`` the
        safety margin to plan with), or None when no reachable, non-blacklisted frontier
        remains with ``margin_m`` nor with ``narrow_margin_m`` (exploration is complete).
        ``heading_xy`` (2,): direction of travel; ``current``: the goal flown to so far;
        ``skip``: a goal not to choose (nor blacklist) this time, with the goals within half a
        tile of it (the goal the vehicle is about to pass, when choosing the one after it)."""
        labels, keep, base = self._tiles(grid)  # once: the passes differ in their goals
        if not base:
            return None
        pos = np.asarray(position_xy, dtype=float)
        passes = [(self.margin_m, self.min_gain_m2)]
        if self.narrow_margin_m is not None and self.narrow_margin_m < self.margin_m:
            passes.append((self.narrow_margin_m, self.narrow_min_gain_m2))
        for margin, min_gain in passes:
            frs = self._evaluate(grid, labels, keep, base, pos, margin, heading_xy, current)
            if skip is not None and skip.goal_xy is not None:
                frs = [f for f in frs if not self.same_goal(f.goal_xy, skip.goal_xy)]
            goal = self._best_goal(frs, min_gain)
            if goal is not None:
                return goal
        return None

    def same_goal(self, a_xy: np.ndarray | None, b_xy: np.ndarray) -> bool:
        """True when goal ``a_xy`` (2,) [m] (None: no goal) lies within half a tile of goal
        ``b_xy`` (2,) [m]: the same goal, for the utility's hysteresis and the goal skipped."""
        return a_xy is not None and float(np.hypot(*(a_xy - b_xy))) <= 0.5 * self.max_frontier_m

    def _best_goal(self, frs: list[Frontier], min_gain_m2: float) -> Frontier | None:
        """The reachable frontier of ``frs`` seeing at least ``min_gain_m2`` [m^2] with the
        best utility whose goal is farther than ``reached_m`` (closer ones are blacklisted),
        or None."""
        candidates = [f for f in frs if f.reachable and f.gain_m2 >= min_gain_m2]
        for f in sorted(candidates, key=lambda f: -f.utility):
            if f.goal_xy is not None and f.cost_m < self.reached_m:
                # the vehicle is at this goal and the frontier is still there: it cannot be
                # explored from here (unobservable unknown cells); never choose it again
                self.blacklist(f.goal_xy)
                continue
            return f
        return None

    def still_frontier(self, grid: OccupancyGrid, frontier: Frontier) -> bool:
        """True while ``grid`` still has at least a minimal frontier within
        ``max_frontier_m`` of ``frontier``'s centroid (False: seen on the way, choose again)."""
        c = grid.world_to_grid(frontier.centroid_xy)
        r = int(math.ceil(self.max_frontier_m / grid.resolution)) + 1
        x0, y0 = max(int(c[0]) - r, 0), max(int(c[1]) - r, 0)
        x1, y1 = min(int(c[0]) + r + 1, grid.width), min(int(c[1]) + r + 1, grid.height)
        if x0 >= x1 or y0 >= y1:
            return False
        window = OccupancyGrid(grid.prob[y0:y1, x0:x1], grid.resolution, (0.0, 0.0, 0.0),
                               grid.occupied_thresh, grid.free_thresh)  # fmt: skip
        min_cells = max(int(math.ceil(self.min_frontier_m / grid.resolution)), 1)
        return int(frontier_mask(window).sum()) >= min_cells

    def goal_is_stale(self, grid: OccupancyGrid, goal: Frontier) -> bool:
        """True when flying on to ``goal`` is no longer worth it: its frontier is gone
        (:meth:`still_frontier`, both strategies) or, for the utility strategy, the unknown
        area visible from it has dropped below ``stale_gain_fraction`` of its gain when it
        was chosen."""
        if not self.still_frontier(grid, goal):
            return True
        if self.strategy != "utility" or goal.goal_xy is None or goal.gain_m2 <= 0.0:
            return False
        pt = np.asarray(goal.goal_xy, dtype=float)[None, :]
        gain = float(visible_unknown_area(grid, pt, self.sensor_range_m, self.n_gain_rays)[0])
        return gain < self.stale_gain_fraction * goal.gain_m2

    def blacklist(self, goal_xy: np.ndarray) -> None:
        """Never choose a goal within ``blacklist_radius_m`` of ``goal_xy`` (2,) [m] again
        (the mission calls this when it failed to reach a goal)."""
        self.blacklisted.append(np.asarray(goal_xy, dtype=float).copy())

    def _is_blacklisted(self, goal_xy: np.ndarray) -> bool:
        return any(
            float(np.hypot(*(goal_xy - b))) <= self.blacklist_radius_m for b in self.blacklisted
        )


def coverage(grid: OccupancyGrid, reference_free_mask: np.ndarray) -> float:
    """Fraction of the reference free cells that ``grid`` has seen free [-].

    Parameters
    ----------
    grid
        The map built so far, in the same frame and shape as the reference.
    reference_free_mask
        (H, W) bool, the reachable free cells of the true map.
    """
    ref = np.asarray(reference_free_mask, dtype=bool)
    if ref.shape != grid.prob.shape:
        raise ValueError(f"reference mask shape {ref.shape} != grid shape {grid.prob.shape}")
    total = int(ref.sum())
    if total == 0:
        return 1.0
    return float((grid.free_mask() & ref).sum()) / total
