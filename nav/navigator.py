"""The navigator: the flight software's estimation pipeline, fed sensor data, queried for state.

Data are pushed in (``add_imu``, ``add_compass``, ``add_range``, ``add_scan``) and results
pulled out (``estimate()``, ``map()``), as in Cartographer's LocalTrajectoryBuilder2D. One
scan goes through these steps::

    project   tilt the scan into the horizontal plane with the EKF's roll and pitch,
              drop floor/ceiling hits and no-returns from the matching points
    prior     the EKF pose at the scan's stamp, and the EKF's own motion since the previous
              scan (IMU, compass, altimeter; not the scan poses' corrections): the SLAM's
              odometry
    match     scan-to-map matching (the known floorplan, or the SLAM map)
    delay     the pose measurement becomes available ``match_latency_s`` later
    fuse      the EKF fuses it at the scan's stamp (state history and replay)
    map       (SLAM) the scan is inserted at the matched pose

The localizer is a strategy: :class:`MapLocalizer` matches against a fixed floorplan,
:class:`SlamLocalizer` against the map it builds. The navigator never sees ground truth.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from maps.grid import OccupancyGrid
from nav.angles import wrap_angle, yaw_from_quaternion
from nav.ekf import ErrorStateEkf
from nav.ekf_models import euler_from_matrix, quat_to_matrix
from nav.guard import GuardConfig, ScanObstacles
from nav.msgs import (
    CompassReading,
    ImuSample,
    LaserScan,
    PoseMeasurement,
    RangeReading,
    StateEstimate,
)
from nav.slam.mapper import WALL, MapHistory, project_scan
from nav.slam.matcher import DistanceMap, ScanMatch, ScanMatcher
from nav.slam.offline import SlamConfig, SubmapSlam, scan_due
from nav.slam.posegraph import compose, relative_pose


@dataclass(frozen=True)
class NavigatorConfig:
    """Timing and geometry of the estimation pipeline."""

    align_s: float = 2.0  # [s] at-rest alignment before the EKF starts
    match_latency_s: float = 0.05  # [s] scan stamp -> pose measurement available
    laser_height_m: float = 0.1  # [m] laser origin above the body origin, along body z
    floor_z_m: float = 0.0  # [m] floor plane in W
    ceiling_z_m: float = 2.6  # [m] ceiling plane in W
    min_match_points: int = 30  # fewer wall points: the scan is not matched
    rest_period_s: float = 0.1  # [s] resting pseudo-measurements while on the ground


class Localizer(Protocol):
    """Scan-to-map localization strategy."""

    def localize(
        self,
        points_xy: np.ndarray,
        kinds: np.ndarray,
        prior: np.ndarray,
        stamp: float,
        motion: np.ndarray | None = None,
    ) -> ScanMatch | None:
        """Match the scan's points (n, 2) in the body's level frame [m] with beam kinds (n,),
        seeded by ``prior`` (3,) (the EKF pose at ``stamp`` [s]); ``motion`` (3,) is the
        filter's motion since the previous scan, in that scan's body frame, without the
        corrections of pose measurements (None: the first scan). None when it fails."""
        ...

    @property
    def uses_heading(self) -> bool:
        """True when ``add_heading`` is used (the navigator computes headings only then)."""
        ...

    def add_heading(self, stamp: float, yaw: float) -> None:
        """An absolute heading (the compass's own, in W [rad]) at ``stamp`` [s]."""
        ...

    def map(self) -> OccupancyGrid:
        """The map localized against."""
        ...

    def finish(self) -> None:
        """The flight is over (landed): settle the map (a final optimization for SLAM)."""
        ...


class MapLocalizer:
    """Localization on a known floorplan: match each scan against its signed distance field.

    A floorplan's occupied cells are solid: a beam stops at a cell's edge, half a cell before
    its centre. The target is therefore the signed distance to the cell *surfaces*: outside
    an obstacle the distance between cell centres minus half a cell, inside it minus the
    distance to the nearest free cell centre plus half a cell. Its zero level is the wall
    surface with a restoring slope on both sides; an unsigned field, flat (zero) inside walls,
    lets points sink into walls and biases the match by up to a cell.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        matcher: ScanMatcher | None = None,
        min_inlier_fraction: float = 0.5,  # [-] fraction of points on a wall to accept a match
    ) -> None:
        self._grid = grid
        self.min_inlier_fraction = min_inlier_fraction
        self.matcher = matcher or ScanMatcher()
        self.matcher.set_target(signed_surface_distance(grid))

    def localize(
        self,
        points_xy: np.ndarray,
        kinds: np.ndarray,
        prior: np.ndarray,
        stamp: float = 0.0,
        motion: np.ndarray | None = None,
    ) -> ScanMatch | None:
        """Match the WALL beams against the floorplan (seeded by ``prior``; ``motion`` is
        not used).

        A match that fits the walls (``min_inlier_fraction`` of its points within 0.1 m of a
        wall) is used even when it is degenerate along one direction, as in a long aisle: its
        covariance is capped there (10 m std), so the EKF takes the constraint across the
        aisle and the heading and leaves the along-aisle position to the IMU.
        """
        result = self.matcher.match(points_xy[kinds == WALL], prior)
        return result if result.inlier_fraction >= self.min_inlier_fraction else None

    uses_heading = False  # the floorplan fixes the heading (the EKF fuses the compass)

    def add_heading(self, stamp: float, yaw: float) -> None:
        """Unused (``uses_heading`` is False)."""

    def map(self) -> OccupancyGrid:
        """The floorplan."""
        return self._grid

    def finish(self) -> None:
        """Nothing to settle: the floorplan is fixed."""


def signed_surface_distance(grid: OccupancyGrid, max_distance_m: float = 1.0) -> DistanceMap:
    """The signed distance [m] from each cell centre to the surface of the occupied cells
    (positive in free space, negative inside obstacles), clipped to +-``max_distance_m``."""
    occ = grid.occupied_mask()
    half = np.float32(0.5 * grid.resolution)
    outside = DistanceMap.from_occupied(occ, grid.resolution, grid.origin, max_distance_m)
    inside = DistanceMap.from_occupied(~occ, grid.resolution, grid.origin, max_distance_m)
    signed = np.where(occ, -(inside.distance - half), outside.distance - half)
    return DistanceMap(signed.astype(np.float32), grid.resolution, grid.origin)


class CompassDisturbanceGate:
    """Passes the compass on as a heading prior only where the field is not distorted.

    Indoors, steel and cables turn the horizontal field by tenths of a radian within metres,
    and a reading turned by less than the filter's gate (a few hundredths) is accepted. As a
    prior on the pose graph, every such reading pulls the map's heading. The SLAM's own
    heading drifts slowly instead. So the offset ``o = wrap(compass - SLAM heading)`` at a
    scan (the compass's headings since the previous scan averaged, against the SLAM's
    predicted heading) is compared with its slow average ``o_slow`` (exponential, time
    constant ``tau_s``, over the offsets that passed): the heading passes when
    ``|o - o_slow| <= gate_rad``. A distortion moves ``o`` within a second of flight; the
    drift it is meant to correct moves ``o_slow`` along. After ``tau_s`` without a pass (a
    loop closure turned the map, or a long stay in a distorted field) ``o_slow`` starts over.
    """

    def __init__(self, gate_rad: float = 0.01, tau_s: float = 20.0, max_age_s: float = 0.1):
        self.gate_rad = gate_rad  # [rad]
        self.tau_s = tau_s  # [s]
        self.max_age_s = max_age_s  # [s] older headings are not averaged into a check
        self._readings: list[tuple[float, float]] = []  # (stamp [s], heading [rad] unwrapped)
        self._slow: float | None = None  # [rad] the offset's slow average
        self._passed = -math.inf  # [s] the last heading passed

    def add(self, stamp: float, yaw: float) -> None:
        """A compass heading [rad] at ``stamp`` [s]."""
        ref = self._readings[0][1] if self._readings else float(yaw)
        self._readings.append((float(stamp), ref + float(wrap_angle(yaw - ref))))

    def check(self, stamp: float, slam_yaw: float) -> float | None:
        """The mean heading [rad] read since the last check (within ``max_age_s`` of
        ``stamp`` [s]) if it passes against the SLAM's heading ``slam_yaw`` [rad]; None when
        it does not or none was read."""
        fresh = [h for t, h in self._readings if abs(stamp - t) <= self.max_age_s]
        self._readings = []
        if not fresh:
            return None
        heading = float(wrap_angle(float(np.mean(fresh))))
        offset = float(wrap_angle(heading - slam_yaw))
        if self._slow is None or stamp - self._passed > self.tau_s:
            self._slow = offset  # the first, or refused for longer than tau_s: start over
        deviation = float(wrap_angle(offset - self._slow))
        if abs(deviation) > self.gate_rad:
            return None
        alpha = min(1.0, max(stamp - self._passed, 0.0) / self.tau_s)
        self._slow = float(wrap_angle(self._slow + alpha * deviation))
        self._passed = stamp
        return heading


class SlamLocalizer:
    """Localization and mapping from an empty map: submap SLAM with loop closure.

    Each scan goes to :class:`nav.slam.offline.SubmapSlam` with the EKF's own motion since
    the previous scan (``motion``, without the corrections the SLAM's poses made) as its
    odometry prior; the SLAM's pose (in the map frame anchored at the
    start pose) and the front-end match's covariance are the measurement. The map the
    flight software plans on is a global log-odds grid with every scan inserted at its SLAM
    pose, rebuilt from the optimized poses after each pose-graph optimization that moves one
    of its scans by more than ``map_rebuild_tolerance_m`` (half a cell), and exported
    at most every ``map_period_s`` of scan time (planning on a map 1 s old is fine; exporting
    it every scan would cost more than the matching). Its cells have their corners on the
    lattice through ``map_lattice_xy`` (in flight the input floorplan's origin, so that the
    map and the floorplan share their cells; ignored with ``config``, which carries its own).
    """

    def __init__(
        self,
        start_pose: np.ndarray,
        resolution_m: float = 0.05,  # [m/cell]
        max_range_m: float = 30.0,  # [m] laser range: longer returns count as no-return
        map_period_s: float = 1.0,  # [s]
        config: SlamConfig | None = None,
        map_error_std: tuple[float, float, float] = (0.03, 0.03, 0.008),  # [m, m, rad]
        scan_rate_hz: float = 10.0,  # [Hz] the laser's scan rate
        map_lattice_xy: tuple[float, float] = (0.0, 0.0),  # [m] a corner of the map's cells
    ) -> None:
        # a submap's matching target changes little within 0.2 s of scans: rebuild its
        # distance field that often (every 2nd scan at 10 Hz: half the cost, no measurable
        # loss; every scan at 40 Hz made the UTM-30LX warehouse explore 6x slower than real
        # time, a 60 m submap's field per scan)
        # submaps of 2 x 6 s of scans: each switch to a younger submap adds a random step to
        # the front end's drift; with 2 x 4 s the office loop's front end drifted 19.6 cm /
        # 16.5 mrad, with 2 x 6 s 5.3 cm / 7.8 mrad (docs/slam.md)
        # the filter's own motion between two scans (the odometry of the front end, without
        # the corrections of the scan poses: Navigator._fuse_pose) is off by 2.4 mm and 0.13
        # mrad RMS at 10 Hz (warehouse explore, seed 5): the match's prior. At 0.3 mrad
        # instead of 3 the gyro holds the heading from scan to scan against the range noise;
        # 20 warehouse explores: median ATE 17.7 -> 12.4 cm, heading 0.76 -> 0.43 deg
        # (docs/slam.md, "Session 9")
        cfg = config or SlamConfig(resolution_m=resolution_m, max_range_m=max_range_m,
                                   match_max_range_m=max_range_m,
                                   refresh_every=max(1, round(0.2 * scan_rate_hz)),
                                   scans_per_submap=max(1, round(6.0 * scan_rate_hz)),
                                   odometry_std_m=0.005, odometry_std_rad=0.0003,
                                   loop_far_m=0.1, map_lattice_xy=map_lattice_xy)  # fmt: skip
        self.start_pose = np.asarray(start_pose, dtype=float)
        self.slam = SubmapSlam(cfg, self.start_pose)
        x0, y0 = self.start_pose[:2]
        self.mapper = self.slam.map_mapper((x0 - 10.0, y0 - 10.0), (20.0, 20.0))
        self.map_period_s = map_period_s
        self.map_error_std = np.asarray(map_error_std, dtype=float)  # (3,) submap error std
        self.max_step_m = 5.0  # [m] filter motion between two scans beyond this: diverged
        self._optimizations = 0
        self._grid: OccupancyGrid | None = None
        self._grid_stamp = -math.inf
        self._stamp = 0.0
        # the global map (planned on, and after landing the map of record) takes a scan every
        # 0.1 s at most: a 40 Hz scanner's every scan cost 4x the mapping for no gain, and
        # each rebuild after a loop closure grew with all of them (the UTM-30LX warehouse
        # explore had not reached 300 simulated s after 45 min of CPU). Every 0.2 s in flight
        # (the map of record still at 0.1 s) took 40 % of the inserts out of an office explore,
        # but 20 apartment explores of 60 s covered 0.916 instead of 0.955 (median): the
        # frontiers clear more slowly (docs/planning.md, "Session 11")
        self.map_insert_period_s = 0.1  # [s]
        self._inserted_stamp = -math.inf
        self._history = MapHistory()  # copies of the global map for partial rebuilds
        # after a pose-graph optimization the global map is rebuilt only when one of its scans
        # moved farther than this: its position change plus the range limit times its turn
        # (the farthest endpoint's shift; half a cell). In a whole office explore half of the
        # optimizations moved every scan by less, and the rebuilds took a quarter of the time
        self.map_rebuild_tolerance_m = 0.5 * cfg.resolution_m  # [m]
        self._map_scans: list[int] = []  # indices of the scans in the global map ...
        self._map_poses: list[np.ndarray] = []  # ... and the (3,) poses they went in at
        # the compass's own heading as a prior on each pose-graph node, with this std per
        # node (None: off), through the disturbance gate. On 0.10.0 (the braking line and
        # the loop rule that took out the office's collisions), 20 explores per floorplan
        # with / without: no collision in either; office ATE 3.0 / 3.4 cm, coverage 0.953 /
        # 0.951; warehouse precision / recall 0.885 / 0.931 against 0.840 / 0.860, ATE 12.8
        # / 10.8 cm (docs/slam.md, "Compass heading priors")
        self.heading_std: float | None = 0.03  # [rad]
        self.heading_gate = CompassDisturbanceGate()

    def localize(
        self,
        points_xy: np.ndarray,
        kinds: np.ndarray,
        prior: np.ndarray,
        stamp: float = 0.0,
        motion: np.ndarray | None = None,
    ) -> ScanMatch | None:
        """Add the scan to the SLAM with ``motion`` as its odometry (``prior`` is not used:
        the SLAM's frame is its own); its pose and covariance (None for the first scan or a
        failed match), after mapping it."""
        odom = None if motion is None else np.asarray(motion, dtype=float)
        if odom is not None and not (
            np.all(np.isfinite(odom)) and math.hypot(odom[0], odom[1]) <= self.max_step_m
        ):
            # the filter's motion between two scans is not physical (it has diverged): do not
            # map the scan there; without pose updates the filter turns unhealthy and the
            # mission lands, instead of a map growing to the diverged pose
            return None
        heading = None
        if self.heading_std is not None and self.slam.local and odom is not None:
            predicted = self.slam.to_global(compose(self.slam.local[-1], odom))
            yaw = self.heading_gate.check(stamp, float(predicted[2]))
            heading = None if yaw is None else (yaw, self.heading_std)
        pose = self.slam.add_scan(stamp, points_xy, kinds, odom, heading)
        self._stamp = stamp
        rebuilt = self.slam.n_optimizations != self._optimizations and self._rebuild_map()
        if not rebuilt and scan_due(stamp, self._inserted_stamp, self.map_insert_period_s):
            self._insert(len(self.slam.scans) - 1, pose)
        match = self.slam.last_match
        if match is None:
            return None
        # the match is precise relative to its submap; the submap itself carries the map's
        # error, which the pose measurement must include to keep the EKF consistent
        cov = match.covariance + np.diag(np.square(self.map_error_std))
        return dataclasses.replace(match, pose=pose, covariance=cov)

    @property
    def uses_heading(self) -> bool:
        """True when heading priors are on (``heading_std`` set)."""
        return self.heading_std is not None

    def add_heading(self, stamp: float, yaw: float) -> None:
        """A compass heading [rad] in the map frame: the headings read between two scans,
        averaged, are the next scan's prior when its node needs one (``heading_gate``)."""
        self.heading_gate.add(stamp, yaw)

    def map(self) -> OccupancyGrid:
        """The map built so far (refreshed every ``map_period_s``)."""
        if self._grid is None or self._stamp - self._grid_stamp >= self.map_period_s:
            self._grid = self.mapper.to_grid()
            self._grid_stamp = self._stamp
        return self._grid

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(S,) every scan's stamp [s] and (S, 3) its pose [m, m, rad] in the map frame from
        the pose graph's latest optimization (after :meth:`finish`: the final trajectory)."""
        return np.array(self.slam.stamps, dtype=float), self.slam.poses()

    def finish(self) -> None:
        """Landed: optimize the pose graph with every loop closure found (they are applied
        in batches during the flight), its front-end edges loosened along what their scans
        did not see (``SubmapSlam.optimize_final``), and rebuild the whole map from the
        optimized poses, as the map of record (what the run writes out)."""
        if self.slam.node_ids:
            self.slam.optimize_final()
            self._rebuild_map(whole=True)

    def _insert(self, k: int, pose: np.ndarray) -> None:
        """Insert scan ``k`` of the SLAM into the global map at ``pose`` (3,) [m, m, rad]."""
        self.mapper.update_kinds(pose, *self.slam.scans[k])
        self._inserted_stamp = self.slam.stamps[k]
        self._map_scans.append(k)
        self._map_poses.append(np.array(pose, dtype=float))
        self._history.record(len(self._map_scans), self.mapper)

    def _rebuild_map(self, whole: bool = False) -> bool:
        """The global map rebuilt from the pose graph's latest optimization, when that moved
        one of its scans by more than ``map_rebuild_tolerance_m``; True if rebuilt.

        The scans before the first that moved stay as they went in (each within the
        tolerance of its new pose): the rebuild goes on from the map's last copy before it
        (:class:`nav.slam.mapper.MapHistory`). ``whole``: every scan again, from an empty map.
        """
        self._optimizations = self.slam.n_optimizations
        poses = self.slam.poses()
        first = 0  # position in the map's scans of the first to insert again
        if self._map_scans and not whole:
            old = np.array(self._map_poses)
            new = poses[self._map_scans]
            turn = np.abs(wrap_angle(new[:, 2] - old[:, 2]))
            shift = np.hypot(*(new[:, :2] - old[:, :2]).T) + self.slam.config.max_range_m * turn
            moved = np.flatnonzero(shift > self.map_rebuild_tolerance_m)
            if not len(moved):
                return False
            first = int(moved[0])
        scans = self.slam.map_scans(self.map_insert_period_s)  # the kept ones are its prefix
        kept, mapper = self._history.restore(first)
        self.mapper = mapper or self.slam.build_map(poses, scans=[])
        del self._map_scans[kept:], self._map_poses[kept:]
        for k in scans[kept:]:
            self._insert(k, poses[k])
        self._grid = None
        return True


class Navigator:
    """EKF + scan localization, with at-rest alignment and delayed pose fusion.

    Parameters
    ----------
    ekf
        The filter (not yet initialised: the navigator aligns it on the ground).
    localizer
        Known-map or SLAM localization.
    start_position
        (3,) known start position of the body origin in W [m] (the anchor of the map frame).
    config
        Timing and geometry.
    guard
        How far and how long the wall returns are kept for the proximity guard
        (:attr:`obstacles`).
    """

    def __init__(
        self,
        ekf: ErrorStateEkf,
        localizer: Localizer,
        start_position: np.ndarray,
        config: NavigatorConfig | None = None,
        guard: GuardConfig | None = None,
    ) -> None:
        self.ekf = ekf
        self.localizer = localizer
        self.config = config or NavigatorConfig()
        self.start_position = np.asarray(start_position, dtype=float)
        self._align_imu: list[ImuSample] = []
        self._align_compass: list[CompassReading] = []
        self._pending: deque[tuple[float, PoseMeasurement]] = deque()
        # (3,) the filter's planar pose at the last localized scan, moved with the filter by
        # every pose measurement fused since (see ``_fuse_pose``) [m, m, rad]
        self._prev_prior: np.ndarray | None = None
        # the recent scans' wall returns, at the filter's corrections (nav.guard)
        self.obstacles = ScanObstacles(guard)
        self._estimate: StateEstimate | None = None
        self.last_match: ScanMatch | None = None
        self._rest_z: float | None = None
        self._last_rest = -math.inf
        self.scans_matched = 0
        self.scans_unmatched = 0

    # ------------------------------------------------------------------ inputs
    def add_imu(self, sample: ImuSample) -> None:
        """Predict with one IMU sample (collect it while aligning); fuse due pose updates."""
        if not self.ekf.initialized:
            self._align_imu.append(sample)
            if sample.stamp - self._align_imu[0].stamp >= self.config.align_s and (
                self._align_compass
            ):
                self.ekf.initialize_at_rest(
                    self._align_imu, self._align_compass, self.start_position
                )
                self._align_imu, self._align_compass = [], []
            self._estimate = None
            return
        self.ekf.add_imu(sample)
        if self._rest_z is not None and sample.stamp - self._last_rest >= self.config.rest_period_s:
            self.ekf.add_rest(sample.stamp, self._rest_z)
            self._last_rest = sample.stamp
        while self._pending and self._pending[0][0] <= sample.stamp:
            self._fuse_pose(self._pending.popleft()[1])
        self._estimate = None

    def _fuse_pose(self, measurement: PoseMeasurement) -> None:
        """Fuse a pose measurement, and move the last scan's prior with the filter's jump.

        The motion the localizer gets between two scans must be the filter's own (IMU,
        compass, altimeter), not the corrections made by the scan poses it gave: with
        ``before`` and ``after`` the filter's planar pose around the update, the last scan's
        prior ``p`` becomes ``after (+) (before (-) p)``, so the next motion is the motion
        from ``p`` to the update in the old estimate, then from the update to the scan in the
        new one. Without this every correction came back in the next prior and was counted
        twice (docs/slam.md, "Session 9"). The proximity guard's returns move the same way."""
        before = self._planar_pose()
        self.ekf.add_pose(measurement)
        after = self._planar_pose()
        if self._prev_prior is not None:
            self._prev_prior = compose(after, relative_pose(before, self._prev_prior))
        self.obstacles.move(before, after)

    def _planar_pose(self) -> np.ndarray:
        """(3,) the filter's x [m], y [m] and yaw [rad] now."""
        x = self.ekf.state
        return np.array([x[0], x[1], yaw_from_quaternion(x[6:10])])

    def realign(self, position: np.ndarray) -> None:
        """Align again on the ground before another take-off, resting at ``position`` (3,)
        [m] in W: a fresh filter, initialized at rest after ``align_s`` as at the start. After
        a touchdown the filter's biases carry the floor's reaction, and the ground station's
        take-off on that filter lost its height within a second (estimator unhealthy, then a
        wall; docs/viewer.md)."""
        self.ekf = ErrorStateEkf(self.ekf.config)
        self.start_position = np.asarray(position, dtype=float).copy()
        self._align_imu, self._align_compass = [], []
        self._pending.clear()
        self._estimate = None

    def set_resting(self, rest_z: float | None) -> None:
        """The vehicle rests on the floor with its body origin at ``rest_z`` [m] (the mission
        disarmed it), or None once it is armed: while resting, zero velocity and the resting
        height are fused every ``rest_period_s``."""
        self._rest_z = rest_z

    def add_compass(self, reading: CompassReading) -> None:
        """Fuse a magnetometer reading (collect it while aligning)."""
        if not self.ekf.initialized:
            self._align_compass.append(reading)
            return
        accepted = self.ekf.add_compass(reading)
        if accepted and self.localizer.uses_heading:  # an accepted reading: a heading prior
            heading = self.ekf.compass_heading(reading)
            if heading is not None:
                self.localizer.add_heading(reading.stamp, heading[0])
        self._estimate = None

    def add_range(self, reading: RangeReading) -> None:
        """Fuse an IR altimeter reading (the EKF skips invalid ones)."""
        if self.ekf.initialized:
            self.ekf.add_range(reading)
            self._estimate = None

    def add_scan(self, scan: LaserScan) -> None:
        """Localize one scan; its pose measurement is fused ``match_latency_s`` later."""
        if not self.ekf.initialized:
            return
        cfg = self.config
        est = self.estimate()
        roll, pitch, yaw = euler_from_matrix(quat_to_matrix(est.quaternion))
        points, kinds = project_scan(
            scan, roll, pitch, cfg.laser_height_m, cfg.floor_z_m, cfg.ceiling_z_m,
            float(est.position[2]),
        )  # fmt: skip
        prior = np.array([est.position[0], est.position[1], yaw])
        walls = kinds == WALL
        self.obstacles.add(scan.stamp, prior, points[walls])
        if int(np.count_nonzero(walls)) < cfg.min_match_points:
            # nothing within range to match: the laser works, the space is open
            self.scans_unmatched += 1
            self.ekf.skip_pose(scan.stamp)
            return
        motion = None if self._prev_prior is None else relative_pose(self._prev_prior, prior)
        self._prev_prior = prior
        match = self.localizer.localize(points, kinds, prior, scan.stamp, motion)
        if match is None:
            self.scans_unmatched += 1
            return
        self.last_match = match
        self.scans_matched += 1
        self._pending.append((scan.stamp + cfg.match_latency_s, match.to_measurement(scan.stamp)))

    # ------------------------------------------------------------------ outputs
    @property
    def aligned(self) -> bool:
        """True once the EKF has been initialised."""
        return self.ekf.initialized

    def estimate(self) -> StateEstimate:
        """The current state estimate (the start pose at rest while aligning)."""
        if self._estimate is None:
            if self.ekf.initialized:
                self._estimate = self.ekf.estimate()
            else:
                stamp = self._align_imu[-1].stamp if self._align_imu else 0.0
                self._estimate = StateEstimate(
                    stamp, self.start_position.copy(), np.zeros(3),
                    np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3),
                )  # fmt: skip
        return self._estimate

    def map(self) -> OccupancyGrid:
        """The map the flight software uses (floorplan or SLAM map)."""
        return self.localizer.map()

    def finish(self) -> None:
        """The mission is over (landed): settle the map (see ``Localizer.finish``)."""
        self.localizer.finish()
