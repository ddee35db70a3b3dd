"""Scan-to-map matching: a correlative search (optional) followed by multi-resolution
Gauss-Newton on a bilinearly interpolated distance map.

One implementation serves both uses:

- localization on a known map: ``ScanMatcher(DistanceMap.from_grid(floorplan))``;
- SLAM: the mapper's growing map, ``ScanMatcher(mapper.distance_map())``.

The map is represented by its Euclidean distance field ``d(x, y)`` (distance to the nearest
occupied cell centre, OpenCV's exact transform), interpolated bilinearly between cell centres
as Hector SLAM interpolates its occupancy map (Kohlbrecher et al., SSRR 2011). The cost is the
truncated point-to-map distance ``sum_i min(d(T(xi) p_i), w)^2``; coarse-to-fine "levels"
shrink the truncation ``w`` (a wide basin first, then a tight one against outliers), which plays
the role of Hector's map pyramid without storing several maps. Where the prior is too poor for
a local method (large steps, loop closure), a correlative search over a window (Olson, ICRA
2009) on max-pooled precomputation grids (Hess et al., ICRA 2016) first finds the basin; the
search keeps a beam of the best candidates per level (a bounded-width branch and bound).

The choice (see docs/slam.md) was made by measurement on the Freiburg 079 and Intel logs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from maps.grid import OccupancyGrid
from nav.angles import wrap_angle
from nav.jit import kernel
from nav.msgs import PoseMeasurement


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply the planar pose ``world_from_body = (x, y, yaw)`` to (N, 2) body points [m]."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    px, py = points[:, 0], points[:, 1]
    return np.stack([c * px - s * py + pose[0], s * px + c * py + pose[1]], axis=1)


# ---------------------------------------------------------------------------------- the map
@dataclass
class DistanceMap:
    """The matching target: the distance field of an occupancy grid's occupied cells.

    Parameters
    ----------
    distance
        (H, W) float32 distance from each cell centre to the nearest occupied cell centre [m],
        clipped at ``max_distance_m``. Row 0 is the origin row (as in OccupancyGrid).
    resolution
        Cell edge [m/cell].
    origin
        (x [m], y [m], yaw [rad]) world pose of the corner of cell (0, 0).
    """

    distance: np.ndarray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _pyramid: dict = field(default_factory=dict, repr=False)
    # sub-cell wall lines (mapper.surface_planes): (H, W) int32 index of each occupied cell
    # (-1 elsewhere) into a (5, K) table (normal x, y; surface point x, y [m]; tangent weight)
    planes: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @classmethod
    def from_occupied(
        cls,
        occupied: np.ndarray,
        resolution: float,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
        max_distance_m: float = 1.0,  # [m] the field is clipped here (>= largest truncation)
    ) -> DistanceMap:
        """Build from an (H, W) bool mask of occupied cells (row 0 = origin row)."""
        occupied = np.asarray(occupied, dtype=bool)
        if occupied.any():
            src = np.where(occupied, 0, 255).astype(np.uint8)
            dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            dist = dist * np.float32(resolution)
            np.minimum(dist, np.float32(max_distance_m), out=dist)
        else:
            dist = np.full(occupied.shape, max_distance_m, dtype=np.float32)
        ox, oy, oyaw = (float(v) for v in origin)
        return cls(dist.astype(np.float32), float(resolution), (ox, oy, oyaw))

    @classmethod
    def from_grid(cls, grid: OccupancyGrid, max_distance_m: float = 1.0) -> DistanceMap:  # [m]
        """Build from an OccupancyGrid (a floorplan for localization, or an exported map)."""
        return cls.from_occupied(grid.occupied_mask(), grid.resolution, grid.origin, max_distance_m)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) [cells]."""
        h, w = self.distance.shape
        return int(h), int(w)

    def to_grid_coords(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) world points [m] -> (N, 2) continuous (column, row) coordinates [cells]."""
        ox, oy, oyaw = self.origin
        c, s = np.cos(oyaw), np.sin(oyaw)
        dx, dy = xy[:, 0] - ox, xy[:, 1] - oy
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1) / self.resolution

    def score_pyramid(self, sigma_m: float, depth: int, pad: int) -> list[np.ndarray]:
        """Precomputation grids for the correlative search, zero-padded by ``pad`` cells.

        Level 0 is the per-cell score ``exp(-d^2 / (2 sigma^2))``; level h holds, at cell
        (x, y), the maximum of level 0 over the cells [x, x + 2^h) x [y, y + 2^h), so a
        candidate's score at level h bounds the scores of all its offsets from above.
        Each level is padded with ``pad`` zero cells on every side.
        """
        key = (round(sigma_m, 9), depth, pad)
        if key not in self._pyramid:
            p0 = np.exp(-0.5 * (self.distance / sigma_m) ** 2).astype(np.float32)
            levels: list[np.ndarray] = [p0]
            for h in range(1, depth + 1):
                k = 2**h
                kernel = np.ones((k, k), np.uint8)
                levels.append(cv2.dilate(p0, kernel, anchor=(0, 0), borderValue=0.0))
            levels = [np.pad(lv, pad) for lv in levels]
            self._pyramid = {key: levels}  # keep one set (the map changes between uses)
        return self._pyramid[key]


# ---------------------------------------------------------------------------------- config
@dataclass
class MatcherConfig:
    """Scan matcher settings."""

    truncation_m: tuple[float, ...] = (0.2, 0.1, 0.05)  # [m] GN levels, coarse to fine
    max_iterations: int = 10  # GN iterations per level
    tolerance_m: float = 1e-4  # [m] a level stops when its step is below this ...
    tolerance_rad: float = 1e-4  # [rad] ... and this
    min_inliers: int = 10  # fewer points within the finest truncation -> not converged
    inlier_distance_m: float = 0.1  # [m] points this close to a wall count as inliers
    damping: float = 1e-6  # Levenberg damping added to the GN normal matrix [-]
    covariance_scale: float = 1.0  # [-] inflation of sigma^2 H^-1 (correlated errors)
    planes: bool = True  # [-] finest level point-to-line where the target has wall lines
    min_std_m: float = 0.005  # [m] floor on the reported position standard deviation
    min_std_rad: float = 0.002  # [rad] floor on the reported yaw standard deviation
    max_std_m: float = 10.0  # [m] cap (degenerate directions, e.g. a featureless corridor)
    # with a motion prior (``prior_std``), a position direction with less information than
    # this many unit-gradient residuals (the eigenvalue of J^T J, rotation marginalized) is
    # degenerate: the pose keeps the prior along it and reports no information there
    # (solution remapping, Zhang et al. 2016)
    min_information: float = 10.0  # [-]
    # ... measured twice: the Gauss-Newton normal matrix (local, cell scale) and the cost's
    # curvature over +-this step along each direction (a ragged wall-cell row gives the first
    # but not the second); the smaller one counts
    information_step_m: float = 0.1  # [m]
    # correlative search (used when a search window is passed to ``match``)
    search_sigma_m: float = 0.07  # [m] width of the per-cell score exp(-d^2 / 2 sigma^2)
    search_depth: int = 3  # precomputation levels above the map resolution (2^depth cells)
    search_beam: int = 24  # candidates kept per level; 0: exact branch and bound
    search_angular_step_rad: float = 0.0  # [rad] 0: from the scan's extent (Olson 2009)
    search_min_angular_step_rad: float = 0.006  # [rad]
    search_max_points: int = 200  # points used by the search (evenly subsampled) [-]


@dataclass(frozen=True)
class ScanMatch:
    """The result of one match, in the target map's world frame."""

    pose: np.ndarray  # (3,) x [m], y [m], yaw [rad] of the body in W
    covariance: np.ndarray  # (3, 3) [m^2, m^2, rad^2]
    inlier_fraction: float  # [-] points within inlier_distance_m of a mapped wall
    rms_m: float  # [m] RMS point-to-map distance of those inliers
    iterations: int  # total GN iterations
    converged: bool  # enough inliers and a well-conditioned normal matrix
    score: float  # [-] mean exp(-d^2 / 2 search_sigma^2) over all points at the final pose
    search_score: float = float("nan")  # [-] correlative score in [0, 1] when a search ran
    # [-] position directions the scan does not constrain (``ScanMatcher.match``: measured
    # with a motion prior or when asked; 0 otherwise)
    n_degenerate: int = 0

    def to_measurement(self, stamp: float) -> PoseMeasurement:
        """The nav.msgs.PoseMeasurement of this match, valid at the scan's ``stamp`` [s]."""
        return PoseMeasurement(stamp, self.pose.copy(), self.covariance.copy())


