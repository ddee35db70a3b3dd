"""Log-odds occupancy mapping, and the projection of a tilted scan into the horizontal plane.

The mapper keeps log-odds ``L = log(p / (1 - p))`` per cell (additive Bayes updates, clamped)
and exports an :class:`maps.grid.OccupancyGrid` of probabilities. One scan update:

- free space: the star-shaped polygon sensor -> endpoint_0 -> endpoint_1 -> ... -> sensor is
  rasterised at once with ``cv2.fillPoly`` (every cell a beam crosses lies inside it, plus the
  thin slivers between adjacent beams), minus the polygon edges joining neighbouring wall hits
  (they run along the wall), and each cell in it gets ``log_odds_miss`` once;
- obstacles: the endpoint cells of wall hits get ``log_odds_hit`` instead (once per scan);
- a no-return beam clears up to ``no_return_clear_m`` and adds no obstacle; a floor/ceiling
  hit clears up to its horizontal endpoint and adds no obstacle; an invalid beam does
  nothing (its polygon vertex is the sensor itself).

The grid grows in chunks when a scan reaches past its border.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from maps.grid import OccupancyGrid
from nav.jit import kernel
from nav.msgs import LaserScan
from nav.slam.matcher import DistanceMap

WALL = 0  # beam kind: hit a wall (an obstacle in the horizontal map)
FLOOR_CEILING = 1  # beam kind: hit the floor or the ceiling (free space, not a wall)
NO_RETURN = 2  # beam kind: no return within range (clears free space up to a limit)
INVALID = 3  # beam kind: unusable (below the minimum range, not finite)

_SHIFT = 4  # fractional bits of cv2.fillPoly vertex coordinates (1/16 cell)


def project_scan(
    scan: LaserScan,
    roll: float,  # [rad] body roll (from the EKF)
    pitch: float,  # [rad] body pitch
    mount_height_m: float,  # [m] laser origin above the body origin, along body z
    floor_z: float,  # [m] floor plane height in W
    ceiling_z: float,  # [m] ceiling plane height in W
    z: float,  # [m] body origin height in W
    surface_tolerance_m: float = 0.05,  # [m] endpoints this close to floor/ceiling are theirs
) -> tuple[np.ndarray, np.ndarray]:
    """Project a tilted planar scan into the horizontal plane and classify its beams.

    Beam i has direction ``b_i = (cos a_i, sin a_i, 0)`` in the laser frame (aligned with the
    body). With ``R = R_y(pitch) R_x(roll)`` (the Z-Y-X attitude without yaw), its endpoint in
    the yaw-free, level frame centred under the body origin is

        e_i = R (0, 0, mount_height) + r_i R b_i,   height in W:  z + e_i,z

    A beam with an endpoint within ``surface_tolerance_m`` of (or beyond) the floor or the
    ceiling plane is FLOOR_CEILING, a nan or > range_max range is NO_RETURN (its point is at
    ``range_max`` along the beam), a range below range_min is INVALID, others are WALL. A
    single no-return between two WALL beams is a dropout and becomes INVALID.

    Returns
    -------
    points_xy
        (n, 2) horizontal endpoint coordinates in the body's yaw frame [m] (x forward, y left).
    kinds
        (n,) int8 beam kinds WALL / FLOOR_CEILING / NO_RETURN / INVALID.
    """
    a = scan.angles
    r = np.asarray(scan.ranges, dtype=float)
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    rot = np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])
    dirs = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1) @ rot.T  # (n, 3)
    origin = rot @ np.array([0.0, 0.0, mount_height_m])
    no_ret = ~np.isfinite(r) | (r > scan.range_max)
    invalid = ~no_ret & (r < scan.range_min)
    rr = np.where(no_ret, scan.range_max, np.where(invalid, 0.0, r))
    ends = origin[None, :] + rr[:, None] * dirs
    ez = z + ends[:, 2]
    kinds = np.full(r.shape, WALL, dtype=np.int8)
    surf = (ez <= floor_z + surface_tolerance_m) | (ez >= ceiling_z - surface_tolerance_m)
    kinds[surf & ~no_ret & ~invalid] = FLOOR_CEILING
    kinds[no_ret] = NO_RETURN
    kinds[invalid] = INVALID
    # an isolated no-return between two wall returns is a dropout (dark or specular spot),
    # not open space: clearing along it would erase the wall and the space behind it
    isolated = no_ret.copy()
    isolated[1:-1] &= (kinds[:-2] == WALL) & (kinds[2:] == WALL)
    isolated[[0, -1]] = False
    kinds[isolated] = INVALID
    return ends[:, :2].copy(), kinds


@dataclass
class MapperConfig:
    """Log-odds mapper settings."""

    resolution_m: float = 0.05  # [m/cell]
    log_odds_hit: float = 0.85  # [-] added to an endpoint cell (p = 0.70)
    log_odds_miss: float = -0.4  # [-] added to a traversed cell (p = 0.40)
    log_odds_min: float = -4.0  # [-] clamp
    log_odds_max: float = 4.0  # [-] clamp
    occupied_log_odds: float = 0.6  # [-] cells above this are walls for matching (one hit)
    no_return_clear_m: float = 4.0  # [m] a no-return beam clears this far
    grow_chunk_m: float = 8.0  # [m] margin added when the grid grows
    distance_max_m: float = 1.0  # [m] clip of the matching distance field
    unknown_is_free: bool = False  # [-] match points in never-observed cells (see distance_map)
    subcell_planes: bool = True  # [-] match the finest level point-to-plane (surface_planes)
    hit_depth_m: float = 0.0  # [m] a hit marks the cell this far behind the endpoint (below)
    # ... measured across the surface: along a beam that grazes it, 1 / sin(incidence) times
    # farther (the surface's direction from the hits 3 beams either side), up to this factor
    hit_depth_max_factor: float = 3.0  # [-]
    plane_window: int = 3  # [cells] odd window over which endpoints fit a cell's wall line
    plane_max_flatness: float = 0.3  # [-] window eigenvalue ratio above it: not a line


_NO_MOMENTS = np.zeros((6, 1, 1), np.float32)


@kernel
def _apply_scan(
    log_odds, observed, moments, with_moments, mask, r0, c0, cells, res, miss, hit, lo, hi
):  # fmt: skip  # noqa: ANN001, ANN202 (numba kernel; see LogOddsMapper.update)
    """Add one scan's log-odds to the grid window at (row ``r0``, column ``c0``): ``miss``
    where ``mask`` (the swept polygon, uint8) is set, ``hit`` instead in the cells of the wall
    hits ``cells`` (M, 2) (continuous column, row of the whole grid; hits outside the window
    are dropped), once per cell; clamp to [lo, hi]; mark the cells observed; and, when
    ``with_moments``, add every hit's offset from its cell centre [m] to the cell's endpoint
    moments (count, sums of dx, dy, dx^2, dx dy, dy^2). Compiled with numba when installed."""
    mh, mw = mask.shape
    for m in range(cells.shape[0]):
        fx, fy = math.floor(cells[m, 0]), math.floor(cells[m, 1])
        cx, cy = int(fx) - c0, int(fy) - r0
        if not (0 <= cx < mw and 0 <= cy < mh):
            continue
        mask[cy, cx] = 2
        if with_moments:
            dx = (cells[m, 0] - fx - 0.5) * res
            dy = (cells[m, 1] - fy - 0.5) * res
            r, c = cy + r0, cx + c0
            moments[0, r, c] += 1.0
            moments[1, r, c] += dx
            moments[2, r, c] += dy
            moments[3, r, c] += dx * dx
            moments[4, r, c] += dx * dy
            moments[5, r, c] += dy * dy
    for i in range(mh):
        for j in range(mw):
            v = mask[i, j]
            if v == 0:
                continue
            x = log_odds[i + r0, j + c0] + (miss if v == 1 else hit)
            log_odds[i + r0, j + c0] = min(max(x, lo), hi)
            observed[i + r0, j + c0] = True


_CHORD_M = 0.5  # [m] endpoints of a chord farther apart are not taken as one surface
# [-] a surface's direction at endpoint i is the chord from i - k to i + k: over one beam
# spacing range noise (1 %) swamps a head-on surface's direction (the chord is 3 cm at 2.5 m)
_CHORD_STEPS = 3


@kernel
def _incidence_sine(q, vec, hits, floor):  # noqa: ANN001, ANN202 (numba kernel)
    """(n,) sine of the angle between each beam ``vec`` (n, 2) [m] and the surface it hits, at
    least ``floor`` (in (0, 1]): the surface's direction at endpoint i of ``q`` (n, 2) [m, in
    beam order] is the chord between endpoints i - k and i + k (``_CHORD_STEPS``) when both
    are ``hits`` (n,) bool less than ``_CHORD_M`` apart; 1 elsewhere."""
    k = _CHORD_STEPS
    n = q.shape[0]
    out = np.ones(n)
    for i in range(k, n - k):
        a, b = i - k, i + k
        if not (hits[a] and hits[b]):
            continue
        cx, cy = q[b, 0] - q[a, 0], q[b, 1] - q[a, 1]
        length = math.hypot(cx, cy)
        norm = length * math.hypot(vec[i, 0], vec[i, 1])
        if length < _CHORD_M and norm > 0.0:
            out[i] = abs(vec[i, 0] * cy - vec[i, 1] * cx) / norm
    for i in range(n):
        out[i] = max(out[i], floor)
    return out


@kernel
def _scan_endpoints(
    pose, pts, usable, no_ret, free_only, sensor_body, clear_m, depth, min_sine
):  # fmt: skip  # noqa: ANN001, ANN202 (numba kernel; see LogOddsMapper.update)
    """A scan's swept polygon in W: ``(q, sensor, hits, box)``.

    ``q`` (n, 2) [m]: the vertices after the sensor's position ``sensor`` (2,) [m], each beam's
    endpoint ``pts`` (n, 2) [m, body plane] at ``pose`` (3,); a no-return beam (``no_ret``)
    clipped to ``clear_m`` from the sensor; a beam not ``usable`` or not finite at the sensor
    itself; a wall hit (``hits`` (n,) bool: valid, neither no-return nor ``free_only``) moved
    ``depth`` [m] across the surface beyond its endpoint, i.e. ``depth / sine`` along the beam
    with the incidence sine at least ``min_sine`` (no move when ``depth`` is 0). ``box`` (4,)
    [m]: the polygon's x, y minimum and x, y maximum."""
    n = pts.shape[0]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    sensor = np.empty(2)
    sensor[0] = pose[0] + c * sensor_body[0] - s * sensor_body[1]
    sensor[1] = pose[1] + s * sensor_body[0] + c * sensor_body[1]
    q = np.empty((n, 2))
    vec = np.empty((n, 2))  # beams from the sensor, unclipped [m]
    hits = np.zeros(n, np.bool_)
    for i in range(n):
        px, py = pts[i, 0], pts[i, 1]
        valid = usable[i] and math.isfinite(px) and math.isfinite(py)
        if not valid:
            px, py = 0.0, 0.0
        x = pose[0] + c * px - s * py
        y = pose[1] + s * px + c * py
        vx, vy = x - sensor[0], y - sensor[1]
        vec[i, 0], vec[i, 1] = vx, vy
        f = 1.0
        d = math.hypot(vx, vy)
        if no_ret[i] and d > clear_m:
            f = clear_m / max(d, 1e-12)
        q[i, 0], q[i, 1] = sensor[0] + vx * f, sensor[1] + vy * f
        if not valid:
            q[i, 0], q[i, 1] = sensor[0], sensor[1]
        hits[i] = valid and not no_ret[i] and not free_only[i]
    if depth > 0.0:
        sine = _incidence_sine(q, vec, hits, min_sine)
        for i in range(n):
            if hits[i]:
                f = depth / sine[i] / max(math.hypot(vec[i, 0], vec[i, 1]), 1e-9)
                q[i, 0] += vec[i, 0] * f
                q[i, 1] += vec[i, 1] * f
    box = np.empty(4)
    box[0], box[1], box[2], box[3] = sensor[0], sensor[1], sensor[0], sensor[1]
    for i in range(n):
        box[0], box[1] = min(box[0], q[i, 0]), min(box[1], q[i, 1])
        box[2], box[3] = max(box[2], q[i, 0]), max(box[3], q[i, 1])
    return q, sensor, hits, box


