"""The world as it truly is: a floorplan's walls from floor to ceiling, and what the body hits.

:class:`World` joins an :class:`~maps.grid.OccupancyGrid` (the walls and obstacles, extruded
from the floor to the ceiling) and an :class:`~maps.environment.Environment` (floor and
ceiling heights, magnetic anomalies). It owns the exact ray caster the range sensors use and
answers collision queries for the vehicle's body: a vertical cylinder (a disc of ``radius_m``
spanning ``below_m`` under to ``above_m`` over the body origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maps.environment import Environment
from maps.grid import OccupancyGrid
from sim.raycast import RayCaster, distance_cells

SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True, slots=True)
class BodyShape:
    """The vehicle body for collision checks: a vertical cylinder around the body origin.

    Defaults from the paper's airframe: 450 x 450 x 200 mm (L x W x H), so a 0.225 m radius
    reaching the rotor tips and 0.1 m above and below the centre.
    """

    radius_m: float = 0.225  # [m] disc radius in the horizontal plane
    below_m: float = 0.1  # [m] extent below the body origin (landing gear)
    above_m: float = 0.1  # [m] extent above the body origin


@dataclass(frozen=True, slots=True)
class Collision:
    """The result of a collision query; ``any`` is True when the body touches something."""

    wall: bool  # the disc overlaps a blocked cell
    floor: bool  # the body's bottom is below the floor plane
    ceiling: bool  # the body's top is above the ceiling plane
    outside: bool  # the body origin is outside the grid
    clearance_m: float  # [m] horizontal distance from the origin to the nearest blocked cell:
    # exact below radius_m + sqrt(2) res, a lower bound beyond (inf with no blocked cell)

    @property
    def any(self) -> bool:
        """True for any contact (wall, floor, ceiling) or leaving the map."""
        return self.wall or self.floor or self.ceiling or self.outside


class World:
    """A 2.5D world: walls from floor to ceiling on an occupancy grid, plus planes.

    Parameters
    ----------
    grid
        The floorplan; occupied cells are walls and obstacles.
    environment
        Floor and ceiling heights and magnetic anomalies.
    unknown_is_obstacle
        Treat unknown cells as walls (for maps whose outside is unknown rather than free).
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        environment: Environment | None = None,
        unknown_is_obstacle: bool = False,
    ) -> None:
        self.grid = grid
        self.environment = environment if environment is not None else Environment()
        env = self.environment
        if not env.floor_z_m < env.ceiling_z_m:
            raise ValueError(
                f"floor_z_m {env.floor_z_m} must be below ceiling_z_m {env.ceiling_z_m}"
            )
        self.caster = RayCaster.from_grid(
            grid, env.floor_z_m, env.ceiling_z_m, unknown_is_obstacle=unknown_is_obstacle
        )
        self.blocked = self.caster.blocked.astype(bool)
        # distance from each cell centre to the nearest blocked cell centre [m]
        self._centre_dist = distance_cells(self.blocked) * np.float32(grid.resolution)
        ox, oy, oyaw = (float(v) for v in grid.origin)
        # world_to_grid of one point in floats (the collision check runs at 100 Hz)
        self._frame = (ox, oy, math.cos(oyaw), math.sin(oyaw))
        self._any_blocked = bool(self.blocked.any())

    # ------------------------------------------------------------------ queries
    @property
    def floor_z_m(self) -> float:
        """Floor plane height in W [m]."""
        return self.environment.floor_z_m

    @property
    def ceiling_z_m(self) -> float:
        """Ceiling plane height in W [m]."""
        return self.environment.ceiling_z_m

    def is_blocked(self, xy: np.ndarray) -> np.ndarray:
        """(...,) bool: True where the (..., 2) world points [m] fall in a blocked cell."""
        cells = self.grid.world_to_cell(xy)
        inside = self.grid.in_bounds(cells)
        out = np.zeros(cells.shape[:-1], dtype=bool)
        out[inside] = self.blocked[cells[inside][:, 1], cells[inside][:, 0]]
        return out

    def clearance(self, xy: np.ndarray) -> float:
        """Exact horizontal distance [m] from the point ``xy`` (2,) in W to the nearest blocked
        cell (0 inside one, inf when there is none nearby or at all).

        The distance field gives a lower bound: a blocked cell's nearest point is at least
        ``D - sqrt(2) res`` away when the point's cell centre is ``D`` from its centre. Cells
        within ``D + sqrt(2) res`` (an upper bound on the distance to the nearest one) are then
        measured exactly as point-to-square distances.
        """
        g = self.grid.world_to_grid(np.asarray(xy, dtype=float)[:2])
        res = self.grid.resolution
        ix, iy = int(math.floor(g[0])), int(math.floor(g[1]))
        h, w = self.blocked.shape
        if 0 <= ix < w and 0 <= iy < h:
            if self.blocked[iy, ix]:
                return 0.0
            d_centre = float(self._centre_dist[iy, ix])
            if not self._any_blocked:
                return math.inf
            reach = d_centre / res + SQRT2 + 1.0  # [cells] search radius
        else:  # outside the grid: search the whole grid (rare)
            if not self._any_blocked:
                return math.inf
            reach = float(h + w)
        return self._window_distance(g, reach) * res

    def _window_distance(self, g: np.ndarray, reach: float) -> float:
        """Distance [cells] from grid point g to the nearest blocked square within ``reach``."""
        h, w = self.blocked.shape
        x0 = max(int(math.floor(g[0] - reach)), 0)
        x1 = min(int(math.ceil(g[0] + reach)) + 1, w)
        y0 = max(int(math.floor(g[1] - reach)), 0)
        y1 = min(int(math.ceil(g[1] + reach)) + 1, h)
        if x0 >= x1 or y0 >= y1:
            return math.inf
        iy, ix = np.nonzero(self.blocked[y0:y1, x0:x1])
        if ix.size == 0:
            return math.inf
        ix = ix + x0
        iy = iy + y0
        dx = np.maximum(np.maximum(ix - g[0], g[0] - (ix + 1)), 0.0)
        dy = np.maximum(np.maximum(iy - g[1], g[1] - (iy + 1)), 0.0)
        return float(np.sqrt(dx * dx + dy * dy).min())

    def check_collision(self, position: np.ndarray, body: BodyShape | None = None) -> Collision:
        """Whether the body at ``position`` touches a wall, the floor or the ceiling.

        Parameters
        ----------
        position
            (3,) body origin in W [m].
        body
            The body's cylinder (defaults to :class:`BodyShape`).

        Notes
        -----
        Walls span the full height between floor and ceiling, so the wall test is planar: the
        disc collides when the exact distance from its centre to the nearest blocked cell is
        below ``radius_m``. The distance field answers almost every query at once (no blocked
        cell can be nearer than ``D - sqrt(2) res``); only near walls are cells measured.
        """
        body = body if body is not None else BodyShape()
        px, py, pz = (float(v) for v in position)
        res = self.grid.resolution
        ox, oy, c, s = self._frame
        dx, dy = px - ox, py - oy
        ix, iy = math.floor((c * dx + s * dy) / res), math.floor((c * dy - s * dx) / res)
        h, w = self.blocked.shape
        outside = not (0 <= ix < w and 0 <= iy < h)
        bound = -math.inf if outside else float(self._centre_dist[iy, ix]) - SQRT2 * res
        if bound > body.radius_m:
            clearance = bound  # a lower bound
            wall = False
        else:
            clearance = self.clearance(np.array([px, py]))
            wall = clearance < body.radius_m
        env = self.environment
        return Collision(
            wall=wall,
            floor=pz - body.below_m < env.floor_z_m,
            ceiling=pz + body.above_m > env.ceiling_z_m,
            outside=outside,
            clearance_m=clearance,
        )

    def collides(self, position: np.ndarray, body: BodyShape | None = None) -> bool:
        """True when the body at ``position`` (3,) [m] in W touches anything (see
        :meth:`check_collision`)."""
        return self.check_collision(position, body).any
