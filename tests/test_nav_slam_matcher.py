"""Scan matcher: recovers known offsets on a synthetic room; covariance shape; API checks."""

from __future__ import annotations

import numpy as np
import pytest

from nav.msgs import PoseMeasurement
from nav.slam.matcher import (
    DistanceMap,
    MatcherConfig,
    ScanMatcher,
    _position_information,
    _sampled_curvature,
    gauss_newton_level,
    measure_scan_match_scans_per_s,
    percentile,
    raycast_occupied,
    synthetic_room,
)

RES = 0.05  # [m]
TRUE = np.array([5.6, 4.1, 0.4])  # [m, m, rad] true scan pose in the room
ANGLES = np.linspace(-2.0944, 2.0944, 683)  # [rad] URG-04LX-like beams


@pytest.fixture(scope="module")
def room() -> tuple[DistanceMap, np.ndarray]:
    occ, org = synthetic_room(RES)
    dmap = DistanceMap.from_occupied(occ, RES, (org[0], org[1], 0.0))
    r = raycast_occupied(occ, RES, org, TRUE, ANGLES, 5.6)
    r = r + np.random.default_rng(0).normal(0.0, 0.01, r.shape)  # 1 cm range noise
    ok = np.isfinite(r)
    pts = np.stack([r[ok] * np.cos(ANGLES[ok]), r[ok] * np.sin(ANGLES[ok])], axis=1)
    return dmap, pts


def _err(pose: np.ndarray) -> tuple[float, float]:
    d = pose - TRUE
    return float(np.hypot(d[0], d[1])), float(abs((d[2] + np.pi) % (2 * np.pi) - np.pi))


@pytest.mark.parametrize(
    "offset",
    [(0.3, 0.0, 0.0), (0.0, -0.3, 0.0), (-0.21, 0.21, 0.0), (0.0, 0.0, np.radians(10)),
     (0.0, 0.0, -np.radians(10))],
)  # fmt: skip
def test_gauss_newton_recovers_offsets(room, offset) -> None:
    dmap, pts = room
    m = ScanMatcher(dmap).match(pts, TRUE + np.array(offset))
    pos, yaw = _err(m.pose)
    assert m.converged
    assert pos < 0.02 and yaw < np.radians(0.5), (offset, m.pose)


@pytest.mark.parametrize(
    "offset",
    [(0.3, 0.0, np.radians(10)), (-0.3, 0.2, -np.radians(10)), (0.1, -0.3, np.radians(10)),
     (-0.25, -0.25, -np.radians(8))],
)  # fmt: skip
def test_correlative_search_then_gauss_newton_recovers_offsets(room, offset) -> None:
    dmap, pts = room
    m = ScanMatcher(dmap).match(
        pts, TRUE + np.array(offset), linear_window_m=0.5, angular_window_rad=0.3
    )
    pos, yaw = _err(m.pose)
    assert pos < 0.02 and yaw < np.radians(0.5), (offset, m.pose)
    assert m.search_score > 0.3


def test_covariance_is_large_along_a_featureless_corridor() -> None:
    # two parallel walls along x: the along-corridor position is unobservable
    occ = np.zeros((60, 400), dtype=bool)
    occ[10, :] = True
    occ[50, :] = True
    dmap = DistanceMap.from_occupied(occ, RES)
    x = np.linspace(5.0, 15.0, 200)
    pts = np.concatenate([np.stack([x - 10.0, np.full_like(x, -0.99)], 1),
                          np.stack([x - 10.0, np.full_like(x, 1.01)], 1)])  # fmt: skip
    prior = np.array([10.0, 1.5 + 0.02, 0.01])
    m = ScanMatcher(dmap).match(pts, prior)
    cov = m.covariance
    assert np.allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    assert cov[0, 0] > 100 * cov[1, 1]  # along the corridor >> across it
    # wall cell centres at y = 0.525 and 2.525 m: the points at -0.99 and +1.01 m fit at 1.515
    assert abs(m.pose[1] - 1.515) < 1e-3 and abs(m.pose[2]) < 0.003
    # counted only when asked (a loop closure's match): one direction the scan does not see,
    # and the pose and covariance stay the scan's
    assert m.n_degenerate == 0
    asked = ScanMatcher(dmap).match(pts, prior, report_degeneracy=True)
    assert asked.n_degenerate == 1
    assert np.allclose(asked.pose, m.pose) and np.allclose(asked.covariance, m.covariance)