@kernel
def _window_vertices(sensor, q, hits, origin, res, c0, r0, shift):  # noqa: ANN001, ANN202
    """``(poly, cells)`` of a scan's polygon on a grid with its lower-left corner at
    ``origin`` (2,) [m] and cells of ``res`` [m] (numba kernel): ``poly`` (n + 1, 2) int32
    vertices (``sensor`` (2,), then ``q`` (n, 2) [m]) as (column, row) of cell centres in the
    window from column ``c0``, row ``r0`` on, with ``shift`` fractional bits (cv2's fixed
    point); ``cells`` (M, 2) the continuous (column, row) of the ``hits`` (n,) in the whole
    grid, the cell edges at integers."""
    n = q.shape[0]
    scale = float(1 << shift)
    poly = np.empty((n + 1, 2), np.int32)
    poly[0, 0] = np.int32(np.round(((sensor[0] - origin[0]) / res - c0 - 0.5) * scale))
    poly[0, 1] = np.int32(np.round(((sensor[1] - origin[1]) / res - r0 - 0.5) * scale))
    cells = np.empty((np.count_nonzero(hits), 2))
    m = 0
    for i in range(n):
        cx, cy = (q[i, 0] - origin[0]) / res, (q[i, 1] - origin[1]) / res
        poly[i + 1, 0] = np.int32(np.round((cx - c0 - 0.5) * scale))
        poly[i + 1, 1] = np.int32(np.round((cy - r0 - 0.5) * scale))
        if hits[i]:
            cells[m, 0], cells[m, 1] = cx, cy
            m += 1
    return poly, cells


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the runs of at least two consecutive True ``flags`` (n,)."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    edges = np.flatnonzero(f[1:] != f[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= 2]


