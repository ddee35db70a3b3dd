"""Submap SLAM on a sequence of planar scans, and its offline run on a CARMEN log.

The pipeline (after Cartographer's 2D design, Hess et al. 2016, with Hector's matcher):

1. predict the scan's pose (constant velocity, zero motion, or odometry increments);
2. match the scan against the older of the two active submaps (Gauss-Newton, optionally after
   a correlative search in a window), in the front end's local frame; with odometry, the
   prediction is a Gaussian prior of the match (directions the scan does not constrain, as
   along a corridor, follow the odometry);
3. insert the scan into both active submaps; a submap holding ``2 * scans_per_submap`` scans
   is finished (frozen) and a new one starts;
4. every trajectory node (a scan after enough motion) gets edges to the submaps it was
   inserted into and to the previous node, and is searched against finished submaps near its
   global estimate (correlative window, then Gauss-Newton) for loop closures;
5. the pose graph (nodes + submap anchors) is optimized with sparse robust least squares
   whenever new loop closures accumulate, and at the end;
6. the map is rebuilt from the optimized poses.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maps.grid import OccupancyGrid
from nav.slam.carmen import CarmenLog
from nav.slam.mapper import INVALID, NO_RETURN, WALL, LogOddsMapper, MapperConfig
from nav.slam.matcher import DistanceMap, MatcherConfig, ScanMatch, ScanMatcher, wrap_angle
from nav.slam.posegraph import PoseGraph, compose, relative_pose


@dataclass
class SlamConfig:
    """Settings of the submap SLAM."""

    resolution_m: float = 0.05  # [m/cell] submap and final map cells
    max_range_m: float = 25.0  # [m] returns beyond are treated as no-return (free space only)
    min_range_m: float = 0.05  # [m] shorter returns are invalid
    motion_prior: str = "constant_velocity"  # "constant_velocity" | "zero" (odometry: passed in)
    velocity_window: int = 1  # [-] steps whose median is the constant-velocity prediction
    scans_per_submap: int = 40  # [-] a submap holds 2x this many scans
    match_max_range_m: float = 25.0  # [m] only returns this close are matched
    refresh_every: int = 1  # [-] rebuild the matching distance map every k insertions
    search_linear_m: float = 0.0  # [m] front-end correlative window (0: Gauss-Newton only)
    search_angular_rad: float = 0.0  # [rad]
    recovery_min_inliers: float = 0.7  # [-] a front-end match below this inlier fraction, ...
    recovery_step_m: float = 0.25  # [m] ... or after a step longer than this ...
    recovery_step_rad: float = 0.15  # [rad] ... or turning more than this (or the 2nd scan),
    recovery_linear_m: float = 1.1  # [m] is also tried with a correlative search of this
    recovery_angular_rad: float = 0.6  # [rad] half-width around the last pose (zero motion)
    recovery_margin: float = 0.1  # [-] the search result must beat the local one by this score
    # with odometry (the EKF in flight) only a poor match triggers the search, and it searches
    # around the odometry prediction, within the prediction's error over one scan
    recovery_odom_linear_m: float = 0.3  # [m]
    recovery_odom_angular_rad: float = 0.1  # [rad]
    odometry_std_m: float = 0.05  # [m] error of an odometry step (the prior of the match)
    odometry_std_rad: float = 0.02  # [rad]
    node_min_distance_m: float = 0.3  # [m] motion that makes a scan a pose-graph node ...
    node_min_angle_rad: float = 0.1  # [rad] ... or this rotation
    local_sigma: tuple[float, float, float] = (0.02, 0.02, 0.005)  # [m, m, rad] front-end edges
    # [-] the final optimization (:meth:`SubmapSlam.loosen_unseen`) adds to each front-end
    # edge's position variance, along the directions its scans' matches left to the motion
    # prior (an aisle), this fraction of each such step, squared; 0: off. Warehouse SLAM
    # loops, seeds 0-9, each flight finished both ways: SLAM trajectory 18.0 -> 15.9 cm,
    # map precision / recall 0.805 / 0.868 -> 0.870 / 0.918; whole warehouse explores,
    # seeds 0-7, 18.8 -> 13.9 cm, none of those 18 runs worse than off (1.0: 15.8 cm, three
    # worse); 120 s warehouse explores (quadnav eval, 10 seeds): mean 16.3 -> 13.9 cm, 4
    # worse by 0.4-2.2 cm; office runs unchanged (docs/slam.md, "Session 32")
    unseen_step_rel: float = 0.3
    loop_sigma: tuple[float, float, float] = (0.05, 0.05, 0.01)  # [m, m, rad] loop edges
    loop_every_nodes: int = 3  # [-] search loops for every k-th node
    loop_max_distance_m: float = 6.0  # [m] submap centres this close to a node are searched
    loop_max_submaps: int = 2  # [-] nearest candidate submaps per search
    loop_linear_window_m: float = 1.0  # [m] loop-closure search half-width
    loop_angular_window_rad: float = 0.35  # [rad]
    loop_skip_recent_submaps: int = 1  # [-] finished submaps just behind the front end: skip
    loop_min_score: float = 0.55  # [-] correlative score to accept a loop closure
    loop_min_inliers: float = 0.6  # [-] Gauss-Newton inlier fraction to accept
    loop_gate_m: float = 0.05  # [m] a loop match may move the node this far from the graph's
    loop_gate_rel: float = 0.01  # [-] estimate plus this fraction of the path since the submap
    loop_gate_rad: float = 0.02  # [rad] and turn it this much plus ...
    loop_gate_rad_per_m: float = 0.0005  # [rad/m] ... this per metre of path (0: no gate)
    # a loop match that moves the node more than loop_far_m from the graph's estimate must
    # score at least loop_far_min_score (in flight 0.1 m: there the graph's estimate is a few
    # cm off; off by default, for logs without odometry). Measured cause: pivoting at a door
    # of the office, eight loops against two old submaps all put the vehicle 27-29 cm off
    # sideways at scores 0.69-0.82 (the loops of the same seconds to two other submaps,
    # within 1-2 cm, scored 0.90-0.98); within the drift gate, they moved the estimate 12 cm
    # and the vehicle into a wall (docs/planning.md, "Session 11")
    loop_far_m: float = math.inf  # [m]
    loop_far_min_score: float = 0.9  # [-]
    # [-] optimize after this many new loop edges. In flight the estimate and the planned-on
    # map take a loop's correction only then: at 8 instead of 30, 20 warehouse explores of
    # 60 s gave median ATE 17.7 cm (21.2) and P/R 0.76 / 0.82 (0.72 / 0.72), no collision,
    # the corridor unchanged; 20 whole office explores gave ATE 3.8 cm (4.8), coverage 0.943
    # (0.943), precision 0.998 (0.995), no collision (docs/slam.md, "Session 8")
    optimize_every_loops: int = 8
    # ... or after this many new nodes with a heading prior (``add_scan(..., heading=)``, a
    # compass): the priors pull the graph's heading drift back between loop closures
    optimize_every_headings: int = 30  # [-]
    # [-] log-odds a hit adds in the output map (planned on and written out; the matching
    # maps keep ``mapper.log_odds_hit``). At 0.4, as large as a miss, a cell is a wall where
    # more than half of the scans that see it put one: 20 whole office explores gave coverage
    # 0.949 (0.945 at 0.85) and precision 0.998 (0.995), but one of 20 warehouse explores
    # collided after a SLAM failure (none at 0.85), so the default stays (docs/slam.md)
    map_log_odds_hit: float = 0.85
    # [m] a corner of the output map's cells: every output map (in flight, rebuilt, written
    # out) has its cell corners on this lattice. In flight, the input floorplan's origin: the
    # map then compares with it cell for cell (docs/slam.md, "Session 16")
    map_lattice_xy: tuple[float, float] = (0.0, 0.0)
    # laser-only runs (``slam_scans`` without a motion prior) decide each scan's pose late, from a
    # beam of this many front-end hypotheses (nav/slam/tracks.py; 1: ``SubmapSlam.add_scan``
    # alone). Measured on Intel (910 scans, 0.55 m / 0.31 rad per scan, 180-deg scanner): 3
    # tracks 32 wrong steps of 909 and ATE 1.21 m, 1 track 41 and 2.00 m, the single front
    # end 81 and 2.41 m (all with track_log_odds_miss = -0.1; 284 and 12.5 m before)
    front_end_tracks: int = 3  # [-]
    track_lag: int = 6  # [-] a scan's pose is decided this many scans later (10: no better)
    track_branch_margin: float = 0.05  # [-] candidates within this total score of the best
    track_max_children: int = 3  # [-] ... branch, at most this many per track and scan
    track_subwindow_m: float = 0.37  # [m] half-width of the 3 x 3 sub-window searches
    track_min_score_ratio: float = 0.5  # [-] candidates below this fraction of the best: out
    # [-] log-odds a traversed cell gets in the tracks' submaps (their matching targets; the
    # loop-closure submaps keep ``mapper.log_odds_miss``). Measured cause: the 180-deg
    # scanner sees the corridor walls beside it only at grazing angles, and at -0.4 a wall
    # cell hit once and crossed by one later beam is no wall; the submap's walls then end
    # short and pull the scans back along the corridor (docs/slam.md, "Session 28")
    track_log_odds_miss: float = -0.1
    track_reverse_scans: int = 3  # [-] previous scans scored on the new scan's field
    track_reverse_slack_m: float = 0.3  # [m] a previous point counts up to this beyond a beam
    loss: str = "soft_l1"  # robust loss of the pose graph
    loss_scale: float = 3.0  # [-] f_scale in whitened units
    mapper: MapperConfig = field(default_factory=MapperConfig)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)


@dataclass(eq=False)
class _Submap:
    mapper: LogOddsMapper
    anchor_local: np.ndarray  # (3,) local-frame pose its graph node stands for
    node: int  # pose-graph node index
    n_scans: int = 0
    finished: bool = False
    dmap: DistanceMap | None = None
    dirty: bool = True
    center: np.ndarray | None = None  # (2,) centre of the observed area, local frame [m]
    first_scan: int = 0  # index of the first scan inserted

    @property
    def anchor_scan(self) -> int:
        """Index of the scan whose local pose is the anchor: the one before the first
        inserted (a submap starts after the scan that filled the one before it), or the
        first scan of all."""
        return max(self.first_scan - 1, 0)

    def target(self, refresh_every: int = 1) -> DistanceMap:
        if self.dmap is None or (self.dirty and self.n_scans % refresh_every == 0):
            # a young submap matches against single hits, an older one against confirmed walls
            # (cropped to the observed area: beyond it every cell is unknown and farther
            # than the field's clip from any wall, as a point off the cropped map counts)
            young = self.n_scans < 3
            window = self.mapper.observed_window(self.mapper.config.distance_max_m)
            centre, half = window if window else (None, None)
            self.dmap = self.mapper.distance_map(centre, half, 0.0 if young else None)
            self.dirty = False
        return self.dmap

    def finish(self) -> None:
        """Freeze: keep the distance map cropped to the observed area, drop the log-odds."""
        window = self.mapper.observed_window(1.0)
        if window is None:
            self.center = self.anchor_local[:2].copy()
            self.dmap = self.mapper.distance_map()
        else:
            self.center, half = window
            self.dmap = self.mapper.distance_map(self.center, half)
        self.finished = True
        self.dirty = False
        self.mapper = None  # type: ignore[assignment]


@dataclass
class SlamResult:
    """The optimized trajectory and map."""

    stamps: np.ndarray  # (S,) [s]
    poses: np.ndarray  # (S, 3) x [m], y [m], yaw [rad] in the map frame (the first scan's)
    grid: OccupancyGrid  # map rebuilt from the optimized poses
    n_nodes: int
    n_submaps: int
    n_loop_closures: int
    n_match_failures: int
    wall_time_s: float  # [s] whole pipeline (matching, graph, map rebuild)


class SubmapSlam:
    """Online submap SLAM: push scans in (``add_scan``), pull poses and the map out.

    Parameters
    ----------
    config
        SLAM settings.
    initial_pose
        (3,) pose of the first scan in the output frame [m, m, rad].
    """

    def __init__(self, config: SlamConfig | None = None, initial_pose=(0.0, 0.0, 0.0)) -> None:
        self.config = config or SlamConfig()
        cfg = self.config
        cfg.mapper.resolution_m = cfg.resolution_m
        self.matcher = ScanMatcher(config=cfg.matcher)
        self.graph = PoseGraph(loss=cfg.loss, f_scale=cfg.loss_scale)
        self.initial_pose = np.asarray(initial_pose, dtype=float)
        self.submaps: list[_Submap] = []
        self.local: list[np.ndarray] = []  # front-end local poses of every scan
        self.stamps: list[float] = []
        self.scan_node: list[int] = []  # index of the node at or before each scan
        self.node_scan: list[int] = []  # scan index of each trajectory node
        self.node_ids: list[int] = []  # graph index of each trajectory node
        self.scans: list[tuple[np.ndarray, np.ndarray]] = []  # (points, kinds) for the rebuild
        self.path_m: list[float] = []  # front-end path length at each scan [m]
        # (2, 2) per scan: the summed squared steps [m^2], local frame, along the position
        # directions the matches so far left to the motion prior (``loosen_unseen``)
        self.unseen_sum: list[np.ndarray] = []
        self.local_edges: list[tuple[int, int, int]] = []  # (edge, scan from, scan to)
        self.n_loops = 0
        self.n_loops_since_opt = 0
        self.n_headings_since_opt = 0
        self.n_loops_gated = 0  # loop matches rejected by the drift gate
        self.n_loops_weak = 0  # loop matches far from the graph's estimate, not good enough
        self.n_failures = 0
        self.n_recoveries = 0
        self.n_optimizations = 0  # pose-graph optimizations so far (the map is rebuilt after)
        self.last_match: ScanMatch | None = None  # front-end match of the latest scan (None:
        # the first scan, or the match failed and the prior was kept)
        self._with_pyramid: set[int] = set()  # ids of finished submaps holding search grids
        self._submap_by_id: dict[int, _Submap] = {}
        self.global_from_local = self.initial_pose.copy()

    # ---------------------------------------------------------------- helpers
    def _new_submap(self, anchor_local: np.ndarray) -> _Submap:
        r = 5.0  # [m] initial half-size; the submap grows with its scans
        mapper = LogOddsMapper(
            self.config.mapper, (anchor_local[0] - r, anchor_local[1] - r), (2 * r, 2 * r)
        )
        node = self.graph.add_node(compose(self.global_from_local, anchor_local))
        sm = _Submap(mapper, anchor_local.copy(), node, first_scan=len(self.local))
        self.submaps.append(sm)
        self._submap_by_id[id(sm)] = sm
        return sm

    def _predict(self, odom_delta: np.ndarray | None) -> np.ndarray:
        if not self.local:
            return np.zeros(3)
        last = self.local[-1]
        if odom_delta is not None:
            return compose(last, odom_delta)
        if self.config.motion_prior == "constant_velocity" and len(self.local) >= 2:
            # the median of the last few steps: one mis-estimated step does not stop the robot
            n = min(len(self.local) - 1, self.config.velocity_window)
            recent = np.array(self.local[-n - 1 :])
            steps = relative_pose(recent[:-1], recent[1:])
            return compose(last, np.median(steps, axis=0))
        return last.copy()

    def _needs_search(self, inlier_fraction: float, odometry: bool) -> bool:
        """True for a poor local match, and without odometry also after a large step (or at
        the second scan)."""
        cfg = self.config
        if inlier_fraction < cfg.recovery_min_inliers:
            return True
        if odometry:
            return False
        if len(self.local) < 2:
            return True
        step = relative_pose(self.local[-2], self.local[-1])
        return bool(
            np.hypot(step[0], step[1]) > cfg.recovery_step_m or abs(step[2]) > cfg.recovery_step_rad
        )

    def to_global(self, local_pose: np.ndarray) -> np.ndarray:
        """A front-end local pose in the output frame, with the latest loop correction."""
        return compose(self.global_from_local, local_pose)

    # ---------------------------------------------------------------- main step
    def add_scan(
        self,
        stamp: float,  # [s]
        points_xy: np.ndarray,
        kinds: np.ndarray,
        odom_delta: np.ndarray | None = None,
        heading: tuple[float, float] | None = None,
        pose: np.ndarray | None = None,
    ) -> np.ndarray:
        """Process one scan.

        Parameters
        ----------
        points_xy
            (n, 2) endpoints in the body's horizontal plane [m], in beam order.
        kinds
            (n,) beam kinds (mapper.WALL / FLOOR_CEILING / NO_RETURN / INVALID).
        odom_delta
            (3,) odometry motion since the previous scan, in the previous body frame, or None.
        heading
            (absolute yaw in the output frame [rad], its std [rad]) at the scan, e.g. from a
            compass, or None: when the scan becomes a trajectory node, a heading prior on it.
        pose
            (3,) the scan's front-end local pose [m, m, rad] decided elsewhere (the delayed
            decisions of :class:`nav.slam.tracks.TrackedFrontEnd`), or None: matched here.
            A given pose skips the match and is inserted, noded and loop-searched as is.

        Returns
        -------
        (3,) the scan's pose in the output frame (current best estimate).
        """
        cfg = self.config
        kinds = np.asarray(kinds)
        self.last_match = None
        matched = pose is None and bool(self.submaps)  # the pose comes from a match here
        if pose is not None:
            pose = np.asarray(pose, dtype=float).reshape(3).copy()
        elif not self.submaps:
            pose = self._predict(odom_delta)
        else:
            pose = self._match(points_xy, kinds, odom_delta)
        if not self.submaps:
            self._new_submap(pose)
        k = len(self.local)
        step = 0.0 if not self.local else float(np.hypot(*(pose[:2] - self.local[-1][:2])))
        self.path_m.append(step + (self.path_m[-1] if self.path_m else 0.0))
        unseen = self._unseen(pose) if matched else np.zeros((2, 2))
        self.unseen_sum.append(unseen + (self.unseen_sum[-1] if self.unseen_sum else 0.0))
        self.local.append(pose)
        self.stamps.append(stamp)
        self.scans.append((points_xy, kinds))

        # insert into the active submaps
        active = [s for s in self.submaps if not s.finished]
        for sm in active:
            sm.mapper.update_kinds(pose, points_xy, kinds)
            sm.n_scans += 1
            sm.dirty = True
        if active[-1].n_scans >= cfg.scans_per_submap:
            self._new_submap(pose)
        for sm in active:
            if sm.n_scans >= 2 * cfg.scans_per_submap:
                sm.finish()

        # trajectory node?
        is_node = not self.node_scan
        if not is_node:
            rel = relative_pose(self.local[self.node_scan[-1]], pose)
            is_node = (
                np.hypot(rel[0], rel[1]) >= cfg.node_min_distance_m
                or abs(rel[2]) >= cfg.node_min_angle_rad
            )
        if is_node:
            self._add_node(k, pose, active, heading)
        self.scan_node.append(len(self.node_scan) - 1)
        return self.to_global(pose)

    def _match(
        self, points_xy: np.ndarray, kinds: np.ndarray, odom_delta: np.ndarray | None
    ) -> np.ndarray:
        """(3,) the front-end local pose of a scan ((n, 2) points, (n,) kinds) matched against
        the older active submap from the motion prior, with a recovery search when
        :meth:`_needs_search`; the prior itself when no match is usable (a failure)."""
        cfg = self.config
        wall = match_points(points_xy, kinds, cfg)
        prior = self._predict(odom_delta)
        target = self.submaps[0 if len(self.submaps) == 1 else -2]
        tgt = target if not target.finished else self.submaps[-1]
        dmap = tgt.target(cfg.refresh_every)
        odometry = odom_delta is not None
        std = (cfg.odometry_std_m, cfg.odometry_std_rad) if odometry else None
        m = self.matcher.match(
            wall, prior, dmap, cfg.search_linear_m, cfg.search_angular_rad, prior_std=std
        )
        if cfg.recovery_linear_m > 0 and self._needs_search(m.inlier_fraction, odometry):
            # the local method may be outside its basin: also search a window around the
            # odometry prediction, or without odometry around the last pose (wide enough
            # for the largest expected step); keep the better score
            self.n_recoveries += 1
            centre, lin, ang = (
                (prior, cfg.recovery_odom_linear_m, cfg.recovery_odom_angular_rad)
                if odometry
                else (self.local[-1], cfg.recovery_linear_m, cfg.recovery_angular_rad)
            )
            m2 = self.matcher.match(wall, centre, dmap, lin, ang, prior_std=std)
            if m2.score > m.score + cfg.recovery_margin or not m.converged:
                m = m2
        if m.converged and m.inlier_fraction > 0.3:
            self.last_match = m
            return m.pose
        self.n_failures += 1
        return prior

    def _add_node(
        self,
        k: int,
        pose: np.ndarray,
        active: list[_Submap],
        heading: tuple[float, float] | None = None,
    ) -> None:
        cfg = self.config
        nid = self.graph.add_node(self.to_global(pose))
        if heading is not None:
            self.graph.add_heading(nid, heading[0], heading[1])
            self.n_headings_since_opt += 1
        if self.node_ids:
            prev_local = self.local[self.node_scan[-1]]
            self._local_edge(self.node_ids[-1], nid, prev_local, pose, self.node_scan[-1], k)
        for sm in active:
            self._local_edge(sm.node, nid, sm.anchor_local, pose, sm.anchor_scan, k)
        self.node_scan.append(k)
        self.node_ids.append(nid)
        if len(self.node_ids) % cfg.loop_every_nodes == 0:
            self._search_loops(k, nid, pose, active)
        if self.n_loops_since_opt >= cfg.optimize_every_loops or (
            0 < cfg.optimize_every_headings <= self.n_headings_since_opt
        ):
            self.optimize()

    def _local_edge(
        self, i: int, j: int, pose_i: np.ndarray, pose_j: np.ndarray, scan_i: int, scan_j: int
    ) -> None:
        """A front-end edge from node ``i`` to node ``j`` at local poses (3,) of scans
        ``scan_i`` and ``scan_j``, with ``local_sigma``."""
        self.local_edges.append((len(self.graph.edges), scan_i, scan_j))
        self.graph.add_edge(i, j, relative_pose(pose_i, pose_j), sigma=self.config.local_sigma)

    def _unseen(self, pose: np.ndarray) -> np.ndarray:
        """(2, 2) squared step [m^2] from the last scan to the matched ``pose`` (3,), local
        frame, along the position directions the match left to the motion prior: those of
        the reported std above 1 m (the matcher's degenerate directions), every direction
        when the match failed (the prior is the pose)."""
        d = pose[:2] - self.local[-1][:2]
        step2 = float(d @ d)
        m = self.last_match
        if m is None:
            return step2 * np.eye(2)
        vals, vecs = np.linalg.eigh(m.covariance[:2, :2])
        loose = vecs[:, vals > 1.0]
        return step2 * (loose @ loose.T)

    def loosen_unseen(self) -> None:
        """Give each front-end edge the drift its scans' motion prior may have had along the
        directions their matches did not see (``unseen_step_rel`` of each such step, summed
        in variance), before a final optimization. In flight those edges keep ``local_sigma``
        (a loose edge lets each optimization move the front end, and the filter with it);
        after the flight only the map and the trajectory of record move."""
        rel = self.config.unseen_step_rel
        if rel <= 0.0:
            return
        base = np.diag(np.square(np.asarray(self.config.local_sigma, dtype=float)))
        for e, a, b in self.local_edges:
            c, s = math.cos(self.local[a][2]), math.sin(self.local[a][2])
            rot = np.array([[c, -s], [s, c]])  # the local frame from scan a's frame
            cov = base.copy()
            cov[:2, :2] += rel**2 * (rot.T @ (self.unseen_sum[b] - self.unseen_sum[a]) @ rot)
            edge = self.graph.edges[e]
            self.graph.edges[e] = dataclasses.replace(
                edge, sqrt_info=np.linalg.cholesky(np.linalg.inv(cov)).T
            )

    def optimize_final(self, max_nfev: int = 30) -> None:
        """The final optimization (after a flight, at the end of a log): the front-end edges
        loosened along what their scans did not see (:meth:`loosen_unseen`), then
        :meth:`optimize`."""
        self.loosen_unseen()
        self.optimize(max_nfev=max_nfev)

    def _search_loops(self, k: int, nid: int, pose: np.ndarray, active: list[_Submap]) -> None:
        cfg = self.config
        g = self.to_global(pose)
        recent = len(self.submaps) - len(active) - cfg.loop_skip_recent_submaps
        old = [sm for sm in self.submaps[: max(recent, 0)] if sm.finished and sm.center is not None]
        cands = []
        if old:
            # the submaps' centres in the output frame via their optimized anchors
            g_sm = np.array([self.graph.poses[sm.node] for sm in old])
            anchors = np.array([sm.anchor_local for sm in old])
            centres = np.array([[sm.center[0], sm.center[1], 0.0] for sm in old])  # type: ignore[index]
            c = compose(g_sm, relative_pose(anchors, centres))
            dist = np.hypot(c[:, 0] - g[0], c[:, 1] - g[1])
            cands = [
                (float(dist[i]), old[i]) for i in np.flatnonzero(dist < cfg.loop_max_distance_m)
            ]
        cands.sort(key=lambda t: t[0])
        # keep the search grids of the submaps searched now only (memory)
        now = {id(sm) for _, sm in cands[: cfg.loop_max_submaps]}
        for key in self._with_pyramid - now:
            held = self._submap_by_id[key].dmap
            if held is not None:
                held._pyramid.clear()
        self._with_pyramid = now
        points, kinds = self.scans[k]
        wall = points[kinds == WALL]
        for _, sm in cands[: cfg.loop_max_submaps]:
            g_sm = self.graph.poses[sm.node]
            prior = compose(sm.anchor_local, relative_pose(g_sm, g))  # in the submap's frame
            m = self.matcher.match(
                wall,
                prior,
                sm.dmap,
                cfg.loop_linear_window_m,
                cfg.loop_angular_window_rad,
                report_degeneracy=True,
            )
            # judged against the graph's estimate: the front end drifts by at most a fraction
            # of the path flown since the submap was built
            path = self.path_m[k] - self.path_m[min(sm.first_scan, k)]
            verdict = loop_verdict(cfg, m, relative_pose(prior, m.pose), path)
            if verdict == "gated":
                self.n_loops_gated += 1
            elif verdict == "weak":
                self.n_loops_weak += 1
            elif verdict == "accepted":
                z = relative_pose(sm.anchor_local, m.pose)
                self.graph.add_edge(sm.node, nid, z, sigma=cfg.loop_sigma)
                self.n_loops += 1
                self.n_loops_since_opt += 1

    def optimize(self, max_nfev: int = 30) -> None:
        """Optimize the pose graph and update the local-to-output correction."""
        self.graph.optimize(max_nfev=max_nfev)
        self.n_loops_since_opt = 0
        self.n_headings_since_opt = 0
        self.n_optimizations += 1
        if self.node_ids:
            last = self.node_ids[-1]
            g = self.graph.poses[last]
            loc = self.local[self.node_scan[-1]]
            # global_from_local such that compose(global_from_local, loc) == g
            rot = g[2] - loc[2]
            c, s = np.cos(rot), np.sin(rot)
            t = g[:2] - np.array([c * loc[0] - s * loc[1], s * loc[0] + c * loc[1]])
            self.global_from_local = np.array([t[0], t[1], float(wrap_angle(rot))])

    # ---------------------------------------------------------------- results
    def poses(self) -> np.ndarray:
        """(S, 3) every scan's pose in the output frame from the graph's node poses: scans
        between nodes keep their front-end motion relative to the node before them."""
        if not self.local:
            return np.empty((0, 3))
        local = np.array(self.local)  # (S, 3)
        node = np.array(self.scan_node)  # (S,) trajectory node of each scan
        node_local = local[np.array(self.node_scan)[node]]
        node_pose = np.array(self.graph.poses)[np.array(self.node_ids)[node]]
        return compose(node_pose, relative_pose(node_local, local))

    def map_mapper(self, origin_xy: tuple[float, float], size_m: tuple[float, float]):
        """An empty LogOddsMapper for the output map: no wall-line moments (it is not matched
        against), and each hit marks the cell half a cell behind its endpoint, so a wall's
        surface cell, not the free cell in front of it, gets the hits scattered around it.
        ``origin_xy`` is moved down onto the lattice of ``SlamConfig.map_lattice_xy``."""
        res = self.config.mapper.resolution_m
        lattice = np.asarray(self.config.map_lattice_xy, dtype=float)
        corner = lattice + np.floor((np.asarray(origin_xy, dtype=float) - lattice) / res) * res
        corner = np.round(corner, 9)  # [m] -31.65, not -31.650000000000002, in map.yaml
        cfg = dataclasses.replace(
            self.config.mapper,
            subcell_planes=False,
            hit_depth_m=0.5 * res,
            log_odds_hit=self.config.map_log_odds_hit,
        )
        return LogOddsMapper(cfg, (float(corner[0]), float(corner[1])), size_m)

    def build_map(self, poses: np.ndarray, scans: list[int] | None = None):
        """A LogOddsMapper with the scans inserted at ``poses`` (S, 3): every scan, or those
        of ascending index ``scans`` (e.g. from :meth:`map_scans`)."""
        r = self.config.mapper.grow_chunk_m  # [m] margin; the grid grows to the scans
        lo = poses[:, :2].min(axis=0) - r
        hi = poses[:, :2].max(axis=0) + r
        mapper = self.map_mapper((lo[0], lo[1]), (hi[0] - lo[0], hi[1] - lo[1]))
        for k in range(len(self.scans)) if scans is None else scans:
            pts, kinds = self.scans[k]
            mapper.update_kinds(poses[k], pts, kinds)
        return mapper

    def map_scans(self, min_period_s: float = 0.0) -> list[int]:
        """Indices of the scans a map takes at one scan per ``min_period_s`` [s] of scan time
        at most (all of them at 0)."""
        out: list[int] = []
        last = -math.inf
        for k, stamp in enumerate(self.stamps):
            if scan_due(stamp, last, min_period_s):
                out.append(k)
                last = stamp
        return out


def loop_verdict(cfg: SlamConfig, match: ScanMatch, off: np.ndarray, path_m: float) -> str:
    """What a loop-closure match is: "gated" (its offset ``off`` (3,) [m, m, rad] from the
    graph's estimate is more than the front end can have drifted over ``path_m`` [m] since
    the submap: an alias, as repeated rooms and doors score as well as the true place),
    "weak" (farther than ``loop_far_m`` and scoring below ``loop_far_min_score``), "poor"
    (not converged, degenerate, or below the score or inlier minimum) or "accepted"."""
    shift = float(np.hypot(off[0], off[1]))
    if cfg.loop_gate_rad_per_m > 0 and (
        shift > cfg.loop_gate_m + cfg.loop_gate_rel * path_m
        or abs(off[2]) > cfg.loop_gate_rad + cfg.loop_gate_rad_per_m * path_m
    ):
        return "gated"
    if not (
        match.converged
        and match.n_degenerate == 0  # along a corridor the match does not know where
        and match.search_score >= cfg.loop_min_score
        and match.inlier_fraction >= cfg.loop_min_inliers
    ):
        return "poor"
    if shift > cfg.loop_far_m and match.search_score < cfg.loop_far_min_score:
        return "weak"
    return "accepted"


def match_points(points_xy: np.ndarray, kinds: np.ndarray, cfg: SlamConfig) -> np.ndarray:
    """(M, 2) the wall returns of a scan's (n, 2) body-frame points [m] (kinds (n,)) within
    ``cfg.match_max_range_m``: what the front end matches."""
    use = np.asarray(kinds) == WALL
    if cfg.match_max_range_m < cfg.max_range_m:
        use &= np.hypot(points_xy[:, 0], points_xy[:, 1]) <= cfg.match_max_range_m
    return points_xy[use]


def scan_due(stamp: float, last: float, period_s: float) -> bool:
    """True when a scan at ``stamp`` [s] is at least ``period_s`` after the ``last`` one taken
    (to within the rounding of summed scan periods): one scan per period."""
    return stamp - last >= period_s - 1e-9


def beam_kinds(ranges: np.ndarray, min_range_m: float, max_range_m: float) -> np.ndarray:
    """(n,) int8 kinds of a level scan's ranges (n,) [m]: not finite or at or beyond
    max_range_m NO_RETURN, below min_range_m INVALID, others WALL."""
    r = np.asarray(ranges, dtype=float)
    kinds = np.full(r.shape, WALL, dtype=np.int8)
    no_ret = ~np.isfinite(r) | (r >= max_range_m)
    kinds[no_ret] = NO_RETURN
    kinds[~no_ret & (r < min_range_m)] = INVALID
    return kinds


def scan_points(
    ranges: np.ndarray, angles: np.ndarray, min_range_m: float, max_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 2) [m] and :func:`beam_kinds` (n,) of a level scan (a NO_RETURN beam's
    point at max_range_m)."""
    r = np.asarray(ranges, dtype=float)
    kinds = beam_kinds(r, min_range_m, max_range_m)
    rr = np.where(kinds == NO_RETURN, max_range_m, r)
    return np.stack([rr * np.cos(angles), rr * np.sin(angles)], axis=1), kinds


def _odom_at(odom: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """(S, 3) odometry poses at the scan stamps: the latest ODOM message at or before each
    (messages sorted by time, zero-stamp messages dropped)."""
    od = odom[odom[:, 0] > 0]
    od = od[np.argsort(od[:, 0], kind="stable")]
    idx = np.clip(np.searchsorted(od[:, 0], stamps, side="right") - 1, 0, len(od) - 1)
    return od[idx, 1:]


# scan k's motion prior (3,) [m, m, rad] in scan k-1's frame from the log and the SLAM so far
# (its ``local`` poses), or None for the SLAM's own prior (constant velocity)
MotionPrior = Callable[[int, "SubmapSlam"], "np.ndarray | None"]


def beam_angles(log: Any) -> Callable[[int], np.ndarray]:
    """Scan k's (n,) beam angles [rad] of a log with per-scan ``ranges``, ``angle_min``,
    ``angle_increment`` and ``angles(k)`` (:class:`CarmenLog`, a bag's scan log), computed
    once per beam layout."""
    cache: dict[tuple[int, float, float], np.ndarray] = {}

    def angles(k: int) -> np.ndarray:
        key = (len(log.ranges[k]), float(log.angle_min[k]), float(log.angle_increment[k]))
        if key not in cache:
            cache[key] = log.angles(k)
        return cache[key]

    return angles


def slam_scans(
    stamps: np.ndarray,
    scan: Callable[[int], tuple[np.ndarray, np.ndarray]],
    config: SlamConfig,
    motion: MotionPrior | None = None,
    progress: Any = None,
) -> SlamResult:
    """Offline SLAM over a log's scans, the one loop of every log format (:func:`run_slam`,
    ``sim.rosbag_io.run_bag_slam``); the output frame is the first scan's pose.

    Parameters
    ----------
    stamps
        (S,) scan stamps [s].
    scan
        Scan k's points (n, 2) [m, scan frame, beam order] and beam kinds (n,) int8.
    motion
        Scan k's motion prior (from scan 1 on), or None for none at all: a laser-only log,
        whose poses the tracked front end decides late (``config.front_end_tracks`` > 1,
        nav/slam/tracks.py).
    progress
        Optional tqdm-like object with ``update(n)``.
    """
    t0 = time.perf_counter()
    tracked = None
    if motion is None and config.front_end_tracks > 1:
        from nav.slam.tracks import TrackedFrontEnd

        tracked = TrackedFrontEnd(config)
    slam = tracked.slam if tracked is not None else SubmapSlam(config)
    for k in range(len(stamps)):
        pts, kinds = scan(k)
        if tracked is not None:
            tracked.add_scan(float(stamps[k]), pts, kinds)
        else:
            delta = motion(k, slam) if motion is not None and k > 0 else None
            slam.add_scan(float(stamps[k]), pts, kinds, delta)
        if progress is not None:
            progress.update(1)
    if tracked is not None:
        tracked.flush()
    return finish_slam(slam, t0)


def run_slam(
    log: CarmenLog,
    config: SlamConfig | None = None,
    use_odometry: bool = False,
    progress: Any = None,
) -> SlamResult:
    """Offline SLAM on a CARMEN log (:func:`slam_scans`); the output frame is the first
    scan's pose.

    Parameters
    ----------
    use_odometry
        Use ODOM increments as the motion prior (for logs with real odometry); otherwise
        laser only.
    progress
        Optional tqdm-like object with ``update(n)``.
    """
    cfg = config or SlamConfig()
    angles = beam_angles(log)

    def scan(k: int) -> tuple[np.ndarray, np.ndarray]:
        top = min(cfg.max_range_m, float(log.range_max[k]))
        return scan_points(log.ranges[k], angles(k), cfg.min_range_m, top)

    motion = None
    if use_odometry and log.has_odometry():
        odom = _odom_at(log.odom, log.stamps)
        motion = odometry_prior(odom)
    return slam_scans(log.stamps, scan, cfg, motion, progress)


def odometry_prior(poses: np.ndarray) -> MotionPrior:
    """The motion prior of (S, 3) odometry poses [m, m, rad] at the scan stamps: the
    increment ``relative_pose(p_{k-1}, p_k)``."""

    def motion(k: int, _slam: SubmapSlam) -> np.ndarray:
        return relative_pose(poses[k - 1], poses[k])

    return motion


def finish_slam(slam: SubmapSlam, t0: float) -> SlamResult:
    """The final optimization, the poses and the map rebuilt from them, of an offline run
    started at ``t0`` (``time.perf_counter()``)."""
    slam.optimize_final(max_nfev=100)
    poses = slam.poses()
    mapper = slam.build_map(poses)
    return SlamResult(
        stamps=np.asarray(slam.stamps),
        poses=poses,
        grid=mapper.to_grid(),
        n_nodes=len(slam.node_ids),
        n_submaps=len(slam.submaps),
        n_loop_closures=slam.n_loops,
        n_match_failures=slam.n_failures,
        wall_time_s=time.perf_counter() - t0,
    )


def align_se2(est_xy: np.ndarray, ref_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid 2D alignment (rotation R, translation t) minimizing sum |R est + t - ref|^2.

    Umeyama (1991) / Horn without scale: with centred point sets, ``H = sum e_c r_c^T``,
    ``H = U S V^T``, ``R = V diag(1, det(V U^T)) U^T`` and ``t = mean(ref) - R mean(est)``.
    """
    me, mr = est_xy.mean(axis=0), ref_xy.mean(axis=0)
    h = (est_xy - me).T @ (ref_xy - mr)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, d]) @ u.T
    return rot, mr - rot @ me


def ate_rmse(est_xy: np.ndarray, ref_xy: np.ndarray) -> float:
    """Absolute trajectory error RMSE [m] of (N, 2) positions after SE(2) alignment."""
    rot, t = align_se2(est_xy, ref_xy)
    err = est_xy @ rot.T + t - ref_xy
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def relative_pose_errors(
    est: np.ndarray, ref: np.ndarray, step: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose errors of (N, 3) planar poses ``est`` against ``ref`` (x [m], y [m],
    theta [rad]) over the pairs (i, i + step): the motion between the two in the first's
    frame, ``d = relative_pose(p_i, p_i+step)``, and the error ``e = relative_pose(d_ref,
    d_est)``; returns (translational ``|e_xy|`` [m], rotational ``|e_theta|`` [rad]), each
    (N - step,). The metric of Kümmerle et al. (2009), here over the trajectory's own
    consecutive pairs instead of their published relation files: no alignment, so a drift
    that accumulates slowly costs little, and a wrong step costs its own size."""
    est = np.asarray(est, dtype=float)
    ref = np.asarray(ref, dtype=float)
    d_est = relative_pose(est[:-step], est[step:])
    d_ref = relative_pose(ref[:-step], ref[step:])
    e = relative_pose(d_ref, d_est)
    return np.hypot(e[:, 0], e[:, 1]), np.abs(e[:, 2])