def test_a_room_scan_constrains_every_direction(room) -> None:
    dmap, pts = room
    m = ScanMatcher(dmap).match(pts, TRUE, linear_window_m=0.3, report_degeneracy=True)
    assert m.converged and m.n_degenerate == 0


def test_measurement_and_bad_input(room) -> None:
    dmap, pts = room
    m = ScanMatcher(dmap).match(pts, TRUE)
    meas = m.to_measurement(12.5)
    assert isinstance(meas, PoseMeasurement) and meas.stamp == 12.5
    assert meas.pose.shape == (3,) and meas.covariance.shape == (3, 3)
    std = np.sqrt(np.diag(meas.covariance))
    assert np.all(std < 0.05) and np.all(std > 0)
    with pytest.raises(ValueError):
        ScanMatcher(dmap).match(np.zeros((10, 3)), TRUE)
    with pytest.raises(ValueError):
        ScanMatcher().match(pts, TRUE)


@pytest.mark.parametrize("window", [0.0, 0.5])
def test_a_scan_without_returns_is_not_a_match(room, window) -> None:
    # every return beyond the match range (an open hall): no pose, not a crash
    dmap, _ = room
    m = ScanMatcher(dmap).match(np.zeros((0, 2)), TRUE, linear_window_m=window)
    assert not m.converged and m.score == 0.0
    assert np.allclose(m.pose, TRUE)


def test_benchmark_function_measures_a_rate() -> None:
    assert measure_scan_match_scans_per_s(n_scans=5, seed=1) > 0.0


def _corridor_with_face(n_face: int) -> tuple[DistanceMap, np.ndarray]:
    """Two walls along x and a short wall across them (a pillar's face) at x = 10 m; a scan
    of both walls and ``n_face`` points of that face seen 0.1 m farther along x."""
    occ = np.zeros((60, 400), dtype=bool)
    occ[10, :] = True
    occ[50, :] = True
    occ[26:30, 200] = True  # cell centres x = 10.025 m, y = 1.325 .. 1.475 m
    dmap = DistanceMap.from_occupied(occ, RES)
    x = np.linspace(-4.0, 4.0, 200)
    walls = np.concatenate([np.stack([x, np.full_like(x, -0.975)], 1),
                            np.stack([x, np.full_like(x, 1.025)], 1)])  # fmt: skip
    face = np.stack([np.full(n_face, 0.125), np.linspace(-0.175, -0.025, n_face)], 1)
    return dmap, np.concatenate([walls, face])


def test_motion_prior_holds_the_direction_the_scan_barely_constrains() -> None:
    # prior at x = 10.0: the 16 face points pull x to 9.9; the walls fix y and yaw
    dmap, pts = _corridor_with_face(16)
    prior = np.array([10.0, 1.5 + 0.03, 0.0])
    free = ScanMatcher(dmap).match(pts, prior)
    tight = ScanMatcher(dmap).match(pts, prior, prior_std=(0.005, 0.01))
    loose = ScanMatcher(dmap).match(pts, prior, prior_std=(10.0, 10.0))
    assert abs(free.pose[0] - 9.9) < 0.01  # the scan alone follows the face points
    assert abs(loose.pose[0] - free.pose[0]) < 0.002  # a weak prior changes nothing
    # MAP along x: 16 unit-gradient residuals against the prior's weight s2 / var, with s2
    # the quantization variance res^2 / 12 (the residuals are ~0): x = 10 - 0.1 * 16 / (16 + w)
    w = RES**2 / 12.0 / 0.005**2
    assert abs(tight.pose[0] - (10.0 - 0.1 * 16.0 / (16.0 + w))) < 0.003
    for m in (free, tight, loose):  # across the corridor the walls decide
        assert abs(m.pose[1] - 1.5) < 0.003 and abs(m.pose[2]) < 0.003
    # the covariance is the scan's alone, whatever the prior
    assert np.allclose(np.diag(tight.covariance), np.diag(free.covariance), rtol=0.2)


def test_a_direction_with_too_little_information_keeps_the_prior() -> None:
    # 4 face points: 4 residuals' worth of information along x, below min_information (10)
    dmap, pts = _corridor_with_face(4)
    prior = np.array([10.0, 1.5 + 0.03, 0.0])
    m = ScanMatcher(dmap).match(pts, prior, prior_std=(1.0, 1.0))
    assert abs(m.pose[0] - 10.0) < 1e-3  # along the corridor: the prior
    assert abs(m.pose[1] - 1.5) < 0.003  # across it: the walls
    assert m.covariance[0, 0] > 0.9 * ScanMatcher().config.max_std_m ** 2  # no information
    assert m.covariance[1, 1] < 1e-3
    # with the check off, the four points decide x
    for m in (
        ScanMatcher(dmap, config=MatcherConfig(min_information=0.0)).match(
            pts, prior, prior_std=(1.0, 1.0)
        ),
        ScanMatcher(dmap).match(pts, prior),  # without a motion prior, the scan alone
    ):
        assert abs(m.pose[0] - 9.9) < 0.01