# ---------------------------------------------------------------------------------- cores
def _interp_distance(dmap: DistanceMap, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear distance d (N,) [m] at (N, 2) world points, and an (N,) bool "inside the
    map" (d is 0 outside); :func:`_bilinear` per point, compiled (:func:`_distances`)."""
    ox, oy, oyaw = dmap.origin
    pts = np.ascontiguousarray(xy, dtype=np.float64)
    return _distances(dmap.distance, float(ox), float(oy), float(oyaw), float(dmap.resolution),
                      pts)  # fmt: skip


@kernel
def _bilinear(dist, gx, gy):  # noqa: ANN001, ANN202 (numba kernel)
    """Bilinear distance ``d`` [m] and its derivatives ``dd/du``, ``dd/dv`` [m/cell] along the
    grid's columns and rows at continuous grid coordinates ``(gx, gy)`` [cells] of the
    (H, W) field ``dist``, and whether the point is inside it (else all 0).

    Cell centres sit at integer + 0.5 grid coordinates; with ``u = gx - 0.5 - floor(gx -
    0.5)`` (same for v)::

        d = (1-u)(1-v) d00 + u(1-v) d10 + (1-u) v d01 + u v d11
        dd/du = (1-v)(d10 - d00) + v (d11 - d01),  dd/dv = (1-u)(d01 - d00) + u (d11 - d10)
    """
    h, w = dist.shape
    ux, uy = gx - 0.5, gy - 0.5
    fx, fy = math.floor(ux), math.floor(uy)
    if not (0 <= fx < w - 1 and 0 <= fy < h - 1):
        return 0.0, 0.0, 0.0, False
    ix, iy = int(fx), int(fy)
    u, v = ux - fx, uy - fy
    d00, d10 = dist[iy, ix], dist[iy, ix + 1]
    d01, d11 = dist[iy + 1, ix], dist[iy + 1, ix + 1]
    a = d10 - d00
    b = d11 - d01
    d = d00 + u * a + v * (d01 - d00) + u * v * (b - a)
    du = a + v * (b - a)
    dv = (d01 - d00) + u * (d11 - d10 - d01 + d00)
    return d, du, dv, True


@kernel
def _distances(dist, ox, oy, oyaw, res, xy):  # noqa: ANN001, ANN202 (numba kernel)
    """(N,) bilinear distances [m] of the (H, W) field ``dist`` with its cell (0, 0) corner
    at ``(ox, oy)`` [m] turned by ``oyaw`` [rad], cells of ``res`` [m], at the (N, 2) world
    points ``xy`` [m], and (N,) bool inside."""
    n = xy.shape[0]
    co, so = math.cos(oyaw), math.sin(oyaw)
    d = np.zeros(n)
    inside = np.zeros(n, np.bool_)
    for i in range(n):
        dx, dy = xy[i, 0] - ox, xy[i, 1] - oy
        di, _, _, ok = _bilinear(dist, (co * dx + so * dy) / res, (-so * dx + co * dy) / res)
        d[i], inside[i] = di, ok
    return d, inside


def gauss_newton_level(
    dmap: DistanceMap,
    points: np.ndarray,
    pose: np.ndarray,
    truncation_m: float,
    max_iterations: int,
    tolerance_m: float = 1e-4,
    tolerance_rad: float = 1e-4,
    damping: float = 1e-6,
    planes: bool = False,
    anchor: np.ndarray | None = None,
    prior_var: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, float, int, int]:
    """Gauss-Newton on the truncated point-to-map distance at one level.

    With ``planes`` (and ``dmap.planes`` present) the residuals are point-to-line instead:
    each point is associated with the wall line ``(n, s)`` of the occupied cell nearest to its
    cell, ``r_i = n^T (q_i - s)`` (plus ``t^T (q_i - s)``, ``t = (-n_y, n_x)``, where the
    target is a point, not a line), inliers ``|r_i| < w`` with the cell within ``w`` of an
    occupied cell, and ``J_i = n^T dq_i/dxi`` (the association held fixed per iteration, as
    in point-to-plane ICP). This removes the cell-centre quantization of the distance field.

    Cost ``E(xi) = sum_i r_i^2`` over inliers (``r_i = d(q_i) < w``), with
    ``q_i = R(theta) p_i + t`` the world point of body point ``p_i`` and ``xi = (x, y, theta)``.
    The Jacobian of one residual (chain rule through the bilinear interpolation) is

        J_i = grad d(q_i)^T dq_i/dxi,  dq_i/dxi = [[1, 0, -sin(th) p_x - cos(th) p_y],
                                                  [0, 1,  cos(th) p_x - sin(th) p_y]]

    and each step solves ``(J^T J + lambda I) dxi = -J^T r`` (Kohlbrecher 2011, eq. 7-12).

    ``anchor`` (3,) and ``prior_var = (var_m, var_rad)`` [m^2, rad^2] add a Gaussian motion
    prior ``s2 (|t - a_t|^2 / var_m + (theta - a_theta)^2 / var_rad)`` to the cost (the MAP
    estimate with the residuals' variance ``s2``; a variance <= 0 drops that term): along
    directions the scan constrains well the scan decides; along one it barely constrains (a
    wall seen alone, a far pillar), the pose stays near the anchor instead of following the
    residuals' noise. The returned normal matrix is the scan's alone.

    Returns the pose (3,), the normal matrix J^T J (3, 3) and the sum of squares [m^2] and
    count of the residuals of the last iteration's inliers, and the iteration count. The
    iterations run in one compiled kernel (:func:`_gauss_newton_kernel`).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    use_planes = planes and dmap.planes is not None
    index, table = dmap.planes if use_planes else _NO_PLANES  # type: ignore[misc]
    ox, oy, oyaw = dmap.origin
    a = pose if anchor is None else anchor
    out = _gauss_newton_kernel(
        dmap.distance, float(ox), float(oy), float(oyaw), float(dmap.resolution),
        index, table, use_planes, pts[:, 0].copy(), pts[:, 1].copy(),
        float(pose[0]), float(pose[1]), float(pose[2]), float(truncation_m),
        int(max_iterations), float(tolerance_m), float(tolerance_rad), float(damping),
        float(a[0]), float(a[1]), float(a[2]), float(prior_var[0]), float(prior_var[1]),
    )  # fmt: skip
    x, y, th, acc, it = out
    hess = acc[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
    return np.array([x, y, float(wrap_angle(th))]), hess, float(acc[9]), int(acc[10]), int(it)


_NO_PLANES = (np.full((1, 1), -1, np.int32), np.zeros((5, 1), np.float32))


@kernel
def _add_residual(acc, j0, j1, j2, r):  # noqa: ANN001, ANN202 (numba kernel)
    """Add one residual ``r`` [m] with Jacobian row ``(j0, j1, j2)`` to the normal equations
    ``acc`` (11,): J^T J upper triangle (00, 01, 02, 11, 12, 22), J^T r (3), r^2, count."""
    acc[0] += j0 * j0
    acc[1] += j0 * j1
    acc[2] += j0 * j2
    acc[3] += j1 * j1
    acc[4] += j1 * j2
    acc[5] += j2 * j2
    acc[6] += j0 * r
    acc[7] += j1 * r
    acc[8] += j2 * r
    acc[9] += r * r
    acc[10] += 1.0


@kernel
def _gauss_newton_kernel(
    dist, ox, oy, oyaw, res, index, table, use_planes, px, py,
    x, y, th, trunc, max_it, tol_m, tol_rad, damping, ax, ay, ath, var_m, var_rad,
):  # fmt: skip  # noqa: ANN001, ANN202 (numba kernel; see gauss_newton_level)
    """The iterations of :func:`gauss_newton_level` as scalar loops over the points: the
    normal equations are accumulated point by point (:func:`_add_residual`) and the damped
    3x3 system solved by LU (a closed form loses the degenerate axis of a corridor to
    cancellation), with the prior term ``w (xi - a)`` added to the gradient and ``w`` to the
    diagonal, ``w = s2 / var`` (``s2`` the residual variance of the iteration, at least the
    map's quantization variance; ``var`` <= 0: no prior). Grid coordinates of a world point
    ``q``: ``g = R(-oyaw) (q - o) / res``; bilinear cells centre at ``g - 0.5``. Returns
    the pose, the last iteration's accumulator (see :func:`_add_residual`) and the iteration
    count."""
    h, w = dist.shape
    co, so = math.cos(oyaw), math.sin(oyaw)
    inv = 1.0 / res
    reach = int(math.ceil(trunc * inv))  # [cells] an occupied cell within trunc lies this close
    acc = np.zeros(11)
    it = 0
    for _ in range(max_it):
        it += 1
        c, s = math.cos(th), math.sin(th)
        acc[:] = 0.0
        for i in range(px.shape[0]):
            rx = c * px[i] - s * py[i]
            ry = s * px[i] + c * py[i]
            qx, qy = rx + x, ry + y
            gx = (co * (qx - ox) + so * (qy - oy)) * inv
            gy = (-so * (qx - ox) + co * (qy - oy)) * inv
            if use_planes:
                cx, cy = math.floor(gx), math.floor(gy)
                if not (0 <= cx < w and 0 <= cy < h):
                    continue
                icx, icy = int(cx), int(cy)
                if not dist[icy, icx] < trunc:
                    continue
                # the occupied cell nearest to this cell (its centre; raster order on ties)
                k = -1
                best = math.inf
                for jy in range(max(icy - reach, 0), min(icy + reach + 1, h)):
                    for jx in range(max(icx - reach, 0), min(icx + reach + 1, w)):
                        kk = index[jy, jx]
                        d2 = (jy - icy) ** 2 + (jx - icx) ** 2
                        if kk >= 0 and d2 < best:
                            best = d2
                            k = kk
                if k < 0:
                    continue
                nx, ny = table[0, k], table[1, k]
                ddx, ddy = qx - table[2, k], qy - table[3, k]
                wt = table[4, k]
                r1 = nx * ddx + ny * ddy
                if not abs(r1) < trunc:
                    continue
                _add_residual(acc, nx, ny, -nx * ry + ny * rx, r1)
                r2 = wt * (nx * ddy - ny * ddx)
                if wt > 0.0 and abs(r2) < trunc:
                    _add_residual(acc, -wt * ny, wt * nx, wt * (ny * ry + nx * rx), r2)
            else:
                # _bilinear written out: as a call (inline="always" too) the iterations
                # without planes took 20 % longer
                ux, uy = gx - 0.5, gy - 0.5
                fx, fy = math.floor(ux), math.floor(uy)
                if not (0 <= fx < w - 1 and 0 <= fy < h - 1):
                    continue
                ix, iy = int(fx), int(fy)
                u, v = ux - fx, uy - fy
                d00, d10 = dist[iy, ix], dist[iy, ix + 1]
                d01, d11 = dist[iy + 1, ix], dist[iy + 1, ix + 1]
                a = d10 - d00
                b = d11 - d01
                d = d00 + u * a + v * (d01 - d00) + u * v * (b - a)
                if not d < trunc:
                    continue
                du = a + v * (b - a)
                dv = (d01 - d00) + u * (d11 - d10 - d01 + d00)
                j0 = (co * du - so * dv) * inv
                j1 = (so * du + co * dv) * inv
                _add_residual(acc, j0, j1, -j0 * ry + j1 * rx, d)
        if acc[10] < 3.0:
            break
        s2 = max(acc[9] / max(acc[10] - 3.0, 1.0), res * res / 12.0)
        wm = s2 / var_m if var_m > 0.0 else 0.0  # the prior's weights
        wr = s2 / var_rad if var_rad > 0.0 else 0.0
        dm, dr = damping + wm, damping + wr
        mat = np.array([[acc[0] + dm, acc[1], acc[2]], [acc[1], acc[3] + dm, acc[4]],
                        [acc[2], acc[4], acc[5] + dr]])  # fmt: skip
        dth = (th - ath + math.pi) % (2.0 * math.pi) - math.pi
        grad = np.array([acc[6] + wm * (x - ax), acc[7] + wm * (y - ay), acc[8] + wr * dth])
        step = np.linalg.solve(mat, -grad)  # LU: exact for singular axes
        sx, sy, st = step[0], step[1], step[2]
        if not (math.isfinite(sx) and math.isfinite(sy) and math.isfinite(st)):
            break
        # guard against wild steps on flat residuals: at most a truncation width per step
        n = math.hypot(sx, sy)
        if n > trunc:
            sx *= trunc / n
            sy *= trunc / n
            st *= trunc / n
        x += sx
        y += sy
        th += st
        if math.hypot(sx, sy) < tol_m and abs(st) < tol_rad:
            break
    return x, y, th, acc, it


@kernel
def _candidate_scores(grid, base, ai, shift):  # noqa: ANN001, ANN202 (numba kernel)
    """(M,) mean of the flat score ``grid`` over each candidate's points: candidate m has the
    flat cell indices ``base[ai[m]]`` (``base`` (A, n)) shifted by ``shift[m]``."""
    n = base.shape[1]
    out = np.empty(ai.shape[0])
    for m in range(ai.shape[0]):
        row, sh = ai[m], shift[m]
        acc = 0.0
        for j in range(n):
            acc += grid[base[row, j] + sh]
        out[m] = acc / n
    return out


def percentile(values: np.ndarray, q: float) -> float:
    """``np.percentile(values, q)`` of (N,) values, N >= 1 (linear interpolation, the same
    arithmetic bit for bit) by a partial sort of the two order statistics it needs: 6 us
    instead of 87 for a scan's 683 ranges (most of a loop search's setup)."""
    n = values.shape[0]
    v = (q / 100.0) * (n - 1)
    lo = int(math.floor(v))
    hi = min(lo + 1, n - 1)
    t = v - lo
    part = np.partition(values, [lo, hi])
    a, b = float(part[lo]), float(part[hi])
    d = b - a
    return b - d * (1.0 - t) if t >= 0.5 else a + d * t


def correlative_search(
    dmap: DistanceMap,
    points: np.ndarray,
    prior: np.ndarray,
    linear_window_m: float,
    angular_window_rad: float,
    sigma_m: float = 0.07,
    depth: int = 3,
    beam: int = 12,
    angular_step_rad: float = 0.0,
    min_angular_step_rad: float = 0.004,
    min_score: float = 0.0,
) -> tuple[np.ndarray, float]:
    """Best pose in a window around ``prior`` by exhaustive-at-the-root, beam-pruned search.

    Score of a pose = mean over points of the per-cell score ``exp(-d^2 / 2 sigma^2)`` at the
    point's cell (Olson 2009). Translations are integer cell offsets; the root level evaluates
    every angle and every offset on a 2^depth-cell lattice with the max-pooled grid (an upper
    bound of all offsets it covers, Hess 2016); each finer level splits the kept candidates in
    four and keeps the ``beam`` best, down to single cells (``beam`` <= 0: exact depth-first
    branch and bound, pruning subtrees whose bound is below the best leaf or ``min_score``;
    returns the prior and score 0 when nothing beats ``min_score``). The angular step defaults to
    ``acos(1 - r^2 / (2 d_max^2))`` with d_max the 95th percentile point range.

    Parameters
    ----------
    points
        (N, 2) scan points in the body frame [m].
    prior
        (3,) initial pose (x [m], y [m], yaw [rad]) in the map's world frame.

    Returns
    -------
    The best pose (3,) and its score in [0, 1] (the prior and 0 for a scan without points).
    """
    if points.shape[0] == 0:
        return np.asarray(prior, dtype=float).copy(), 0.0
    res = dmap.resolution
    h, w = dmap.distance.shape
    if angular_step_rad <= 0.0:
        dmax = percentile(np.hypot(points[:, 0], points[:, 1]), 95.0)
        dmax = max(dmax, res)
        angular_step_rad = float(np.arccos(max(-1.0, 1.0 - res**2 / (2.0 * dmax**2))))
        angular_step_rad = max(angular_step_rad, min_angular_step_rad)
    na = int(np.ceil(angular_window_rad / angular_step_rad))
    angles = prior[2] + angular_step_rad * np.arange(-na, na + 1)
    lin = int(np.ceil(linear_window_m / res))
    top = 2**depth
    reach = lin + top  # [cells] the largest offset a candidate covers
    pad = 2 * reach + 2
    pyr = [lv.ravel() for lv in dmap.score_pyramid(sigma_m, depth, pad)]
    wp = w + 2 * pad
    root = np.arange(-lin, lin + 1, top)
    ox, oy = np.meshgrid(root, root, indexing="xy")
    offs = np.stack([ox.ravel(), oy.ravel()], axis=1)  # (T, 2) cell offsets (column, row)

    # per-angle flat indices of the point cells at the prior translation in the padded grids;
    # a point off the map goes to the middle of the zero pad's corner, which no offset leaves
    n = points.shape[0]
    parked = (pad // 2) * wp + pad // 2
    ca, sa = np.cos(angles)[:, None], np.sin(angles)[:, None]  # (A, 1)
    px, py = points[None, :, 0], points[None, :, 1]
    q = np.stack([ca * px - sa * py + prior[0], sa * px + ca * py + prior[1]], axis=-1)
    c = np.floor(dmap.to_grid_coords(q.reshape(-1, 2))).astype(np.intp).reshape(-1, n, 2)
    off_map = (c[..., 0] < 0) | (c[..., 0] >= w) | (c[..., 1] < 0) | (c[..., 1] >= h)
    base = np.where(off_map, parked, (c[..., 1] + pad) * wp + c[..., 0] + pad)  # (A, n)

    def scores(level: int, ai: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Mean level score of candidates (angle index ai (M,), cell offset off (M, 2))."""
        return _candidate_scores(pyr[level], base, ai, off[:, 1] * wp + off[:, 0])

    # root: every angle x every lattice offset, scored with the coarsest (max-pooled) grid
    ai = np.repeat(np.arange(angles.size), offs.shape[0])
    off = np.tile(offs, (angles.size, 1))
    sc = scores(depth, ai, off)
    if beam <= 0:
        # exact branch and bound (Hess 2016, Alg. 3): depth-first, best child first; a node
        # whose upper bound cannot beat the best leaf so far is pruned with its subtree
        best_sc, best_ai, best_off = min_score, -1, np.zeros(2, dtype=np.intp)
        order = np.argsort(sc)
        stack = [(depth, int(ai[i]), off[i], float(sc[i])) for i in order]
        while stack:
            level, a_i, o, bound = stack.pop()
            if bound <= best_sc:
                continue
            if level == 0:
                best_sc, best_ai, best_off = bound, a_i, o
                continue
            step = 2 ** (level - 1)
            kids = o[None, :] + np.array([[0, 0], [step, 0], [0, step], [step, step]])
            kids = kids[(np.abs(kids) <= lin).all(axis=1)]
            ks = scores(level - 1, np.full(len(kids), a_i), kids)
            for i in np.argsort(ks):
                if ks[i] > best_sc:
                    stack.append((level - 1, a_i, kids[i], float(ks[i])))
        if best_ai < 0:
            return np.asarray(prior, dtype=float).copy(), 0.0
        ai, off, sc = np.array([best_ai]), best_off[None, :], np.array([best_sc])
    for level in range(depth - 1, -1, -1) if beam > 0 else ():
        keep = np.argsort(sc)[::-1][:beam]
        ai, off = ai[keep], off[keep]
        step = 2**level
        kids = np.array([[0, 0], [step, 0], [0, step], [step, step]])
        ai = np.repeat(ai, 4)
        off = (off[:, None, :] + kids[None, :, :]).reshape(-1, 2)
        inwin = (np.abs(off) <= lin).all(axis=1)
        ai, off = ai[inwin], off[inwin]
        sc = scores(level, ai, off)
    best = int(np.argmax(sc))
    oyaw = dmap.origin[2]
    c, s = np.cos(oyaw), np.sin(oyaw)
    dx, dy = off[best] * res
    pose = np.array([prior[0] + c * dx - s * dy, prior[1] + s * dx + c * dy, angles[ai[best]]])
    pose[2] = float(wrap_angle(pose[2]))
    return pose, float(sc[best])


# ---------------------------------------------------------------------------------- matcher
class ScanMatcher:
    """Scan-to-map matcher seeded by a prior pose.

    Parameters
    ----------
    target
        The map to match against (a DistanceMap); may be replaced with ``set_target`` or
        passed per call (the SLAM's growing map).
    config
        Matcher settings.
    """

    def __init__(self, target: DistanceMap | None = None, config: MatcherConfig | None = None):
        self.target = target
        self.config = config or MatcherConfig()

    def set_target(self, target: DistanceMap) -> None:
        """Replace the map matched against."""
        self.target = target

    def match(
        self,
        points_body_xy: np.ndarray,
        prior_pose: np.ndarray,
        target: DistanceMap | None = None,
        linear_window_m: float = 0.0,  # [m] > 0 runs a correlative search first
        angular_window_rad: float = 0.0,  # [rad] half-width of the search's angle window
        prior_std: tuple[float, float] | None = None,  # [m, rad] std of the prior pose
        report_degeneracy: bool = False,
    ) -> ScanMatch:
        """Match a scan against the map.

        Parameters
        ----------
        points_body_xy
            (N, 2) scan endpoints projected into the horizontal plane, in the body frame [m]
            (the caller removes roll/pitch and drops floor, ceiling and no-return beams).
        prior_pose
            (3,) x [m], y [m], yaw [rad] of the body in the map's world frame (e.g. the EKF
            prediction at the scan's stamp).
        target
            Map to match against; defaults to ``self.target``.
        linear_window_m, angular_window_rad
            Half-widths of a correlative search window around the prior; 0 (default) goes
            straight to Gauss-Newton.
        prior_std
            (position, yaw) std of ``prior_pose`` (e.g. odometry's error since the last
            scan): Gauss-Newton then estimates the pose from the scan and this Gaussian prior
            (see :func:`gauss_newton_level`), and along a position direction the scan does
            not constrain (``min_information``) the pose is the prior's; None: from the scan
            alone. The covariance is the scan's alone (the caller has the prior's information).
        report_degeneracy
            Without a prior, also count the directions the scan does not constrain
            (``ScanMatch.n_degenerate``; e.g. to refuse a loop closure along a corridor).

        Returns
        -------
        ScanMatch with the pose and its covariance ``s * sigma^2 (J^T J)^-1`` (sigma^2 the
        residual variance of the finest level's inliers, at least res^2 / 12, the
        quantization variance of the map; s = ``covariance_scale``), floored and capped.
        """
        dmap = target if target is not None else self.target
        if dmap is None:
            raise ValueError("ScanMatcher.match: no target map")
        cfg = self.config
        pts = np.asarray(points_body_xy, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points_body_xy must be (N, 2), got {pts.shape}")
        pts = pts[np.isfinite(pts).all(axis=1)]
        pose = np.asarray(prior_pose, dtype=float).reshape(3).copy()
        search_score = float("nan")
        if linear_window_m > 0.0 or angular_window_rad > 0.0:
            sub = pts
            if pts.shape[0] > cfg.search_max_points:
                sub = pts[np.linspace(0, pts.shape[0] - 1, cfg.search_max_points).astype(int)]
            pose, search_score = correlative_search(
                dmap,
                sub,
                pose,
                linear_window_m,
                angular_window_rad,
                cfg.search_sigma_m,
                cfg.search_depth,
                cfg.search_beam,
                cfg.search_angular_step_rad,
                cfg.search_min_angular_step_rad,
            )
        iters = n_in = 0
        ssq = 0.0
        hess = np.zeros((3, 3))
        anchor = np.asarray(prior_pose, dtype=float).reshape(3)
        var = (0.0, 0.0) if prior_std is None else (prior_std[0] ** 2, prior_std[1] ** 2)
        for level, w in enumerate(cfg.truncation_m):
            pose, hess, ssq, n_in, it = gauss_newton_level(
                dmap,
                pts,
                pose,
                w,
                cfg.max_iterations,
                cfg.tolerance_m,
                cfg.tolerance_rad,
                cfg.damping,
                planes=cfg.planes and level == len(cfg.truncation_m) - 1,
                anchor=anchor,
                prior_var=var,
            )
            iters += it
        res = dmap.resolution
        sigma2 = max(ssq / max(n_in - 3, 1), res * res / 12.0)
        found = []
        if prior_std is not None or report_degeneracy:
            found = self._degenerate_directions(dmap, pts, pose, hess)
        # held to the prior: only with one (without, the pose and covariance are the scan's)
        degenerate = found if prior_std is not None else []
        for direction in degenerate:  # the scan does not see along it: keep the prior there
            pose[:2] -= direction * float(direction @ (pose[:2] - anchor[:2]))
        cov = self._covariance(hess, sigma2, degenerate)
        well = n_in >= max(cfg.min_inliers, 3) and np.linalg.cond(hess) < 1e8
        d, inside = _interp_distance(dmap, transform_points(pose, pts))
        point_scores = np.where(inside, np.exp(-0.5 * (d / cfg.search_sigma_m) ** 2), 0.0)
        score = float(point_scores.mean()) if point_scores.size else 0.0  # no returns: 0
        n_close = int(np.count_nonzero(inside & (d < cfg.inlier_distance_m)))
        return ScanMatch(
            pose=pose,
            covariance=cov,
            inlier_fraction=n_close / max(pts.shape[0], 1),
            rms_m=float(np.sqrt(ssq / max(n_in, 1))),
            iterations=iters,
            converged=bool(well),
            score=score,
            search_score=search_score,
            n_degenerate=len(found),
        )

    def _degenerate_directions(
        self, dmap: DistanceMap, pts: np.ndarray, pose: np.ndarray, hess: np.ndarray
    ) -> list[np.ndarray]:
        """Unit (2,) position directions that a match of (N, 2) body points ``pts`` at
        ``pose`` (3,) with normal matrix ``hess`` (3, 3) does not see: the smaller of the
        local information (``_position_information``) and the cost's curvature over
        ``information_step_m`` (``_sampled_curvature``) is below ``min_information``."""
        cfg = self.config
        local, vecs = _position_information(hess)
        sampled = _sampled_curvature(
            dmap, pts, pose, vecs, cfg.information_step_m, max(cfg.truncation_m)
        )
        info = np.minimum(local, sampled)
        return [vecs[:, i].copy() for i in range(2) if info[i] < cfg.min_information]

    def _covariance(
        self, hess: np.ndarray, sigma2: float, degenerate: Sequence[np.ndarray] = ()
    ) -> np.ndarray:
        """``s sigma^2 H^-1`` with its eigenvalues clipped to the configured std floor/cap;
        along each ``degenerate`` (2,) unit direction of the position, the cap."""
        cfg = self.config
        vals, vecs = np.linalg.eigh(hess + 1e-12 * np.eye(3))
        vals = np.maximum(vals, 1e-12)
        cov = (vecs / vals) @ vecs.T * (cfg.covariance_scale * sigma2)
        cov = 0.5 * (cov + cov.T)
        lo = np.array([cfg.min_std_m, cfg.min_std_m, cfg.min_std_rad]) ** 2
        cov[np.diag_indices(3)] += lo
        for direction in degenerate:
            cov[:2, :2] += cfg.max_std_m**2 * np.outer(direction, direction)
        # cap: clip eigenvalues at the max variance
        vals, vecs = np.linalg.eigh(cov)
        vals = np.minimum(vals, cfg.max_std_m**2)
        return (vecs * vals) @ vecs.T


def _position_information(hess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (2,) ascending and unit eigenvectors (2, 2) (columns) of a match's normal
    matrix ``hess`` (3, 3) for the position with the yaw marginalized out (the Schur
    complement ``H_tt - H_ta H_aa^-1 H_at``): the information per direction in unit-gradient
    residuals.

    Measured cause of its use: in a rack aisle the walls are parallel lines and the position
    along them is unobservable, but the ragged cells of a SLAM map and the wall-line fits of
    short windows leave one or two residuals' worth of information there (eigenvalue 0.7-5
    against 50-3000 across), enough for a 1-2 cm reported std while the match lags the truth
    by ~1 cm per scan; the filter believed it over the IMU and the rotor drag.
    """
    h_aa = hess[2, 2]
    schur = hess[:2, :2] - np.outer(hess[:2, 2], hess[2, :2]) / h_aa if h_aa > 0 else hess[:2, :2]
    vals, vecs = np.linalg.eigh(0.5 * (schur + schur.T))
    return np.maximum(vals, 0.0), vecs


def _sampled_curvature(
    dmap: DistanceMap,
    pts: np.ndarray,
    pose: np.ndarray,
    directions: np.ndarray,
    step_m: float,
    truncation_m: float,
) -> np.ndarray:
    """Curvature (K,) of the cost ``C = 0.5 sum_i min(d_i, w)^2`` of (N, 2) body points
    ``pts`` at ``pose`` (3,) along the K unit position directions (columns of ``directions``
    (2, K)), by central differences ``(C(+h) + C(-h) - 2 C(0)) / h^2`` with ``h = step_m``,
    the yaw held; points off the map count ``w``. In the units of ``J^T J`` (unit-gradient
    residuals), clipped at 0.

    A ragged row of wall cells along a straight wall gives each point a local gradient along
    the wall, and so information in ``J^T J``, but shifting the whole scan along it by a
    couple of cells leaves the sum of the residuals unchanged: the curvature over that scale
    is what the scan really holds.
    """
    k = directions.shape[1]
    offsets = np.concatenate([np.zeros((1, 2)), step_m * directions.T, -step_m * directions.T])
    world = transform_points(pose, pts)
    shifted = (world[None, :, :] + offsets[:, None, :]).reshape(-1, 2)
    d, inside = _interp_distance(dmap, shifted)
    d = np.where(inside, np.minimum(d, truncation_m), truncation_m).reshape(1 + 2 * k, -1)
    cost = 0.5 * np.sum(d * d, axis=1)
    curvature = (cost[1 : 1 + k] + cost[1 + k :] - 2.0 * cost[0]) / (step_m * step_m)
    return np.maximum(curvature, 0.0)


# ---------------------------------------------------------------------------------- synthetic
def raycast_occupied(
    occupied: np.ndarray,
    resolution: float,
    origin_xy: tuple[float, float],
    pose: np.ndarray,
    angles: np.ndarray,
    max_range_m: float,
    step_m: float | None = None,
) -> np.ndarray:
    """Ranges of beams marched through an occupancy mask (a simple test raycaster).

    Parameters
    ----------
    occupied
        (H, W) bool occupied cells, row 0 = origin row, grid yaw 0.
    pose
        (3,) sensor pose x [m], y [m], yaw [rad] in W.
    angles
        (n,) beam angles in the sensor frame [rad].

    Returns
    -------
    (n,) ranges [m]; nan where nothing is hit within ``max_range_m``.
    """
    step = step_m or 0.25 * resolution
    t = np.arange(step, max_range_m + step, step)
    a = pose[2] + angles
    xs = pose[0] + np.cos(a)[:, None] * t[None, :]
    ys = pose[1] + np.sin(a)[:, None] * t[None, :]
    ix = np.floor((xs - origin_xy[0]) / resolution).astype(np.intp)
    iy = np.floor((ys - origin_xy[1]) / resolution).astype(np.intp)
    h, w = occupied.shape
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    hit = np.zeros(ix.shape, dtype=bool)
    hit[ok] = occupied[iy[ok], ix[ok]]
    first = np.argmax(hit, axis=1)
    any_hit = hit[np.arange(hit.shape[0]), first]
    return np.where(any_hit, t[first], np.nan)


def synthetic_room(resolution: float = 0.05) -> tuple[np.ndarray, tuple[float, float]]:  # [m]
    """An (H, W) bool occupancy mask of a 12 m x 9 m room with an inner wall and pillars
    (origin (0, 0), yaw 0): an asymmetric test scene for the matcher. Returns (mask, origin).
    """
    w, h = int(round(12.0 / resolution)), int(round(9.0 / resolution))
    occ = np.zeros((h, w), dtype=bool)
    t = max(1, int(round(0.1 / resolution)))

    def box(x0: float, y0: float, x1: float, y1: float) -> None:
        c0, r0 = int(x0 / resolution), int(y0 / resolution)
        c1, r1 = int(np.ceil(x1 / resolution)), int(np.ceil(y1 / resolution))
        occ[r0:r1, c0:c1] = True

    occ[:t, :] = occ[-t:, :] = True
    occ[:, :t] = occ[:, -t:] = True
    box(4.0, 0.0, 4.1, 5.0)  # inner wall with a door gap above y = 5 m
    box(4.0, 6.2, 4.1, 9.0)
    box(7.5, 3.0, 8.1, 3.6)  # pillar
    box(9.5, 6.5, 10.5, 6.8)  # cabinet
    box(2.0, 7.0, 2.4, 7.4)  # column
    box(8.0, 0.0, 8.1, 1.5)  # a short wall jutting into the room
    return occ, (0.0, 0.0)


def measure_scan_match_scans_per_s(n_scans: int = 200, seed: int = 0) -> float:
    """Matches per second of the matcher alone on 683-beam scans (``quadnav bench``).

    Builds the synthetic room (5 cm cells), ray-casts URG-04LX-like scans (683 beams over 240
    deg, 5.6 m, 1 cm range noise) from random free poses, perturbs each initial guess by
    ~0.1 m and ~3 deg (normal, per axis), and times ``ScanMatcher.match`` over all scans.
    """
    rng = np.random.default_rng(seed)
    res = 0.05
    occ, org = synthetic_room(res)
    dmap = DistanceMap.from_occupied(occ, res, (org[0], org[1], 0.0))
    angles = np.linspace(-2.0944, 2.0944, 683)
    clearance = cv2.distanceTransform(np.where(occ, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)
    free_r, free_c = np.nonzero(clearance * res > 0.4)
    scans: list[np.ndarray] = []
    priors: list[np.ndarray] = []
    while len(scans) < n_scans:
        k = rng.integers(free_r.size)
        pose = np.array(
            [(free_c[k] + 0.5) * res, (free_r[k] + 0.5) * res, rng.uniform(-np.pi, np.pi)]
        )
        rng_ = raycast_occupied(occ, res, org, pose, angles, 5.6)
        rng_ = rng_ + rng.normal(0.0, 0.01, rng_.shape)
        ok = np.isfinite(rng_)
        if ok.sum() < 100:
            continue
        pts = np.stack([rng_[ok] * np.cos(angles[ok]), rng_[ok] * np.sin(angles[ok])], axis=1)
        scans.append(pts)
        priors.append(pose + np.array([*rng.normal(0.0, 0.1 / np.sqrt(2), 2), rng.normal(0, 0.05)]))
    matcher = ScanMatcher(dmap)
    matcher.match(scans[0], priors[0])  # warm-up
    t0 = time.perf_counter()
    for pts, prior in zip(scans, priors, strict=True):
        matcher.match(pts, prior)
    return n_scans / (time.perf_counter() - t0)
