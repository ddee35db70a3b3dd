"""A laser-only front end that keeps doubtful steps open: a small beam of hypotheses.

Without odometry the front end's constant-velocity guess is no prior worth keeping, and on a
log like Intel's (0.55 m / 0.31 rad between scans, a 180-deg scanner, long corridors) one
scan often cannot tell the true step from a pose pulled back along a corridor by the
submap's extent (docs/slam.md, "Session 28"). Here every step that needs a search produces a
set of candidate poses; when several score about as well, each becomes a *track* with its
own copy of the active submaps, and the tracks are ranked by their accumulated score. A
scan's pose is decided (committed to :class:`nav.slam.offline.SubmapSlam`, which then
inserts it, makes it a node and searches loops as usual) only ``track_lag`` scans later, from
the best track; tracks that disagree with the decision are dropped.

All poses here are front-end local poses (x [m], y [m], yaw [rad]), as ``SubmapSlam.local``.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from nav.slam.mapper import WALL, LogOddsMapper
from nav.slam.matcher import DistanceMap, ScanMatch, _interp_distance, transform_points
from nav.slam.offline import SlamConfig, SubmapSlam, _Submap, match_points
from nav.slam.posegraph import compose, relative_pose


@dataclass(eq=False)
class _Track:
    """One hypothesis of the recent trajectory and the local map built from it."""

    poses: list[np.ndarray]  # (3,) local pose of every scan so far
    submaps: list[_Submap]  # the active submaps (1 or 2; the first is the matching target)
    score: float = 0.0  # [-] accumulated candidate score (only differences matter)
    failed: list[bool] = field(default_factory=list)  # per scan: no usable match, prior kept

    def branch(self) -> _Track:
        """An independent copy (the submaps' log-odds copied, their fields shared until
        the next insertion replaces them)."""
        subs = [
            _Submap(
                sm.mapper.copy(), sm.anchor_local, -1, sm.n_scans, dmap=sm.dmap, dirty=sm.dirty
            )  # fmt: skip
            for sm in self.submaps
        ]
        return _Track(list(self.poses), subs, self.score, list(self.failed))


@dataclass(frozen=True)
class _Candidate:
    pose: np.ndarray  # (3,) local pose
    forward: float  # [-] mean score of the scan's points on the track's target
    reverse: float  # [-] mean score of the previous scans' points on this scan's field
    match: ScanMatch | None  # None: the prior kept (no usable match)

    @property
    def total(self) -> float:
        """The candidate's score on its track: forward plus reverse."""
        return self.forward + self.reverse


def scan_field(wall_xy: np.ndarray, resolution: float, margin_m: float = 1.0) -> DistanceMap:
    """The distance field (body frame) of one scan's (N, 2) wall points [m]: the target of
    the reverse check. Cells holding a point are occupied; the field is clipped at 1 m."""
    lo = wall_xy.min(axis=0) - margin_m
    hi = wall_xy.max(axis=0) + margin_m
    shape = np.ceil((hi - lo) / resolution).astype(int) + 1
    occ = np.zeros((shape[1], shape[0]), dtype=bool)
    cells = np.floor((wall_xy - lo) / resolution).astype(int)
    occ[cells[:, 1], cells[:, 0]] = True
    return DistanceMap.from_occupied(occ, resolution, (float(lo[0]), float(lo[1]), 0.0))


def visible_points(
    points_body: np.ndarray, ranges: np.ndarray, angles: np.ndarray, slack_m: float
) -> np.ndarray:
    """(M,) bool: which of the (M, 2) points [m], in the new scan's body frame, that scan
    should have seen: within its beams' angles (``angles`` (n,) ascending [rad]) and short
    of the range ``ranges`` (n,) [m] of the nearest beam plus ``slack_m``."""
    ang = np.arctan2(points_body[:, 1], points_body[:, 0])
    rng = np.hypot(points_body[:, 0], points_body[:, 1])
    step = (angles[-1] - angles[0]) / max(len(angles) - 1, 1)
    idx = np.rint((ang - angles[0]) / step).astype(int)
    inside = (idx >= 0) & (idx < len(angles))
    beam = np.where(inside, ranges[np.clip(idx, 0, len(angles) - 1)], 0.0)
    return inside & (rng < beam + slack_m)


