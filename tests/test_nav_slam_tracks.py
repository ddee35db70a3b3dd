"""The laser-only front end with delayed decisions (nav/slam/tracks.py)."""

from __future__ import annotations

import numpy as np

from nav.slam.matcher import _interp_distance, raycast_occupied, synthetic_room
from nav.slam.offline import SlamConfig, SubmapSlam, scan_points
from nav.slam.posegraph import compose, relative_pose
from nav.slam.tracks import TrackedFrontEnd, scan_field, visible_points

RES = 0.05
ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 181)  # a 180-deg scanner, as the CARMEN logs'


def _scans(poses: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    occ, org = synthetic_room(RES)
    out = []
    for pose in poses:
        r = raycast_occupied(occ, RES, org, pose, ANGLES, 8.0, step_m=0.005)
        out.append(scan_points(np.where(np.isfinite(r), r, 80.0), ANGLES, 0.05, 25.0))
    return out


def test_scan_field_is_zero_on_the_points_and_grows_away() -> None:
    pts = np.array([[1.0, 0.0], [1.0, 0.5], [2.0, -1.0]])
    field = scan_field(pts, RES)
    d, inside = _interp_distance(field, np.array([[1.0, 0.0], [1.3, 0.0]]))
    assert inside.all()
    assert d[0] < RES  # bilinear between cell centres: within a cell of the point
    assert abs(d[1] - 0.3) < 0.06


def test_visible_points_are_in_the_field_of_view_and_short_of_the_beams() -> None:
    angles = np.linspace(-np.pi / 2, np.pi / 2, 5)  # -90, -45, 0, 45, 90 deg
    ranges = np.full(5, 2.0)
    pts = np.array([[1.0, 0.0], [2.2, 0.0], [2.5, 0.0], [-1.0, 0.0], [0.0, 1.5]])
    vis = visible_points(pts, ranges, angles, slack_m=0.3)
    assert vis.tolist() == [True, True, False, False, True]


def test_a_given_pose_is_inserted_as_is() -> None:
    slam = SubmapSlam(SlamConfig())
    (pts, kinds), (pts2, kinds2) = _scans(np.array([[2.0, 4.0, 0.0], [2.5, 4.0, 0.1]]))
    slam.add_scan(0.0, pts, kinds, pose=np.zeros(3))
    given = np.array([0.3, -0.2, 0.05])  # not where the scan matches
    slam.add_scan(0.1, pts2, kinds2, pose=given)
    np.testing.assert_array_equal(slam.local[-1], given)


def test_large_steps_of_a_180_deg_scanner_are_tracked() -> None:
    # 0.5 m steps and 0.3 rad turns, with a stop and an in-place turn: the step sizes of the
    # Intel log, which a constant-velocity guess gets wrong at every change
    steps = [(0.5, 0.0, 0.0)] * 4 + [(0.0, 0.0, 0.3)] * 3 + [(0.5, 0.0, 0.0)] * 3
    steps += [(0.0, 0.0, -0.3)] * 2 + [(0.4, 0.0, 0.0)] * 3
    truth = [np.array([1.0, 4.5, 0.0])]
    for s in steps:
        truth.append(compose(truth[-1], np.array(s)))
    truth = np.array(truth)
    cfg = SlamConfig(front_end_tracks=3, track_lag=3, track_log_odds_miss=-0.1)
    fe = TrackedFrontEnd(cfg)
    scans = _scans(truth)
    for k, (pts, kinds) in enumerate(scans):
        fe.add_scan(0.1 * k, pts, kinds)
    assert len(fe.slam.local) == len(scans) - cfg.track_lag  # the last ones still pending
    fe.flush()
    est = np.array(fe.slam.local)
    assert est.shape == truth.shape
    err = relative_pose(est[:-1], est[1:]) - relative_pose(truth[:-1], truth[1:])
    assert np.abs(err[:, :2]).max() < 0.1
    assert np.abs(err[:, 2]).max() < 0.05
    assert 1 <= len(fe.tracks) <= cfg.front_end_tracks
