"""The navigator's pipeline around the localizer: what it is given and when."""

from __future__ import annotations

import numpy as np
from test_nav_ekf_consistency import initial_covariance, start_filter, synthetic_flight

from nav.angles import wrap_angle, yaw_from_quaternion
from nav.ekf import EkfConfig
from nav.msgs import LaserScan
from nav.navigator import Navigator, NavigatorConfig
from nav.slam.matcher import ScanMatch
from nav.slam.posegraph import relative_pose


class _ShiftedLocalizer:
    """A perfect localizer in a map frame shifted from W by ``shift`` (3,): records the
    motion it is given and answers the true pose in its frame."""

    uses_heading = False

    def __init__(self, truth, shift: np.ndarray) -> None:  # noqa: ANN001 (stamp -> pose)
        self.truth, self.shift = truth, shift
        self.motions: list[tuple[float, np.ndarray | None]] = []

    def localize(self, points_xy, kinds, prior, stamp, motion=None):  # noqa: ANN001, ANN201
        self.motions.append((stamp, motion))
        pose = self.truth(stamp) + self.shift
        cov = np.diag([0.01**2, 0.01**2, 0.002**2])
        return ScanMatch(pose, cov, 1.0, 0.01, 1, True, 1.0)

    def add_heading(self, stamp: float, yaw: float) -> None: ...


def _fly(flight, localizer: _ShiftedLocalizer, ranges: np.ndarray | None) -> Navigator:  # noqa: ANN001
    """Feed a synthetic flight's IMU, compass and altimeter to a navigator (filter started at
    the truth) with ``localizer``, and a 10 Hz scan of ``ranges`` (n,) [m] over 360 deg
    (None: no scans)."""
    config = EkfConfig()
    nav = Navigator(start_filter(flight, config, initial_covariance(), None), localizer,
                    flight.x[0, 0:3], NavigatorConfig(ceiling_z_m=10.0))  # fmt: skip
    for k in range(1, len(flight.imu)):
        nav.add_imu(flight.imu[k])
        if k in flight.compass:
            nav.add_compass(flight.compass[k])
        if k in flight.altimeter:
            nav.add_range(flight.altimeter[k])
        if ranges is not None and k % 20 == 0:
            step = 2 * np.pi / len(ranges)
            nav.add_scan(LaserScan(float(flight.t[k]), -np.pi, step, 0.05, 5.6, ranges))
    return nav


def test_the_localizer_gets_the_filters_motion_without_its_own_corrections() -> None:
    # every scan pose is (0.2, -0.1) m off the filter's frame: the filter jumps to the
    # localizer's frame at the first fused poses. The motion between two scans handed to the
    # localizer must be the flight's (IMU), not that jump counted again
    flight = synthetic_flight(3, 6.0, EkfConfig())
    poses = np.c_[flight.x[:, 0:2], [yaw_from_quaternion(q) for q in flight.x[:, 6:10]]]

    def truth(stamp: float) -> np.ndarray:
        return poses[int(round((stamp - flight.t[0]) / (flight.t[1] - flight.t[0])))]

    loc = _ShiftedLocalizer(truth, np.array([0.2, -0.1, 0.0]))
    nav = _fly(flight, loc, np.full(360, 2.0))
    assert loc.motions[0][1] is None and len(loc.motions) >= 25
    est = nav.estimate()
    shifted = poses[-1, :2] + loc.shift[:2]
    assert np.hypot(*(est.position[:2] - shifted)) < 0.02  # the filter is in the new frame
    errors = []
    for (s0, _), (s1, motion) in zip(loc.motions[:-1], loc.motions[1:], strict=True):
        true = relative_pose(truth(s0), truth(s1))
        errors.append(np.r_[motion[:2] - true[:2], wrap_angle(motion[2] - true[2])])
    errors = np.abs(np.array(errors))
    # the filter's velocity takes part of the jump (up to 7 mm per step); the difference of
    # the priors would have handed the localizer the 0.17 m jump of the first fused pose
    assert errors[:, :2].max() < 0.01 and errors[:, 2].max() < 0.001


def test_scans_with_nothing_in_range_keep_the_pose_stream_alive() -> None:
    # 3 s of scans whose beams all go beyond the range (open space): no pose to fuse, but the
    # laser works. The filter stays healthy on the IMU; with no scans at all it times out
    flight = synthetic_flight(4, 3.0, EkfConfig())
    results = {}
    for ranges in (np.full(360, np.nan), None):
        loc = _ShiftedLocalizer(lambda stamp: np.zeros(3), np.zeros(3))
        nav = _fly(flight, loc, ranges)
        results[ranges is not None] = (nav.estimate().healthy, nav.scans_unmatched, loc.motions)
    assert results[True][0] and results[True][1] >= 29 and results[True][2] == []
    assert not results[False][0]


def test_compass_gate_passes_slow_drift_and_refuses_a_distortion() -> None:
    from nav.navigator import CompassDisturbanceGate

    gate = CompassDisturbanceGate(gate_rad=0.01, tau_s=20.0)
    rng = np.random.default_rng(3)
    passed = []
    for k in range(600):  # 60 s of scans at 10 Hz
        t = 0.1 * k
        slam_yaw = 0.0001 * t  # the SLAM's heading drifts 0.34 deg a minute (lags by 2 mrad)
        distortion = 0.1 if 300 <= k < 320 else 0.0  # 2 s in a distorted field
        for j in range(5):  # 50 Hz compass, 0.008 rad noise, the map's true heading 0.5 rad
            gate.add(t - 0.02 * j, 0.5 + distortion + 0.008 * rng.standard_normal())
        passed.append(gate.check(t, slam_yaw + 0.5) is not None)
    passed_arr = np.array(passed)
    assert not passed_arr[300:320].any()  # the distortion is refused
    assert passed_arr[:300].mean() > 0.95 and passed_arr[320:].mean() > 0.95  # the drift is not
    assert gate.check(100.0, 0.0) is None  # nothing read since the last check
    gate.add(0.0, 0.5)
    assert gate.check(100.0, 0.5) is None  # too old
