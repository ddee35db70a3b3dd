"""Map quality against the true floorplan: coverage, precision and recall.

The built map and the true floorplan may have different grids (origin, size, even yaw); every
comparison looks the built map up at the world positions of the true cells' centres.

- *Reachable free area*: the true free cells the vehicle's body can reach from the start: the
  union of the discs of ``robot_radius_m`` centred at the free cells where such a disc fits
  and that connect (4-neighbours) to the start (a gap narrower than the vehicle, behind a desk,
  is free but not reachable). With radius 0: the free cells 4-connected to the start cell.
- ``coverage``: fraction of the reachable free area that the built map marks free.
- ``map_precision``: fraction of the built map's occupied cells lying within one cell of a
  true occupied cell.
- ``map_recall``: of the true wall cells bordering the reachable free area that the built map
  observed (within one cell of an observed cell), the fraction mapped occupied within one cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
_BOX = np.ones((3, 3), np.uint8)


def reachable_free(
    truth: OccupancyGrid,
    start_xy: np.ndarray,
    robot_radius_m: float = 0.0,  # [m]
) -> np.ndarray:
    """(H, W) bool true free cells the vehicle's disc reaches from ``start_xy`` (2,) [m]
    (module docstring); the disc fits where a cell centre is farther than the radius from
    every non-free cell centre. The start itself must be such a centre (it is where the
    vehicle stands); otherwise nothing is reachable."""
    free = truth.free_mask()
    fit = free
    if robot_radius_m > 0.0:
        dist = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        fit = dist * truth.resolution > robot_radius_m
    _, labels = cv2.connectedComponents(fit.astype(np.uint8), connectivity=4)
    ix, iy = truth.world_to_cell(np.asarray(start_xy, dtype=float))
    if not truth.in_bounds(np.array([ix, iy])) or not fit[iy, ix]:
        return np.zeros(free.shape, bool)
    centres = labels == labels[iy, ix]
    if robot_radius_m <= 0.0:
        return centres
    r = int(math.ceil(robot_radius_m / truth.resolution))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(centres.astype(np.uint8), disc).astype(bool) & free


def _states_at_true_cells(built: OccupancyGrid, truth: OccupancyGrid) -> np.ndarray:
    """(H, W) built-map states at the true grid's cell centres (UNKNOWN outside ``built``).

    When the two grids share their lattice (the maps built in flight do: docs/slam.md,
    "Session 16"), the overlap is one slice; otherwise every centre is looked up. Measured
    cause: the lookup of every centre at 1 Hz took 11 % of a whole office explore."""
    shift = _lattice_shift(built, truth)
    if shift is None:
        iy, ix = np.mgrid[0 : truth.height, 0 : truth.width]
        return built.state_at(truth.cell_to_world(np.stack([ix, iy], axis=-1)))
    dx, dy = shift
    out = np.full((truth.height, truth.width), UNKNOWN, dtype=np.int8)
    x0, x1 = max(0, -dx), min(truth.width, built.width - dx)
    y0, y1 = max(0, -dy), min(truth.height, built.height - dy)
    if x0 < x1 and y0 < y1:
        out[y0:y1, x0:x1] = built.states()[y0 + dy : y1 + dy, x0 + dx : x1 + dx]
    return out


def _lattice_shift(built: OccupancyGrid, truth: OccupancyGrid) -> tuple[int, int] | None:
    """(dx, dy) [cells] with true cell (ix, iy) = built cell (ix + dx, iy + dy) when both
    grids are axis-aligned with the same cells on one lattice; None otherwise."""
    res = truth.resolution
    if built.origin[2] != 0.0 or truth.origin[2] != 0.0 or abs(built.resolution - res) > 1e-9 * res:
        return None
    shift = ((truth.origin[0] - built.origin[0]) / res, (truth.origin[1] - built.origin[1]) / res)
    cells = (round(shift[0]), round(shift[1]))
    if abs(shift[0] - cells[0]) > 1e-6 or abs(shift[1] - cells[1]) > 1e-6:
        return None
    return cells


@dataclass(frozen=True)
class MapQuality:
    """Quality figures of a built map (fractions in [0, 1]; nan when undefined)."""

    coverage: float
    map_precision: float
    map_recall: float


class MapScorer:
    """Scores built maps against one true floorplan and start (precomputes the truth side).

    Parameters
    ----------
    truth
        The true floorplan.
    start_xy
        (2,) start position [m]: defines the reachable free area.
    robot_radius_m
        Vehicle radius [m]: the reachable free area is what its body can reach (0: every free
        cell connected to the start).
    """

    def __init__(
        self, truth: OccupancyGrid, start_xy: np.ndarray, robot_radius_m: float = 0.0
    ) -> None:
        self.truth = truth
        self.reachable = reachable_free(truth, start_xy, robot_radius_m)
        occ = truth.occupied_mask()
        near_reach = cv2.dilate(self.reachable.astype(np.uint8), _CROSS).astype(bool)
        self.boundary_walls = occ & near_reach  # walls bordering the reachable area
        self.true_occ_dilated = cv2.dilate(occ.astype(np.uint8), _BOX).astype(bool)
        self.n_reachable = int(self.reachable.sum())

    def coverage(self, built: OccupancyGrid) -> float:
        """Fraction of the reachable free area the built map marks free."""
        return self._coverage(_states_at_true_cells(built, self.truth))

    def _coverage(self, states: np.ndarray) -> float:
        if self.n_reachable == 0:
            return float("nan")
        return float(np.count_nonzero((states == FREE) & self.reachable) / self.n_reachable)

    def score(self, built: OccupancyGrid) -> MapQuality:
        """Coverage, precision and recall of ``built``."""
        states = _states_at_true_cells(built, self.truth)
        coverage = self._coverage(states)
        # precision: built occupied cells (at their own centres) near a true wall
        occ_cells = np.argwhere(built.occupied_mask())  # (k, 2) rows (iy, ix)
        if len(occ_cells):
            centres = built.cell_to_world(occ_cells[:, ::-1])
            tc = self.truth.world_to_cell(centres)
            inside = self.truth.in_bounds(tc)
            near = np.zeros(len(tc), bool)
            near[inside] = self.true_occ_dilated[tc[inside, 1], tc[inside, 0]]
            precision = float(near.mean())
        else:
            precision = float("nan")
        # recall: observed boundary walls mapped occupied within one cell
        built_occ = cv2.dilate((states == OCCUPIED).astype(np.uint8), _BOX).astype(bool)
        observed = cv2.dilate((states != UNKNOWN).astype(np.uint8), _BOX).astype(bool)
        seen = self.boundary_walls & observed
        recall = float((built_occ & seen).sum() / seen.sum()) if seen.any() else float("nan")
        return MapQuality(coverage, precision, recall)
