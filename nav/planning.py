"""Path planning in the plane: configuration space, OMPL planners, grid-optimal references.

The configuration space is the current map (during missions the SLAM map) with every cell
within ``robot_radius_m + margin_m`` of an occupied cell blocked and every unknown cell blocked
(unknown space is not free). Planning runs in continuous *grid coordinates* (column, row in
cells, see :meth:`maps.grid.OccupancyGrid.world_to_grid`), so the map's origin yaw never enters
the hot loops; paths are converted to world metres on the way out.

Validity is decided at cell resolution: a point is valid when the cell containing it is free in
the configuration space, and a straight motion is valid when *every* cell the segment passes
through is free (an exact grid traversal, not sampling: see
:meth:`ConfigurationSpace.segment_is_free`).
A clearance field gives an O(1) accept test for segments far from obstacles (sphere tracing),
so most OMPL motion checks never reach numpy.

The grid-optimal reference (:func:`grid_shortest_path`) is a 16-connected Dijkstra on the same
configuration space followed by line-of-sight string pulling; it is what the OMPL path length is
measured against (docs/planning.md).

References: Karaman & Frazzoli, "Sampling-based algorithms for optimal motion planning"
(IJRR 2011, RRT*, PRM*); Gammell et al., "Informed RRT*" (IROS 2014) and "Batch Informed
Trees (BIT*)" (ICRA 2015); OMPL (Sucan, Moll, Kavraki 2012).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from maps.errors import MissionError
from maps.grid import OccupancyGrid
from nav.jit import kernel

SQRT2 = math.sqrt(2.0)  # [-]
ALGORITHMS = ("bitstar", "informed_rrtstar", "rrtstar", "rrtconnect")
DEFAULT_ALGORITHM = "bitstar"  # chosen by measurement, docs/planning.md
DEFAULT_EFFORT = 500  # [-] motion checks an anytime planner spends after its first solution
MAX_MOTION_CHECKS = 200_000  # [-] motion checks after which a query without solution gives up
# [-] planner iterations (termination-condition polls) after which OMPL stops, solved or not:
# through a narrow passage a uniform sampler's time to a first solution is heavy-tailed (docs)
MAX_ITERATIONS = 5_000
# [-] BIT* batches (of 100 samples each) after which OMPL stops, solved or not. A start in a
# pocket the samples rarely reach gets a new batch at every iteration: 768 batches in 2000
# iterations, and when a solution came, BIT*'s prune took each of the 77 000 samples out of
# its GNAT nearest-neighbour tree one by one, rebuilding the tree as it went, for hours
# (whole warehouse explore, docs/planning.md, "Session 25"). A whole office explore needs at
# most 21
MAX_BATCHES = 64
_OMPL_SEEDED = False  # OMPL's process-wide seed has been set


class UnreachableGoalError(MissionError):
    """The goal cannot be reached in the configuration space (exit code 3 in the CLI).

    Parameters
    ----------
    reason
        One line saying why (goal in an obstacle, in unknown space, not connected, ...).
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


_CORNER_EPS = 1e-9  # [-] line crossings this close along the segment are one corner crossing


@kernel
def _segment_free(
    free: np.ndarray, clear: np.ndarray, ax: float, ay: float, bx: float, by: float
) -> bool:
    """True when every cell the segment a -> b (grid coordinates [cells]) passes through is
    free; ``free`` (H, W) uint8 (1 = free), ``clear`` (H, W) float32 its clearance [cells].

    A fast accept comes first: a point ``p`` in cell ``c`` is at least ``clear[c] - sqrt(2)``
    cells from any point of a blocked cell (half a diagonal at each end), so the segment is
    free where it stays inside such discs (sphere tracing from both ends, a handful of steps).
    The rest is walked cell by cell (Amanatides & Woo 1987): at each step the segment leaves
    its cell through the nearer of the next vertical (x = k) and horizontal (y = k) grid line.
    Where it passes through a grid corner (crossings within ``_CORNER_EPS`` of each other,
    absorbing the rounding of the accumulated parameters) it steps to the diagonal cell: the
    cells beside the corner share a single point with the segment, as with dense sampling.
    (:func:`nav.jit.kernel`: compiled with numba when installed.)
    """
    h, w = free.shape
    if not (0.0 <= ax < w and 0.0 <= ay < h and 0.0 <= bx < w and 0.0 <= by < h):
        return False
    if free[int(ay), int(ax)] == 0 or free[int(by), int(bx)] == 0:
        return False
    dx = bx - ax
    dy = by - ay
    length = math.sqrt(dx * dx + dy * dy)
    if length == 0.0:
        return True
    ta = 0.0  # sphere tracing from a ...
    for _ in range(8):
        r = clear[int(ay + ta * dy), int(ax + ta * dx)] - SQRT2
        if r <= 0.25:
            break
        ta += r / length
        if ta >= 1.0:
            return True
    tb = 1.0  # ... then from b
    for _ in range(8):
        r = clear[int(ay + tb * dy), int(ax + tb * dx)] - SQRT2
        if r <= 0.25:
            break
        tb -= r / length
        if tb <= ta:
            return True
    x0, y0 = ax + ta * dx, ay + ta * dy
    ix, iy = int(math.floor(x0)), int(math.floor(y0))
    n_cells = abs(int(math.floor(ax + tb * dx)) - ix) + abs(int(math.floor(ay + tb * dy)) - iy)
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    inf = math.inf
    # parameter (along a -> b) of the next vertical / horizontal line crossing, and the step
    tmx = ((ix + (sx > 0)) - ax) / dx if dx != 0.0 else inf
    tmy = ((iy + (sy > 0)) - ay) / dy if dy != 0.0 else inf
    tdx = abs(1.0 / dx) if dx != 0.0 else inf
    tdy = abs(1.0 / dy) if dy != 0.0 else inf
    for _ in range(n_cells + 2):
        if not (0 <= ix < w and 0 <= iy < h) or free[iy, ix] == 0:
            return False
        if min(tmx, tmy) >= tb:  # the segment ends in this cell (b's own cell was checked)
            return True
        if abs(tmx - tmy) <= _CORNER_EPS:  # through a grid corner: straight to the diagonal
            ix += sx
            iy += sy
            tmx += tdx
            tmy += tdy
        elif tmx < tmy:
            ix += sx
            tmx += tdx
        else:
            iy += sy
            tmy += tdy
    return False  # not reached: rounding walked off the segment (conservative)