class TrackedFrontEnd:
    """Laser-only front end with delayed decisions, feeding a :class:`SubmapSlam`.

    Push scans in with :meth:`add_scan` (no odometry); call :meth:`flush` after the last one.
    ``slam`` holds the decided scans (``slam.local`` lags the input by ``track_lag`` scans
    until the flush).
    """

    def __init__(self, config: SlamConfig | None = None) -> None:
        self.slam = SubmapSlam(config)
        self.config = self.slam.config
        self.matcher = self.slam.matcher
        self.tracks: list[_Track] = []
        # (stamp [s], (n, 2) points, (n,) kinds) of the undecided scans
        self.pending: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self.history: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per scan:
        # (wall points (N, 2) body frame, ranges (n,), angles (n,)) for the reverse check
        # the tracks' own submaps (their matching targets) take a miss of track_log_odds_miss
        self.mapper_config = dataclasses.replace(
            self.config.mapper, log_odds_miss=self.config.track_log_odds_miss
        )
        self._field_scan = -1  # len(history) when _field_cache was built
        self._field_cache: DistanceMap | None = None
        self.n_branched = 0  # scans at which some track kept more than one candidate
        self.n_max_tracks = 0

    # ---------------------------------------------------------------- per scan
    def add_scan(self, stamp: float, points_xy: np.ndarray, kinds: np.ndarray) -> None:
        """Process one scan ((n, 2) body-frame points [m] in beam order, (n,) beam kinds)."""
        kinds = np.asarray(kinds)
        wall = match_points(points_xy, kinds, self.config)
        ranges = np.hypot(points_xy[:, 0], points_xy[:, 1])
        ranges = np.where(kinds == WALL, ranges, self.config.max_range_m)
        angles = np.arctan2(points_xy[:, 1], points_xy[:, 0])
        self.history.append((wall, ranges, angles))
        self.pending.append((stamp, points_xy, kinds))
        if not self.tracks:
            track = _Track([np.zeros(3)], [self._new_submap(np.zeros(3))], failed=[False])
            self._insert(track, np.zeros(3), points_xy, kinds)
            self.tracks = [track]
        else:
            self.tracks = self._extend(points_xy, kinds, wall)
        self.n_max_tracks = max(self.n_max_tracks, len(self.tracks))
        if len(self.pending) > self.config.track_lag:
            self._commit()

    def flush(self) -> None:
        """Decide every pending scan from the best track."""
        while self.pending:
            self._commit()

    # ---------------------------------------------------------------- helpers
    def _new_submap(self, anchor: np.ndarray) -> _Submap:
        """A track's own submap anchored at ``anchor`` (3,) (no graph node: -1)."""
        r = 5.0  # [m] initial half-size, as SubmapSlam's
        mapper = LogOddsMapper(self.mapper_config, (anchor[0] - r, anchor[1] - r), (2 * r, 2 * r))
        return _Submap(mapper, anchor.copy(), -1)

    def _insert(
        self, track: _Track, pose: np.ndarray, points_xy: np.ndarray, kinds: np.ndarray
    ) -> None:
        """Insert a scan at ``pose`` into the track's active submaps, as SubmapSlam does
        (a new submap after ``scans_per_submap`` scans, the older one dropped at twice)."""
        for sm in track.submaps:
            sm.mapper.update_kinds(pose, points_xy, kinds)
            sm.n_scans += 1
            sm.dirty = True
        n = self.config.scans_per_submap
        if track.submaps[-1].n_scans >= n:
            track.submaps.append(self._new_submap(pose))
        track.submaps = [sm for sm in track.submaps if sm.n_scans < 2 * n]

    def _extend(self, points_xy: np.ndarray, kinds: np.ndarray, wall: np.ndarray) -> list[_Track]:
        """Every track's children for the new scan ((n, 2) points, (n,) kinds, (M, 2) wall
        points), the best ``front_end_tracks`` kept."""
        cfg = self.config
        children: list[tuple[float, _Track, _Candidate]] = []  # (score, parent, candidate)
        branched = False
        for track in self.tracks:
            cands = self._candidates(track, wall)
            best = cands[0].total
            kept = [c for c in cands if c.total >= best - cfg.track_branch_margin]
            kept = kept[: cfg.track_max_children]
            branched |= len(kept) > 1
            children.extend((track.score + c.total, track, c) for c in kept)
        self.n_branched += int(branched)
        children.sort(key=lambda t: -t[0])
        children = children[: cfg.front_end_tracks]
        # the parent's submaps go to its last surviving child; the others get copies
        last_child = {}
        for i, (_, parent, _) in enumerate(children):
            last_child[id(parent)] = i
        out = []
        for i, (score, parent, cand) in enumerate(children):
            # siblings come first in this order, so they copied the parent before it moves on
            track = parent if last_child[id(parent)] == i else parent.branch()
            track.poses.append(cand.pose)
            track.failed.append(cand.match is None)
            track.score = score
            self._insert(track, cand.pose, points_xy, kinds)
            out.append(track)
        return out

    def _candidates(self, track: _Track, wall: np.ndarray) -> list[_Candidate]:
        """The scan's candidate poses on a track, best total first (near-duplicates merged).

        Gauss-Newton from the constant-velocity prior; after a large step or a poor match
        also the correlative searches around the last pose: the whole window
        (``recovery_linear_m``) and a 3 x 3 grid of sub-windows of half-width
        ``track_subwindow_m`` covering it (the search's beam keeps few peaks per window)."""
        cfg = self.config
        last = track.poses[-1]
        step = relative_pose(track.poses[-2], last) if len(track.poses) >= 2 else None
        prior = last.copy() if step is None else compose(last, step)
        dmap = track.submaps[0].target(cfg.refresh_every)
        matches = [self.matcher.match(wall, prior, dmap)]
        search = (
            step is None
            or matches[0].inlier_fraction < cfg.recovery_min_inliers
            or np.hypot(step[0], step[1]) > cfg.recovery_step_m
            or abs(step[2]) > cfg.recovery_step_rad
        )
        if search and cfg.recovery_linear_m > 0:
            lin, ang = cfg.recovery_linear_m, cfg.recovery_angular_rad
            matches.append(self.matcher.match(wall, last, dmap, lin, ang))
            sub = cfg.track_subwindow_m
            for dx in (-2 * sub, 0.0, 2 * sub):
                for dy in (-2 * sub, 0.0, 2 * sub):
                    centre = compose(last, np.array([dx, dy, 0.0]))
                    matches.append(self.matcher.match(wall, centre, dmap, sub, ang))
        good = [m for m in matches if m.converged and m.inlier_fraction > 0.3]
        if not good:
            return [_Candidate(prior, 0.0, 0.0, None)]
        top = max(m.score for m in good)
        good = [m for m in good if m.score >= cfg.track_min_score_ratio * top]
        if len(good) == 1 and len(self.tracks) == 1:
            # nothing to rank: the scores only matter between candidates and tracks
            return [_Candidate(good[0].pose, good[0].score, 0.0, good[0])]
        cands: list[_Candidate] = []
        for m in good:  # near-duplicates (several searches find the same peak): the first
            if not any(_same_pose(m.pose, c.pose) for c in cands):
                cands.append(_Candidate(m.pose, m.score, self._reverse(track, m.pose), m))
        cands.sort(key=lambda c: -c.total)
        return cands

    def _reverse(self, track: _Track, pose: np.ndarray) -> float:
        """Mean score of the previous ``track_reverse_scans`` scans' wall points that the new
        scan at ``pose`` should see, on the new scan's own distance field (0 without any)."""
        cfg = self.config
        n = cfg.track_reverse_scans
        if n <= 0:
            return 0.0
        wall, ranges, angles = self.history[-1]
        if wall.shape[0] < 3:
            return 0.0
        k = len(track.poses)  # the new scan's index
        pts = []
        for j in range(max(0, k - n), k):
            rel = relative_pose(pose, track.poses[j])  # scan j in the new scan's frame
            pts.append(transform_points(rel, self.history[j][0]))
        p = np.concatenate(pts) if pts else np.empty((0, 2))
        p = p[visible_points(p, ranges, angles, cfg.track_reverse_slack_m)]
        if p.shape[0] == 0:
            return 0.0
        d, inside = _interp_distance(self._field(), p)
        sig = self.matcher.config.search_sigma_m
        return float(np.mean(np.where(inside, np.exp(-0.5 * (d / sig) ** 2), 0.0)))

    def _field(self) -> DistanceMap:
        """The newest scan's own distance field (:func:`scan_field`), built once per scan."""
        k = len(self.history)
        if self._field_cache is None or self._field_scan != k:
            self._field_cache = scan_field(self.history[-1][0], self.config.resolution_m)
            self._field_scan = k
        return self._field_cache

    def _commit(self) -> None:
        """Decide the oldest pending scan from the best track; drop the tracks that put it
        elsewhere."""
        stamp, points_xy, kinds = self.pending.popleft()
        k = len(self.slam.local)
        best = max(self.tracks, key=lambda t: t.score)
        pose = best.poses[k]
        # every track shares the decided scans before k; at k, a child of the same parent
        # holds the very same array
        self.tracks = [t for t in self.tracks if t.poses[k] is pose]
        self.slam.n_failures += int(best.failed[k])
        self.slam.add_scan(stamp, points_xy, kinds, pose=pose)


def _same_pose(a: np.ndarray, b: np.ndarray, tol_m: float = 0.05, tol_rad: float = 0.02) -> bool:
    d = relative_pose(a, b)
    return bool(np.hypot(d[0], d[1]) < tol_m and abs(d[2]) < tol_rad)
