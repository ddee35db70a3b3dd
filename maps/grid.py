"""OccupancyGrid: a 2D grid of occupancy probabilities anchored in the world frame.

Conventions (those of ROS ``nav_msgs/OccupancyGrid``):

- ``prob[iy, ix]`` is the occupancy probability of the cell in row ``iy`` and column ``ix``;
  row 0 is the row at the origin (lowest y in the grid frame), so the array is the map image
  flipped upside down. ``nan`` marks an unknown cell.
- ``origin = (x, y, yaw)`` is the world pose of the corner of cell (0, 0) (its lower-left
  corner in the grid frame); the grid frame's x axis runs along columns, y along rows.
- A cell is occupied when ``prob > occupied_thresh``, free when ``prob < free_thresh`` and
  unknown otherwise (or when ``nan``): strict inequalities, exactly as ROS map_server
  (``image_loader.cpp``) and nav2 (``map_io.cpp``) classify ``occ`` of an image pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FREE = 0  # cell state: free (value as in nav_msgs/OccupancyGrid)
OCCUPIED = 100  # cell state: occupied
UNKNOWN = -1  # cell state: unknown


@dataclass
class OccupancyGrid:
    """Occupancy probabilities on a regular grid.

    Parameters
    ----------
    prob
        (H, W) float occupancy probability in [0, 1]; nan = unknown. Row 0 is the origin row.
    resolution
        Cell edge length [m/cell], > 0.
    origin
        (x [m], y [m], yaw [rad]) world pose of the corner of cell (0, 0).
    occupied_thresh, free_thresh
        Classification thresholds on ``prob`` (map_server defaults 0.65 and 0.196); a cell is
        occupied when ``prob > occupied_thresh`` and free when ``prob < free_thresh``.
    """

    prob: np.ndarray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196

    def __post_init__(self) -> None:
        self.prob = np.asarray(self.prob, dtype=np.float32)
        if self.prob.ndim != 2 or self.prob.size == 0:
            raise ValueError(f"prob must be a non-empty 2D array, got shape {self.prob.shape}")
        if not self.resolution > 0:
            raise ValueError(f"resolution must be > 0, got {self.resolution}")
        self.origin = tuple(float(v) for v in self.origin)  # type: ignore[assignment]

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_states(
        cls,
        states: np.ndarray,
        resolution: float,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> OccupancyGrid:
        """Build a grid from (H, W) cell states FREE / OCCUPIED / UNKNOWN."""
        states = np.asarray(states)
        prob = np.full(states.shape, np.nan, dtype=np.float32)
        prob[states == FREE] = 0.0
        prob[states == OCCUPIED] = 1.0
        return cls(prob, resolution, origin)

    @classmethod
    def empty(
        cls,
        width: int,
        height: int,
        resolution: float,
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> OccupancyGrid:
        """An all-unknown grid of ``height`` rows and ``width`` columns."""
        return cls(np.full((height, width), np.nan, dtype=np.float32), resolution, origin)

    # ------------------------------------------------------------------ shape
    @property
    def height(self) -> int:
        """Number of rows [cells]."""
        return int(self.prob.shape[0])

    @property
    def width(self) -> int:
        """Number of columns [cells]."""
        return int(self.prob.shape[1])

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the grid [m]."""
        return self.width * self.resolution, self.height * self.resolution

    # ------------------------------------------------------------------ states
    def states(self) -> np.ndarray:
        """(H, W) int8 cell states: FREE (0), OCCUPIED (100) or UNKNOWN (-1)."""
        out = np.full(self.prob.shape, UNKNOWN, dtype=np.int8)
        with np.errstate(invalid="ignore"):
            out[self.free_mask()] = FREE
            out[self.occupied_mask()] = OCCUPIED
        return out

    def occupied_mask(self) -> np.ndarray:
        """(H, W) bool, True where the cell is occupied (``prob > occupied_thresh``, compared in
        float64 so that a threshold is not rounded to float32)."""
        with np.errstate(invalid="ignore"):
            return self.prob > np.float64(self.occupied_thresh)

    def free_mask(self) -> np.ndarray:
        """(H, W) bool, True where the cell is free (``prob < free_thresh``, in float64)."""
        with np.errstate(invalid="ignore"):
            return self.prob < np.float64(self.free_thresh)

    def unknown_mask(self) -> np.ndarray:
        """(H, W) bool, True where the cell is neither free nor occupied."""
        return ~(self.occupied_mask() | self.free_mask())

    # ------------------------------------------------------------------ frames
    def world_to_grid(self, xy: np.ndarray) -> np.ndarray:
        """World points to continuous grid coordinates.

        Parameters
        ----------
        xy
            (..., 2) points in W [m].

        Returns
        -------
        (..., 2) (column, row) coordinates in cells; cell (ix, iy) spans [ix, ix+1) x [iy, iy+1).
        """
        xy = np.asarray(xy, dtype=float)
        ox, oy, oyaw = self.origin
        dx = xy[..., 0] - ox
        dy = xy[..., 1] - oy
        c, s = np.cos(oyaw), np.sin(oyaw)
        gx = (c * dx + s * dy) / self.resolution
        gy = (-s * dx + c * dy) / self.resolution
        return np.stack([gx, gy], axis=-1)

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """World points to integer cell indices.

        Parameters
        ----------
        xy
            (..., 2) points in W [m].

        Returns
        -------
        (..., 2) int64 (ix, iy) = (column, row); may lie outside the grid (see ``in_bounds``).
        """
        return np.floor(self.world_to_grid(xy)).astype(np.int64)

    def cell_to_world(self, cells: np.ndarray) -> np.ndarray:
        """Cell indices to the world position of the cell centres.

        Parameters
        ----------
        cells
            (..., 2) (ix, iy) cell indices (int or float grid coordinates of the corner).

        Returns
        -------
        (..., 2) centres in W [m].
        """
        return self.grid_to_world(np.asarray(cells, dtype=float) + 0.5)

    def grid_to_world(self, g: np.ndarray) -> np.ndarray:
        """Continuous grid coordinates (..., 2) [cells] to world points (..., 2) [m]."""
        g = np.asarray(g, dtype=float) * self.resolution
        ox, oy, oyaw = self.origin
        c, s = np.cos(oyaw), np.sin(oyaw)
        x = ox + c * g[..., 0] - s * g[..., 1]
        y = oy + s * g[..., 0] + c * g[..., 1]
        return np.stack([x, y], axis=-1)

    def in_bounds(self, cells: np.ndarray) -> np.ndarray:
        """(...,) bool, True where the (..., 2) cell indices (ix, iy) lie inside the grid."""
        cells = np.asarray(cells)
        return (
            (cells[..., 0] >= 0)
            & (cells[..., 0] < self.width)
            & (cells[..., 1] >= 0)
            & (cells[..., 1] < self.height)
        )

    def state_at(self, xy: np.ndarray) -> np.ndarray:
        """(...,) int8 cell state at world points (..., 2) [m]; UNKNOWN outside the grid."""
        cells = self.world_to_cell(xy)
        inside = self.in_bounds(cells)
        out = np.full(cells.shape[:-1], UNKNOWN, dtype=np.int8)
        states = self.states()
        out[inside] = states[cells[inside][:, 1], cells[inside][:, 0]]
        return out

    # ------------------------------------------------------------------ geometry
    def distance_field(self) -> np.ndarray:
        """(H, W) float32 Euclidean distance from each cell centre to the nearest occupied
        cell centre [m] (OpenCV exact distance transform); inf when there is no occupied cell.
        """
        occ = self.occupied_mask()
        if not occ.any():
            return np.full(occ.shape, np.inf, dtype=np.float32)
        src = np.where(occ, 0, 255).astype(np.uint8)
        dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        return dist * np.float32(self.resolution)

    def inflate(self, radius_m: float) -> np.ndarray:
        """(H, W) bool mask of cells within ``radius_m`` [m] of an occupied cell (occupied
        cells included): the configuration-space obstacles of a disc of that radius.
        """
        return self.distance_field() <= radius_m

    def window(self, x0: int, y0: int, x1: int, y1: int) -> OccupancyGrid:
        """The sub-grid of cell columns [x0, x1) and rows [y0, y1), clipped to the grid: a
        view of the same probabilities, resolution and thresholds, its origin at the window's
        first cell corner."""
        x0, y0 = max(int(x0), 0), max(int(y0), 0)
        x1, y1 = min(int(x1), self.width), min(int(y1), self.height)
        ox, oy = self.grid_to_world(np.array([float(x0), float(y0)]))
        return OccupancyGrid(
            self.prob[y0:y1, x0:x1],
            self.resolution,
            (float(ox), float(oy), self.origin[2]),
            self.occupied_thresh,
            self.free_thresh,
        )

    def region(self, x0: int, y0: int, x1: int, y1: int) -> OccupancyGrid:
        """The cells of columns [x0, x1) and rows [y0, y1) (x1 > x0, y1 > y0), unknown where
        the grid does not reach (a map built in flight does not reach everywhere yet): a copy,
        its origin at the region's first cell corner."""
        if x1 <= x0 or y1 <= y0:
            raise ValueError(f"empty region [{x0}, {x1}) x [{y0}, {y1})")
        prob = np.full((y1 - y0, x1 - x0), np.nan, dtype=np.float32)
        cx0, cy0 = max(x0, 0), max(y0, 0)
        cx1, cy1 = min(x1, self.width), min(y1, self.height)
        if cx1 > cx0 and cy1 > cy0:
            prob[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0] = self.prob[cy0:cy1, cx0:cx1]
        ox, oy = self.grid_to_world(np.array([float(x0), float(y0)]))
        return OccupancyGrid(prob, self.resolution, (float(ox), float(oy), self.origin[2]),
                             self.occupied_thresh, self.free_thresh)  # fmt: skip

    def copy(self) -> OccupancyGrid:
        """A deep copy (the probability array is copied)."""
        return OccupancyGrid(
            self.prob.copy(), self.resolution, self.origin, self.occupied_thresh, self.free_thresh
        )
