"""Sub-cell wall lines (mapper.surface_planes) and point-to-line matching: unbiased walls."""

from __future__ import annotations

import numpy as np

from nav.slam.mapper import LogOddsMapper, MapperConfig
from nav.slam.matcher import ScanMatcher, raycast_occupied, synthetic_room

RES = 0.05  # [m]


def _noisy_scan(
    occ: np.ndarray, pose: np.ndarray, rng: np.random.Generator, rel_noise: float = 0.01
) -> np.ndarray:
    """(n, 2) body-frame endpoints of a 683-beam scan with range noise of 1 % of the range."""
    angles = np.linspace(-2.0944, 2.0944, 683)
    r = raycast_occupied(occ, RES, (0.0, 0.0), pose, angles, 5.6, step_m=0.002)
    r = r + rng.normal(0.0, 1.0, r.shape) * np.maximum(0.01, rel_noise * r)
    ok = np.isfinite(r)
    return np.stack([r[ok] * np.cos(angles[ok]), r[ok] * np.sin(angles[ok])], axis=1)


def test_wall_line_recovers_a_sub_cell_surface() -> None:
    # a straight wall at y = 2.537 m (inside a cell, 1.3 cm above its centre), endpoints with
    # 2 cm noise across it: the lines of its occupied cells pass within 3 mm of it
    rng = np.random.default_rng(0)
    m = LogOddsMapper(MapperConfig(resolution_m=RES), (0.0, 0.0), (5.0, 5.0))
    y_wall = 2.537
    for _ in range(20):
        x = rng.uniform(1.0, 4.0, 300)
        pts = np.stack([x - 2.5, y_wall + rng.normal(0.0, 0.02, x.size) - 0.5], axis=1)
        m.update(np.array([2.5, 0.5, 0.0]), pts)
    dmap = m.distance_map()
    assert dmap.planes is not None
    index, table = dmap.planes
    # the wall's occupied cells along x = 2.0 .. 3.0
    cols = np.arange(int(2.0 / RES), int(3.0 / RES))
    row = int(y_wall / RES)
    k = index[row, cols]
    assert np.all(k >= 0) and np.all(index[row - 3, cols] == -1)
    ny, py, wt = table[1, k], table[3, k], table[4, k]
    assert np.all(np.abs(ny) > 0.995)  # within 0.1 rad of the true normal (3x3 window)
    assert np.all(wt == 0.0)  # lines, not points
    assert np.max(np.abs(py - y_wall)) < 0.003


def test_point_to_line_matching_is_unbiased_with_range_noise() -> None:
    # map the synthetic room from known poses with noisy (1 % of range) scans, then match new
    # noisy scans from offset priors: the point-to-line finest level recovers the poses
    # within 1 cm / 2 mrad on average
    rng = np.random.default_rng(1)
    occ, _ = synthetic_room(RES)
    m = LogOddsMapper(MapperConfig(resolution_m=RES), (0.0, 0.0), (12.0, 9.0))
    poses = [np.array([x, y, a]) for x, y, a in [(2.0, 2.0, 0.3), (6.0, 2.5, 1.2),
                                                 (10.0, 4.5, 2.5), (6.0, 7.5, -2.0),
                                                 (2.5, 5.0, -0.7)]]  # fmt: skip
    for pose in poses:
        for _ in range(8):
            m.update(pose, _noisy_scan(occ, pose, rng))
    dmap = m.distance_map()
    matcher = ScanMatcher(dmap)
    errs = []
    for pose in poses:
        pts = _noisy_scan(occ, pose, rng)
        prior = pose + np.array([0.06, -0.05, 0.03])
        got = matcher.match(pts, prior).pose
        errs.append([np.hypot(*(got[:2] - pose[:2])), abs(got[2] - pose[2])])
    errs = np.array(errs)
    assert errs[:, 0].mean() < 0.01
    assert errs[:, 1].mean() < 0.002
