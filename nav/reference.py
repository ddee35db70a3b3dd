"""Reference shaping: a planned path becomes a time-parametrised setpoint stream.

The polyline is turned into a sequence of *pieces* the vehicle flies one after the other:

- **line**: a straight segment with a trapezoidal speed profile (accelerate at ``a_max``,
  cruise at ``<= v_max``, decelerate at ``a_max``) between given entry and exit speeds;
- **arc**: the blend of a horizontal corner, a circular arc tangent to both segments, flown at
  a constant speed ``c`` so that the acceleration is purely centripetal, ``|a| = c^2 / R``;
- **pivot**: a turn on the spot (at a vertex where the vehicle stops) with a trapezoidal
  yaw-rate profile. A turn after a stop (or from the start heading) is flown instead, on the
  line that follows, as far as that line's duration and ``max_flying_turn_rad`` allow: yaw
  then follows its own rest-to-rest trapezoid from the old heading to the line's, and only
  the remainder is a pivot. Stopping to turn on the spot costs up to ``pi / w + w / alpha``
  (3.6 s at 1 rad/s and 2 rad/s^2) per turn.

Corner blending (arc of radius ``R`` between unit directions ``d1`` and ``d2``, turn angle
``phi = acos(d1 . d2)``): the arc touches each segment ``T = R tan(phi / 2)`` from the vertex
and passes ``R (1 / cos(phi / 2) - 1)`` inside it. ``R`` is the largest radius that keeps this
corner cut within ``corner_deviation_m`` (the planner's safety margin must exceed it, since a
taut path's vertices sit on inflated obstacle corners) and ``T`` within half of each adjacent
segment. The arc speed is ``c = min(v_max, sqrt(a_max R), yaw_rate_max R)``: the centripetal
acceleration stays within ``a_max`` and the heading, which follows the tangent, turns at
``c / R <= yaw_rate_max``. With ``max_yaw_lag_rad`` the yaw need not follow the tangent
through an arc: the arc is flown at ``min(v_max, sqrt(a_max R))`` and the yaw turns from the
old heading to the new one on a rest-to-rest yaw-rate trapezoid centred on the arc, from the
line before it to the line after it (moved into one of them as far as the other has not the
time); corners whose turns would overlap share one over their net angle. The laser then
looks ahead of the motion before the arc and lags it after; a corner whose turn would be
more than ``max_yaw_lag_rad`` off the tangent, or overlap anything but straight lines
without a turn of their own, keeps the tangent yaw. On a 90 deg corner cut by 5 cm (R = 0.12
m) the arc speed goes from 0.12 to 0.35 m/s and the yaw is at most 29 deg off. Corners
sharper than ``max_blend_angle_rad``, corners next to a
climbing segment, and U-turns become stop + pivot. A replan in flight may ask for its first
segment, the braking line along the current motion, to be flown at the current yaw and to
end at rest (``hold_first_yaw``): the vehicle then brakes straight, whichever way it faces.

Speeds at the piece junctions come from the usual forward/backward pass: start at the
current speed along the first segment (``start_velocity``; rest by default, so a replan in
flight does not brake to a stop) and end at rest, ``v_{k+1} <= sqrt(v_k^2 + 2 a_max L_k)``
forward and the same backward, capped by each node's own limit (arc speed, 0 at stops,
``v_max`` elsewhere). Every line then fits a
trapezoid, so speed, acceleration and yaw rate stay within their limits everywhere, the
position is C1 (velocity continuous) and the velocity and acceleration returned are the exact
derivatives of the position. Yaw points along the horizontal direction of travel (the laser
looks where the vehicle goes), but for the turns across arcs above; on purely vertical
segments it is held.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from nav.angles import wrap_angle
from nav.msgs import Setpoint

_EPS = 1e-9  # [m] geometric tolerance


@dataclass(frozen=True)
class Trapezoid:
    """A 1-D trapezoidal (or triangular) profile over a distance, from speed ``u`` to ``w``.

    ``s(tau)`` accelerates at ``a`` to ``peak``, cruises, decelerates at ``a`` to ``w``.
    Requires ``|w^2 - u^2| <= 2 a length`` (guaranteed by the junction speed passes).
    """

    length: float  # [m] (or [rad] for yaw)
    u: float  # [m/s] entry speed
    w: float  # [m/s] exit speed
    peak: float  # [m/s] cruise speed
    accel: float  # [m/s^2]
    t1: float  # [s] end of the acceleration phase
    t2: float  # [s] end of the cruise phase
    duration: float  # [s]

    @classmethod
    def fit(cls, length: float, u: float, w: float, vmax: float, amax: float) -> Trapezoid:
        """The fastest profile over ``length`` from ``u`` to ``w`` with ``|v| <= vmax`` and
        ``|a| <= amax``. Peak ``v_p = min(vmax, sqrt(a L + (u^2 + w^2) / 2))`` (the triangle's
        apex where the acceleration and deceleration parabolas meet)."""
        if length <= _EPS:
            return cls(0.0, u, w, max(u, w), amax, 0.0, 0.0, 0.0)
        peak = min(vmax, math.sqrt(amax * length + 0.5 * (u * u + w * w)))
        peak = max(peak, u, w)
        d1 = (peak * peak - u * u) / (2.0 * amax)
        d3 = (peak * peak - w * w) / (2.0 * amax)
        d2 = max(length - d1 - d3, 0.0)
        t1 = (peak - u) / amax
        t2 = t1 + (d2 / peak if peak > 0 else 0.0)
        duration = t2 + (peak - w) / amax
        return cls(length, u, w, peak, amax, t1, t2, duration)

    def at(self, tau: float) -> tuple[float, float, float]:
        """(s [m], ds/dt [m/s], d2s/dt2 [m/s^2]) at local time ``tau`` [s]."""
        a = self.accel
        if tau <= 0.0:
            return 0.0, self.u, 0.0
        if tau >= self.duration:
            return self.length, self.w, 0.0
        if tau < self.t1:
            return self.u * tau + 0.5 * a * tau * tau, self.u + a * tau, a
        s1 = self.u * self.t1 + 0.5 * a * self.t1 * self.t1
        if tau < self.t2:
            return s1 + self.peak * (tau - self.t1), self.peak, 0.0
        s2 = s1 + self.peak * (self.t2 - self.t1)
        r = tau - self.t2
        return s2 + self.peak * r - 0.5 * a * r * r, self.peak - a * r, -a


# ---------------------------------------------------------------------------------------------
# pieces: each evaluates (position (3,), velocity (3,), acceleration (3,), yaw, yaw rate)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Line:
    p0: np.ndarray  # (3,) start in W [m]
    direction: np.ndarray  # (3,) unit direction
    profile: Trapezoid
    yaw: float  # [rad] (unwrapped) heading of the line, reached by the end of ``turn``
    turn: Trapezoid | None = None  # [rad] yaw turned while flying the line (after a stop)
    turn_sign: float = 0.0  # +1 counter-clockwise

    @property
    def duration(self) -> float:
        return self.profile.duration

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        s, v, a = self.profile.at(tau)
        d = self.direction
        if self.turn is None:
            return self.p0 + s * d, v * d, a * d, self.yaw, 0.0
        th, om, _ = self.turn.at(tau)
        yaw = self.yaw - self.turn_sign * (self.turn.length - th)
        return self.p0 + s * d, v * d, a * d, yaw, self.turn_sign * om


@dataclass(frozen=True)
class _Arc:
    centre: np.ndarray  # (3,) in W [m]
    radius: float  # [m]
    theta0: float  # [rad] polar angle of the entry point about the centre
    sweep: float  # [rad] > 0, turn angle
    sign: float  # +1 counter-clockwise (left turn), -1 clockwise
    speed: float  # [m/s] constant
    yaw0: float  # [rad] heading at entry (unwrapped)

    @property
    def duration(self) -> float:
        return self.radius * self.sweep / self.speed

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        tau = min(max(tau, 0.0), self.duration)
        omega = self.sign * self.speed / self.radius  # [rad/s] polar rate = heading rate
        th = self.theta0 + omega * tau
        c, s = math.cos(th), math.sin(th)
        r, v = self.radius, self.speed
        pos = self.centre + np.array([r * c, r * s, 0.0])
        vel = self.sign * v * np.array([-s, c, 0.0])
        acc = -(v * v / r) * np.array([c, s, 0.0])
        return pos, vel, acc, self.yaw0 + omega * tau, omega


@dataclass(frozen=True)
class _Pivot:
    position: np.ndarray  # (3,) in W [m]
    yaw0: float  # [rad] (unwrapped)
    sign: float  # +1 counter-clockwise
    profile: Trapezoid  # over the absolute yaw change [rad]

    @property
    def duration(self) -> float:
        return self.profile.duration

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        s, v, _ = self.profile.at(tau)
        z = np.zeros(3)
        return self.position.copy(), z, z.copy(), self.yaw0 + self.sign * s, self.sign * v


@dataclass(frozen=True)
class _YawTurn:
    """The yaw across arcs flown faster than the yaw rate lets the tangent turn, from the
    heading before them to the one after them; while it lasts it replaces the pieces' yaw."""

    start: float  # [s] from the reference's start
    yaw0: float  # [rad] heading before the arc (unwrapped)
    sign: float  # +1 counter-clockwise
    profile: Trapezoid  # over the absolute yaw change [rad], rest to rest

    @property
    def end(self) -> float:
        return self.start + self.profile.duration

    def at(self, tau: float) -> tuple[float, float]:
        """(yaw [rad], yaw rate [rad/s]) at ``tau`` [s] from the reference's start."""
        s, v, _ = self.profile.at(tau - self.start)
        return self.yaw0 + self.sign * s, self.sign * v


