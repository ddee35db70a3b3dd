"""The mission state machine: align on the ground, take off, fly tasks, return home, land.

::

    ALIGN --(estimator initialised, align time over)--> TAKEOFF --(at altitude)--> FLY
    FLY --(task gives a path)--> FLY (following it) --(task exhausted)--> RETURN_HOME? --> HOVER
    HOVER --(hover time over)--> LAND --(on the floor, slow)--> LANDED

    abort paths:  low battery      -> RETURN_HOME (then HOVER, LAND)
                  estimator unhealthy -> HOVER (hold the estimate) -> LAND
                  unreachable goal -> HOVER -> LAND, ``failure`` set (the CLI exits 3)
                  a waypoint held back from twice -> the same
                  ground station   -> MANUAL (sticks; automatic hover when released)

A *task* says where to go next (:class:`WaypointTask`, :class:`GotoTask`,
:class:`ExploreTask`); the mission turns each path into a timed :class:`nav.reference.Reference`
and samples it into setpoints for the position loop. The mission reads only the state
estimate, the flight software's map and the battery reading, never the truth.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from maps.errors import MissionError
from maps.grid import OccupancyGrid
from nav.angles import wrap_angle, yaw_from_quaternion
from nav.explore import Frontier, FrontierExplorer
from nav.guard import GuardConfig, ProximityGuard, ScanObstacles
from nav.msgs import Setpoint, StateEstimate
from nav.planning import DEFAULT_EFFORT, Planner, WallClearance, path_length, window_cspace
from nav.reference import PacedReference, Reference


class Mode(StrEnum):
    """Mission modes (what the ground station shows)."""

    ALIGN = "align"
    TAKEOFF = "takeoff"
    FLY = "fly"
    RETURN_HOME = "return_home"
    HOVER = "hover"
    LAND = "land"
    LANDED = "landed"
    MANUAL = "manual"


@dataclass(frozen=True)
class MissionConfig:
    """Timing and limits of the mission."""

    align_s: float = 2.0  # [s] on the ground at rest before take-off (estimator alignment)
    cruise_z_m: float = 1.0  # [m] cruise altitude in W (take-off climbs to it)
    climb_speed_mps: float = 0.5  # [m/s] take-off climb speed
    land_speed_mps: float = 0.3  # [m/s] descent speed
    hover_s: float = 2.0  # [s] hover at the last goal before landing
    max_speed_mps: float = 1.0  # [m/s] horizontal speed limit
    max_accel_mps2: float = 1.0  # [m/s^2] acceleration limit
    # [m/s] above it a new path starts where the vehicle can stop (Mission._path_start); a
    # stop from below it overshoots a few centimetres (0.5 m/s: 6 cm)
    moving_speed_mps: float = 0.5
    # [m/s^2] a braking line is never shorter than the stop at this deceleration (the
    # guard's brake_mps2): the vehicle flies that far whatever the map says, and a new path
    # started short of it is a step back that the position loop flies as a reversal
    hard_brake_mps2: float = 1.5
    # [rad] moving within this of the heading, the yaw turns along the braking line and the
    # path may go on without a stop (the shortest line, 0.125 m from 0.5 m/s in 0.5 s, turns
    # 7 deg at 2 rad/s^2); further off, the line is flown at the current yaw and ends at rest
    braking_max_yaw_offset_rad: float = math.radians(7.0)
    max_yaw_rate_radps: float = 1.0  # [rad/s]
    # [rad] across a blended corner the yaw may lead or lag the motion by this much, so the
    # arc is flown at its acceleration limit rather than the yaw rate's (Reference). Off:
    # at 60 deg whole office explores were 4.5 % shorter, but the guard acted four times as
    # long and one of 20 touched a block in a 0.8 m slot (docs/planning.md, "Session 24")
    max_yaw_lag_rad: float = 0.0
    # [m] a path's reference slows its clock while it leads the estimate by more than this
    # along its motion, and stops it at pace_stop_lead_m (PacedReference): a vehicle the
    # guard holds back is waited for, not chased. Over a whole office explore the lead stays
    # below 0.24 m, so in normal flight the reference runs on mission time
    pace_lead_m: float = 0.35
    pace_stop_lead_m: float = 0.6  # [m]
    # [s] a path whose clock has stood this long is given up: the task chooses again (the
    # way home is planned again) from where the vehicle is
    pace_stall_s: float = 3.0
    # [m] the estimate moved this much farther in one tick than its velocity carried it (a
    # pose correction): the path is given up and the task chooses again from the new
    # estimate, as when it is blocked. Kept, the path is a step for the position loop, which
    # overshoots it: 0.16 m past a guarded setpoint after a 0.32 m correction, into a rack
    # (docs/planning.md, "Session 26"). In 20 whole office explores the estimate's 20 Hz
    # second difference stays below 13 mm: the rule is for the warehouse's corrections
    replan_jump_m: float = 0.10
    # [s] a path's horizontal acceleration feed-forward leads its reference by this, the
    # attitude loop's lag (PacedReference). On the office main job, 0 / 0.15 / 0.25 / 0.35 s
    # gave a velocity tracking error of 0.176 / 0.103 / 0.089 / 0.095 m/s RMS and 28.7 /
    # 14.2 / 1.8 / 0.5 s above 1.1 m/s (docs/planning.md, "Session 26")
    accel_lead_s: float = 0.25
    touchdown_height_m: float = 0.06  # [m] above the resting height: counts as landed
    return_home: bool = False  # fly back to the start when the task is exhausted
    low_battery_fraction: float = 0.25  # [-] remaining charge that triggers return home
    unhealthy_hover_s: float = 3.0  # [s] hover on estimator failure before landing
    # [s] a take-off after a landing (the ground station's) waits until the vehicle has
    # rested this long, then aligns again: an alignment that began at the touchdown took
    # its bounce for biases, and the take-off lost its height within a second
    landed_settle_s: float = 1.0
    manual_speed_mps: float = 0.8  # [m/s] full stick horizontal speed
    manual_climb_mps: float = 0.5  # [m/s] full stick climb rate
    manual_yaw_rate_radps: float = 1.0  # [rad/s] full stick yaw rate
    manual_timeout_s: float = 0.5  # [s] sticks without update count as released
    replan_interval_s: float = 1.0  # [s] how often the remaining path is re-checked
    # [m] waypoint missions: the path is fitted to the map this far ahead (WaypointTask;
    # 0: the waypoints are flown as given), and kept this far beyond the robot radius from
    # walls. At 0.05 (the guard's 0.30 m) 2 of 10 warehouse SLAM loops touched, at 0.10 none
    # (docs/planning.md, "Session 30")
    waypoint_lookahead_m: float = 4.0
    waypoint_clear_m: float = 0.10
    task_deadline_s: float = math.inf  # [s] after this the task ends: return home and land


COMMANDS = ("takeoff", "land", "return_home", "hover", "goto", "explore", "manual")


def _checked_numbers(
    values: Any, lengths: tuple[int, ...], what: str, nan_last: bool = False
) -> tuple[float, ...]:
    """``values`` as floats when there are ``lengths`` of them and all are finite (the last
    may be NaN with ``nan_last``); ValueError naming ``what`` otherwise."""
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers, got {values!r}") from None
    finite = [math.isfinite(v) or (nan_last and i == len(out) - 1 and math.isnan(v))
              for i, v in enumerate(out)]  # fmt: skip
    if len(out) not in lengths or not all(finite):
        raise ValueError(f"{what} must be {' or '.join(map(str, lengths))} finite numbers, "
                         f"got {values!r}")  # fmt: skip
    return out


@dataclass(frozen=True, slots=True)
class MissionOutput:
    """What the mission asks of the flight controller at one tick."""

    setpoint: Setpoint
    armed: bool  # False: rotors stopped (on the ground)
    mode: Mode


class Task(Protocol):
    """Where to go next. ``next_path`` returns (n, 2|3) world points starting at the vehicle,
    or None when the task is complete. It may raise :class:`maps.errors.MissionError` for an
    unreachable goal. The mission also asks, where a task has them: ``path_blocked`` /
    ``home_path_blocked`` or ``blocked_ahead`` (each ``replan_interval_s``), ``path_after_goal``
    (approaching the goal) and ``resume`` (a path given up on the way)."""

    def next_path(self, position: np.ndarray, grid: OccupancyGrid | None) -> np.ndarray | None:
        """The next path from ``position`` (3,) [m] on the current map, or None when done."""
        ...


@dataclass
class WaypointTask:
    """Fly straight lines through given waypoints (n, 3) [m], once, around what the map
    shows in the way.

    :meth:`next_path` hands the mission every waypoint left in one path, fitted to the map
    (the SLAM map as it now is, or the floorplan) within ``lookahead_m`` of the path's
    start, where ``reach_m`` (the vehicle's radius plus ``clear_m``: 0.35 m, 5 cm beyond
    the guard's disc) is the nearest the vehicle may come to a wall:
    - a leg that passes closer than that to a wall within the lookahead, away from its ends
      (an end that close, the vehicle beside a wall, is judged outside ``reach_m`` of it),
      is flown around it:
      OMPL plans it on the map near it, with the planning margin, else a narrower one,
      unknown space counted free (:meth:`detour`);
    - a waypoint that close to a wall (but the last) is passed by: the path is planned from
      the point before it to the next waypoint clear of walls, and the waypoint counts as
      reached at the plan's vertex nearest it. A door's waypoint that the map, 0.3-0.5 m
      off, puts in the jamb is flown through the door as mapped.
    Without a plan the waypoints are flown as given, and the guard stops the vehicle where
    the laser sees the wall. :meth:`blocked_ahead` is the mission's periodic check of the
    path within ``lookahead_m`` as the map grows and moves with the estimate. Without them,
    the user's lines were flown where the map put the estimate: with the estimate 0.3-0.5 m
    off, into the jambs of doors (docs/planning.md, "Session 30"). ``lookahead_m`` 0: the
    waypoints are flown as given.

    When the mission gives a path up on the way (blocked ahead, the guard held the vehicle
    back, the estimate jumped), :meth:`resume` hands back the waypoints it had not reached,
    and the next path flies on to them from where the vehicle is. Held back a second time
    on the way to the same waypoint without coming ``progress_m`` closer to it, the vehicle
    cannot reach it, and the next :meth:`next_path` raises :class:`maps.errors.MissionError`.
    (A waypoint the guard stops the vehicle short of is not held back from: the path ends
    there, and its clock stops only 0.6 m behind its reference.)
    """

    waypoints: np.ndarray
    planning: PlanningConfig = field(default_factory=lambda: PlanningConfig())
    clear_m: float = MissionConfig.waypoint_clear_m  # [m] beyond the robot radius
    lookahead_m: float = MissionConfig.waypoint_lookahead_m  # [m]
    detour_pad_m: float = 3.0  # [m] a detour is planned within this of its leg's box
    progress_m: float = 0.25  # [m]
    _left: np.ndarray | None = field(default=None, init=False)  # (k, 3) not handed out [m]
    _given: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), init=False)
    # (n, 3) the path handed out last, the row in it at which each waypoint of ``_given``
    # is reached, and the rows handed out as given (no plan), which blocked_ahead lets be
    _path: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), init=False)
    _rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int), init=False)
    _as_given: set[int] = field(default_factory=set, init=False)
    # (waypoints left, distance [m] to the next one) when the vehicle was last held back
    _held: tuple[int, float] | None = field(default=None, init=False)
    _unreachable: str | None = field(default=None, init=False)
    _count: int = field(default=0, init=False)  # waypoints, consecutive repeats as one

    @classmethod
    def flown(cls, waypoints: np.ndarray, config: MissionConfig) -> WaypointTask:
        """The task for ``waypoints`` (n, 3) [m], fitted as ``config`` says
        (``waypoint_lookahead_m``, ``waypoint_clear_m``)."""
        return cls(waypoints, clear_m=config.waypoint_clear_m,
                   lookahead_m=config.waypoint_lookahead_m)  # fmt: skip

    @property
    def reach_m(self) -> float:
        """[m] the nearest a path may come to a wall: the radius plus ``clear_m``."""
        return self.planning.robot_radius_m + self.clear_m

    def next_path(self, position: np.ndarray, grid: OccupancyGrid | None) -> np.ndarray | None:
        """``position`` (3,) [m] and every waypoint left, fitted to ``grid`` (class
        docstring), or None when no waypoint is left."""
        if self._unreachable is not None:
            raise MissionError(self._unreachable)
        if self._left is None:
            w = np.asarray(self.waypoints, dtype=float).reshape(-1, 3)
            keep = np.ones(len(w), dtype=bool)  # none at all: the ground station's take-off
            keep[1:] = np.linalg.norm(np.diff(w, axis=0), axis=1) > 1e-6
            self._left = w[keep]  # as the reference keeps them: counted alike (resume)
            self._count = len(self._left)
        if not len(self._left):
            return None
        self._given, self._left = self._left, self._left[:0]
        path, rows = [np.asarray(position, dtype=float)], []
        as_given: set[int] = set()
        passed: list[np.ndarray] = []  # waypoints passed by, too near a wall
        run = 0.0  # [m] along the path to its last point
        for i, w in enumerate(self._given):
            a = path[-1]
            # the map, where the path is fitted to it: within the lookahead, and on to the
            # first waypoint clear of walls after one passed by
            fit = grid if run < self.lookahead_m or passed else None
            near = fit is not None and self._too_near(fit, w)
            if near and i < len(self._given) - 1:
                passed.append(w)
                continue
            start = len(path)  # a is row start - 1
            blocked = fit is not None and (
                bool(passed) or self._leg_blocked(fit, a, w, self.lookahead_m - run)
            )
            plan = self.detour(fit, a, w) if fit is not None and blocked else None
            if plan is not None:
                path.extend(np.column_stack([plan[1:-1], np.full(len(plan) - 2, w[2])]))
                path.append(w)
                rows.extend(self._passed_rows(np.vstack(path[start:]), passed, start))
                rows.append(len(path) - 1)
            else:
                stops = [*passed, w]
                if blocked or near:
                    as_given.update(range(len(path), len(path) + len(stops)))
                rows.extend(range(len(path), len(path) + len(stops)))
                path.extend(stops)
            passed = []
            run += path_length(np.vstack(path[start - 1 :]))
        self._path, self._rows, self._as_given = np.vstack(path), np.array(rows), as_given
        return self._path

    @staticmethod
    def _passed_rows(plan: np.ndarray, passed: list[np.ndarray], first: int) -> list[int]:
        """The rows at which the waypoints ``passed`` by (each (3,) [m], in order) count as
        reached: each at the vertex of ``plan`` (k, 3) [m] (rows ``first`` on) nearest it,
        in order. Counted as reached at the plan's end instead, a waypoint the vehicle had
        flown past was handed back when the plan was given up, and the next path flew back
        to it (office loop, seed 4, 85 s)."""
        rows, k = [], 0
        for p in passed:
            k += int(np.argmin(np.linalg.norm(plan[k:] - p, axis=1)))
            rows.append(first + k)
        return rows

    def blocked_ahead(self, ahead: np.ndarray, grid: OccupancyGrid | None) -> bool:
        """True when, within ``lookahead_m`` of its start, a point of ``ahead`` (k, 3) [m]
        (the reference's point now, then the points of the last path it has not reached)
        comes closer to a wall of ``grid`` than ``reach_m``, or a leg between them does (as
        :meth:`next_path` judges them), unless that point was handed out as given."""
        if grid is None or len(ahead) < 2:
            return False
        first = len(self._path) - (len(ahead) - 1)  # the row of ahead[1] in the last path
        run = 0.0
        for j in range(1, len(ahead)):
            if run >= self.lookahead_m:
                break
            a, b = ahead[j - 1], ahead[j]
            if first + j - 1 not in self._as_given and (
                self._too_near(grid, b) or self._leg_blocked(grid, a, b, self.lookahead_m - run)
            ):
                return True
            run += float(np.linalg.norm(b - a))
        return False

    def _too_near(self, grid: OccupancyGrid, w: np.ndarray) -> bool:
        """True when ``w`` (3,) [m] is ``reach_m`` or nearer to a wall of ``grid`` (between
        cell centres): outside the free space of the margin ``clear_m``, to which
        :meth:`detour` can plan."""
        near = WallClearance(grid, w[None, :2], self.reach_m).at(w[None, :2])[0]
        return bool(near <= self.reach_m)

    def _leg_blocked(
        self, grid: OccupancyGrid, a: np.ndarray, b: np.ndarray, upto_m: float = math.inf
    ) -> bool:
        """True when the first ``upto_m`` [m] of the leg from ``a`` to ``b`` (3,) [m] (the
        lookahead left: a long leg's far part is judged as the vehicle comes near it, and
        the map's region judged stays small) pass closer than ``reach_m`` to a wall of
        ``grid`` (by more than half a cell; sampled at half a cell), apart from within
        ``reach_m`` of an end that is itself that close."""
        reach, res = self.reach_m, grid.resolution
        length = float(np.hypot(*(b[:2] - a[:2])))
        seen = min(length, upto_m)  # [m] of the leg judged
        if seen <= 0.0:
            return False
        n = int(math.ceil(2.0 * seen / res)) + 1
        along = np.linspace(0.0, seen, n)  # [m]
        pts = a[:2] + (along / length)[:, None] * (b[:2] - a[:2])
        near = WallClearance(grid, pts[[0, -1]], reach).at(pts)
        spared = (along < reach) & (near[0] < reach)
        if seen == length:
            spared |= (length - along < reach) & (near[-1] < reach)
        return bool(np.any(near[~spared] < reach - 0.5 * res))

    def detour(self, grid: OccupancyGrid, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """(n, 2) a path [m] from ``a`` to ``b`` (3,) [m] planned by OMPL on ``grid`` within
        ``detour_pad_m`` of the leg, unknown space free, with the planning margin, else the
        narrow margin, else ``clear_m`` (the margin at which the waypoints judged clear of
        walls are free); None when none finds one."""
        cfg = self.planning
        pad = self.detour_pad_m
        box = np.array([np.minimum(a[:2], b[:2]) - pad, np.maximum(a[:2], b[:2]) + pad])
        lo, hi = np.floor(grid.world_to_grid(box)).astype(int)
        window = grid.region(int(lo[0]), int(lo[1]), int(hi[0]) + 1, int(hi[1]) + 1)
        for margin in (cfg.margin_m, cfg.narrow_margin_m, self.clear_m):
            planner = Planner(window, cfg.robot_radius_m, margin, unknown_is_free=True, seed=0)
            try:
                return planner.plan(a[:2], b[:2], cfg.plan_effort)
            except MissionError:
                continue
        return None

    def resume(self, unreached: np.ndarray, position: np.ndarray, held_back: bool) -> None:
        """The mission gave up the last path with its points ``unreached`` (k, 3) [m] (its
        tail is that of the last path handed out) and the vehicle at ``position`` (3,) [m];
        ``held_back``: because the vehicle could not follow it (class docstring)."""
        left = self._given[self._rows >= len(self._path) - len(unreached)]
        if held_back and len(left):
            gap = float(np.linalg.norm(np.asarray(position, dtype=float) - left[0]))
            held = self._held
            if held is not None and held[0] == len(left) and gap > held[1] - self.progress_m:
                x, y, z = left[0]
                number = self._count - len(left) + 1
                self._unreachable = (f"waypoint {number} ({x:g}, {y:g}, {z:g}) not reached: "
                                     f"held back {gap:.2f} m from it twice")  # fmt: skip
            else:
                self._held = (len(left), gap)
        self._left, self._given = left, left[:0]


HOME_APPROACH_M = 0.6  # [m] the way home may end this far from home, then fly straight in
LEVEL_SNAP_M = 0.05  # [m] a path starts at its altitude when the estimate is this close to it


@dataclass(frozen=True)
class PlanningConfig:
    """How goal-directed tasks plan on the flight software's map."""

    robot_radius_m: float = 0.25  # [m] vehicle radius for the configuration space
    # the margins were measured on maps whose cells straddled the floorplan's, where the
    # wall cells reached up to half a cell in front of the surface; on the floorplan's own
    # cells (SlamConfig.map_lattice_xy) they reach none, so each margin has that half cell
    # (0.025 m) more (docs/planning.md, "Session 16")
    margin_m: float = 0.225  # [m] safety margin added to the radius (SLAM errors ~0.2 m)
    plan_effort: int = DEFAULT_EFFORT  # [-] OMPL motion checks per query after a first solution
    goal_tolerance_m: float = 0.2  # [m] a goal this close counts as reached
    check_margin_m: float = 0.125  # [m] margin of the blocked-path check (< margin_m)
    # [m] exploration's second pass: once no frontier is worth a trip with margin_m, the
    # pockets behind narrower passages are explored with this margin, and their paths are
    # checked with half of it (see FrontierExplorer.narrow_margin_m)
    narrow_margin_m: float = 0.125

    def check_margin_for(self, goal_margin_m: float) -> float:
        """Margin [m] of the blocked-path check of a path to a goal found reachable with
        ``goal_margin_m`` [m]: the check margin, or half the goal's margin when that is
        thinner (a goal of the explorer's second pass, behind a narrow passage)."""
        return min(self.check_margin_m, 0.5 * goal_margin_m)


class _PlanningTask:
    """Shared planning of the goal-directed tasks (OMPL on the current map)."""

    def __init__(self, planning: PlanningConfig | None = None) -> None:
        self.planning = planning or PlanningConfig()
        self._grid: OccupancyGrid | None = None  # the latest map planned or checked on
        self._planners: dict[float, Planner] = {}  # on ``_grid``, by margin [m]
        self._home_margin = self.planning.margin_m  # [m] the last way home was planned with

    def _planner_for(self, grid: OccupancyGrid, margin_m: float | None = None) -> Planner:
        """A planner on ``grid`` with ``margin_m`` [m] (default: the planning margin), built
        once per map object and margin."""
        cfg = self.planning
        margin = cfg.margin_m if margin_m is None else margin_m
        self._use_map(grid)
        if margin not in self._planners:
            self._planners[margin] = Planner(grid, cfg.robot_radius_m, margin, seed=0)
        return self._planners[margin]

    def _use_map(self, grid: OccupancyGrid) -> None:
        """Make ``grid`` the latest map (the way home is planned on it); planners on an older
        map are dropped."""
        if grid is not self._grid:
            self._grid, self._planners = grid, {}

    def _plan(
        self,
        grid: OccupancyGrid | None,
        start: np.ndarray,
        goal: np.ndarray,
        margin_m: float | None = None,
    ) -> np.ndarray:
        """(n, 2) a path from ``start`` to ``goal`` [m] on ``grid`` with ``margin_m`` [m]
        (default: the planning margin)."""
        if grid is None:
            raise MissionError("no map to plan on")
        planner = self._planner_for(grid, margin_m)
        return planner.plan(start[:2], goal[:2], self.planning.plan_effort)

    def _check_margin(self) -> float:
        """Margin [m] of the blocked-path check of the current path."""
        return self.planning.check_margin_m

    def path_blocked(self, path: np.ndarray, grid: OccupancyGrid | None) -> bool:
        """True when the remaining ``path`` (n, 3) [m] crosses blocked space of the new map.

        Paths are planned with ``margin_m`` but checked with the thinner ``check_margin_m``
        (hysteresis): map noise near walls narrows the planning free space by a cell or two
        at every update, and checking against it replanned, from rest, every second. A
        first vertex inside the check's blocked space (the plan escaped from there) does not
        count."""
        return self._crosses_blocked(path, grid, self._check_margin(), home=False)

    def home_path_blocked(self, path: np.ndarray, grid: OccupancyGrid | None) -> bool:
        """:meth:`path_blocked` for the way home (n, 3) [m] of :meth:`plan_home`, checked
        with ``check_margin_for`` the margin it was planned with; a last vertex (home) inside
        the check's blocked space does not count either (the way home ends with a straight
        leg into home when the map puts it in the margin of clutter).

        Without it the way home was planned once and flown whatever the map showed later:
        flying home with the estimate 0.53 m off, the map took the rack ends where the scans
        now put them, 0.15 m from the path, and the vehicle touched one (whole warehouse
        explore, nearest frontier, seed 1, docs/planning.md, "Session 24")."""
        margin = self.planning.check_margin_for(self._home_margin)
        return self._crosses_blocked(path, grid, margin, home=True)

    def _crosses_blocked(
        self, path: np.ndarray, grid: OccupancyGrid | None, margin_m: float, home: bool
    ) -> bool:
        """True when ``path`` (n, 3) [m] crosses the configuration space of ``grid`` with
        ``margin_m`` [m] (the latest map from now on), its first vertex not counted when
        inside it, nor its last one with ``home``."""
        if grid is None or len(path) < 2:
            return False
        self._use_map(grid)
        xy = np.asarray(path, dtype=float)[:, :2]
        cs, g = window_cspace(grid, xy, self.planning.robot_radius_m, margin_m)
        if not cs.grid_point_free(float(g[0, 0]), float(g[0, 1])):
            g = g[1:]
        if home and len(g) and not cs.grid_point_free(float(g[-1, 0]), float(g[-1, 1])):
            g = g[:-1]
        return len(g) >= 2 and not cs.grid_path_is_free(g)

    def free_distance(self, start_xy: np.ndarray, end_xy: np.ndarray) -> float:
        """How far [m] the straight line from ``start_xy`` toward ``end_xy`` (world (2,) [m])
        stays in the free space paths are planned in (the latest map, the safety margin; from
        a start inside that margin, the thinner check margin's): its length when all of it
        does, 0 when the start is not free, else up to the first blocked cell (sampled at a
        fifth of a cell). Without a map, the whole length.

        The check margin from inside the safety margin, because that is where a path turns
        blocked (a map update moves a wall by a cell or two, the position loop overshoots a
        corner): flying at 1 m/s along a wall 0.40 m away, a braking line of 0 started the
        new path where the vehicle was, at speed, and its first leg (out of the margin,
        backwards) was flown as a reversal that swung the vehicle into the wall (office
        explore, seed 12, 0.10.0 before this)."""
        a, b = np.asarray(start_xy, dtype=float)[:2], np.asarray(end_xy, dtype=float)[:2]
        length = float(np.hypot(*(b - a)))
        if self._grid is None or length == 0.0:
            return length
        cfg = self.planning
        for margin in (cfg.margin_m, cfg.check_margin_m):
            cs, g = window_cspace(self._grid, np.array([a, b]), cfg.robot_radius_m, margin)
            if cs.grid_point_free(float(g[0, 0]), float(g[0, 1])):
                break
        n = int(math.ceil(5.0 * length / self._grid.resolution)) + 1
        pts = np.floor(g[0] + np.linspace(0.0, 1.0, n)[:, None] * (g[1] - g[0])).astype(int)
        blocked = np.flatnonzero(~cs.cells_free(pts[:, 0], pts[:, 1]))
        return length if blocked.size == 0 else length * max(int(blocked[0]) - 1, 0) / (n - 1)

    def plan_home(self, position: np.ndarray, home: np.ndarray) -> np.ndarray:
        """(n, 2) a path from ``position`` back to ``home`` on the last map [m]: planned with
        the safety margin, else with the thinner check margin, else with the margin the
        explorer's second pass checks its paths with (``check_margin_for(narrow_margin_m)``):
        a pocket entered along such a path can be left along one. Measured cause: an office explore
        (seed 0) flew into a pocket of the south-east room on the second pass, and on the
        map it then had, the way out was blocked at the check margin: the mission landed
        there, "no path home" (docs/planning.md, "Session 15"). Home is where the vehicle took
        off, so it is free even when the map puts it in the margin of clutter or next to the
        unknown wedge the laser never saw behind the take-off: the plan then ends at the free
        cell nearest to home (within ``HOME_APPROACH_M``) and the last leg flies straight home.

        Raises
        ------
        MissionError
            When no path is found (the mission then lands where it is: a straight line home
            would cross whatever the planner could not get around).
        """
        if self._grid is None:
            raise MissionError("no map to plan the way home on")
        cfg = self.planning
        reason = "no free space near home"
        last = cfg.check_margin_for(cfg.narrow_margin_m)
        for margin in dict.fromkeys((cfg.margin_m, cfg.check_margin_m, last)):
            planner = self._planner_for(self._grid, margin)
            cs = planner.cspace
            goal = np.array(home[:2], dtype=float)
            cx, cy = (int(v) for v in np.floor(cs.to_grid(goal)))
            approach = 0 <= cx < cs.width and 0 <= cy < cs.height and bool(cs.blocked[cy, cx])
            try:
                if approach:
                    ex, ey = cs.nearest_free_cell((cx, cy), HOME_APPROACH_M / cs.grid.resolution)
                    goal = cs.to_world(np.array([ex + 0.5, ey + 0.5]))
                path = planner.plan(position[:2], goal, cfg.plan_effort)
            except MissionError as exc:
                reason = str(exc)
                continue
            self._home_margin = margin
            return np.vstack([path, home[:2]]) if approach else path
        raise MissionError(f"no path home: {reason}")


class GotoTask(_PlanningTask):
    """Plan to one goal (x, y[, z]) [m] on the current map; replan when the path is blocked."""

    def __init__(self, goal: np.ndarray, planning: PlanningConfig | None = None) -> None:
        super().__init__(planning)
        self.goal = np.asarray(goal, dtype=float)

    def check_reachable(self, grid: OccupancyGrid, start_xy: np.ndarray) -> None:
        """Raise :class:`nav.planning.UnreachableGoalError` (a MissionError) unless the goal
        is reachable from ``start_xy`` (2,) [m] on ``grid`` (fast: no search)."""
        self._planner_for(grid).check_reachable(start_xy, self.goal[:2])

    def next_path(self, position: np.ndarray, grid: OccupancyGrid | None) -> np.ndarray | None:
        """A path to the goal, or None once within the goal tolerance."""
        if np.hypot(*(position[:2] - self.goal[:2])) <= self.planning.goal_tolerance_m:
            return None
        path = self._plan(grid, position, self.goal)
        z = self.goal[2] if self.goal.size > 2 else math.nan
        return np.column_stack([path, np.full(len(path), z)])


class ExploreTask(_PlanningTask):
    """Frontier exploration: fly to the best frontier until none is reachable.

    Unreachable frontiers are blacklisted. The current goal is kept while its frontier
    exists: a blocked path is replanned to the same goal (the utility strategy may switch to
    a clearly better one, see ``FrontierExplorer.keep_bonus``). A new goal is chosen when the
    goal's frontier has been seen on the way or the goal is reached. The direction of travel
    (along the current path, at the vehicle) goes to the explorer, whose utility strategy
    prefers frontiers ahead.

    Approaching a goal, within ``pass_through_m`` along the path, the task chooses
    the goal after it, as if the vehicle were there (:meth:`path_after_goal`); when the path
    to it leaves the goal within ``pass_max_turn_rad`` of the way in, the vehicle flies
    through the goal instead of stopping at it. Without this, a whole warehouse explore
    stopped about once every 3 s, mostly at goals followed by one straight ahead
    (docs/planning.md, "Session 23").
    """

    def __init__(self, explorer: FrontierExplorer, planning: PlanningConfig | None = None) -> None:
        super().__init__(planning)
        self.explorer = explorer
        self.goal: Frontier | None = None
        self.decisions = 0  # goals chosen (a replan to the same goal does not count)
        self.replans = 0  # paths planned
        self.max_attempts = 8  # frontiers tried per decision before giving up on the rest
        self.pass_through_m = 1.5  # [m] choose the goal after this far before a goal (0: off)
        self.pass_max_turn_rad = math.pi / 3.0  # [rad] sharper turns at a goal stop there
        # [m] farther than this before the path's start (on its braking line), not yet
        self.pass_start_m = 0.05
        self._path: np.ndarray | None = None  # (n, 2) last path given [m]
        self._pass_asked: Frontier | None = None  # the goal the one after it was sought for
        self._passed: list[np.ndarray] = []  # (2,) goals flown through without stopping [m]

    def _nearest_segment(self, position_xy: np.ndarray) -> tuple[int, float]:
        """(index k, fraction s in [0, 1]) of the point of the last path's segment k nearest
        ``position_xy`` (2,) [m]; needs a path of at least two points."""
        path = self._path
        assert path is not None and len(path) >= 2
        a, b = path[:-1], path[1:]
        ab = b - a
        ll = np.maximum((ab * ab).sum(axis=1), 1e-12)
        s = np.clip(((position_xy - a) * ab).sum(axis=1) / ll, 0.0, 1.0)
        d2 = ((a + s[:, None] * ab - position_xy) ** 2).sum(axis=1)
        k = int(np.argmin(d2))
        return k, float(s[k])

    def travel_direction(self, position_xy: np.ndarray) -> np.ndarray | None:
        """(2,) unit direction of the last path's segment nearest ``position_xy`` (2,) [m];
        None without a path or at its end (the vehicle is at rest there)."""
        path = self._path
        if path is None or len(path) < 2:
            return None
        k, s = self._nearest_segment(position_xy)
        if k == len(path) - 2 and s >= 1.0 - 1e-9:
            return None
        ab = path[k + 1] - path[k]
        return ab / max(float(np.hypot(*ab)), 1e-6)

    def path_after_goal(
        self, position: np.ndarray, grid: OccupancyGrid | None
    ) -> np.ndarray | None:
        """(n, 3) the path on from the current goal (its first point) to the goal after it (z
        nan), once the vehicle at ``position`` (3,) [m] is within ``pass_through_m`` of the
        goal along the path, or None: not there yet, asked already for this goal, no goal
        after it, no path to it, or a turn at the goal sharper than ``pass_max_turn_rad``
        between the line from the vehicle to the goal and the way out (the path's first
        point 0.5 m from the goal): the vehicle then stops at the goal and chooses again.
        The goal after it is the explorer's choice from the current goal with the direction
        of the way in, the current goal skipped; given a path, it becomes the goal.

        The mission then flies the straight line from the vehicle to the goal, so it is not
        asked yet while the vehicle is more than ``pass_start_m`` before the path's start
        (on the braking line of a path just planned) or while that line crosses the blocked
        space of the path check (:meth:`path_blocked`'s margin). Measured cause: a replan's
        path (a braking line, then a dog-leg to a goal 1.1 m away, its vertices up to 0.41 m
        off the line) was replaced at the next tick by the line, 62 deg off the motion; the
        reference began with a pivot from rest while the vehicle flew on at 0.77 m/s, and it
        came back into a rack (whole warehouse explore, nearest seed 2, docs/planning.md,
        "Session 27")."""
        goal, path = self.goal, self._path
        if grid is None or goal is None or path is None or len(path) < 2:
            return None
        end = path[-1]
        if self.pass_through_m <= 0.0 or self._pass_asked is goal:
            return None
        if math.hypot(position[0] - end[0], position[1] - end[1]) > self.pass_through_m:
            return None  # farther in a straight line (the fast path, at every tick)
        k, frac = self._nearest_segment(position[:2])
        seg = np.hypot(*(path[1:] - path[:-1]).T)
        if (1.0 - frac) * seg[k] + seg[k + 1 :].sum() > self.pass_through_m:
            return None  # farther along the path than that
        start_gap = math.hypot(position[0] - path[0, 0], position[1] - path[0, 1])
        if k == 0 and frac == 0.0 and start_gap > self.pass_start_m:
            return None  # on the braking line before the path's start: asked again later
        line = np.array([position[:2], end])
        if self._crosses_blocked(line, grid, self._check_margin(), home=False):
            return None  # the line cuts the path's corners through blocked space: later
        self._pass_asked = goal
        way_in = end - position[:2]
        way_in = way_in / max(float(np.hypot(*way_in)), 1e-6)
        after = self.explorer.next_goal(grid, end, way_in, skip=goal)
        if after is None or after.goal_xy is None or self._was_passed(after):
            return None
        try:
            on = self._plan(grid, end, np.asarray(after.goal_xy), after.margin_m)
        except MissionError:
            return None  # left to the decision at the goal, which blacklists it
        out = on[np.hypot(*(on - end).T) > 0.5]  # the way out, past any kink at the goal
        if len(out) == 0:
            return None
        d = out[0] - end
        cos_turn = float(d @ way_in) / float(np.hypot(*d))
        if cos_turn < math.cos(self.pass_max_turn_rad):
            return None
        self.decisions += 1
        self.replans += 1
        self._passed.append(np.asarray(goal.goal_xy, dtype=float).copy())
        self.goal = after
        self._path = np.vstack([position[:2], on]).astype(float)
        return np.column_stack([on, np.full(len(on), math.nan)])

    def _was_passed(self, goal: Frontier) -> bool:
        """True when ``goal`` is one the vehicle flew through (within half a tile)."""
        return any(self.explorer.same_goal(goal.goal_xy, xy) for xy in self._passed)

    def next_path(self, position: np.ndarray, grid: OccupancyGrid | None) -> np.ndarray | None:
        """A path to the next frontier, or None when exploration is complete. A goal the
        vehicle flew through (:meth:`path_after_goal`) chosen again is blacklisted, as one
        reached and still a frontier (``FrontierExplorer.reached_m``)."""
        if grid is None:
            return None
        heading = self.travel_direction(position[:2])
        current = self.goal
        if current is not None and self.explorer.goal_is_stale(grid, current):
            current = None
        for _ in range(self.max_attempts):
            goal = self.explorer.next_goal(grid, position[:2], heading, current)
            if goal is None:
                self.goal = self._path = None
                return None
            if self._was_passed(goal):
                # flown through and still the best: as a goal reached and still a frontier
                self.explorer.blacklist(np.asarray(goal.goal_xy))
                gone = goal.goal_xy
                self._passed = [xy for xy in self._passed if not self.explorer.same_goal(gone, xy)]
                continue
            try:
                path = self._plan(grid, position, np.asarray(goal.goal_xy), goal.margin_m)
            except MissionError:
                self.explorer.blacklist(np.asarray(goal.goal_xy))
                continue
            same = (
                self.goal is not None
                and self.goal.goal_xy is not None
                and float(np.hypot(*(goal.goal_xy - self.goal.goal_xy))) <= 0.5
            )
            self.decisions += 0 if same else 1
            self.replans += 1
            self.goal = goal
            self._path = np.asarray(path, dtype=float)[:, :2].copy()
            return np.column_stack([path, np.full(len(path), math.nan)])
        self.goal = self._path = None
        return None

    def _check_margin(self) -> float:
        """The check margin for the current goal's margin (``PlanningConfig.check_margin_for``)."""
        if self.goal is None or math.isnan(self.goal.margin_m):
            return self.planning.check_margin_m
        return self.planning.check_margin_for(self.goal.margin_m)

    def path_blocked(self, path: np.ndarray, grid: OccupancyGrid | None) -> bool:
        """Blocked (see :meth:`_PlanningTask.path_blocked`), or the goal has been seen on the
        way (``FrontierExplorer.goal_is_stale``)."""
        if super().path_blocked(path, grid):
            return True
        return (
            grid is not None
            and self.goal is not None
            and self.explorer.goal_is_stale(grid, self.goal)
        )


def _yaw_of(q: np.ndarray) -> float:
    """Heading [rad] of a world_from_body quaternion [x, y, z, w]."""
    return float(yaw_from_quaternion(q))


class Mission:
    """The state machine; call :meth:`update` at the position-loop rate.

    Parameters
    ----------
    task
        What to fly once airborne.
    config
        Timing and limits.
    task_factories
        Tasks the ground station can start by name (``"explore"``).
    guard
        The proximity guard's geometry (:mod:`nav.guard`): every airborne setpoint is kept
        clear of the laser returns :meth:`update` is given.
    """

    def __init__(
        self,
        task: Task,
        config: MissionConfig | None = None,
        task_factories: dict[str, Callable[[], Task]] | None = None,
        guard: GuardConfig | None = None,
        heights: tuple[float, float] = (-math.inf, math.inf),
    ) -> None:
        self.task = task
        self.guard = ProximityGuard(guard)
        # (lowest, highest) z [m] in W the ground station may send the vehicle to, with a goto
        # or the sticks (sim.scenario.flight_heights: away from floor and ceiling, and within
        # the altimeter's range, above which the height is not measured)
        self.heights = heights
        self.task_factories = dict(task_factories or {})  # ground-station tasks by name
        self.hold_when_done = False  # hover (not land) when the task is exhausted
        self._commands: list[tuple[str, tuple | None]] = []
        self.config = config or MissionConfig()
        self.mode = Mode.ALIGN
        self.failure: str | None = None  # why the mission could not be completed
        # why the ground station's latest task was refused (an unreachable goal): the
        # operator's command fails, not the mission; the vehicle hovers where it is
        self.refusal: str | None = None
        self.home: np.ndarray | None = None  # (3,) resting position on the ground [m]
        self._reference: PacedReference | None = None
        self._mode_since = 0.0  # [s] time the current mode was entered
        self._hold: Setpoint | None = None
        self._manual: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._manual_stamp = -math.inf
        self._takeoff_after = math.inf  # [s] a take-off commanded while landed: align then
        self._last_t = 0.0
        self._hover_duration = 0.0  # [s] how long the current HOVER lasts
        self._last_replan_check = -math.inf
        self.paced_ticks = 0  # ticks with the reference's clock slowed (PacedReference)
        self.stalls = 0  # paths given up after their clock stood pace_stall_s
        self.jumps = 0  # paths given up after the estimate jumped replan_jump_m
        # (t [s], x, y [m], vx, vy [m/s]) of the last estimate, horizontal, in W
        self._last_estimate: tuple[float, float, float, float, float] | None = None

    # ------------------------------------------------------------------ public
    @property
    def finished(self) -> bool:
        """True once landed after take-off."""
        return self.mode == Mode.LANDED

    @property
    def path(self) -> np.ndarray:
        """(n, 3) the path being followed [m] (empty when none)."""
        return self._reference.points if self._reference is not None else np.zeros((0, 3))

    def command(self, kind: str, target: tuple | None = None, sticks: tuple | None = None) -> None:
        """A ground-station command (applied at the next :meth:`update`).

        ``takeoff`` (from the ground), ``land``, ``return_home``, ``hover``, ``goto`` (target
        (x, y[, z]) [m]), ``explore`` (the task registered in ``task_factories``), ``manual``
        (sticks: roll, pitch, yaw rate, climb, each in [-1, 1]). After any command but
        ``land`` the vehicle hovers when its task is done instead of landing (the operator
        decides when to land). A malformed command (an unknown kind, a target or sticks of
        the wrong length, not numbers or not finite; a goto's z may be NaN: the cruise
        altitude) raises ValueError here, not in flight at the next tick.
        """
        if kind not in COMMANDS:
            raise ValueError(f"unknown ground command {kind!r}; one of {', '.join(COMMANDS)}")
        if kind == "goto":
            target = _checked_numbers(target, (2, 3), "a goto target (x, y[, z])", nan_last=True)
        if kind == "manual":
            if sticks is None:
                return
            vals = _checked_numbers(sticks, (4,), "sticks (roll, pitch, yaw rate, climb)")
            self._manual = tuple(float(v) for v in np.clip(vals, -1.0, 1.0))  # type: ignore
            self._manual_stamp = self._last_t
        self._commands.append((kind, target))

    def _apply_commands(self, t: float, est: StateEstimate) -> None:
        """Apply the ground-station commands queued since the last tick."""
        for kind, target in self._commands:
            airborne = self.mode not in (Mode.ALIGN, Mode.LANDED, Mode.LAND)
            if kind != "land":
                self.hold_when_done = True
            if kind == "land" and airborne:
                self._start_landing(t, est)
            elif kind == "land":  # on the ground: it stays there (a pending take-off is off)
                self._takeoff_after = math.inf
                if self.mode == Mode.ALIGN:
                    self._enter(Mode.LANDED, t)
            elif kind == "takeoff" and self.mode == Mode.LANDED:
                # aligned again where it rests (the navigator starts a fresh filter) once it
                # has settled, then up; home becomes the new start, as an autopilot's home
                # is where it armed
                self.task = WaypointTask(np.zeros((0, 3)))
                self._takeoff_after = self._mode_since + self.config.landed_settle_s
            elif kind == "return_home" and airborne:
                self._go_home(t, est)
            elif kind == "hover" and airborne:
                self._hold_here(t, est, math.inf)
            elif kind == "goto" and target is not None:
                z = float(np.clip(target[2], *self.heights)) if len(target) > 2 else math.nan
                self.task = GotoTask(np.array([target[0], target[1], z]))  # planned, not straight
                if airborne:
                    self._reference = None
                    self._enter(Mode.FLY, t)
            elif kind == "explore" and "explore" in self.task_factories:
                self.task = self.task_factories["explore"]()
                if airborne:
                    self._reference = None
                    self._enter(Mode.FLY, t)
            elif kind == "manual" and airborne and self.mode != Mode.MANUAL:
                self._reference = None
                self._hold = None
                self._enter(Mode.MANUAL, t)
        self._commands.clear()

    def update(
        self,
        t: float,
        estimate: StateEstimate,
        grid: OccupancyGrid | None = None,
        battery_fraction: float = 1.0,
        obstacles: ScanObstacles | None = None,
    ) -> MissionOutput:
        """Advance the state machine to ``t`` [s] and return the setpoint to fly, kept clear
        of ``obstacles`` (the recent laser returns, :class:`nav.guard.ScanObstacles`)."""
        self._last_t = t
        cfg = self.config
        if self._commands:
            self._apply_commands(t, estimate)
        if self.mode == Mode.ALIGN:
            if self.home is None:
                self.home = estimate.position.copy()
            if t - self._mode_since >= cfg.align_s:
                self.home = estimate.position.copy()
                self._start_takeoff(t, estimate)
            else:
                return MissionOutput(self._rest(t, estimate), False, self.mode)
        if self.mode == Mode.LANDED and t >= self._takeoff_after:
            self._takeoff_after = math.inf
            self._enter(Mode.ALIGN, t)
            return MissionOutput(self._rest(t, estimate), False, self.mode)
        if self.mode == Mode.LANDED:
            return MissionOutput(self._rest(t, estimate), False, self.mode)
        if self.mode not in (Mode.LAND, Mode.HOVER) and not estimate.healthy:
            self._hover_then_land(t, estimate, "estimator unhealthy")
        low_battery = battery_fraction < cfg.low_battery_fraction
        if self.mode == Mode.FLY and (low_battery or t >= cfg.task_deadline_s):
            self.failure = self.failure or ("low battery" if low_battery else None)
            self._go_home(t, estimate)
        elif self.mode == Mode.MANUAL and low_battery:
            self.failure = self.failure or "low battery"
            self._go_home(t, estimate)
        sp = self._step(t, estimate, grid)
        if obstacles is not None and self.mode != Mode.LANDED:
            sp = self.guard.apply(sp, estimate, obstacles)
            if self.mode == Mode.MANUAL:
                self._hold = sp  # the sticks move the guarded hold point, not one in a wall
        return MissionOutput(sp, True, self.mode)

    # ------------------------------------------------------------------ modes
    def _step(self, t: float, est: StateEstimate, grid: OccupancyGrid | None) -> Setpoint:
        """One tick of the airborne modes."""
        cfg = self.config
        jumped = self._estimate_jumped(t, est)
        if self.mode == Mode.MANUAL:
            return self._manual_setpoint(t, est)
        if self.mode == Mode.HOVER:
            if t - self._mode_since >= self._hover_duration:
                self._start_landing(t, est)
            else:
                return self._hold_setpoint(t)
        ref = self._reference
        if ref is not None:
            ref.advance(t, est.position)
            self.paced_ticks += ref.rate < 1.0
        flying = self.mode in (Mode.FLY, Mode.RETURN_HOME) and ref is not None
        # a clock stood pace_stall_s: the vehicle is held back from the path (by the guard,
        # on a map that has the path clear)
        stalled = flying and ref is not None and ref.stopped_s >= cfg.pace_stall_s
        self.stalls += stalled
        self.jumps += flying and jumped
        if flying and (stalled or jumped or self._replan_due(t, grid)):
            if self.mode == Mode.FLY:
                # blocked, held back, a jump of the estimate, or the goal is stale: choose again
                self._hand_back(t, est, held_back=stalled)
                self._reference = None
            else:
                self._go_home(t, est)  # the same on the way home: plan it again
        elif flying and self.mode == Mode.FLY:
            self._pass_through(t, est, grid)
        if self.mode in (Mode.TAKEOFF, Mode.FLY, Mode.RETURN_HOME) and (
            self._reference is None or self._reference.done(t)
        ):
            self._next(t, est, grid)
        if self.mode == Mode.HOVER:
            return self._hold_setpoint(t)
        if self.mode == Mode.LAND:
            assert self.home is not None
            landed_z = self.home[2] + cfg.touchdown_height_m
            if est.position[2] <= landed_z and abs(est.velocity[2]) < 0.15:
                self._enter(Mode.LANDED, t)
                return self._rest(t, est)
        assert self._reference is not None
        return self._reference.sample(t)

    def _estimate_jumped(self, t: float, est: StateEstimate) -> bool:
        """True when the estimate's horizontal position is more than ``replan_jump_m`` from
        where the last one's velocity carried it (a pose correction); remembers ``est``."""
        x, y = float(est.position[0]), float(est.position[1])
        vx, vy = float(est.velocity[0]), float(est.velocity[1])
        last, self._last_estimate = self._last_estimate, (t, x, y, vx, vy)
        if last is None:
            return False
        t0, x0, y0, vx0, vy0 = last
        dt = t - t0
        return math.hypot(x - x0 - vx0 * dt, y - y0 - vy0 * dt) > self.config.replan_jump_m

    def _hand_back(self, t: float, est: StateEstimate, held_back: bool) -> None:
        """The current path is given up at ``t`` [s]: the task's ``resume`` (when it has one)
        is given the path's points not reached, the estimate's position and ``held_back``."""
        resume = getattr(self.task, "resume", None)
        if resume is not None and self._reference is not None:
            resume(self._reference.unreached(t), est.position, held_back)

    def _replan_due(self, t: float, grid: OccupancyGrid | None) -> bool:
        """At ``replan_interval_s``: ask the task whether the remaining path still holds (the
        way home's check when flying home; a task's ``blocked_ahead`` is given the path from
        the reference's point now on, ``path_blocked`` the whole path)."""
        home = self.mode == Mode.RETURN_HOME
        ahead = None if home else getattr(self.task, "blocked_ahead", None)
        check = getattr(self.task, "home_path_blocked" if home else "path_blocked", None)
        if (check is None and ahead is None) or (
            t - self._last_replan_check < self.config.replan_interval_s
        ):
            return False
        self._last_replan_check = t
        assert self._reference is not None
        if ahead is not None:
            return bool(ahead(self._reference.ahead(t), grid))
        assert check is not None
        remaining = self._reference.points  # conservative: the whole current path
        return bool(check(remaining, grid))

    def _pass_through(self, t: float, est: StateEstimate, grid: OccupancyGrid | None) -> None:
        """Fly on through the current goal when the task has the path after it (the task's
        ``path_after_goal``, asked while the vehicle approaches the goal): from the estimate,
        at its velocity, to the goal, then that path."""
        after = getattr(self.task, "path_after_goal", None)
        if after is None:
            return
        on = after(est.position, grid)
        if on is None:
            return
        # est.position stands for the start _follow replaces with the estimate; on[0] is the goal
        self._follow(t, est, self._at_cruise(np.vstack([est.position, on])), None)

    def _next(self, t: float, est: StateEstimate, grid: OccupancyGrid | None) -> None:
        """The current reference is done: move on to the next path or mode."""
        if self.mode == Mode.RETURN_HOME:
            self._hover(t, est, self.config.hover_s)
            return
        if t >= self.config.task_deadline_s:
            self._go_home(t, est)
            return
        self.mode = Mode.FLY
        try:
            start, via = self._path_start(est)
            path = self.task.next_path(self._cruise_point(start), grid)
        except MissionError as exc:
            if self.hold_when_done:  # the operator's command, refused: hover for the next
                self.refusal = str(exc)
                self.task = WaypointTask(np.zeros((0, 3)))
                self._hover(t, est, math.inf)
                return
            self.failure = str(exc)
            self._hover(t, est, self.config.hover_s)
            return
        if path is None:
            if self.hold_when_done:
                self._hover(t, est, math.inf)
            elif self.config.return_home:
                self._go_home(t, est)
            else:
                self._hover(t, est, self.config.hover_s)
            return
        self._follow(t, est, self._at_cruise(path), via)

    def _start_takeoff(self, t: float, est: StateEstimate) -> None:
        assert self.home is not None
        top = self._cruise_point(self.home)
        self._reference = PacedReference(  # vertical: the clock is mission time
            Reference(
                np.vstack([self.home, top]),
                start_time_s=t,
                start_yaw_rad=_yaw_of(est.quaternion),
                max_speed_mps=self.config.climb_speed_mps,
                max_accel_mps2=self.config.max_accel_mps2,
            )
        )
        self._enter(Mode.TAKEOFF, t)

    def _start_landing(self, t: float, est: StateEstimate) -> None:
        assert self.home is not None
        here = est.position.copy()
        floor = here.copy()
        floor[2] = self.home[2] - 0.05  # aim slightly below the resting height: settle firmly
        self._reference = PacedReference(
            Reference(
                np.vstack([here, floor]),
                start_time_s=t,
                start_yaw_rad=_yaw_of(est.quaternion),
                max_speed_mps=self.config.land_speed_mps,
                max_accel_mps2=self.config.max_accel_mps2,
            )
        )
        self._enter(Mode.LAND, t)

    def _go_home(self, t: float, est: StateEstimate) -> None:
        assert self.home is not None
        start, via = self._path_start(est)
        path = np.vstack([self._cruise_point(start), self._cruise_point(self.home)])
        planner = getattr(self.task, "plan_home", None)
        if planner is not None:
            try:
                path = planner(start, self.home)
            except MissionError as exc:
                self._hover_then_land(t, est, str(exc))
                return
            path = self._at_cruise(path[:, :2])
        self._follow(t, est, path, via)
        self._enter(Mode.RETURN_HOME, t)

    def _braking_point(self, est: StateEstimate) -> np.ndarray | None:
        """(3,) [m] where the vehicle comes to rest from its horizontal velocity at
        ``max_accel_mps2`` along a straight line, or where that line leaves the free space
        (the task's ``free_distance``: the reference then brakes harder, from a lower start
        speed), but never nearer than the stop at ``hard_brake_mps2``; None below
        ``moving_speed_mps``, or with no room and no floor.

        The floor because the vehicle flies its stop whatever the map says. A path started
        short of it (the estimate 0.3-0.6 m off in a warehouse aisle, so the map put the
        vehicle in a rack's margin and left no room) began from rest at the estimate while
        the vehicle went on at 1 m/s: it stopped 0.36 m past, flew back at 0.73 m/s and
        overshot into the rack (docs/planning.md, "Session 27"). Along the floor's line the
        guard, not the map, keeps the vehicle off walls."""
        v = est.velocity[:2]
        speed = math.hypot(v[0], v[1])
        cfg = self.config
        if speed < cfg.moving_speed_mps:
            return None
        p = est.position.copy()
        stop = speed / (2.0 * cfg.max_accel_mps2)  # [s]: v * stop is the distance
        room = getattr(self.task, "free_distance", None)
        if room is not None:  # never into blocked space: a shorter line brakes harder
            floor = speed / (2.0 * cfg.hard_brake_mps2)
            stop = max(room(p[:2], p[:2] + v * stop) / speed, floor)
        if stop <= 0.0:  # no room, and no floor (hard_brake_mps2 inf): from where it is
            return None
        p[:2] += v * stop
        return p

    def _path_start(self, est: StateEstimate) -> tuple[np.ndarray, np.ndarray | None]:
        """(where a new path starts (3,) [m], the braking point or None): the braking point
        when the vehicle is moving (a path that leaves at a sharp angle to the motion would
        otherwise start from rest where the vehicle is, and the position loop brake it past
        the planned free space: 0.5 m at 1.4 m/s), else where it is."""
        via = self._braking_point(est)
        return (est.position if via is None else via), via

    def _follow(
        self, t: float, est: StateEstimate, path: np.ndarray, via: np.ndarray | None
    ) -> None:
        """Fly ``path`` (n, 3) [m], planned from :meth:`_path_start`: from the estimate, at
        its velocity, straight to the braking point ``via`` (3,) [m] when there is one, then
        the path. Moving more than ``braking_max_yaw_offset_rad`` off the heading, the
        braking line is flown at the current yaw and ends at rest (were the yaw to turn
        along it, a turn larger than the short line can fly would be a pivot from rest
        before it, and the vehicle's speed across the path would be lost to the position
        loop: 0.6 m/s into a corridor wall)."""
        cfg = self.config
        head = [est.position] if via is None else [est.position, self._cruise_point(via)]
        path = np.vstack([*head, path[1:]]) if len(path) > 1 else path
        if len(path) > 1 and abs(path[0, 2] - path[1, 2]) <= LEVEL_SNAP_M:
            # at the path's altitude: the reference counts a segment that climbs by the
            # estimate's millimetres as a climb, and stops at the corner after it to pivot
            path[0, 2] = path[1, 2]
        yaw = _yaw_of(est.quaternion)
        v = est.velocity
        off = abs(wrap_angle(math.atan2(v[1], v[0]) - yaw))
        reference = Reference(
            path,
            start_time_s=t,
            start_yaw_rad=yaw,
            max_speed_mps=cfg.max_speed_mps,
            max_accel_mps2=cfg.max_accel_mps2,
            max_yaw_rate_radps=cfg.max_yaw_rate_radps,
            start_velocity=v,
            hold_first_yaw=via is not None and off > cfg.braking_max_yaw_offset_rad,
            max_yaw_lag_rad=cfg.max_yaw_lag_rad,
        )
        self._reference = PacedReference(
            reference, cfg.pace_lead_m, cfg.pace_stop_lead_m, accel_lead_s=cfg.accel_lead_s
        )

    def _hover(self, t: float, est: StateEstimate, duration_s: float) -> None:
        """Hover for ``duration_s`` [s], then land: at the end of the current reference (the
        point just reached), or where the estimate is now when the reference was dropped
        mid-flight (a blocked path, a new ground-station goal) and no next path came."""
        if self._reference is None:
            self._hold_here(t, est, duration_s)
            return
        self._hold = self._reference.final()
        self._hover_duration = duration_s
        self._reference = None
        self._enter(Mode.HOVER, t)

    def _hover_then_land(self, t: float, est: StateEstimate, why: str) -> None:
        self.failure = self.failure or why
        self.hold_when_done = False
        self._hold_here(t, est, self.config.unhealthy_hover_s)

    def _hold_here(self, t: float, est: StateEstimate, duration_s: float) -> None:
        """Hover where the estimate is now for ``duration_s`` [s], then land."""
        self._hold = Setpoint(
            t, est.position.copy(), np.zeros(3), np.zeros(3), _yaw_of(est.quaternion)
        )
        self._reference = None
        self._hover_duration = duration_s
        self._enter(Mode.HOVER, t)

    def _hold_setpoint(self, t: float) -> Setpoint:
        assert self._hold is not None
        h = self._hold
        return Setpoint(t, h.position, np.zeros(3), np.zeros(3), h.yaw)

    def _manual_setpoint(self, t: float, est: StateEstimate) -> Setpoint:
        """Sticks move the hold point; released (or stale) sticks hold it: automatic hover."""
        cfg = self.config
        if self._hold is None:
            self._hold = Setpoint(
                t, est.position.copy(), np.zeros(3), np.zeros(3), _yaw_of(est.quaternion)
            )
        roll, pitch, yaw_rate, climb = self._manual
        if t - self._manual_stamp > cfg.manual_timeout_s:
            roll = pitch = yaw_rate = climb = 0.0
        h = self._hold
        c, s = math.cos(h.yaw), math.sin(h.yaw)
        # body frame: pitch stick +1 forward (+x), roll stick +1 banks right, towards -y
        # (sim.viewer.station.GroundCommand); it had moved the vehicle left
        vel = np.array(
            [
                cfg.manual_speed_mps * (c * pitch + s * roll),
                cfg.manual_speed_mps * (s * pitch - c * roll),
                cfg.manual_climb_mps * climb,
            ]
        )
        dt = t - h.stamp
        # a deflection's velocity is reached at the acceleration limit (centred sticks still
        # hold at once): a step to full stick had the hold point lead the vehicle by 0.27 m,
        # which the position loop chased at 1.09 m/s, past where the guard stopped the hold
        # point, into a door jamb
        dv = vel - h.velocity
        step = float(np.linalg.norm(dv))
        if vel.any() and step > cfg.max_accel_mps2 * dt:
            dv *= cfg.max_accel_mps2 * dt / step
            vel = h.velocity + dv
        yaw = h.yaw + cfg.manual_yaw_rate_radps * yaw_rate * dt
        position = h.position + vel * dt
        lo, hi = self.heights
        if not lo <= position[2] <= hi:  # the sticks climb no higher than the heights allow
            position[2] = min(max(position[2], lo), hi)
            vel[2] = 0.0
        self._hold = Setpoint(t, position, vel, np.zeros(3), yaw, yaw_rate)
        return self._hold

    def _rest(self, t: float, est: StateEstimate) -> Setpoint:
        return Setpoint(t, est.position.copy(), np.zeros(3), np.zeros(3), _yaw_of(est.quaternion))

    def _enter(self, mode: Mode, t: float) -> None:
        self.mode = mode
        self._mode_since = t

    # ------------------------------------------------------------------ geometry
    @property
    def _cruise_z(self) -> float:
        return self.config.cruise_z_m

    def _at_cruise(self, path: np.ndarray) -> np.ndarray:
        """(n, 3) a task's path (n, 2) or (n, 3) [m] with the cruise altitude where it has
        none (z nan, or no z at all)."""
        path = np.asarray(path, dtype=float)
        if path.shape[1] == 2:
            return np.column_stack([path, np.full(len(path), self._cruise_z)])
        path = path.copy()
        path[np.isnan(path[:, 2]), 2] = self._cruise_z
        return path

    def _cruise_point(self, p: np.ndarray) -> np.ndarray:
        return np.array([p[0], p[1], self._cruise_z])