def test_sampled_curvature_counts_the_points_a_shift_moves_off_their_wall() -> None:
    # at the pose where every point lies on a cell row (d = 0), a shift of h moves each point
    # that is not along its wall to d = h: curvature (2 * 0.5 n h^2) / h^2 = n
    dmap, pts = _corridor_with_face(16)
    pose = np.array([9.9, 1.5, 0.0])
    k = _sampled_curvature(dmap, pts, pose, np.eye(2), 0.1, 0.2)
    assert abs(k[0] - 16.0) < 0.5  # along x only the 16 face points leave their wall
    assert k[1] > 400.0  # across: the 400 wall points (and the face's ends)


def test_a_ragged_wall_row_gives_no_information_along_itself() -> None:
    # walls along x drawn as cell rows that step randomly between two rows (a SLAM map's
    # walls); the scan sees straight walls. Gauss-Newton's local normal matrix finds tens of
    # residuals' worth of information along x, the cost over two cells none: with a motion
    # prior the match keeps the prior along x and reports no information there
    rng = np.random.default_rng(0)
    occ = np.zeros((60, 400), dtype=bool)
    cols = np.arange(400)
    occ[10 + rng.integers(0, 2, 400), cols] = True
    occ[50 + rng.integers(0, 2, 400), cols] = True
    dmap = DistanceMap.from_occupied(occ, RES)
    x = np.linspace(-4.0, 4.0, 200)
    pts = np.concatenate([np.stack([x, np.full_like(x, -0.95)], 1),
                          np.stack([x, np.full_like(x, 1.05)], 1)])  # fmt: skip
    pts += rng.normal(0.0, 0.01, pts.shape)
    prior = np.array([10.0, 1.5, 0.0])
    pose, hess, *_ = gauss_newton_level(dmap, pts, prior, 0.05, 10, planes=True)
    local, vecs = _position_information(hess)
    assert abs(vecs[0, 0]) > 0.99 and local[0] > 2.0 * MatcherConfig().min_information
    assert _sampled_curvature(dmap, pts, pose, vecs, 0.1, 0.2)[0] < 1.0
    m = ScanMatcher(dmap).match(pts, prior + np.array([0.0, 0.02, 0.0]), prior_std=(0.005, 0.003))
    assert abs(m.pose[0] - 10.0) < 1e-3 and abs(m.pose[1] - 1.5) < 0.01
    assert m.covariance[0, 0] > 0.9 * MatcherConfig().max_std_m ** 2


def test_percentile_is_numpys_bit_for_bit():
    """The partial-sort percentile of the search's angular step equals np.percentile."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        values = rng.exponential(size=int(rng.integers(1, 800))) * rng.uniform(0.1, 30.0)
        for q in (0.0, 5.0, 50.0, 95.0, 100.0, float(rng.uniform(0.0, 100.0))):
            assert percentile(values, q) == np.percentile(values, q)


def test_position_information_marginalizes_the_yaw() -> None:
    """Normal matrix H = [[4, 0, 2], [0, 9, 0], [2, 0, 2]]: x is correlated with the yaw, y
    is not. With the yaw unknown, the information left on the position is the Schur
    complement H_tt - H_ta H_aa^-1 H_at = [[4 - 2 * 2 / 2, 0], [0, 9]] = diag(2, 9): part of
    what the residuals say about x is spent on the yaw (adding it instead would report more
    information than the scan holds, and hide a degenerate direction)."""
    hess = np.array([[4.0, 0.0, 2.0], [0.0, 9.0, 0.0], [2.0, 0.0, 2.0]])
    vals, vecs = _position_information(hess)
    np.testing.assert_allclose(vals, [2.0, 9.0], rtol=1e-12)
    assert abs(vecs[0, 0]) > 1 - 1e-12  # the weak direction is x
    # a rotated copy: the same information along the rotated axes
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    vals_r, vecs_r = _position_information(rot @ hess @ rot.T)
    np.testing.assert_allclose(vals_r, [2.0, 9.0], rtol=1e-12)
    assert abs(vecs_r[:, 0] @ np.array([c, s])) > 1 - 1e-9