# ---------------------------------------------------------------------------------------------
class Reference:
    """A time-parametrised reference along a path.

    Parameters
    ----------
    path
        (n, 2) or (n, 3) waypoints in W [m]; for (n, 2) the altitude is ``altitude_m``.
    altitude_m
        Flight altitude [m] for a 2-D path (ignored for (n, 3)).
    start_time_s
        Time at which the reference starts [s] (simulated time, the ``stamp`` of setpoints).
    start_yaw_rad
        Current heading [rad]; the reference first turns on the spot from it to the first
        direction of travel. None: start already facing along the path.
    max_speed_mps
        Speed limit [m/s].
    max_accel_mps2
        Acceleration limit (norm of the acceleration vector) [m/s^2].
    max_yaw_rate_radps
        Yaw-rate limit [rad/s].
    max_yaw_accel_radps2
        Yaw acceleration limit in pivots [rad/s^2].
    corner_deviation_m
        Largest distance the blended corner may cut inside a path vertex [m].
    max_blend_angle_rad
        Corners turning more than this stop and pivot instead of blending [rad].
    start_velocity
        (3,) current velocity in W [m/s] (the setpoint velocity of the reference being
        replaced). The first line starts at its component along the first segment, clipped
        to ``[0, max_speed_mps]`` and to what the line can brake from (a replan in flight
        need not stop). None: start at rest.
    max_flying_turn_rad
        The initial turn from ``start_yaw_rad`` to the first heading is flown during the
        first line (yaw-rate trapezoid, no stop) up to this angle and as far as the line's
        duration allows; the rest is a pivot before it, which needs the first line to start
        at rest. 0: always pivot first [rad].
    hold_first_yaw
        Fly the first segment at ``start_yaw_rad`` and come to rest at its end: a braking
        line along the current motion when the vehicle does not face it. The turn to the
        next heading is flown after the stop like any turn after a stop. Needs
        ``start_yaw_rad``.
    max_yaw_lag_rad
        Largest angle the yaw may lead or lag the direction of travel across an arc, so
        that the arc is not slowed to ``yaw_rate_max R`` (module docstring). 0: the yaw
        follows the tangent everywhere [rad].
    """

    def __init__(
        self,
        path: np.ndarray,
        altitude_m: float = 1.0,
        start_time_s: float = 0.0,
        start_yaw_rad: float | None = None,
        max_speed_mps: float = 1.0,
        max_accel_mps2: float = 1.0,
        max_yaw_rate_radps: float = 1.0,
        max_yaw_accel_radps2: float = 2.0,
        corner_deviation_m: float = 0.05,
        max_blend_angle_rad: float = 0.8 * math.pi,
        start_velocity: np.ndarray | None = None,
        max_flying_turn_rad: float = 2.0 * math.pi / 3.0,
        hold_first_yaw: bool = False,
        max_yaw_lag_rad: float = 0.0,
    ) -> None:
        path = np.asarray(path, dtype=float)
        if path.ndim != 2 or path.shape[1] not in (2, 3) or path.shape[0] < 1:
            raise ValueError(f"path must be (n, 2) or (n, 3), got shape {path.shape}")
        if not np.all(np.isfinite(path)):
            raise ValueError("path contains non-finite values")
        for name, val in (
            ("max_speed_mps", max_speed_mps),
            ("max_accel_mps2", max_accel_mps2),
            ("max_yaw_rate_radps", max_yaw_rate_radps),
            ("max_yaw_accel_radps2", max_yaw_accel_radps2),
            ("corner_deviation_m", corner_deviation_m),
        ):
            if not val > 0:
                raise ValueError(f"{name} must be > 0, got {val}")
        if hold_first_yaw and start_yaw_rad is None:
            raise ValueError("hold_first_yaw needs start_yaw_rad")
        if path.shape[1] == 2:
            path = np.column_stack([path, np.full(path.shape[0], float(altitude_m))])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-6])
        self.points = path[keep]  # (m, 3) waypoints without duplicates [m]
        self.start_time_s = float(start_time_s)  # [s]
        self.max_speed_mps = float(max_speed_mps)  # [m/s]
        self.max_accel_mps2 = float(max_accel_mps2)  # [m/s^2]
        self.max_yaw_rate_radps = float(max_yaw_rate_radps)  # [rad/s]
        self.max_yaw_accel_radps2 = float(max_yaw_accel_radps2)  # [rad/s^2]
        self.corner_deviation_m = float(corner_deviation_m)  # [m]
        self.max_blend_angle_rad = float(max_blend_angle_rad)  # [rad]
        self.max_flying_turn_rad = max(float(max_flying_turn_rad), 0.0)  # [rad]
        v0 = np.zeros(3) if start_velocity is None else np.asarray(start_velocity, float)
        if v0.shape != (3,) or not np.all(np.isfinite(v0)):
            raise ValueError(f"start_velocity must be a finite (3,) vector, got {v0!r}")
        self.start_velocity = v0  # (3,) [m/s]
        self.hold_first_yaw = bool(hold_first_yaw)
        self.max_yaw_lag_rad = max(float(max_yaw_lag_rad), 0.0)  # [rad]
        self._pieces: list[_Line | _Arc | _Pivot] = []
        self._turns: list[_YawTurn] = []  # in time order, none overlapping
        # per point, the index of the first piece after the line into it (_lay sets every
        # point's but the first's, at each lay)
        self._arrival_pieces = [0] * len(self.points)
        self._build(start_yaw_rad)
        self._starts = [0.0]
        for p in self._pieces:
            self._starts.append(self._starts[-1] + p.duration)
        # [s] per point, when the reference reaches it: the end of the line into it, or the
        # middle of its blended corner's arc (the arc's nearest, corner_deviation_m from it)
        self._arrivals = [self._arrival(j) for j in self._arrival_pieces]
        self.duration = self._starts[-1]  # [s] total duration
        self._turn_starts = [q.start for q in self._turns]
        self._final = self._end_state(start_yaw_rad)

    # ------------------------------------------------------------------ construction
    def _build(self, start_yaw: float | None) -> None:
        pts = self.points
        m = pts.shape[0]
        if m < 2:
            return
        vmax, amax, wmax = self.max_speed_mps, self.max_accel_mps2, self.max_yaw_rate_radps
        seg = np.diff(pts, axis=0)  # (m-1, 3)
        seg_len = np.linalg.norm(seg, axis=1)
        dirs = seg / seg_len[:, None]
        horiz = np.linalg.norm(seg[:, :2], axis=1)
        level = np.abs(seg[:, 2]) <= 1e-6
        heading = [
            math.atan2(seg[k, 1], seg[k, 0]) if horiz[k] > 1e-6 * seg_len[k] else None
            for k in range(m - 1)
        ]
        if self.hold_first_yaw:  # flown at the start yaw (as a vertical segment is)
            heading[0] = None
        # vertex decisions: trim[k] = (trim at start of segment k, trim at end of segment k)
        trim_start = np.zeros(m - 1)
        trim_end = np.zeros(m - 1)
        node_kind: list[str] = ["stop"] * m  # per vertex: stop | straight | arc
        node_vmax = np.zeros(m)
        arcs: dict[int, tuple[float, float, float]] = {}  # vertex -> (R, phi, sign)
        fast: dict[int, float] = {}  # arc vertex -> its speed with the yaw turn apart [m/s]
        for i in range(2 if self.hold_first_yaw else 1, m - 1):  # a held line ends at rest
            d1, d2 = dirs[i - 1], dirs[i]
            cosphi = float(np.clip(d1 @ d2, -1.0, 1.0))
            phi = math.acos(cosphi)
            if phi < 1e-6:
                node_kind[i], node_vmax[i] = "straight", vmax
                continue
            if not (level[i - 1] and level[i]) or phi > self.max_blend_angle_rad:
                continue  # stop (and pivot if the heading changes)
            r_dev = self.corner_deviation_m / (1.0 / math.cos(0.5 * phi) - 1.0)
            r_fit = 0.5 * min(seg_len[i - 1], seg_len[i]) / math.tan(0.5 * phi)
            radius = min(r_dev, r_fit)
            tlen = radius * math.tan(0.5 * phi)
            trim_end[i - 1] = tlen
            trim_start[i] = tlen
            sign = 1.0 if (d1[0] * d2[1] - d1[1] * d2[0]) > 0 else -1.0
            arcs[i] = (radius, phi, sign)
            node_kind[i] = "arc"
            node_vmax[i] = min(vmax, math.sqrt(amax * radius), wmax * radius)
            if self.max_yaw_lag_rad > 0.0 and min(vmax, math.sqrt(amax * radius)) > node_vmax[i]:
                fast[i] = min(vmax, math.sqrt(amax * radius))
        line_len = np.maximum(seg_len - trim_start - trim_end, 0.0)
        # arcs flown faster than the tangent's yaw rate, with their yaw turns apart, where
        # those fit (each corner that does not goes back to the tangent yaw, and again)
        while True:
            speeds = node_vmax.copy()
            speeds[list(fast)] = list(fast.values())
            self._pieces = []
            at_arc = self._lay(start_yaw, pts, dirs, line_len, heading, trim_start, trim_end,
                               node_kind, speeds, arcs)  # fmt: skip
            if not fast:  # the yaw on the tangent everywhere
                return
            turns, misfits = self._yaw_turns({i: at_arc[i] for i in fast})
            if not misfits:
                break
            for i in misfits:
                del fast[i]
        self._turns = turns

    def _lay(
        self,
        start_yaw: float | None,
        pts: np.ndarray,
        dirs: np.ndarray,
        line_len: np.ndarray,
        heading: list[float | None],
        trim_start: np.ndarray,
        trim_end: np.ndarray,
        node_kind: list[str],
        node_vmax: np.ndarray,
        arcs: dict[int, tuple[float, float, float]],
    ) -> dict[int, int]:
        """Lay the pieces along the m vertices ``pts`` (m, 3) [m], the segments' unit
        ``dirs`` (m-1, 3), their straight lengths ``line_len`` (m-1,) [m] and headings [rad]
        (None: vertical), the vertices' kinds, speed limits (m,) [m/s] and arcs (vertex ->
        (R [m], turn [rad], sign)). Returns the index in the pieces of each vertex's arc."""
        m = pts.shape[0]
        vmax, amax = self.max_speed_mps, self.max_accel_mps2
        at_arc: dict[int, int] = {}
        # junction speeds: forward/backward passes (entry at the current speed along the path)
        u0 = min(max(float(self.start_velocity @ dirs[0]), 0.0), vmax)
        v = self._junction_speeds(node_vmax, line_len, u0)
        # yaw bookkeeping (unwrapped); the initial turn is flown on the first line as far as
        # it allows, the rest is a pivot (only possible from rest)
        first = next((h for h in heading if h is not None), None)
        yaw = start_yaw if start_yaw is not None else (first if first is not None else 0.0)
        yaw = float(yaw)
        flying = 0.0  # [rad] part of the turn before line k flown on line k
        if heading[0] is not None and start_yaw is not None:
            delta = abs(wrap_angle(heading[0] - yaw))
            for _ in range(2):
                t1 = Trapezoid.fit(float(line_len[0]), float(v[0]), float(v[1]), vmax, amax)
                flying = min(delta, self.max_flying_turn_rad, self._turnable(t1.duration))
                if delta - flying <= 1e-9 or v[0] == 0.0:
                    break
                v = self._junction_speeds(node_vmax, line_len, 0.0)  # must stop to pivot
        for k in range(m - 1):
            hk = heading[k]
            turn = None
            sign = 0.0
            p0 = pts[k] + trim_start[k] * dirs[k]
            prof = Trapezoid.fit(float(line_len[k]), float(v[k]), float(v[k + 1]), vmax, amax)
            if hk is not None:
                target = yaw + wrap_angle(hk - yaw)
                delta = abs(target - yaw)
                if k > 0:  # after a stop: turn while flying the line as far as it allows
                    flying = min(delta, self.max_flying_turn_rad, self._turnable(prof.duration))
                sign = math.copysign(1.0, target - yaw)
                pivot_to = target - sign * flying
                if abs(pivot_to - yaw) > 1e-9:
                    self._pieces.append(self._pivot(p0, yaw, pivot_to))
                if flying > 1e-9:
                    turn = Trapezoid.fit(
                        flying, 0.0, 0.0, self.max_yaw_rate_radps, self.max_yaw_accel_radps2
                    )
                yaw = target
            if prof.duration > 0:
                self._pieces.append(_Line(p0, dirs[k], prof, yaw, turn, sign))
            elif turn is not None:  # a zero-length line: the turn is a pivot after all
                self._pieces.append(self._pivot(p0, yaw - sign * flying, yaw))
            flying = 0.0
            i = k + 1
            self._arrival_pieces[i] = len(self._pieces)  # the arc, when it is one
            if node_kind[i] == "arc":
                radius, phi, sign = arcs[i]
                d1 = dirs[k]
                normal = sign * np.array([-d1[1], d1[0], 0.0])  # toward the centre
                entry = pts[i] - trim_end[k] * d1
                centre = entry + radius * normal
                theta0 = math.atan2(entry[1] - centre[1], entry[0] - centre[0])
                at_arc[i] = len(self._pieces)
                self._pieces.append(_Arc(centre, radius, theta0, phi, sign, float(v[i]), yaw))
                yaw += sign * phi
        self._last_yaw = yaw
        return at_arc

    def _yaw_turns(self, at_arc: dict[int, int]) -> tuple[list[_YawTurn], list[int]]:
        """The yaw turns across the arcs ``at_arc`` (vertex -> index in the pieces) flown
        apart from their tangent, in time order, and the vertices whose turn does not fit.

        An arc's turn is a rest-to-rest trapezoid over its angle, centred on the arc; arcs
        whose turns would overlap share one over their net angle, centred on them together
        (the corners of a short zig-zag). A turn fits when it spans its arcs, the other pieces
        it overlaps are straight lines without a turn of their own, it begins after the
        previous turn ends, and it leads or lags the tangent by at most ``max_yaw_lag_rad``."""
        starts = np.concatenate([[0.0], np.cumsum([q.duration for q in self._pieces])])
        vertex_of = {j: i for i, j in at_arc.items()}
        groups: list[list[int]] = []  # pieces of the arcs sharing a turn, in order
        for j in sorted(vertex_of):
            groups.append([j])
            while len(groups) > 1 and (
                self._group_turn(groups[-2], starts).end
                > self._group_turn(groups[-1], starts).start
            ):
                last = groups.pop()
                groups[-1].extend(last)
        turns: list[_YawTurn] = []
        misfits: list[int] = []
        for group in groups:
            turn = self._place_turn(group, starts, turns[-1].end if turns else 0.0)
            if turn is None:
                misfits += [vertex_of[j] for j in group]
            else:
                turns.append(turn)
        return turns, misfits

    def _group_turn(self, group: list[int], starts: np.ndarray) -> _YawTurn:
        """The turn across the arcs at pieces ``group``: from the heading before the first
        to the heading after the last, centred on them (``starts`` (k+1,) [s])."""
        arcs = [self._pieces[j] for j in group]
        net = sum(q.sign * q.sweep for q in arcs if isinstance(q, _Arc))
        prof = Trapezoid.fit(abs(net), 0.0, 0.0, self.max_yaw_rate_radps, self.max_yaw_accel_radps2)
        mid = 0.5 * (starts[group[0]] + starts[group[-1] + 1])
        first = arcs[0]
        assert isinstance(first, _Arc)
        return _YawTurn(float(mid) - 0.5 * prof.duration, first.yaw0, math.copysign(1.0, net), prof)

    def _plain(self, k: int) -> bool:
        """Whether piece ``k`` is a straight line without a turn of its own."""
        q = self._pieces[k]
        return isinstance(q, _Line) and q.turn is None

    def _place_turn(
        self, group: list[int], starts: np.ndarray, not_before: float
    ) -> _YawTurn | None:
        """The turn across the arcs at pieces ``group`` (``starts`` (k+1,) [s]), centred on
        them and moved as far as needed into the straight lines without a turn of their
        own either side (not before ``not_before`` [s], the previous turn's end), or None
        when it does not fit there, does not span the arcs, or leads or lags the pieces'
        own yaw by more than ``max_yaw_lag_rad`` (sampled every 20 ms and at every piece
        boundary)."""
        first, last = group[0], group[-1]
        if not all(self._plain(k) for k in range(first, last + 1) if k not in group):
            return None
        lo = first
        while lo > 0 and self._plain(lo - 1):
            lo -= 1
        hi = last + 1
        while hi < len(self._pieces) and self._plain(hi):
            hi += 1
        earliest, latest = max(float(starts[lo]), not_before), float(starts[hi])
        turn = self._group_turn(group, starts)
        span = turn.profile.duration
        begin = min(max(turn.start, earliest), latest - span)
        if begin < earliest or begin > starts[first] or begin + span < starts[last + 1]:
            return None
        turn = _YawTurn(begin, turn.yaw0, turn.sign, turn.profile)
        grid = np.arange(turn.start, turn.end, 0.02)
        bounds = starts[(starts > turn.start) & (starts < turn.end)]
        for tau in np.concatenate([grid, bounds, [turn.end]]):
            k = min(int(np.searchsorted(starts, tau, side="right")) - 1, len(self._pieces) - 1)
            own = self._pieces[k].at(float(tau) - float(starts[k]))[3]
            if abs(turn.at(float(tau))[0] - own) > self.max_yaw_lag_rad:
                return None
        return turn

    def _junction_speeds(
        self, node_vmax: np.ndarray, line_len: np.ndarray, u0: float
    ) -> np.ndarray:
        """Speeds at the m vertices [m/s]: ``u0`` at the start (lowered if the first line cannot
        brake from it), 0 at the end, each vertex's own limit, and ``|v_{k+1}^2 - v_k^2| <=
        2 a_max L_k`` (forward and backward passes)."""
        amax = self.max_accel_mps2
        v = node_vmax.copy()
        v[0], v[-1] = u0, 0.0
        for k in range(len(v) - 1):
            v[k + 1] = min(v[k + 1], math.sqrt(v[k] ** 2 + 2.0 * amax * line_len[k]))
        for k in range(len(v) - 2, -1, -1):
            v[k] = min(v[k], math.sqrt(v[k + 1] ** 2 + 2.0 * amax * line_len[k]))
        return v

    def _turnable(self, duration_s: float) -> float:
        """Largest yaw change [rad] from rest to rest within ``duration_s`` [s] under the yaw
        rate and yaw acceleration limits: ``alpha T^2 / 4`` (triangle) up to ``T = 2 w /
        alpha``, then ``w (T - w / alpha)`` (trapezoid)."""
        w, alpha = self.max_yaw_rate_radps, self.max_yaw_accel_radps2
        if duration_s <= 2.0 * w / alpha:
            return 0.25 * alpha * duration_s * duration_s
        return w * (duration_s - w / alpha)

    def _pivot(self, position: np.ndarray, yaw0: float, yaw1: float) -> _Pivot:
        delta = yaw1 - yaw0
        prof = Trapezoid.fit(
            abs(delta), 0.0, 0.0, self.max_yaw_rate_radps, self.max_yaw_accel_radps2
        )
        return _Pivot(
            np.asarray(position, dtype=float).copy(), yaw0, math.copysign(1.0, delta), prof
        )

    def _end_state(self, start_yaw: float | None) -> tuple[np.ndarray, float]:
        if self._pieces:
            return self.points[-1].copy(), self._last_yaw
        return self.points[-1].copy(), float(start_yaw or 0.0)

    def _arrival(self, j: int) -> float:
        """[s] from the start: when the pieces reach the point whose line ends before piece
        ``j`` (its arc's middle when piece ``j`` is the point's arc)."""
        piece = self._pieces[j] if j < len(self._pieces) else None
        return self._starts[j] + (0.5 * piece.duration if isinstance(piece, _Arc) else 0.0)

    # ------------------------------------------------------------------ queries
    @property
    def end_time_s(self) -> float:
        """Time at which the reference comes to rest at the last waypoint [s]."""
        return self.start_time_s + self.duration

    def done(self, t: float) -> bool:
        """True once simulated time ``t`` [s] is at or past the end of the reference."""
        return t >= self.end_time_s

    def reached(self, t: float) -> int:
        """How many of ``points`` the reference has reached by simulated time ``t`` [s],
        counted from the first: a point is reached at the point itself, or at the middle of
        the arc that blends its corner (``corner_deviation_m`` from it)."""
        return bisect.bisect_right(self._arrivals, t - self.start_time_s)

    def sample(self, t: float) -> Setpoint:
        """The setpoint at simulated time ``t`` [s]; before the start it is the initial state,
        after the end the vehicle holds the last waypoint and heading at rest."""
        tau = t - self.start_time_s
        if not self._pieces or tau >= self.duration:
            pos, yaw = self._final
            z = np.zeros(3)
            return Setpoint(t, pos.copy(), z, z.copy(), wrap_angle(yaw), 0.0)
        tau = max(tau, 0.0)
        k = min(bisect.bisect_right(self._starts, tau) - 1, len(self._pieces) - 1)
        pos, vel, acc, yaw, yaw_rate = self._pieces[k].at(tau - self._starts[k])
        j = bisect.bisect_right(self._turn_starts, tau) - 1
        if j >= 0 and tau < self._turns[j].end:  # across an arc the yaw turns on its own
            yaw, yaw_rate = self._turns[j].at(tau)
        return Setpoint(t, pos, vel, acc, wrap_angle(yaw), yaw_rate)

    def sample_many(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """Arrays of the setpoint fields at the (k,) times [s]: ``position`` (k, 3) [m],
        ``velocity`` (k, 3) [m/s], ``acceleration`` (k, 3) [m/s^2], ``yaw`` (k,) [rad],
        ``yaw_rate`` (k,) [rad/s] (for plots and tests)."""
        sps = [self.sample(float(t)) for t in np.asarray(times, dtype=float)]
        return {
            "position": np.array([s.position for s in sps]),
            "velocity": np.array([s.velocity for s in sps]),
            "acceleration": np.array([s.acceleration for s in sps]),
            "yaw": np.array([s.yaw for s in sps]),
            "yaw_rate": np.array([s.yaw_rate for s in sps]),
        }


STOPPED_RATE = 0.01  # [-] a paced clock slower than this is stopped (PacedReference.stopped_s)


class PacedReference:
    """A :class:`Reference` flown on a clock of its own, which slows down to a stop while the
    vehicle lags the reference, so that a vehicle held back (the proximity guard braking it,
    a push) is waited for rather than chased.

    The reference is sampled at ``tau``, which runs at the rate ``s`` in [0, 1] of mission
    time: ``s`` aims at 1 while the reference leads the estimate by at most ``lead_m`` along
    its own horizontal direction of motion, at 0 from ``stop_lead_m`` on (linear between),
    and moves toward that aim at most ``fall_per_s`` down and ``rise_per_s`` up per second.
    The lead is taken along the motion: a vehicle ahead of its reference (an estimate that
    jumped forward) or beside it is not waited for, which would draw it back. The setpoint
    is the reference's at ``tau`` with the chain rule applied: velocity ``r'(tau) s``,
    acceleration ``r''(tau) s^2 + r'(tau) ds/dt``, yaw rate ``psi'(tau) s``, stamped with
    mission time.
    Resuming at ``rise_per_s`` 1/s from a stop adds at most 1 m/s^2 at 1 m/s.

    The horizontal acceleration feed-forward may lead the rest of the setpoint by
    ``accel_lead_s`` of mission time (the reference's at ``tau + accel_lead_s s``): the
    position loop commands a tilt, which the attitude loop reaches about 0.2 s later, so a
    vehicle given each acceleration only when the reference has it falls behind at every
    change of acceleration and catches up with a lurch (docs/planning.md, "Session 26").
    The vertical feed-forward is not led: thrust answers within the motors' lag.

    Without it, a vehicle held back (the guard braking it) or put behind its reference by a
    pose correction chased a setpoint running on at 1 m/s: at up to 1.94 m/s in whole
    warehouse explores, with 0.6-0.7 m of lead (docs/planning.md, "Session 25"). While the
    vehicle keeps within ``lead_m`` (the lead stays below 0.24 m over a whole office
    explore) ``tau`` is mission time exactly and the setpoints are the reference's own.

    Parameters
    ----------
    reference
        The reference; its ``start_time_s`` is the mission time at which ``tau`` starts.
    lead_m, stop_lead_m
        Lead [m] at which the clock starts to slow and at which it stops (``lead_m`` inf:
        the clock is mission time).
    fall_per_s, rise_per_s
        Largest change of the rate [1/s] downward and upward.
    accel_lead_s
        How far [s] the horizontal acceleration feed-forward leads (0: not at all).
    """

    def __init__(
        self,
        reference: Reference,
        lead_m: float = math.inf,
        stop_lead_m: float = math.inf,
        fall_per_s: float = 2.0,
        rise_per_s: float = 1.0,
        accel_lead_s: float = 0.0,
    ) -> None:
        if not 0.0 < lead_m < stop_lead_m and not lead_m == stop_lead_m == math.inf:
            raise ValueError(f"need 0 < lead_m < stop_lead_m, got {lead_m}, {stop_lead_m}")
        if not (fall_per_s > 0.0 and rise_per_s > 0.0):
            raise ValueError("fall_per_s and rise_per_s must be positive")
        if not 0.0 <= accel_lead_s < math.inf:
            raise ValueError(f"accel_lead_s must be finite and not negative, got {accel_lead_s}")
        self.reference = reference
        self.lead_m = float(lead_m)
        self.stop_lead_m = float(stop_lead_m)
        self.fall_per_s = float(fall_per_s)
        self.rise_per_s = float(rise_per_s)
        self.accel_lead_s = float(accel_lead_s)
        self.rate = 1.0  # [-] d tau / dt
        self.rate_change = 0.0  # [1/s] d rate / dt over the last advance
        self.delay_s = 0.0  # [s] t - tau: how far the clock is behind mission time
        # [s] how long the clock has been stopped, or crawling below STOPPED_RATE: from
        # rest the lead grows as slowly as the rate falls, and reaches stop_lead_m only in
        # the limit (a vehicle held at a new path's start, which the clock never waited for)
        self.stopped_s = 0.0
        self._t = reference.start_time_s  # [s] mission time of the last advance
        # (tau [s], the reference's setpoint there) of the last sample: the next advance
        # takes its lead from it rather than sampling the same tau again
        self._last: tuple[float, Setpoint] | None = None

    @property
    def points(self) -> np.ndarray:
        """(m, 3) the reference's waypoints [m]."""
        return self.reference.points

    def clock(self, t: float) -> float:
        """The reference's time ``tau`` [s] at mission time ``t`` [s] (at the current rate
        past the last :meth:`advance`)."""
        return t - self.delay_s - (1.0 - self.rate) * max(t - self._t, 0.0)

    def advance(self, t: float, position: np.ndarray) -> None:
        """Move the clock to mission time ``t`` [s], its rate set by the lead of the
        reference over ``position`` (3,) [m] (the estimate, in W) at the clock's last time."""
        dt = t - self._t
        if dt <= 0.0 or self.lead_m == math.inf:
            return
        span = self.stop_lead_m - self.lead_m
        aim = min(max((self.stop_lead_m - self.lead(position)) / span, 0.0), 1.0)
        step = min(max(aim - self.rate, -self.fall_per_s * dt), self.rise_per_s * dt)
        self.delay_s += (1.0 - self.rate) * dt  # the rate held since the last advance
        self.rate += step
        self.rate_change = step / dt
        self.stopped_s = self.stopped_s + dt if self.rate < STOPPED_RATE else 0.0
        self._t = t

    def lead(self, position: np.ndarray) -> float:
        """How far [m] the reference at the clock's last time is ahead of ``position`` (3,)
        [m] along its horizontal direction of motion (0 where it does not move, as in a
        pivot; negative behind)."""
        sp = self._at(self.clock(self._t))
        vx, vy = sp.velocity[0], sp.velocity[1]
        speed = math.hypot(vx, vy)
        if speed < 1e-6:
            return 0.0
        return ((sp.position[0] - position[0]) * vx + (sp.position[1] - position[1]) * vy) / speed

    def done(self, t: float) -> bool:
        """True once the clock at mission time ``t`` [s] is at or past the reference's end."""
        return self.reference.done(self.clock(t))

    def unreached(self, t: float) -> np.ndarray:
        """(k, 3) the reference's points [m] its clock has not reached at mission time
        ``t`` [s] (:meth:`Reference.reached`), in path order."""
        return self.points[self.reference.reached(self.clock(t)) :]

    def ahead(self, t: float) -> np.ndarray:
        """(k + 1, 3) the path still to fly at mission time ``t`` [s] [m]: the reference's
        position on its clock, then :meth:`unreached`."""
        return np.vstack([self._at(self.clock(t)).position, self.unreached(t)])

    def sample(self, t: float) -> Setpoint:
        """The setpoint at mission time ``t`` [s] (class docstring)."""
        tau = self.clock(t)
        sp = self._at(tau)
        self._last = (tau, sp)
        s, ds = self.rate, self.rate_change
        acc = sp.acceleration
        if self.accel_lead_s > 0.0:
            acc = acc.copy()
            acc[:2] = self.reference.sample(tau + self.accel_lead_s * s).acceleration[:2]
        if s == 1.0 and ds == 0.0:
            return Setpoint(t, sp.position, sp.velocity, acc, sp.yaw, sp.yaw_rate)
        vel = sp.velocity * s
        acc = acc * (s * s) + sp.velocity * ds
        return Setpoint(t, sp.position, vel, acc, sp.yaw, sp.yaw_rate * s)

    def _at(self, tau: float) -> Setpoint:
        """The reference's own setpoint at ``tau`` [s] (the last sample's when it was there)."""
        last = self._last
        return last[1] if last is not None and last[0] == tau else self.reference.sample(tau)

    def final(self) -> Setpoint:
        """The rest at the last waypoint and heading (stamped with the reference's end)."""
        return self.reference.sample(self.reference.end_time_s)