class LogOddsMapper:
    """A growing log-odds occupancy grid (grid yaw 0, row 0 = lowest y).

    Parameters
    ----------
    config
        Mapper settings.
    origin_xy
        (x, y) [m] world position of the initial grid's lower-left corner.
    size_m
        (width, height) [m] of the initial grid.
    """

    def __init__(
        self,
        config: MapperConfig | None = None,
        origin_xy: tuple[float, float] = (-5.0, -5.0),
        size_m: tuple[float, float] = (10.0, 10.0),
    ) -> None:
        self.config = config or MapperConfig()
        if self.config.subcell_planes and self.config.hit_depth_m > 0.0:
            raise ValueError("MapperConfig: the wall lines (subcell_planes) need the endpoints "
                             "where they are: use hit_depth_m only without them")  # fmt: skip
        res = self.config.resolution_m
        w = max(1, int(np.ceil(size_m[0] / res)))
        h = max(1, int(np.ceil(size_m[1] / res)))
        self.origin = np.array(origin_xy, dtype=float)  # (2,) [m]
        self.log_odds = np.zeros((h, w), dtype=np.float32)  # (H, W) [-]
        self.observed = np.zeros((h, w), dtype=bool)  # (H, W) touched by any update
        # (6, H, W) moments of the wall endpoints in each cell, relative to the cell centre:
        # count, sum dx, sum dy [m], sum dx^2, dx dy, dy^2 [m^2] (misses do not touch them);
        # kept only for matching against sub-cell wall lines (a map for planning needs none)
        self.moments: np.ndarray | None = (
            np.zeros((6, h, w), dtype=np.float32) if self.config.subcell_planes else None
        )
        self.n_updates = 0

    @property
    def resolution(self) -> float:
        """Cell edge [m/cell]."""
        return self.config.resolution_m

    # ---------------------------------------------------------------- geometry
    def _to_cells(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) world [m] -> (N, 2) continuous (column, row) grid coordinates [cells]."""
        return (xy - self.origin) / self.resolution

    def _ensure(self, lo_xy: np.ndarray, hi_xy: np.ndarray) -> None:
        """Grow the grid so the box [lo_xy, hi_xy] [m] lies inside it (chunked padding)."""
        res = self.resolution
        h, w = self.log_odds.shape
        lo = np.floor((lo_xy - self.origin) / res).astype(int)
        hi = np.floor((hi_xy - self.origin) / res).astype(int)
        chunk = int(np.ceil(self.config.grow_chunk_m / res))
        left = chunk if lo[0] < 0 else 0
        left += max(0, -lo[0])
        bottom = chunk if lo[1] < 0 else 0
        bottom += max(0, -lo[1])
        right = max(0, hi[0] - (w - 1))
        right += chunk if right > 0 else 0
        top = max(0, hi[1] - (h - 1))
        top += chunk if top > 0 else 0
        if left or right or bottom or top:
            pad = ((bottom, top), (left, right))
            self.log_odds = np.pad(self.log_odds, pad)
            self.observed = np.pad(self.observed, pad)
            if self.moments is not None:
                self.moments = np.pad(self.moments, ((0, 0), *pad))
            self.origin = self.origin - np.array([left, bottom]) * res

    # ---------------------------------------------------------------- update
    def update(
        self,
        pose: np.ndarray,
        points_body_xy: np.ndarray,
        ranges_valid: np.ndarray | None = None,
        no_return_mask: np.ndarray | None = None,
        free_only_mask: np.ndarray | None = None,
        sensor_body_xy: tuple[float, float] = (0.0, 0.0),  # [m] laser origin in B (horizontal)
    ) -> None:
        """Insert one scan at ``pose``.

        Parameters
        ----------
        pose
            (3,) x [m], y [m], yaw [rad] of the body in W.
        points_body_xy
            (n, 2) beam endpoints in the body's horizontal plane [m], in beam (angle) order;
            for no-return beams any point along the beam direction (clipped here to
            ``no_return_clear_m`` from the sensor).
        ranges_valid
            (n,) bool, beams to use at all (default: finite points).
        no_return_mask
            (n,) bool, beams without a return: free space only, up to the clearing limit.
        free_only_mask
            (n,) bool, beams that hit the floor or ceiling: free space only, no obstacle.

        Wall hits mark their endpoint's cell (when ``hit_depth_m`` is set, the cell that far
        behind the surface across it, i.e. up to ``hit_depth_max_factor`` times farther along
        a grazing beam, and the free polygon reaches that far too); every cell of the polygon
        but its edges between neighbouring hits gets a miss, once.
        """
        pts = np.asarray(points_body_xy, dtype=float)
        n = pts.shape[0]
        usable = np.ones(n, bool) if ranges_valid is None else np.asarray(ranges_valid, bool)
        no_ret = np.zeros(n, bool) if no_return_mask is None else np.asarray(no_return_mask, bool)
        free_only = (
            np.zeros(n, bool) if free_only_mask is None else np.asarray(free_only_mask, bool)
        )
        cfg = self.config
        res = self.resolution
        q, sensor, hits, box = _scan_endpoints(
            np.asarray(pose, dtype=float), pts, usable, no_ret, free_only,
            np.asarray(sensor_body_xy, dtype=float), cfg.no_return_clear_m, cfg.hit_depth_m,
            1.0 / cfg.hit_depth_max_factor,
        )  # fmt: skip
        lo, hi = box[:2] - res, box[2:] + res
        self._ensure(lo, hi)

        # local window of the grid covering the scan
        h, w = self.log_odds.shape
        c0, r0 = (max(int(v), 0) for v in np.floor((lo - self.origin) / res))
        c1, r1 = (int(v) + 1 for v in np.floor((hi - self.origin) / res))
        c1, r1 = min(c1, w), min(r1, h)
        poly, cells = _window_vertices(sensor, q, hits, self.origin, res, c0, r0, _SHIFT)
        mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        cv2.fillPoly(mask, [poly], 1, lineType=cv2.LINE_8, shift=_SHIFT)
        # the polygon's edges between neighbouring wall hits run along the wall itself: keep
        # them out of the free space, or every scan would erase the walls it grazes
        # (drawn as one polyline per run of consecutive hits: the same pixels as segment by
        # segment, a few calls instead of hundreds)
        ends = poly[1:]
        runs = _runs(hits)
        if runs:
            cv2.polylines(mask, [ends[a:b] for a, b in runs], False, 0, 1, cv2.LINE_8, _SHIFT)
        _apply_scan(
            self.log_odds, self.observed, self.moments if self.moments is not None else _NO_MOMENTS,
            self.moments is not None, mask, r0, c0, cells, float(self.resolution),
            cfg.log_odds_miss, cfg.log_odds_hit, cfg.log_odds_min, cfg.log_odds_max,
        )  # fmt: skip
        self.n_updates += 1

    def update_kinds(
        self,
        pose: np.ndarray,
        points_body_xy: np.ndarray,
        kinds: np.ndarray,
        sensor_body_xy: tuple[float, float] = (0.0, 0.0),  # [m]
    ) -> None:
        """``update`` with the beam kinds of :func:`project_scan` ((n,) int8)."""
        kinds = np.asarray(kinds)
        self.update(
            pose,
            points_body_xy,
            ranges_valid=kinds != INVALID,
            no_return_mask=kinds == NO_RETURN,
            free_only_mask=kinds == FLOOR_CEILING,
            sensor_body_xy=sensor_body_xy,
        )

    def copy(self) -> LogOddsMapper:
        """An independent copy of the map (its grids, origin and update count; the config is
        shared)."""
        out = LogOddsMapper.__new__(LogOddsMapper)
        out.config = self.config
        out.origin = self.origin.copy()
        out.log_odds = self.log_odds.copy()
        out.observed = self.observed.copy()
        out.moments = None if self.moments is None else self.moments.copy()
        out.n_updates = self.n_updates
        return out

    @property
    def nbytes(self) -> int:
        """Memory held by the grids [B]."""
        grids = (self.log_odds, self.observed, self.moments)
        return sum(g.nbytes for g in grids if g is not None)

    # ---------------------------------------------------------------- export
    def probability(self) -> np.ndarray:
        """(H, W) float32 occupancy probability, nan where never observed."""
        p = 1.0 - 1.0 / (1.0 + np.exp(self.log_odds))
        return np.where(self.observed, p, np.nan).astype(np.float32)

    def to_grid(self) -> OccupancyGrid:
        """The map as an OccupancyGrid (probabilities, nan unknown, origin yaw 0)."""
        return OccupancyGrid(
            self.probability(), self.resolution, (float(self.origin[0]), float(self.origin[1]), 0.0)
        )

    def occupied_mask(self, threshold: float | None = None) -> np.ndarray:
        """(H, W) bool cells whose log-odds exceed ``threshold`` (default
        ``occupied_log_odds``)."""
        return self.log_odds > (self.config.occupied_log_odds if threshold is None else threshold)

    def observed_window(self, margin_m: float) -> tuple[np.ndarray, float] | None:
        """The square around the observed cells with ``margin_m`` [m] to spare: its centre
        (2,) [m] and half-size [m] (for ``distance_map``); None if nothing is observed."""
        rows = np.flatnonzero(self.observed.any(axis=1))
        if rows.size == 0:
            return None
        cols = np.flatnonzero(self.observed.any(axis=0))
        mid = np.array([(cols[0] + cols[-1] + 1) / 2, (rows[0] + rows[-1] + 1) / 2])
        extent = max(cols[-1] - cols[0] + 1, rows[-1] - rows[0] + 1) * self.resolution
        return self.origin + mid * self.resolution, 0.5 * extent + margin_m

    def distance_map(
        self,
        center_xy: np.ndarray | None = None,
        half_size_m: float | None = None,
        threshold: float | None = None,
    ) -> DistanceMap:
        """The matching target of the current map (cells above the log-odds ``threshold``,
        default ``occupied_log_odds``), optionally only a square window ``center_xy`` (2,) [m]
        +- ``half_size_m`` [m] (cheaper on a large map).

        Never-observed cells farther than ``1.5`` cells from a wall get the field's maximum, so
        a scan point there is no inlier: unknown space is not free space (unless
        ``unknown_is_free``). Measured cause: the points of a scan that see a wall farther
        than the map knows it (the leading points in a corridor) were pulled back to the end
        of the mapped wall, and the pose with them (warehouse explores, 4 seeds: median ATE
        0.45 m with unknown space matched as free, 0.20 m without).
        """
        occ = self.occupied_mask(threshold)
        unknown = ~self.observed
        origin = self.origin.copy()
        mom = self.moments
        if center_xy is not None and half_size_m is not None:
            lo = np.floor(self._to_cells(np.asarray(center_xy)[None, :] - half_size_m)[0])
            hi = np.ceil(self._to_cells(np.asarray(center_xy)[None, :] + half_size_m)[0])
            h, w = occ.shape
            c0, r0 = int(np.clip(lo[0], 0, w - 1)), int(np.clip(lo[1], 0, h - 1))
            c1, r1 = int(np.clip(hi[0], c0 + 1, w)), int(np.clip(hi[1], r0 + 1, h))
            occ = occ[r0:r1, c0:c1]
            unknown = unknown[r0:r1, c0:c1]
            mom = None if mom is None else mom[:, r0:r1, c0:c1]
            origin = origin + np.array([c0, r0]) * self.resolution
        dmap = DistanceMap.from_occupied(
            occ,
            self.resolution,
            (float(origin[0]), float(origin[1]), 0.0),
            self.config.distance_max_m,
        )
        if not self.config.unknown_is_free:
            far = unknown & (dmap.distance > 1.5 * self.resolution)
            dmap.distance[far] = np.float32(self.config.distance_max_m)
        if mom is not None:
            cfg = self.config
            dmap.planes = surface_planes(
                occ, mom, self.resolution, dmap.origin, cfg.plane_window, cfg.plane_max_flatness
            )
        return dmap


class MapHistory:
    """Copies of a map taken as scans go in, so that a rebuild from corrected poses can start
    from the last copy before the first scan that moved instead of from an empty map.

    A copy is taken after every ``every``-th scan. When the copies hold more than
    ``max_bytes``, every second copy of the older half is dropped (the oldest one when only
    two are left): the copies stay dense over the recent scans, which an optimization moves
    most, and thin out over the old ones, within the memory budget.
    """

    def __init__(self, every: int = 50, max_bytes: int = 48 << 20) -> None:
        self.every = every  # [scans]
        self.max_bytes = max_bytes  # [B]
        self._copies: list[tuple[int, LogOddsMapper]] = []  # (scans in it, the map)

    def record(self, n_scans: int, mapper: LogOddsMapper) -> None:
        """Keep a copy of ``mapper`` holding the first ``n_scans`` scans, if one is due."""
        if n_scans % self.every:
            return
        self._copies.append((n_scans, mapper.copy()))
        while len(self._copies) > 1 and self.nbytes > self.max_bytes:
            half = len(self._copies) // 2
            older = self._copies[:half][1::2] if half >= 2 else []
            self._copies = older + self._copies[half:]

    @property
    def nbytes(self) -> int:
        """Memory held by the copies [B]."""
        return sum(m.nbytes for _, m in self._copies)

    def restore(self, n_scans: int) -> tuple[int, LogOddsMapper | None]:
        """The latest copy holding at most the first ``n_scans`` scans: (its scan count, a
        copy of it to go on from), or (0, None); later copies are dropped."""
        while self._copies and self._copies[-1][0] > n_scans:
            self._copies.pop()
        if not self._copies:
            return 0, None
        n, mapper = self._copies[-1]
        return n, mapper.copy()


def surface_planes(
    occupied: np.ndarray,
    moments: np.ndarray,
    resolution: float,  # [m/cell]
    origin: tuple[float, float, float],
    window: int = 3,  # [cells] odd
    max_flatness: float = 0.3,  # [-]
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-cell wall lines for point-to-plane matching: the line of every occupied cell.

    The endpoints of a wall scatter around its surface with the range noise; which of the
    cells they fall in stay occupied depends on the misses (a cell in front of the surface is
    crossed by every other beam, one behind it is not), so the occupied cells' *centres* sit
    behind the surface on average (by up to a cell), and they quantize it to the cell size.
    The endpoints themselves are unbiased: the window of ``window x window`` cells around an
    occupied cell gives their count ``S0``, mean ``m`` and covariance ``C`` (from the per-cell
    moments, shifted to the window centre: ``sum (d + o) = S1 + o S0``,
    ``sum (d + o)(d + o)^T = S2 + o S1^T + S1 o^T + o o^T S0`` for the cell offset ``o``);
    the wall line passes through ``m`` with normal ``n`` the eigenvector of the smallest
    eigenvalue of ``C`` (``theta = atan2(2 C_xy, C_xx - C_yy) / 2`` is the line's direction).
    Where the window is not a line (eigenvalue ratio above ``max_flatness``, a corner or a
    pillar) or holds fewer than 3 endpoints, the target is the cell's own mean endpoint in
    both directions (tangent weight 1).

    Parameters
    ----------
    occupied
        (H, W) bool matching cells (row 0 = origin row).
    moments
        (6, H, W) per-cell endpoint moments relative to the cell centres (LogOddsMapper).
    origin
        World pose of the corner of cell (0, 0) (yaw 0).

    Returns
    -------
    index
        (H, W) int32: the column of ``table`` of each occupied cell, -1 elsewhere (the matcher
        associates a point with the nearest occupied cell around its own).
    table
        (5, K) float32 per occupied cell: normal x, normal y [-], surface point x, y in W [m],
        tangent weight [-].
    """
    h, w = occupied.shape
    if not occupied.any():
        return np.full((h, w), -1, np.int32), np.zeros((5, 1), np.float32)
    iy, ix = np.divmod(np.flatnonzero(occupied), w)  # np.nonzero's order, 10x faster
    n_w = _window_sums(moments, iy, ix, window // 2, float(resolution))
    per_occ, line = _cell_planes(n_w, moments, iy, ix, origin[0], origin[1], resolution,
                                 max_flatness)  # fmt: skip
    # a cell at the edge of a wall's band of endpoints sees a window cut off on one side
    # (centroid biased toward the band's interior side): take the line of the cell holding
    # its centroid instead, twice (a mean-shift toward the band's middle)
    index = np.full((h, w), -1, np.int32)
    index[iy, ix] = np.arange(iy.size, dtype=np.int32)
    src = _mean_shift(per_occ, line, index, np.float32(origin[0]), np.float32(origin[1]),
                      np.float32(resolution), 2)  # fmt: skip
    return index, per_occ[:, src]


@kernel
def _cell_planes(n_w, moments, iy, ix, ox, oy, res, max_flatness):  # noqa: ANN001, ANN202
    """``(table (5, K) float32, line (K,) bool)`` of :func:`surface_planes` from the window
    sums ``n_w`` (6, K) of the K occupied cells (iy, ix) and their own ``moments`` (numba
    kernel): per cell the normal (x, y), the surface point (x, y) in W [m] (the window's mean
    endpoint where it is a line, the cell's own mean endpoint elsewhere) and the tangent
    weight (0 on a line, 1 elsewhere); ``line`` where the window holds at least 3 endpoints
    and is flat (eigenvalue ratio at most ``max_flatness``)."""
    k_n = iy.shape[0]
    table = np.empty((5, k_n), np.float32)
    line = np.empty(k_n, np.bool_)
    for k in range(k_n):
        c0 = max(n_w[0, k], 1e-6)
        mx, my = n_w[1, k] / c0, n_w[2, k] / c0
        cxx = n_w[3, k] / c0 - mx * mx
        cxy = n_w[4, k] / c0 - mx * my
        cyy = n_w[5, k] / c0 - my * my
        theta = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
        half_tr = 0.5 * (cxx + cyy)
        d = cxx - cyy
        rad = math.sqrt(max(0.25 * (d * d) + cxy * cxy, 0.0))
        flat = (half_tr - rad) / max(half_tr + rad, 1e-12)
        is_line = c0 >= 3.0 and flat <= max_flatness
        r, c = iy[k], ix[k]
        nc = max(float(moments[0, r, c]), 1e-6)
        px = mx if is_line else float(moments[1, r, c]) / nc
        py = my if is_line else float(moments[2, r, c]) / nc
        table[0, k] = -math.sin(theta)
        table[1, k] = math.cos(theta)
        table[2, k] = ox + (c + 0.5) * res + px
        table[3, k] = oy + (r + 0.5) * res + py
        table[4, k] = 0.0 if is_line else 1.0
        line[k] = is_line
    return table, line


@kernel
def _mean_shift(table, line, index, ox, oy, res, steps):  # noqa: ANN001, ANN202 (numba)
    """(K,) for each of the K cells of ``table`` (5, K) the cell whose line it takes after
    ``steps`` moves to the cell holding its surface point (``index`` (H, W): the column of
    each occupied cell, -1 elsewhere), moving only from a ``line`` cell to a ``line`` cell;
    ``ox``, ``oy``, ``res`` float32 as the table (numba kernel)."""
    h, w = index.shape
    k_n = table.shape[1]
    src = np.arange(k_n)
    for _ in range(steps):
        nxt_src = src.copy()
        for k in range(k_n):
            j = src[k]
            sx = int(math.floor((table[2, j] - ox) / res))
            sy = int(math.floor((table[3, j] - oy) / res))
            if not line[k] or not (0 <= sx < w and 0 <= sy < h):
                continue
            nxt = index[sy, sx]
            if nxt >= 0 and line[nxt]:
                nxt_src[k] = nxt
        src = nxt_src
    return src


@kernel
def _window_sums(
    moments: np.ndarray, iy: np.ndarray, ix: np.ndarray, a: int, resolution: float
) -> np.ndarray:
    """(6, K) endpoint moments summed over the ``(2a+1)^2`` window around each of the K cells
    (iy, ix), shifted to the window's centre cell (zero outside the grid): S0, S1x, S1y,
    S2xx, S2xy, S2yy (see :func:`surface_planes`). Compiled with numba when installed."""
    _, h, w = moments.shape
    out = np.zeros((6, iy.shape[0]))
    for k in range(iy.shape[0]):
        for oy in range(-a, a + 1):
            y = iy[k] + oy
            if y < 0 or y >= h:
                continue
            dy = oy * resolution
            for ox in range(-a, a + 1):
                x = ix[k] + ox
                if x < 0 or x >= w:
                    continue
                dx = ox * resolution
                n = float(moments[0, y, x])
                if n == 0.0:
                    continue
                sx, sy = float(moments[1, y, x]), float(moments[2, y, x])
                out[0, k] += n
                out[1, k] += sx + dx * n
                out[2, k] += sy + dy * n
                out[3, k] += moments[3, y, x] + 2.0 * dx * sx + dx * dx * n
                out[4, k] += moments[4, y, x] + dx * sy + dy * sx + dx * dy * n
                out[5, k] += moments[5, y, x] + 2.0 * dy * sy + dy * dy * n
    return out
