"""The proximity guard: the setpoint kept clear of what the laser sees, whatever the map says.

Planning keeps paths clear of the map's walls at the estimated pose. When the estimate is
wrong (a scan-matching slide along a featureless aisle, the jump of a loop closure), the map
and the vehicle disagree, and a path clear on the map can run into a wall (docs/planning.md,
"Session 17"). The laser's recent returns, placed with the filter's pose at their scan and
moved with every correction of the filter since (:class:`ScanObstacles`), are where the walls
are *relative to the estimate*, which is what the position loop flies on.
:class:`ProximityGuard` applies two rules to each setpoint, with ``p``, ``v`` the estimate's
horizontal position and velocity and ``R`` the guard's radius:

1. **Clear of every return.** The setpoint's horizontal position is moved out of the disc of
   radius ``R`` around every return (the deepest first, ``iterations`` times), and its
   feed-forward velocity and acceleration lose their components toward the return.
2. **Stoppable before the first return ahead.** Along the motion ``u = v / |v|``, the free run
   ``s`` is how far the disc of radius ``R`` centred at ``p`` moves before it touches a
   return (a return at ``a`` along and ``l < R`` across: ``s = a - sqrt(R^2 - l^2)``). When
   ``|v|^2 / (2 a_brake) > s``, the setpoint is drawn back to at most ``s`` ahead of ``p``
   along ``u``, without feed-forward along ``u``: the position loop brakes.

A path planned on a right map keeps its setpoints farther from walls than ``R`` and stops
before them at the reference's own deceleration, so neither rule fires in normal flight; a
setpoint that passes both is returned unchanged (the same object). Rule 2 looks only along
the motion: a disc grown with the closing speed toward every return, tried first, drew the
reference back as the vehicle turned past a corner, and the transient swung it into the
opposite wall of a 0.75 m slot (docs/planning.md, "Session 17").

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
    reach_m: float = 2.5  # [m] returns farther than this from the scanner are not kept
    memory_s: float = 1.0  # [s] returns of earlier scans kept (the scanner's blind sector)
    iterations: int = 4  # projections per setpoint (a corner needs two)

    def __post_init__(self) -> None:
        if self.radius_m < 0.0 or self.reach_m < 0.0 or self.memory_s < 0.0:
            raise ValueError("radius_m, reach_m and memory_s must not be negative")
        if self.brake_mps2 <= 0.0 or self.iterations < 1:
            raise ValueError("brake_mps2 must be positive and iterations at least 1")


class ScanObstacles:
    """The recent scans' wall returns, each scan placed with the filter's planar pose at its
    stamp and moved with every correction of the filter since, so the returns stay where they
    are relative to the current estimate.

    Parameters
    ----------
    config
        ``reach_m`` and ``memory_s`` are used.
    """

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        # (stamp [s], returns (n, 2) [m] in the frame the corrections since are applied to)
        self._scans: deque[tuple[float, np.ndarray]] = deque()
        self._correction = np.eye(3)  # W at the first scan -> W now (homogeneous, planar)
        self._world: np.ndarray | None = None

    def add(self, stamp: float, pose: np.ndarray, points_xy: np.ndarray) -> None:
        """One scan's wall returns ``points_xy`` (n, 2) in the level frame of the body at
        ``pose`` (3,) (x, y [m], yaw [rad] in W, the filter's at ``stamp`` [s])."""
        near = points_xy[np.einsum("ij,ij->i", points_xy, points_xy) <= self.config.reach_m**2]
        if not self._scans:
            self._correction = np.eye(3)  # nothing kept: start the frame afresh
        to_frame = np.linalg.solve(self._correction, _homogeneous(pose))
        self._scans.append((stamp, near @ to_frame[:2, :2].T + to_frame[:2, 2]))
        while self._scans and self._scans[0][0] < stamp - self.config.memory_s:
            self._scans.popleft()
        self._world = None

    def move(self, before: np.ndarray, after: np.ndarray) -> None:
        """The filter's planar pose jumped from ``before`` to ``after`` (3,) (a fused pose
        measurement): every kept return ``o`` becomes ``after (+) (before (-) o)``."""
        jump = _homogeneous(after) @ np.linalg.inv(_homogeneous(before))
        self._correction = jump @ self._correction
        self._world = None

    def world(self) -> np.ndarray:
        """(m, 2) the kept returns in W [m], at the current estimate's corrections."""
        if self._world is None:
            c = self._correction
            pts = [p for _, p in self._scans]
            stacked = np.vstack(pts) if pts else np.zeros((0, 2))
            self._world = np.ascontiguousarray(stacked @ c[:2, :2].T + c[:2, 2])
        return self._world


def _homogeneous(pose: np.ndarray) -> np.ndarray:
    """(3, 3) the planar transform of ``pose`` (x [m], y [m], yaw [rad])."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([[c, -s, pose[0]], [s, c, pose[1]], [0.0, 0.0, 1.0]])


@kernel
def _push_out(obs, rx, ry, radius, iterations):  # noqa: ANN001, ANN202 (numba kernel)
    """The point ``(rx, ry)`` moved out of every return's disc of ``radius`` (rule 1), the
    deepest penetration first, ``iterations`` times. Returns (x, y, nx, ny): the moved point
    and the unit direction it was last pushed along ((0, 0) when it was clear)."""
    nx = ny = 0.0
    r2 = radius * radius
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
    return rx, ry, nx, ny


@kernel
def _free_run(obs, px, py, ux, uy, radius):  # noqa: ANN001, ANN202 (numba kernel)
    """How far [m] the disc of ``radius`` at ``(px, py)`` moves along the unit ``(ux, uy)``
    before it touches a return (rule 2); inf when nothing lies ahead."""
    best = math.inf
    for i in range(obs.shape[0]):
        dx, dy = obs[i, 0] - px, obs[i, 1] - py
        along = dx * ux + dy * uy
        if along <= 0.0:
            continue
        across = dx * uy - dy * ux
        if across * across >= radius * radius:
            continue
        run = along - math.sqrt(radius * radius - across * across)
        if run < best:
            best = run
    return best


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

    def apply(self, sp: Setpoint, est: StateEstimate, obstacles: np.ndarray) -> Setpoint:
        """``sp`` kept clear of the returns and stoppable before them (module docstring);
        ``sp`` itself when both rules hold.

        Parameters
        ----------
        sp
            The mission's setpoint (W).
        est
            The state estimate the position loop flies on.
        obstacles
            (m, 2) laser returns in W [m] (:meth:`ScanObstacles.world`).
        """
        cfg = self.config
        if cfg.radius_m <= 0.0 or len(obstacles) == 0:
            return sp
        pos, vel, acc = sp.position, sp.velocity, sp.acceleration
        rx, ry, nx, ny = _push_out(obstacles, float(pos[0]), float(pos[1]), cfg.radius_m,
                                   cfg.iterations)  # fmt: skip
        moved = nx != 0.0 or ny != 0.0
        if moved:
            pos = np.array([rx, ry, pos[2]])
            vel, acc = _without_toward(vel, -nx, -ny), _without_toward(acc, -nx, -ny)
        p, v = est.position, est.velocity
        speed = math.hypot(v[0], v[1])
        if speed > 1e-3:
            ux, uy = float(v[0]) / speed, float(v[1]) / speed
            run = _free_run(obstacles, float(p[0]), float(p[1]), ux, uy, cfg.radius_m)
            if speed * speed / (2.0 * cfg.brake_mps2) > run:
                ahead = float((pos[0] - p[0]) * ux + (pos[1] - p[1]) * uy)
                back = ahead - max(run, 0.0)
                if back > 0.0:
                    pos = np.array([pos[0] - back * ux, pos[1] - back * uy, pos[2]])
                vel, acc = _without_toward(vel, ux, uy), _without_toward(acc, ux, uy)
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