# ---------------------------------------------------------------------------------------------
# configuration space
# ---------------------------------------------------------------------------------------------
class ConfigurationSpace:
    """The free space of a disc-shaped vehicle on an occupancy grid.

    Parameters
    ----------
    grid
        The map. Occupied cells are inflated by ``robot_radius_m + margin_m``; unknown cells
        are blocked, and inflated like occupied ones when ``inflate_unknown`` (unknown space
        may hide a wall: a goal next to a frontier keeps the full clearance from it).
    robot_radius_m
        Radius of the disc that contains the vehicle [m].
    margin_m
        Extra clearance [m]. Obstacle distances are measured between cell centres, so a
        margin of at least ``resolution * sqrt(2)`` makes the clearance to the true cell
        boundaries at least ``robot_radius_m``.
    unknown_is_free
        Treat unknown cells as free (only for planning on a complete, trusted map).
    inflate_unknown
        Inflate unknown cells too (default). False: unknown cells are blocked but not
        inflated.

    Attributes
    ----------
    blocked
        (H, W) bool, True where the vehicle centre may not be.
    clearance
        (H, W) float32 distance from each cell centre to the nearest blocked cell centre
        [cells]; 0 on blocked cells.
    labels
        (H, W) int32 4-connected component label of each free cell (0 on blocked cells).
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        robot_radius_m: float,
        margin_m: float,
        unknown_is_free: bool = False,
        inflate_unknown: bool = True,
    ) -> None:
        if robot_radius_m < 0 or margin_m < 0:
            raise ValueError("robot_radius_m and margin_m must be >= 0")
        self.grid = grid
        self.robot_radius_m = float(robot_radius_m)  # [m]
        self.margin_m = float(margin_m)  # [m]
        self.inflation_m = self.robot_radius_m + self.margin_m  # [m]
        if unknown_is_free:
            blocked = grid.inflate(self.inflation_m)
        elif inflate_unknown:
            # distance to the nearest occupied-or-unknown cell centre, as grid.distance_field
            obstacles = grid.occupied_mask() | grid.unknown_mask()
            src = np.where(obstacles, 0, 255).astype(np.uint8)
            dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            blocked = obstacles | (dist * grid.resolution <= self.inflation_m)
        else:
            blocked = grid.inflate(self.inflation_m) | grid.unknown_mask()
        self.blocked = blocked
        self.height, self.width = blocked.shape
        free_u8 = np.where(blocked, 0, 1).astype(np.uint8)
        self.clearance = cv2.distanceTransform(free_u8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        _, self.labels = cv2.connectedComponents(free_u8, connectivity=4, ltype=cv2.CV_32S)
        self._free_u8 = free_u8  # (H, W) uint8 1 = free, for the segment kernel
        self._clear32 = np.ascontiguousarray(self.clearance, dtype=np.float32)
        # a flat view for the scalar lookups of the OMPL state checker (~50 ns each)
        self._free_flat = memoryview(free_u8.ravel().tobytes())
        # (x0, y0, x1, y1) [cells] box around the free cells: the only place a path can be
        cols = np.flatnonzero(free_u8.any(axis=0))
        rows = np.flatnonzero(free_u8.any(axis=1))
        self.free_box = (
            (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
            if cols.size
            else (0, 0, self.width, self.height)
        )

    # ------------------------------------------------------------------ points
    @property
    def free(self) -> np.ndarray:
        """(H, W) bool, True where the vehicle centre may be."""
        return ~self.blocked

    def to_grid(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) world points [m] to continuous grid coordinates (column, row) [cells]."""
        return self.grid.world_to_grid(xy)

    def to_world(self, g: np.ndarray) -> np.ndarray:
        """(..., 2) continuous grid coordinates [cells] to world points [m]."""
        return self.grid.grid_to_world(g)

    def cells_free(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """(...,) bool: the cells (ix, iy) are inside the grid and free."""
        ix = np.asarray(ix)
        iy = np.asarray(iy)
        inside = (ix >= 0) & (ix < self.width) & (iy >= 0) & (iy < self.height)
        out = np.zeros(ix.shape, dtype=bool)
        out[inside] = ~self.blocked[iy[inside], ix[inside]]
        return out

    def points_free(self, xy: np.ndarray) -> np.ndarray:
        """(...,) bool: the world points (..., 2) [m] lie in free cells."""
        g = np.floor(self.to_grid(xy)).astype(np.int64)
        return self.cells_free(g[..., 0], g[..., 1])

    def grid_point_free(self, gx: float, gy: float) -> bool:
        """Scalar validity of a grid-coordinate point [cells] (the OMPL state checker)."""
        if not (0.0 <= gx < self.width and 0.0 <= gy < self.height):
            return False
        return self._free_flat[int(gy) * self.width + int(gx)] == 1

    # ------------------------------------------------------------------ segments
    def segment_is_free(self, ax: float, ay: float, bx: float, by: float) -> bool:
        """Exact validity of the straight segment a -> b in grid coordinates [cells]: every
        cell it passes through is free (see :func:`_segment_free`)."""
        return bool(_segment_free(self._free_u8, self._clear32, ax, ay, bx, by))

    def path_is_free(self, path_xy: np.ndarray) -> bool:
        """True when every segment of the (n, 2) world polyline [m] is free."""
        return self.grid_path_is_free(self.to_grid(np.asarray(path_xy, dtype=float)[:, :2]))

    def grid_path_is_free(self, g: np.ndarray) -> bool:
        """True when every segment of the (n, 2) polyline in grid coordinates [cells] is free."""
        if g.shape[0] == 1:
            return self.grid_point_free(float(g[0, 0]), float(g[0, 1]))
        return all(
            self.segment_is_free(float(a[0]), float(a[1]), float(b[0]), float(b[1]))
            for a, b in zip(g[:-1], g[1:], strict=True)
        )

    # ------------------------------------------------------------------ connectivity
    def nearest_free_cell(self, cell: tuple[int, int], max_dist_cells: float) -> tuple[int, int]:
        """The free cell nearest to ``cell`` (ix, iy) within ``max_dist_cells``.

        Raises
        ------
        UnreachableGoalError
            When there is none.
        """
        ix, iy = cell
        r = int(math.ceil(max_dist_cells))
        x0, x1 = max(ix - r, 0), min(ix + r + 1, self.width)
        y0, y1 = max(iy - r, 0), min(iy + r + 1, self.height)
        if x0 >= x1 or y0 >= y1:
            raise UnreachableGoalError("point outside the map")
        sub = ~self.blocked[y0:y1, x0:x1]
        yy, xx = np.nonzero(sub)
        if yy.size == 0:
            raise UnreachableGoalError(f"no free cell within {max_dist_cells:.1f} cells")
        d2 = (xx + x0 - ix) ** 2 + (yy + y0 - iy) ** 2
        k = int(np.argmin(d2))
        if d2[k] > max_dist_cells**2:
            raise UnreachableGoalError(f"no free cell within {max_dist_cells:.1f} cells")
        return int(xx[k] + x0), int(yy[k] + y0)

    def graph(self, connectivity: int = 8) -> csr_matrix:
        """Sparse graph of free cells (node = iy * W + ix), edge weights in cells.

        ``connectivity`` 8 gives the king moves (a diagonal only when both orthogonal
        neighbours are free: no corner cutting); 16 adds the knight moves (1, 2), each allowed
        only when the four cells its centre-to-centre segment passes through are free. The
        16-connected grid distance overestimates the Euclidean one by at most 2.7 %.
        """
        if connectivity not in (4, 8, 16):
            raise ValueError("connectivity must be 4, 8 or 16")
        free = ~self.blocked
        h, w = free.shape
        moves: list[tuple[int, int, list[tuple[int, int]]]] = [(1, 0, []), (0, 1, [])]
        if connectivity >= 8:
            moves += [(1, 1, [(1, 0), (0, 1)]), (1, -1, [(1, 0), (0, -1)])]
        if connectivity == 16:
            moves += [
                (2, 1, [(1, 0), (1, 1)]),
                (1, 2, [(0, 1), (1, 1)]),
                (2, -1, [(1, 0), (1, -1)]),
                (1, -2, [(0, -1), (1, -1)]),
            ]
        moves = moves + [(-dx, -dy, [(-vx, -vy) for vx, vy in via]) for dx, dy, via in moves]
        pad = 2
        fp = np.zeros((h + 2 * pad, w + 2 * pad), dtype=bool)
        fp[pad:-pad, pad:-pad] = free

        def shifted(dx: int, dy: int) -> np.ndarray:
            return fp[pad + dy : pad + dy + h, pad + dx : pad + dx + w]

        # CSR built directly (row-major order, no COO sort): column k of ``ok`` is move k
        ok3 = np.empty((h, w, len(moves)), dtype=bool)
        for k, (dx, dy, via) in enumerate(moves):
            m = free & shifted(dx, dy)
            for vx, vy in via:
                m &= shifted(vx, vy)
            ok3[:, :, k] = m
        ok = ok3.reshape(h * w, len(moves))
        offsets = np.array([dy * w + dx for dx, dy, _ in moves], dtype=np.int64)
        costs = np.array([math.hypot(dx, dy) for dx, dy, _ in moves])
        rows, ks = np.divmod(np.flatnonzero(ok), len(moves))  # np.nonzero(ok), faster
        indices = (rows + offsets[ks]).astype(np.int32)
        indptr = np.zeros(h * w + 1, dtype=np.int64)
        np.cumsum(ok.sum(axis=1), out=indptr[1:])
        return csr_matrix((costs[ks], indices, indptr), shape=(h * w, h * w))

    def cost_to_go(self, cell: tuple[int, int], connectivity: int = 8) -> np.ndarray:
        """(H, W) shortest grid distance from ``cell`` (ix, iy) to every cell [cells]; inf
        where unreachable (Dijkstra on :meth:`graph`, scipy's C implementation)."""
        ix, iy = cell
        dist = dijkstra(self.graph(connectivity), indices=iy * self.width + ix)
        return dist.reshape(self.height, self.width)


# ---------------------------------------------------------------------------------------------
# grid-optimal reference
# ---------------------------------------------------------------------------------------------
def string_pull(cspace: ConfigurationSpace, g: np.ndarray) -> np.ndarray:
    """Shorten a valid grid-coordinate polyline (n, 2) [cells] by line-of-sight shortcuts.

    Greedy: from each kept vertex jump to the farthest later vertex still visible (binary
    search on the visibility of prefix points, then a linear scan back); the result is valid
    and no longer than the input.
    """
    out = [g[0]]
    i = 0
    n = g.shape[0]
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not cspace.segment_is_free(g[i, 0], g[i, 1], g[j, 0], g[j, 1]):
            # jump back quickly, then refine
            step = max((j - i) // 2, 1)
            k = j - step
            while k > i + 1 and not cspace.segment_is_free(g[i, 0], g[i, 1], g[k, 0], g[k, 1]):
                step = max(step // 2, 1)  # halve first: k -= step would overshoot to i
                k -= step
            if k <= i + 1:
                j = i + 1
                break
            # k is visible; try to move forward toward j
            lo, hi = k, j
            while hi - lo > 1:
                m = (lo + hi) // 2
                if cspace.segment_is_free(g[i, 0], g[i, 1], g[m, 0], g[m, 1]):
                    lo = m
                else:
                    hi = m
            j = lo
            break
        out.append(g[j])
        i = j
    return np.asarray(out)


def window_cspace(
    grid: OccupancyGrid, xy: np.ndarray, robot_radius_m: float, margin_m: float
) -> tuple[ConfigurationSpace, np.ndarray]:
    """The configuration space of the part of ``grid`` around the world points ``xy`` (n, 2)
    [m], and the points in its grid coordinates (n, 2) [cells]. The window is their bounding
    box padded by the inflation (plus 2 cells), so its free cells within that box are exactly
    the whole map's, at the cost of the window; the coordinates are the whole map's minus the
    window's integer offset, so segment checks give the whole map's answers to the bit. For
    checking one path against a new map (a whole-map space costs two distance transforms of
    the map)."""
    g = grid.world_to_grid(np.asarray(xy, dtype=float)[:, :2])
    pad = int(math.ceil((robot_radius_m + margin_m) / grid.resolution)) + 2
    last = np.array([grid.width - 1, grid.height - 1])
    lo = np.clip(np.floor(g.min(axis=0)).astype(int) - pad, 0, last)  # never empty: points
    hi = np.maximum(np.floor(g.max(axis=0)).astype(int) + pad + 1, lo + 1)  # off the map
    window = grid.window(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
    return ConfigurationSpace(window, robot_radius_m, margin_m), g - lo


class WallClearance:
    """The distance to the walls of a map near some points: the distance field of the map's
    region around the points' box, padded by ``pad_m`` (so it is the whole map's within
    ``pad_m`` of them).

    Parameters
    ----------
    grid
        The map; its occupied cells are the walls (unknown and free cells are not, nor is
        anything off the map: one built in flight does not reach everywhere yet).
    xy
        (n, 2) the points [m] in W.
    pad_m
        How far around the points' box the field is exact [m].
    """

    def __init__(self, grid: OccupancyGrid, xy: np.ndarray, pad_m: float) -> None:
        g = grid.world_to_grid(np.asarray(xy, dtype=float).reshape(-1, 2))
        pad = int(math.ceil(pad_m / grid.resolution)) + 2
        lo = np.floor(g.min(axis=0)).astype(int) - pad
        hi = np.floor(g.max(axis=0)).astype(int) + pad + 1
        self.window = grid.region(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
        self.field = self.window.distance_field()  # (h, w) [m], inf without a wall

    def at(self, xy: np.ndarray) -> np.ndarray:
        """(n,) the distance [m] from each point (n, 2) [m] to the nearest wall cell centre
        (that of its cell; inf off the region)."""
        cells = np.floor(self.window.world_to_grid(np.asarray(xy, dtype=float))).astype(int)
        inside = np.all((cells >= 0) & (cells < (self.window.width, self.window.height)), axis=1)
        out = np.full(len(cells), np.inf)
        out[inside] = self.field[cells[inside, 1], cells[inside, 0]]
        return out


def path_length(path: np.ndarray) -> float:
    """Length of an (n, d) polyline, in the unit of its coordinates."""
    path = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


@dataclass(frozen=True)
class GridPath:
    """Grid-optimal reference paths between two points (world metres)."""

    path_xy: np.ndarray  # (n, 2) any-angle path (16-connected Dijkstra + string pulling) in W [m]
    length_m: float  # [m] length of path_xy (any-angle reference)
    length_8_m: float  # [m] 8-connected Dijkstra length between the same cells
    length_16_m: float  # [m] 16-connected Dijkstra length


def grid_shortest_path(
    cspace: ConfigurationSpace, start_xy: np.ndarray, goal_xy: np.ndarray
) -> GridPath:
    """Shortest paths on the configuration-space grid from start to goal (world points [m]).

    Both points must lie in free cells of one component. The returned any-angle path runs
    start point -> cell centres of the 16-connected Dijkstra path -> goal point, then is
    string-pulled; its length is the reference for OMPL path lengths.

    Raises
    ------
    UnreachableGoalError
        When the goal is not reachable from the start.
    """
    gs = cspace.to_grid(np.asarray(start_xy, dtype=float)[:2])
    gg = cspace.to_grid(np.asarray(goal_xy, dtype=float)[:2])
    cs = (int(gs[0]), int(gs[1]))
    cg = (int(gg[0]), int(gg[1]))
    w = cspace.width
    lengths = {}
    pred16 = None
    for conn in (8, 16):
        dist, pred = dijkstra(
            cspace.graph(conn),
            indices=cs[1] * w + cs[0],
            return_predecessors=True,
        )
        d = dist[cg[1] * w + cg[0]]
        if not np.isfinite(d):
            raise UnreachableGoalError("goal not connected to the start")
        lengths[conn] = float(d) * cspace.grid.resolution
        if conn == 16:
            pred16 = pred
    assert pred16 is not None
    nodes = [cg[1] * w + cg[0]]
    while nodes[-1] != cs[1] * w + cs[0]:
        nodes.append(int(pred16[nodes[-1]]))
    nodes.reverse()
    nodes_a = np.asarray(nodes)
    centres = np.stack([nodes_a % w + 0.5, nodes_a // w + 0.5], axis=1)
    g = np.vstack([gs, centres, gg])
    g = string_pull(cspace, g)
    xy = cspace.to_world(g)
    return GridPath(
        xy,
        path_length(g) * cspace.grid.resolution,
        lengths[8],
        lengths[16],
    )


# ---------------------------------------------------------------------------------------------
# OMPL planner
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlanResult:
    """One planning query's outcome."""

    path_xy: np.ndarray  # (n, 2) waypoints in W [m], first = start, last = goal
    length_m: float  # [m]
    plan_ms: float  # [ms] wall time of the whole query (checks, OMPL solve, simplification)
    algorithm: str  # the OMPL planner used
    exact: bool  # OMPL found an exact solution (False: fell back to the grid path)


class Planner:
    """OMPL path planner on the configuration space of an occupancy grid.

    Parameters
    ----------
    grid
        The map (the SLAM map during missions).
    robot_radius_m
        Vehicle radius [m].
    margin_m
        Safety margin added to the radius [m].
    algorithm
        One of ``ALGORITHMS``; default chosen by measurement (docs/planning.md).
    simplify
        Run OMPL's PathSimplifier (shortcutting + smoothing) on the solution; the result is
        re-checked and the unsimplified path kept if the simplified one is invalid.
    allow_blocked_start_m
        When the start lies in a blocked cell (inside the safety margin, e.g. after drift, or
        in unknown space), plan from the nearest free cell within this distance [m] instead
        and prepend the start; 0 disables it.
    unknown_is_free
        See :class:`ConfigurationSpace`.
    seed
        Seed of OMPL's random number generator (process-wide in OMPL); None leaves it.
    max_iterations
        OMPL iterations after which a query stops (:func:`ompl_solve`); without an exact
        solution by then the grid path is returned.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        robot_radius_m: float,
        margin_m: float,
        algorithm: str = DEFAULT_ALGORITHM,
        simplify: bool = True,
        allow_blocked_start_m: float = 0.5,
        unknown_is_free: bool = False,
        seed: int | None = None,
        max_iterations: int = MAX_ITERATIONS,
    ) -> None:
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        self.cspace = ConfigurationSpace(grid, robot_radius_m, margin_m, unknown_is_free)
        self.algorithm = algorithm
        self.simplify = simplify
        self.allow_blocked_start_m = float(allow_blocked_start_m)  # [m]
        self.seed = seed
        self.max_iterations = int(max_iterations)
        self.last_result: PlanResult | None = None

    @property
    def grid(self) -> OccupancyGrid:
        """The map planned on."""
        return self.cspace.grid

    # ------------------------------------------------------------------ queries
    def check_reachable(
        self, start_xy: np.ndarray, goal_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Fast reachability test (cell states and connected components, no search).

        Returns
        -------
        (start grid point, goal grid point, escape world point or None) — the escape point is
        the free cell centre the plan starts from when the start itself is blocked.

        Raises
        ------
        UnreachableGoalError
            Goal outside the map, blocked (obstacle, safety margin, unknown), or in another
            connected component than the start.
        """
        cs = self.cspace
        res = cs.grid.resolution
        gs = cs.to_grid(np.asarray(start_xy, dtype=float)[:2])
        gg = cs.to_grid(np.asarray(goal_xy, dtype=float)[:2])
        goal_txt = f"goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f})"
        if not (0 <= gg[0] < cs.width and 0 <= gg[1] < cs.height):
            raise UnreachableGoalError(f"{goal_txt} is outside the map")
        gcell = (int(gg[0]), int(gg[1]))
        if cs.blocked[gcell[1], gcell[0]]:
            state = cs.grid.states()[gcell[1], gcell[0]]
            what = {100: "an obstacle", -1: "unknown space"}.get(
                int(state), f"the {cs.inflation_m:.2f} m safety zone of an obstacle"
            )
            raise UnreachableGoalError(f"{goal_txt} lies in {what}")
        if not (0 <= gs[0] < cs.width and 0 <= gs[1] < cs.height):
            raise UnreachableGoalError("start is outside the map")
        scell = (int(gs[0]), int(gs[1]))
        escape = None
        if cs.blocked[scell[1], scell[0]]:
            if self.allow_blocked_start_m <= 0:
                raise UnreachableGoalError("start lies in blocked space")
            ex, ey = cs.nearest_free_cell(scell, self.allow_blocked_start_m / res)
            scell = (ex, ey)
            escape = cs.to_world(np.array([ex + 0.5, ey + 0.5]))
            gs = np.array([ex + 0.5, ey + 0.5])
        if cs.labels[scell[1], scell[0]] != cs.labels[gcell[1], gcell[0]]:
            raise UnreachableGoalError(f"{goal_txt} is not connected to the start")
        return gs, gg, escape

    def plan(
        self, start_xy: np.ndarray, goal_xy: np.ndarray, effort: int = DEFAULT_EFFORT
    ) -> np.ndarray:
        """Plan a collision-free path; see :meth:`plan_detailed`.

        Returns
        -------
        (n, 2) waypoints in W [m], first = start, last = goal.
        """
        return self.plan_detailed(start_xy, goal_xy, effort).path_xy

    def plan_detailed(
        self, start_xy: np.ndarray, goal_xy: np.ndarray, effort: int = DEFAULT_EFFORT
    ) -> PlanResult:
        """Plan from ``start_xy`` to ``goal_xy`` (world points (2,) [m]).

        Steps: reachability check (raises fast for unreachable goals); if the straight line is
        free, return it; otherwise OMPL solve (an anytime planner improves its first solution
        for ``effort`` more motion checks, see :func:`ompl_solve`), simplify, re-check. If
        OMPL finds no exact solution (the goal is connected, so this only happens when it runs
        out of checks or iterations, typically behind a passage barely wider than the inflated
        vehicle), the grid any-angle path is returned instead, flagged ``exact=False``.

        Raises
        ------
        UnreachableGoalError
            See :meth:`check_reachable`.
        """
        t0 = time.perf_counter()
        cs = self.cspace
        start_xy = np.asarray(start_xy, dtype=float)[:2]
        goal_xy = np.asarray(goal_xy, dtype=float)[:2]
        gs, gg, escape = self.check_reachable(start_xy, goal_xy)
        if cs.segment_is_free(gs[0], gs[1], gg[0], gg[1]):
            g = np.vstack([gs, gg])
            exact = True
        else:
            solved = self._solve(gs, gg, effort)
            exact = solved is not None
            if solved is None:
                ref = grid_shortest_path(cs, cs.to_world(gs), goal_xy)
                solved = cs.to_grid(ref.path_xy)
            g = solved
        xy = cs.to_world(g)
        xy[-1] = goal_xy
        if escape is not None:
            xy = np.vstack([start_xy, xy])
        else:
            xy[0] = start_xy
        result = PlanResult(
            xy, path_length(xy), 1e3 * (time.perf_counter() - t0), self.algorithm, exact
        )
        self.last_result = result
        return result

    def path_is_blocked(self, path_xy: np.ndarray, grid: OccupancyGrid | None = None) -> bool:
        """True when the (n, 2|3) world path [m] crosses blocked space of ``grid`` (default:
        this planner's map) inflated like this planner's; for replanning after a map update.
        """
        cs = self.cspace
        xy = np.asarray(path_xy, dtype=float)[:, :2]
        if grid is None or grid is cs.grid:
            return not cs.path_is_free(xy)
        window, g = window_cspace(grid, xy, cs.robot_radius_m, cs.margin_m)
        return not window.grid_path_is_free(g)

    # ------------------------------------------------------------------ OMPL
    def _solve(self, gs: np.ndarray, gg: np.ndarray, effort: int) -> np.ndarray | None:
        """OMPL query in grid coordinates; (n, 2) [cells] or None without an exact solution."""
        return ompl_solve(self.cspace, gs, gg, self.algorithm, effort, self.simplify, self.seed,
                          max_iterations=self.max_iterations)  # fmt: skip


@dataclass
class _Budget:
    """The termination condition of one OMPL query (:func:`ompl_solve`), counted in effort,
    not wall time: the same query gives the same path on any machine under any load."""

    effort: int  # motion checks after the first exact solution
    max_checks: int  # motion checks without a solution
    max_iterations: int  # polls (planner iterations)
    max_batches: int  # batches of samples begun (BIT*)
    checks: int = 0  # motion checks so far (the motion validator counts them)
    polls: int = 0
    first_solution_at: int = -1  # checks at the first exact solution (-1: none yet)

    def spent(
        self, best_cost: Callable[[], float] | None, batches: Callable[[], int] | None
    ) -> bool:
        """True when the query is to stop (polled by OMPL once per planner iteration), given
        the planner's best cost so far (BIT* reports it before it publishes its solutions;
        None: a planner without one counts its effort from the start) and the batches of
        samples it has begun (None: a planner without batches)."""
        self.polls += 1
        if self.polls >= self.max_iterations:
            return True
        if batches is not None and batches() >= self.max_batches:
            return True
        if self.first_solution_at < 0:
            if best_cost is None or math.isfinite(best_cost()):
                self.first_solution_at = self.checks
            return self.checks >= self.max_checks
        return self.checks - self.first_solution_at >= self.effort


def _make_planner(og, si, algorithm: str):  # noqa: ANN001, ANN202 (OMPL types)
    if algorithm == "bitstar":
        return og.BITstar(si)
    if algorithm == "informed_rrtstar":
        return og.InformedRRTstar(si)
    if algorithm == "rrtstar":
        return og.RRTstar(si)
    if algorithm == "rrtconnect":
        return og.RRTConnect(si)
    raise ValueError(f"unknown algorithm {algorithm!r}")


def ompl_solve(
    cspace: ConfigurationSpace,
    gs: np.ndarray,
    gg: np.ndarray,
    algorithm: str,
    effort: int,
    simplify: bool = True,
    seed: int | None = None,
    max_checks: int = MAX_MOTION_CHECKS,
    max_iterations: int = MAX_ITERATIONS,
    max_batches: int = MAX_BATCHES,
) -> np.ndarray | None:
    """One OMPL query from grid point ``gs`` to ``gg`` (2,) [cells].

    The state space is R^2 bounded by the box around the free cells, the validity checker
    :meth:`ConfigurationSpace.grid_point_free`, the motion validator the exact
    :meth:`ConfigurationSpace.segment_is_free`, the objective path length. All OMPL objects
    live in this function only (no "nanobind: leaked" noise at exit).

    The planner's budget is counted in motion checks, not seconds: an anytime planner stops
    ``effort`` checks after its first exact solution (or after ``max_checks`` without one),
    so with a fixed seed a query gives the same path on any machine under any load. It also
    stops after ``max_iterations`` polls of its termination condition (one per planner
    iteration, motion check or not), which bounds the time of a query whose first solution
    hides behind a narrow passage; the best exact solution by then, if any, is returned.
    BIT* stops, too, once it has begun ``max_batches`` batches of samples: otherwise the
    samples grow without bound, and its prune, inside one iteration, takes them out of its
    nearest-neighbour tree one at a time.

    Returns
    -------
    (n, 2) grid-coordinate waypoints [cells], or None when OMPL found no exact solution.
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    global _OMPL_SEEDED
    ou.setLogLevel(ou.LOG_ERROR)
    if seed is not None and not _OMPL_SEEDED:
        # OMPL's seed is process-wide and can only be set before its first random number
        ou.RNG.setSeed(int(seed) + 1)  # OMPL rejects seed 0
        _OMPL_SEEDED = True
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    # sample only the box around the free cells: early in an exploration most of the map is
    # unknown (blocked), and samples there are wasted
    x0, y0, x1, y1 = cspace.free_box
    bounds.setLow(0, float(x0))
    bounds.setLow(1, float(y0))
    bounds.setHigh(0, x1 - 1e-6)
    bounds.setHigh(1, y1 - 1e-6)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()
    point_free = cspace.grid_point_free
    seg_free = cspace.segment_is_free
    ss.setStateValidityChecker(lambda s: point_free(s[0], s[1]))

    budget = _Budget(effort, max_checks, max_iterations, max_batches)

    class _SegmentValidator(ob.MotionValidator):
        def checkMotion(self, a, b) -> bool:  # noqa: ANN001, N802 (OMPL API)
            budget.checks += 1
            return seg_free(a[0], a[1], b[0], b[1])

    validator = _SegmentValidator(si)
    si.setMotionValidator(validator)
    start = si.allocState()
    goal = si.allocState()
    start[0], start[1] = float(gs[0]), float(gs[1])
    goal[0], goal[1] = float(gg[0]), float(gg[1])
    ss.setStartAndGoalStates(start, goal)
    objective = ob.PathLengthOptimizationObjective(si)
    ss.setOptimizationObjective(objective)
    planner = _make_planner(og, si, algorithm)
    if algorithm in ("rrtstar", "informed_rrtstar", "rrtconnect"):
        # extension range: a tenth of the map diagonal (OMPL's default is a fifth)
        planner.setRange(0.1 * math.hypot(cspace.width, cspace.height))
    ss.setPlanner(planner)
    ss.setup()
    best_cost = (lambda: planner.bestCost().value()) if hasattr(planner, "bestCost") else None
    batches = getattr(planner, "numBatches", None)
    ptc = ob.PlannerTerminationCondition(lambda: budget.spent(best_cost, batches))
    ss.solve(ptc)
    del ptc
    if not ss.haveExactSolutionPath():
        ss.clear()
        return None
    path = ss.getSolutionPath()
    raw = np.array([[s[0], s[1]] for s in path.getStates()], dtype=float)
    out = raw
    if simplify and raw.shape[0] > 2:
        simplifier = og.PathSimplifier(si)
        simplifier.simplifyMax(path)
        candidate = np.array([[s[0], s[1]] for s in path.getStates()], dtype=float)
        ok = all(
            seg_free(a[0], a[1], b[0], b[1])
            for a, b in zip(candidate[:-1], candidate[1:], strict=True)
        )
        if ok and path_length(candidate) <= path_length(raw) + 1e-9:
            out = candidate
        del simplifier
    del path
    ss.clear()
    return out


# ---------------------------------------------------------------------------------------------
# benchmark
# ---------------------------------------------------------------------------------------------
def benchmark_grid(seed: int = 0) -> OccupancyGrid:
    """The map ``measure_plan_ms`` plans on: the shipped warehouse floorplan when the maps
    package provides it, else a generated 40 m x 30 m hall (0.05 m cells) with racks and
    pillars (seeded)."""
    try:
        from maps import floorplans, io
        from maps.errors import BadInputError

        return io.read_map(floorplans.shipped_map_path("warehouse")).grid
    except (ImportError, AttributeError, BadInputError, OSError):
        pass
    return generated_hall(seed)


def generated_hall(
    seed: int = 0, width_m: float = 40.0, height_m: float = 30.0, resolution: float = 0.05
) -> OccupancyGrid:
    """A warehouse-like test map: outer walls, rows of racks with gaps, round pillars.

    Parameters
    ----------
    seed
        Seed of the pillar placement.
    width_m, height_m
        Extent [m].
    resolution
        Cell size [m/cell].
    """
    rng = np.random.default_rng(seed)
    w = int(round(width_m / resolution))
    h = int(round(height_m / resolution))
    occ = np.zeros((h, w), dtype=np.uint8)
    t = max(int(round(0.2 / resolution)), 1)
    occ[:t, :] = occ[-t:, :] = occ[:, :t] = occ[:, -t:] = 1
    # racks: horizontal bars 1 m deep, with aisles, gaps at varying x
    cell = lambda m: int(round(m / resolution))  # noqa: E731
    for y in np.arange(4.0, height_m - 4.0, 4.5):
        x = 3.0
        while x < width_m - 4.0:
            seg = rng.uniform(4.0, 9.0)
            x_end = min(x + seg, width_m - 3.0)
            occ[cell(y) : cell(y + 1.0), cell(x) : cell(x_end)] = 1
            x = x_end + rng.uniform(1.5, 3.0)
    # an inner wall with two doors
    xw = cell(0.5 * width_m)
    occ[cell(height_m - 3.0) :, xw : xw + t] = 1
    # pillars
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(25):
        px, py = rng.uniform(2.0, width_m - 2.0), rng.uniform(2.0, height_m - 2.0)
        occ[
            (xx - px / resolution) ** 2 + (yy - py / resolution) ** 2 <= (0.25 / resolution) ** 2
        ] = 1
    return OccupancyGrid(occ.astype(np.float32), resolution)


def random_queries(
    cspace: ConfigurationSpace, n: int, rng: np.random.Generator, min_dist_m: float = 10.0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` (start, goal) world-point pairs [m] in the largest free component, at least
    ``min_dist_m`` apart and not in line of sight (so the planner has work to do)."""
    labels = cspace.labels
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    yy, xx = np.nonzero(labels == int(np.argmax(counts)))
    out: list[tuple[np.ndarray, np.ndarray]] = []
    res = cspace.grid.resolution
    for _ in range(1000 * n):
        if len(out) == n:
            break
        i, j = rng.integers(0, yy.size, size=2)
        a = np.array([xx[i] + 0.5, yy[i] + 0.5])
        b = np.array([xx[j] + 0.5, yy[j] + 0.5])
        if np.hypot(*(a - b)) * res < min_dist_m or cspace.segment_is_free(a[0], a[1], b[0], b[1]):
            continue
        out.append((cspace.to_world(a), cspace.to_world(b)))
    return out


def measure_plan_ms(
    seed: int = 0,
    n_queries: int = 5,
    effort: int = DEFAULT_EFFORT,
    robot_radius_m: float = 0.25,
    margin_m: float = 0.1,
) -> float:
    """Median wall time of one OMPL planning query [ms] across the benchmark floorplan.

    Parameters
    ----------
    seed
        Seeds the query selection and OMPL.
    n_queries
        Number of (start, goal) pairs, each >= 10 m apart and without line of sight.
    effort
        Motion checks the planner spends after its first solution [-].
    robot_radius_m, margin_m
        Vehicle radius and safety margin [m].
    """
    grid = benchmark_grid(seed)
    planner = Planner(grid, robot_radius_m, margin_m, seed=seed)
    queries = random_queries(planner.cspace, n_queries, np.random.default_rng(seed))
    times = [planner.plan_detailed(a, b, effort).plan_ms for a, b in queries]
    return float(np.median(times))


@dataclass(frozen=True)
class ComparisonRow:
    """One planner's measured quality and speed over a set of queries."""

    algorithm: str
    effort: int  # [-] motion checks after the first solution
    ratio_mean: float  # [-] mean path length / any-angle grid reference length
    ratio_max: float  # [-]
    ratio16_max: float  # [-] max path length / 16-connected Dijkstra length
    plan_ms_median: float  # [ms]
    exact: int  # queries solved exactly by OMPL
    queries: int


def compare_planners(
    efforts: tuple[int, ...] = (300, 1500, 6000),
    n_queries: int = 8,
    seed: int = 0,
    robot_radius_m: float = 0.25,
    margin_m: float = 0.1,
) -> list[ComparisonRow]:
    """Measure every algorithm in ``ALGORITHMS`` on the benchmark floorplan: path length
    against the grid references (:func:`grid_shortest_path`) and planning time, for each
    effort (motion checks after the first solution). ``python -m nav.planning`` prints the
    table (docs/planning.md)."""
    grid = benchmark_grid(seed)
    cs = ConfigurationSpace(grid, robot_radius_m, margin_m)
    queries = random_queries(cs, n_queries, np.random.default_rng(seed))
    refs = [grid_shortest_path(cs, a, b) for a, b in queries]
    rows = []
    for effort in efforts:
        for alg in ALGORITHMS:
            planner = Planner(grid, robot_radius_m, margin_m, algorithm=alg, seed=seed)
            results = [planner.plan_detailed(a, b, effort) for a, b in queries]
            if not all(cs.path_is_free(r.path_xy) for r in results):
                raise AssertionError(f"{alg} returned a path through blocked space")
            ratios = [r.length_m / ref.length_m for r, ref in zip(results, refs, strict=True)]
            r16 = [r.length_m / ref.length_16_m for r, ref in zip(results, refs, strict=True)]
            rows.append(
                ComparisonRow(
                    alg,
                    effort,
                    float(np.mean(ratios)),
                    float(np.max(ratios)),
                    float(np.max(r16)),
                    float(np.median([r.plan_ms for r in results])),
                    sum(r.exact for r in results),
                    len(results),
                )
            )
    return rows


if __name__ == "__main__":
    print(
        "| algorithm | effort | ratio mean | ratio max | ratio max vs 16-conn | plan ms | exact |"
    )
    print("|---|---|---|---|---|---|---|")
    for row in compare_planners():
        print(
            f"| {row.algorithm} | {row.effort} | {row.ratio_mean:.3f} | "
            f"{row.ratio_max:.3f} | {row.ratio16_max:.3f} | {row.plan_ms_median:.0f} | "
            f"{row.exact}/{row.queries} |"
        )
    print(f"measure_plan_ms(seed=0) = {measure_plan_ms(0):.1f} ms")
