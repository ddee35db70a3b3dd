"""Small floorplans the tests write: a walled room at 5 cm/cell, floor at 0 m, ceiling 2.6 m."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maps.environment import Environment
from maps.grid import OccupancyGrid
from maps.io import write_map


def write_walled_map(path: Path, states: np.ndarray, wall_cells: int = 4) -> Path:
    """Write ``states`` (H, W) (0 free, 100 occupied; the interior the test drew) with outer
    walls ``wall_cells`` thick as a map file at ``path``; returns the YAML path."""
    s = np.array(states, dtype=float)
    s[:wall_cells, :] = s[-wall_cells:, :] = 100
    s[:, :wall_cells] = s[:, -wall_cells:] = 100
    yaml_path, _ = write_map(path, OccupancyGrid.from_states(s, 0.05),
                             environment=Environment(0.0, 2.6))  # fmt: skip
    return yaml_path
