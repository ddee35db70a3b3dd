"""The proximity guard: the setpoint kept clear of what the laser sees, whatever the map says.

Planning keeps paths clear of the map's walls at the estimated pose. When the estimate is
wrong (a scan-matching slide along a featureless aisle, the jump of a loop closure), the map
and the vehicle disagree, and a path clear on the map can run into a wall (docs/planning.md,
"Session 17"). The laser's recent returns, placed with the filter's pose at their scan and
moved with every correction of the filter since (:class:`ScanObstacles`), are where the walls
are *relative to the estimate*, which is what the position loop flies on.
:class:`ProximityGuard` applies three rules to each setpoint, with ``p``, ``v`` the estimate's
horizontal position and velocity and ``R`` the guard's radius:

0. **Not behind a return.** When the straight line from ``p`` to the setpoint passes within
   ``behind_m`` of a return (the setpoint is beyond a wall the laser sees), the setpoint is
   moved back along that line to where the line first comes that close; rule 1 then pushes
   it out of the wall's discs, on the vehicle's side. Without it a reference running through
   a wall was pushed out of the discs on the near side until it was ``R`` beyond the wall,
   then let go: the position loop flew at it (whole warehouse, nearest-frontier seed 2,
   docs/planning.md, "Session 21").
1. **Clear of every return.** The setpoint's horizontal position is moved out of the disc of
   radius ``R`` around every return (the deepest first, ``iterations`` times), and its
   feed-forward velocity and acceleration lose their components toward the return. While
   the vehicle itself is within ``R`` of a return, the feed-forward loses its component
   toward the nearest such return too: only the setpoint's position, outside every disc,
   draws the vehicle on. Without it a vehicle braked 0.28 m from a door jamb, 0.2 m off its
   path, was driven into the jamb by the reference's feed-forward from the bend beyond the
   door (north and east), which the pull of the setpoint's position back to the path
   (west) did not outweigh (office waypoint loop, seed 1, docs/planning.md, "Session 31").
2. **Stoppable before the first return ahead.** Along the motion ``u = v / |v|``, the free run
   ``s`` is how far the disc of radius ``R_s`` (``stop_radius_m``, by default ``R``) centred
   at ``p`` moves before it touches a return (a return at ``a`` along and ``l < R_s``
   across: ``s = a - sqrt(R_s^2 - l^2)``). When ``w t_r + |v|^2 / (2 a_brake) > s``, with
   ``t_r`` the loop's response time (``response_s``) and ``w`` the setpoint's feed-forward
   velocity along ``u`` (none when negative: a reference turning away has begun the brake),
   the setpoint is drawn back to at most ``s`` ahead of ``p`` along ``u``, without
   feed-forward along ``u`` or toward that return: the position loop brakes.

A path planned on a right map keeps its setpoints farther from walls than ``R`` and stops
before them at the reference's own deceleration, so rules 0 and 1 do not fire in normal
flight, and rule 2 only briefly (17 of 20 whole office explores, a median 0.65 s per run;
the episodes traced were the vehicle overshooting the reference toward a wall past a corner
of the path); a setpoint that passes every rule is returned unchanged (the same object).
Rule 2 looks only along the motion: a disc grown with the closing speed toward every return,
tried first, drew the reference back as the vehicle turned past a corner, and the transient
swung it into the opposite wall of a 0.75 m slot (docs/planning.md, "Session 17"). And when
it brakes, the feed-forward toward the return that stops it goes too: braked beside a
block's corner 0.29 m aside, the vehicle was pushed into it by the path's feed-forward
across the motion (office seed 21, docs/planning.md, "Session 18").

The guard is a last line, not a planner: it sees the laser's plane only, and behind the
scanner's field of view only what ``memory_s`` of earlier scans saw.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from nav.jit import kernel
from nav.msgs import Setpoint, StateEstimate

EPISODE_GAP_S = 0.5  # [s] engagements closer in time than this are one event


@dataclass(frozen=True)
class GuardConfig:
    """Geometry of the proximity guard (``radius_m`` 0: off)."""

    # [m] nearest a setpoint may lie to a laser return: the body's 0.225 m plus 0.075 m. The
    # planner keeps paths 0.35 m or more from wall surfaces (robot radius 0.25 m plus the
    # 0.125 m check margin, to cell centres), so on a right map rule 1 does not fire
    radius_m: float = 0.30
    # [m/s^2] the vehicle must be able to stop before the first return ahead at this (rule
    # 2); the reference itself brakes at 1 m/s^2 before its goals, 0.35 m or more from walls
    brake_mps2: float = 1.5
    # [s] rule 2's response time: the vehicle follows a reference still running toward the
    # return this long before the brake takes hold (the attitude loop turns the tilt back).
    # Without it, at 1.07 m/s and accelerating 1 m from a wall, the vehicle was braked 0.30 m
    # before the disc touched and went 0.41 m: it touched the wall (docs/planning.md,
    # "Session 22")
    response_s: float = 0.2
    # [m] rule 2's disc: a return beside the motion farther than this is passed, not braked
    # for. At 0.25 m (the body plus 2.5 cm) a whole warehouse explore (seed 0) grazed a rack
    # in the lurch after an 86 cm correction, which 0.30 m had braked for (docs/planning.md,
    # "Session 18")
    stop_radius_m: float = 0.30
    reach_m: float = 2.5  # [m] returns farther than this from the scanner are not kept
    memory_s: float = 0.5  # [s] returns of earlier scans kept (the scanner's blind sector)
    spacing_m: float = 0.04  # [m] returns closer than this along a scan are one (speed)
    iterations: int = 4  # projections per setpoint (a corner needs two)
    # [m] rule 0: a line from the vehicle to the setpoint passing this close to a return
    # goes through the wall (kept returns lie ``spacing_m`` apart along it); at most
    # ``radius_m``
    behind_m: float = 0.10

    def __post_init__(self) -> None:
        if min(self.radius_m, self.stop_radius_m, self.reach_m, self.memory_s,
               self.spacing_m, self.behind_m) < 0.0:  # fmt: skip
            raise ValueError("radius_m, stop_radius_m, reach_m, memory_s, spacing_m and "
                             "behind_m must not be negative")  # fmt: skip
        if 0.0 < self.radius_m < self.behind_m:  # rule 1 must push out what rule 0 moved
            raise ValueError("behind_m must not exceed radius_m")
        if self.brake_mps2 <= 0.0 or self.iterations < 1 or self.response_s < 0.0:
            raise ValueError("brake_mps2 must be positive, response_s not negative and "
                             "iterations at least 1")  # fmt: skip


class ScanObstacles:
    """The recent scans' wall returns, each scan placed with the filter's planar pose at its
    stamp and moved with every correction of the filter since, so the returns stay where they
    are relative to the current estimate.

    The returns are kept in a frame of their own, and one planar transform ``C`` (that frame
    to W, ``(x, y, yaw)``) takes every correction: a jump ``J`` of the filter's pose makes it
    ``J C``. Along each scan a return closer than ``spacing_m`` (of the scan's own polyline)
    to the last one kept is dropped: a disc of 0.3 m then meets the wall it would have met.

    Parameters
    ----------
    config
        ``reach_m``, ``memory_s`` and ``spacing_m`` are used.
    """

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self._scans: deque[tuple[float, np.ndarray]] = deque()  # (stamp [s], (n, 2) [m])
        self.frame = np.zeros((0, 2))  # (m, 2) every kept return, in the frame of ``C`` [m]
        self._yaw = 0.0  # [rad] C's turn
        self.transform = (0.0, 0.0, 1.0, 0.0)  # C: x [m], y [m], cos and sin of its turn
        self._anchor = (0.0, 0.0)  # the latest scan's position, in the frame of ``C`` [m]
        self._nearest = math.inf  # [m] from the anchor to the nearest kept return

    def add(self, stamp: float, pose: np.ndarray, points_xy: np.ndarray) -> None:
        """One scan's wall returns ``points_xy`` (n, 2) in beam order, in the level frame of
        the body at ``pose`` (3,) (x, y [m], yaw [rad] in W, the filter's at ``stamp`` [s])."""
        cfg = self.config
        if not self._scans:  # nothing kept: start the frame afresh
            self._yaw, self.transform = 0.0, (0.0, 0.0, 1.0, 0.0)
        fx, fy = self.to_frame(float(pose[0]), float(pose[1]))
        kept = _thin_and_place(
            np.ascontiguousarray(points_xy, dtype=float), cfg.reach_m, cfg.spacing_m,
            fx, fy, float(pose[2]) - self._yaw,
        )  # fmt: skip
        self._scans.append((stamp, kept))
        while self._scans[0][0] < stamp - cfg.memory_s:
            self._scans.popleft()
        self.frame = np.vstack([p for _, p in self._scans])
        self._anchor = (fx, fy)
        self._nearest = _nearest(self.frame, fx, fy)[0]  # a rigid correction keeps it

    def move(self, before: np.ndarray, after: np.ndarray) -> None:
        """The filter's planar pose jumped from ``before`` to ``after`` (3,) (a fused pose
        measurement): every kept return ``o`` becomes ``after (+) (before (-) o)``."""
        turn = float(after[2]) - float(before[2])
        c, s = math.cos(turn), math.sin(turn)
        cx, cy, _, _ = self.transform
        dx, dy = cx - float(before[0]), cy - float(before[1])
        self._yaw += turn
        self.transform = (c * dx - s * dy + float(after[0]), s * dx + c * dy + float(after[1]),
                          math.cos(self._yaw), math.sin(self._yaw))  # fmt: skip

    def to_frame(self, x: float, y: float) -> tuple[float, float]:
        """The point (x, y) of W [m] in the returns' frame (``C^-1``)."""
        cx, cy, c, s = self.transform
        return c * (x - cx) + s * (y - cy), -s * (x - cx) + c * (y - cy)

    def world(self) -> np.ndarray:
        """(m, 2) the kept returns in W [m], at the current estimate's corrections."""
        cx, cy, c, s = self.transform
        return self.frame @ np.array([[c, s], [-s, c]]) + (cx, cy)

    def near(self) -> tuple[float, float, float]:
        """(x [m], y [m], d [m]): the latest scan's position in W and the distance from it to
        the nearest kept return (inf with none): no return lies within d of that point."""
        cx, cy, c, s = self.transform
        ax, ay = self._anchor
        return c * ax - s * ay + cx, s * ax + c * ay + cy, self._nearest


@kernel
def _thin_and_place(pts, reach, spacing, tx, ty, yaw):  # noqa: ANN001, ANN202 (numba kernel)
    """(k, 2) the returns ``pts`` (n, 2) within ``reach`` of the scanner, thinned along the
    scan to one per ``spacing`` of polyline, moved by the planar transform (tx, ty, yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty((pts.shape[0], 2))
    k = 0
    arc = 0.0
    last_bucket = -1.0
    for i in range(pts.shape[0]):
        x, y = pts[i, 0], pts[i, 1]
        if i > 0:
            arc += math.hypot(x - pts[i - 1, 0], y - pts[i - 1, 1])
        if x * x + y * y > reach * reach:
            continue
        bucket = math.floor(arc / spacing) if spacing > 0.0 else float(i)
        if bucket == last_bucket:
            continue
        last_bucket = bucket
        out[k, 0] = c * x - s * y + tx
        out[k, 1] = s * x + c * y + ty
        k += 1
    return out[:k].copy()


@kernel
def _nearest(obs, qx, qy):  # noqa: ANN001, ANN202 (numba kernel)
    """(d [m], ux, uy): the distance from ``(qx, qy)`` to the nearest of ``obs`` (m, 2) and
    the unit direction to it ((inf, 0, 0) for none; (0, 0, 0) on it)."""
    best, bx, by = math.inf, 0.0, 0.0
    for i in range(obs.shape[0]):
        dx, dy = obs[i, 0] - qx, obs[i, 1] - qy
        d2 = dx * dx + dy * dy
        if d2 < best:
            best, bx, by = d2, dx, dy
    d = math.sqrt(best)
    if d < 1e-9 or math.isinf(d):
        return d, 0.0, 0.0
    return d, bx / d, by / d


@kernel
def _guard(obs, rx, ry, px, py, ux, uy, radius, stop_radius, behind, iterations):  # noqa: ANN001, ANN202
    """The rules' geometry (module docstring) against the returns ``obs`` (m, 2).

    Rule 0: the point ``(rx, ry)`` moved back along the line from ``(px, py)`` to where the
    line first comes within ``behind`` of a return. Rule 1: that point moved out of every
    return's disc of ``radius``, the deepest penetration first, ``iterations`` times. Rule 2:
    how far the disc of ``stop_radius`` at ``(px, py)`` moves along the unit ``(ux, uy)``
    ((0, 0): not moving) before it touches a return. Returns (x, y, nx, ny, run, hx, hy, gx,
    gy): the moved point, the unit direction rule 1 last pushed it along ((0, 0) when it was
    clear), the free run [m] (inf when nothing is ahead), the unit direction from
    ``(px, py)`` to the return that ends it ((0, 0) for none) and the unit direction from
    ``(px, py)`` to the nearest return within ``radius`` of it ((0, 0) for none).
    """
    rx, ry = _before_returns(obs, px, py, rx, ry, behind)
    r2 = radius * radius
    nx = ny = 0.0
    for _ in range(iterations):
        worst, wx, wy = 0.0, 0.0, 0.0
        for i in range(obs.shape[0]):
            dx, dy = rx - obs[i, 0], ry - obs[i, 1]
            d2 = dx * dx + dy * dy
            if d2 >= r2 or d2 < 1e-18:
                continue
            d = math.sqrt(d2)
            if radius - d > worst:
                worst, wx, wy = radius - d, dx / d, dy / d
        if worst <= 0.0:
            break
        rx, ry = rx + worst * wx, ry + worst * wy
        nx, ny = wx, wy
    run, hx, hy = _free_run(obs, px, py, ux, uy, stop_radius)
    near, gx, gy = _nearest(obs, px, py)
    if near >= radius:
        gx = gy = 0.0
    return rx, ry, nx, ny, run, hx, hy, gx, gy


@kernel
def _before_returns(obs, px, py, rx, ry, behind):  # noqa: ANN001, ANN202 (numba kernel)
    """(x, y): ``(rx, ry)`` moved back toward ``(px, py)`` to where the segment between them
    first comes within ``behind`` of a return of ``obs`` (m, 2) (unchanged when it never
    does; ``(px, py)`` when it starts that close)."""
    lx, ly = rx - px, ry - py
    length = math.hypot(lx, ly)
    if length < 1e-9:
        return rx, ry
    wx, wy = lx / length, ly / length
    run, _, _ = _free_run(obs, px, py, wx, wy, behind)
    if run >= length:
        return rx, ry
    run = max(run, 0.0)
    return px + run * wx, py + run * wy


@kernel
def _free_run(obs, px, py, ux, uy, radius):  # noqa: ANN001, ANN202 (numba kernel)
    """(run [m], hx, hy): how far the disc of ``radius`` at ``(px, py)`` moves along the unit
    ``(ux, uy)`` before it touches a return of ``obs`` (m, 2) ahead of its centre (a return
    at ``a`` along and ``l < radius`` across: ``a - sqrt(radius^2 - l^2)``, negative when it
    already overlaps), and the unit direction from ``(px, py)`` to that return; (inf, 0, 0)
    when none is ahead, the disc has no radius or there is no direction ((0, 0))."""
    run = math.inf
    hx = hy = 0.0
    r2 = radius * radius
    if ux == 0.0 and uy == 0.0:
        return run, hx, hy
    for i in range(obs.shape[0]):
        dx, dy = obs[i, 0] - px, obs[i, 1] - py
        along = dx * ux + dy * uy
        if along <= 0.0:
            continue
        across = dx * uy - dy * ux
        if across * across >= r2:
            continue
        free = along - math.sqrt(r2 - across * across)
        if free < run:
            d = math.sqrt(dx * dx + dy * dy)
            run, hx, hy = free, dx / d, dy / d
    return run, hx, hy


class ProximityGuard:
    """Keeps setpoints clear of the laser's returns (module docstring).

    Parameters
    ----------
    config
        Geometry; ``radius_m`` 0 turns the guard off.
    """

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self.engaged_ticks = 0  # setpoints the guard moved (a count of mission ticks)
        # (stamp [s], x [m], y [m]) of the estimate where each engagement began (after at
        # least ``EPISODE_GAP_S`` without one)
        self.events: list[tuple[float, float, float]] = []
        self._last_engaged = -math.inf

    def apply(self, sp: Setpoint, est: StateEstimate, obstacles: ScanObstacles) -> Setpoint:
        """``sp`` kept clear of the returns and stoppable before them (module docstring);
        ``sp`` itself when every rule holds.

        Parameters
        ----------
        sp
            The mission's setpoint (W).
        est
            The state estimate the position loop flies on.
        obstacles
            The recent laser returns (the navigator's).
        """
        cfg = self.config
        if cfg.radius_m <= 0.0:
            return sp
        pos, vel, acc = sp.position, sp.velocity, sp.acceleration
        p, v = est.position, est.velocity
        speed = math.hypot(v[0], v[1])
        ux, uy = (float(v[0]) / speed, float(v[1]) / speed) if speed > 1e-3 else (0.0, 0.0)
        # [m] the run before the brake takes hold, as far as the reference itself still runs
        # along the motion (one turning away has begun the brake), then the stop at brake_mps2
        lead = max(float(vel[0]) * ux + float(vel[1]) * uy, 0.0)  # [m/s]
        stop = lead * cfg.response_s + speed * speed / (2.0 * cfg.brake_mps2)
        qx, qy, nearest = obstacles.near()
        clear_sp = nearest - math.hypot(pos[0] - qx, pos[1] - qy)  # [m] to every return
        clear_p = nearest - math.hypot(p[0] - qx, p[1] - qy)
        # the segment p-sp lies within max(|p - q|, |sp - q|) of q: rule 0 holds too
        if (
            clear_sp >= cfg.radius_m
            and clear_p >= cfg.radius_m
            and clear_p - cfg.stop_radius_m >= stop
            and clear_p >= cfg.behind_m
        ):
            return sp  # no return near enough for any rule
        cx, cy, c, s = obstacles.transform  # the kernel works in the returns' own frame
        frx, fry = obstacles.to_frame(float(pos[0]), float(pos[1]))
        fpx, fpy = obstacles.to_frame(float(p[0]), float(p[1]))
        frx, fry, fnx, fny, run, fhx, fhy, fgx, fgy = _guard(
            obstacles.frame, frx, fry, fpx, fpy, c * ux + s * uy, -s * ux + c * uy,
            cfg.radius_m, cfg.stop_radius_m, cfg.behind_m, cfg.iterations,
        )  # fmt: skip
        rx, ry = c * frx - s * fry + cx, s * frx + c * fry + cy
        nx, ny = c * fnx - s * fny, s * fnx + c * fny
        hx, hy = c * fhx - s * fhy, s * fhx + c * fhy
        gx, gy = c * fgx - s * fgy, s * fgx + c * fgy
        moved = nx != 0.0 or ny != 0.0
        if moved:
            pos = np.array([rx, ry, pos[2]])
            vel, acc = _without_toward(vel, -nx, -ny), _without_toward(acc, -nx, -ny)
        if gx != 0.0 or gy != 0.0:
            vel_g, acc_g = _without_toward(vel, gx, gy), _without_toward(acc, gx, gy)
            moved = moved or vel_g is not vel or acc_g is not acc
            vel, acc = vel_g, acc_g
        if stop > run:
            back = float((pos[0] - p[0]) * ux + (pos[1] - p[1]) * uy) - max(run, 0.0)
            if back > 0.0:
                pos = np.array([pos[0] - back * ux, pos[1] - back * uy, pos[2]])
            for wx, wy in ((ux, uy), (hx, hy)):  # along the motion, toward the return
                vel, acc = _without_toward(vel, wx, wy), _without_toward(acc, wx, wy)
            moved = True
        if not moved:
            return sp
        self.engaged_ticks += 1
        if sp.stamp - self._last_engaged > EPISODE_GAP_S:
            self.events.append((sp.stamp, float(p[0]), float(p[1])))
        self._last_engaged = sp.stamp
        return replace(sp, position=pos, velocity=vel, acceleration=acc)


def _without_toward(vec: np.ndarray, ux: float, uy: float) -> np.ndarray:
    """(3,) ``vec`` without its positive horizontal component along the unit ``(ux, uy)``."""
    along = float(vec[0] * ux + vec[1] * uy)
    if along <= 0.0:
        return vec
    return np.array([vec[0] - along * ux, vec[1] - along * uy, vec[2]])
