"""The mission state machine, driven by an estimate that follows its own setpoints."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from maps.errors import MissionError
from nav.mission import Mission, MissionConfig, Mode, WaypointTask
from nav.msgs import StateEstimate

HOME = np.array([1.0, 2.0, 0.1])


def _estimate(t: float, position: np.ndarray, healthy: bool = True) -> StateEstimate:
    return StateEstimate(
        t, np.asarray(position, float), np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3),
        healthy=healthy,
    )  # fmt: skip


def _fly(mission: Mission, until_s: float, dt: float = 0.01, **kw) -> list[tuple[float, Mode]]:
    """Step the mission with a perfect follower; returns (t, mode) at each mode change."""
    pos = HOME.copy()
    modes: list[tuple[float, Mode]] = []
    t = 0.0
    while t < until_s and not mission.finished:
        out = mission.update(t, _estimate(t, pos, kw.get("healthy", lambda t: True)(t)),
                             battery_fraction=kw.get("battery", lambda t: 1.0)(t))  # fmt: skip
        if not modes or modes[-1][1] != out.mode:
            modes.append((t, out.mode))
        if out.armed:
            pos = out.setpoint.position.copy()
        t += dt
    return modes


def test_waypoint_mission_runs_every_phase_in_order():
    m = Mission(WaypointTask(np.array([[3.0, 2.0, 1.0], [3.0, 4.0, 1.0]])), MissionConfig())
    modes = _fly(m, 60.0)
    assert [md for _, md in modes] == [
        Mode.ALIGN, Mode.TAKEOFF, Mode.FLY, Mode.HOVER, Mode.LAND, Mode.LANDED
    ]  # fmt: skip
    t = dict((md, t) for t, md in modes)
    assert t[Mode.TAKEOFF] == pytest.approx(2.0, abs=0.02)  # align time
    assert t[Mode.LAND] - t[Mode.HOVER] == pytest.approx(2.0, abs=0.02)  # 2 s hover
    assert m.failure is None and m.finished


def test_rotors_stay_off_while_aligning_and_after_landing():
    m = Mission(WaypointTask(np.array([[1.0, 2.0, 1.0]])))
    assert not m.update(0.5, _estimate(0.5, HOME)).armed
    _fly(m, 60.0)
    assert m.finished
    assert not m.update(100.0, _estimate(100.0, HOME)).armed


def test_low_battery_returns_home_before_the_task_is_done():
    far = np.array([[20.0, 2.0, 1.0]])
    m = Mission(WaypointTask(far), MissionConfig())
    modes = _fly(m, 120.0, battery=lambda t: 1.0 if t < 5.0 else 0.2)
    seq = [md for _, md in modes]
    assert Mode.RETURN_HOME in seq and seq[-1] == Mode.LANDED
    assert m.path.size == 0 or np.allclose(m.path[-1, :2], HOME[:2])


def test_unhealthy_estimator_hovers_then_lands_and_reports_failure():
    m = Mission(WaypointTask(np.array([[10.0, 2.0, 1.0]])))
    modes = _fly(m, 60.0, healthy=lambda t: t < 4.0)
    seq = [md for _, md in modes]
    assert seq[-3:] == [Mode.HOVER, Mode.LAND, Mode.LANDED]
    assert m.failure == "estimator unhealthy"


class _Unreachable:
    def next_path(self, position, grid):  # noqa: ANN001, ANN201
        raise MissionError("goal (9.00, 9.00) is not connected to the start")


def test_unreachable_goal_lands_with_the_reason():
    m = Mission(_Unreachable())
    modes = _fly(m, 60.0)
    assert modes[-1][1] == Mode.LANDED
    assert "not connected" in (m.failure or "")


class _EastUntilBlocked:
    """A path east to ``east_x`` [m] that becomes blocked at ``t_block`` [s] of the shared
    ``clock``; the next path is ``then(position)`` (which may raise). Records where and when
    each path was asked for."""

    def __init__(self, clock: list[float], t_block: float, east_x: float, then) -> None:  # noqa: ANN001
        self.clock, self.t_block, self.east_x, self.then = clock, t_block, east_x, then
        self.starts: list[np.ndarray] = []
        self.times: list[float] = []

    def next_path(self, position, grid):  # noqa: ANN001, ANN201
        self.starts.append(np.array(position, float))
        self.times.append(self.clock[0])
        if len(self.starts) == 1:
            return np.array([position, [self.east_x, 2.0, 1.0]])
        self.t_block = np.inf
        return self.then(position)

    def path_blocked(self, path, grid) -> bool:  # noqa: ANN001
        return self.clock[0] >= self.t_block


def _unreachable(position):  # noqa: ANN001, ANN202
    raise MissionError("goal (9.00, 9.00) is not connected to the start")


def test_a_path_dropped_mid_flight_without_a_next_one_hovers_where_the_vehicle_is():
    clock = [0.0]
    m = Mission(_EastUntilBlocked(clock, 8.0, 12.0, _unreachable), MissionConfig())
    pos, t = HOME.copy(), 0.0
    while m.mode != Mode.HOVER and t < 30.0:
        clock[0] = t
        out = m.update(t, _estimate(t, pos))
        pos = out.setpoint.position.copy() if out.armed else pos
        t += 0.01
    dropped_at = pos.copy()
    assert m.mode == Mode.HOVER and 2.0 < dropped_at[0] < 11.0  # mid-way along the path
    sp = m.update(t, _estimate(t, pos)).setpoint
    assert np.allclose(sp.position, dropped_at, atol=0.05) and np.allclose(sp.velocity, 0.0)
    assert _fly_from(m, t, pos, 60.0)[-1] == Mode.LANDED
    assert "not connected" in (m.failure or "")


@pytest.mark.parametrize("yaw_deg", [0.0, 40.0])
def test_a_path_replaced_in_flight_starts_where_the_vehicle_can_stop(yaw_deg):
    # flying east at full speed when the path is blocked: the new path (north) is planned
    # from the braking point v^2 / (2 a) ahead, and the setpoint keeps its velocity. Facing
    # 40 deg off the motion, the braking line is flown at that yaw and ends at rest.
    cfg = MissionConfig()
    clock = [0.0]
    task = _EastUntilBlocked(clock, 12.0, 20.0, lambda p: np.array([p, [p[0], 8.0, 1.0]]))
    m = Mission(task, cfg)
    pos, vel, t = HOME.copy(), np.zeros(3), 0.0
    yaw = math.radians(yaw_deg)
    q = np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    trace = []
    while t < 20.0:
        clock[0] = t
        est = StateEstimate(t, pos.copy(), vel.copy(), q, np.zeros(3))
        sp = m.update(t, est).setpoint
        trace.append((t, sp.position.copy(), sp.velocity.copy(), sp.yaw))
        pos, vel = sp.position.copy(), sp.velocity.copy()
        t += 0.01
    assert len(task.starts) >= 2
    i = next(k for k, tr in enumerate(trace) if tr[0] >= task.times[1])  # the replan
    p_block, v_block = trace[i - 1][1], trace[i - 1][2]
    assert v_block[0] == pytest.approx(cfg.max_speed_mps, abs=1e-6)  # cruising east
    stop = cfg.max_speed_mps**2 / (2.0 * cfg.max_accel_mps2)
    np.testing.assert_allclose(task.starts[1][:2], p_block[:2] + [stop, 0.0], atol=0.02)
    # no velocity step at the replan (1 m/s before: the new path left from rest), but for
    # the corner blend at the braking point, which shortens the braking line by its trim
    assert np.linalg.norm(trace[i][2] - v_block) < 0.2
    x_after = max(tr[1][0] for tr in trace[i:])
    assert x_after == pytest.approx(p_block[0] + stop, abs=0.03)  # braked along the motion
    assert trace[-1][1][1] > 4.0  # and then flew north
    if yaw > cfg.braking_max_yaw_offset_rad:
        line = [tr for tr in trace[i:] if tr[1][0] < p_block[0] + stop - 1e-3]
        assert line and all(tr[3] == pytest.approx(yaw) for tr in line)  # yaw held
        k = next(k for k, tr in enumerate(trace) if tr[1][0] >= p_block[0] + stop - 1e-6)
        assert np.linalg.norm(trace[k][2]) < 0.05  # at rest at the braking point


def _hover_at_the_waypoint(m: Mission) -> tuple[np.ndarray, float]:
    """Fly ``m`` (perfect tracking) until it hovers; (3,) the position [m] and the time [s]."""
    pos = HOME.copy()
    t = 0.0
    while m.mode != Mode.HOVER:
        out = m.update(t, _estimate(t, pos))
        pos = out.setpoint.position.copy() if out.armed else pos
        t += 0.01
    return pos, t


def test_manual_sticks_move_the_hold_point_and_release_hovers():
    m = Mission(WaypointTask(np.array([[1.0, 2.0, 1.0]])), MissionConfig(hover_s=100.0))
    pos, t = _hover_at_the_waypoint(m)
    m.update(t, _estimate(t, pos))
    m.command("manual", sticks=(0.0, 1.0, 0.0, 0.0))  # full forward pitch, facing +x
    start = pos.copy()
    cfg = MissionConfig()
    # 2 s of full stick, refreshed: up to speed at the acceleration limit, then at speed
    ramp = cfg.manual_speed_mps**2 / (2.0 * cfg.max_accel_mps2)  # [m] 0.32 m in 0.8 s
    run = ramp + cfg.manual_speed_mps * (2.0 - cfg.manual_speed_mps / cfg.max_accel_mps2)
    for _ in range(200):
        t += 0.01
        m.command("manual", sticks=(0.0, 1.0, 0.0, 0.0))
        pos = m.update(t, _estimate(t, pos)).setpoint.position.copy()
    assert m.mode == Mode.MANUAL
    assert pos[0] - start[0] == pytest.approx(run, rel=0.02)
    m.command("manual", sticks=(0.0, 0.0, 0.0, 0.0))  # centred: hold at once
    t += 0.01
    start = m.update(t, _estimate(t, pos)).setpoint.position.copy()
    for _ in range(200):  # 2 s of full right roll: banks right, towards -y (facing +x)
        t += 0.01
        m.command("manual", sticks=(1.0, 0.0, 0.0, 0.0))
        pos = m.update(t, _estimate(t, pos)).setpoint.position.copy()
    assert start[1] - pos[1] == pytest.approx(run, rel=0.02)
    assert abs(pos[0] - start[0]) < 1e-6
    held = pos.copy()
    for _ in range(200):  # sticks released (no updates): automatic hover after the timeout
        t += 0.01
        pos = m.update(t, _estimate(t, pos)).setpoint.position.copy()
    assert np.linalg.norm(pos - held) < MissionConfig().manual_speed_mps * 0.6
    sp = m.update(t + 0.01, _estimate(t, pos)).setpoint
    assert np.allclose(sp.velocity, 0.0)


def test_the_ground_station_keeps_the_vehicle_within_its_heights():
    # above the IR altimeter's range the height is not measured: sticks and gotos stop there
    m = Mission(WaypointTask(np.array([[1.0, 2.0, 1.0]])), MissionConfig(hover_s=100.0),
                heights=(0.3, 1.3))  # fmt: skip
    pos, t = _hover_at_the_waypoint(m)
    for _ in range(200):  # 2 s of full climb from 1 m at 0.5 m/s: would reach 2 m
        t += 0.01
        m.command("manual", sticks=(0.0, 0.0, 0.0, 1.0))
        sp = m.update(t, _estimate(t, pos)).setpoint
        pos = sp.position.copy()
    assert m.mode == Mode.MANUAL
    assert pos[2] == pytest.approx(1.3) and sp.velocity[2] == 0.0
    m.command("goto", target=(1.5, 2.0, 5.0))
    m.update(t + 0.01, _estimate(t, pos), _walled_room())
    assert m.refusal is None and m.task.goal[2] == pytest.approx(1.3)


def test_task_deadline_returns_home_and_lands():
    far = np.array([[30.0, 2.0, 1.0]])
    m = Mission(WaypointTask(far), MissionConfig(return_home=True, task_deadline_s=8.0))
    modes = _fly(m, 200.0)
    seq = [md for _, md in modes]
    assert seq[-4:] == [Mode.RETURN_HOME, Mode.HOVER, Mode.LAND, Mode.LANDED]
    t_home = dict((md, t) for t, md in modes)[Mode.RETURN_HOME]
    assert t_home == pytest.approx(8.0, abs=0.02)


def test_ground_station_land_and_takeoff_again():
    m = Mission(WaypointTask(np.array([[2.0, 2.0, 1.0]])), MissionConfig(hover_s=100.0))
    pos, t = _hover_at_the_waypoint(m)  # 1 m east of home
    m.command("land")
    modes = _fly_from(m, t, pos, 30.0)
    assert modes[-1] == Mode.LANDED
    landed_at = np.array([pos[0], pos[1], HOME[2]])  # on the floor below the waypoint
    m.command("takeoff")
    out = m.update(100.0, _estimate(100.0, landed_at))
    assert out.mode == Mode.ALIGN and not out.armed  # aligned again on the ground first
    out = m.update(100.0 + MissionConfig().align_s, _estimate(100.0, landed_at))
    assert out.mode == Mode.TAKEOFF and out.armed
    np.testing.assert_allclose(out.setpoint.position[:2], landed_at[:2], atol=1e-6)


def test_land_before_take_off_keeps_the_vehicle_on_the_ground():
    m = Mission(WaypointTask(np.array([[1.0, 2.0, 1.0]])))
    m.update(0.0, _estimate(0.0, HOME))
    m.command("land")  # while aligning
    modes = _fly_from(m, 0.01, HOME.copy(), 10.0)
    assert set(modes) == {Mode.LANDED}


def test_malformed_ground_commands_are_refused_when_given():
    m = Mission(WaypointTask(np.array([[1.0, 2.0, 1.0]])))
    for kind, target, sticks in [
        ("selfdestruct", None, None),
        ("goto", (3.0,), None),
        ("goto", (3.0, math.inf, 1.0), None),
        ("goto", ("a", "b"), None),
        ("manual", None, (0.0, 1.0, 0.0)),
        ("manual", None, (0.0, math.nan, 0.0, 0.0)),
    ]:
        with pytest.raises(ValueError):
            m.command(kind, target, sticks)
    m.command("goto", (3.0, 2.0, math.nan))  # z NaN: at the cruise altitude
    assert len(m._commands) == 1


def _fly_from(m: Mission, t: float, pos: np.ndarray, duration: float) -> list[Mode]:
    modes = []
    end = t + duration
    while t < end and not m.finished:
        out = m.update(t, _estimate(t, pos))
        modes.append(out.mode)
        pos = out.setpoint.position.copy() if out.armed else pos
        t += 0.01
    modes.append(m.mode)
    return modes


def _walled_room():  # noqa: ANN202
    """A 6 x 4 m room (0.05 m cells) split by a wall at x = 3 m with a door at y = 3..3.8 m;
    home (1.0, 1.0) sits 0.05 m beside an unknown patch the laser never saw."""
    from maps.grid import OccupancyGrid

    s = np.zeros((80, 120))
    s[:2, :] = s[-2:, :] = 100
    s[:, :2] = s[:, -2:] = 100
    s[:, 59:61] = 100
    s[60:76, 59:61] = 0  # the door
    s[14:19, 12:19] = -1  # unknown: x 0.60-0.95 m, y 0.70-0.95 m
    return OccupancyGrid.from_states(s, 0.05)


def test_the_way_home_is_planned_around_walls_and_ends_at_home() -> None:
    from nav.mission import GotoTask
    from nav.planning import ConfigurationSpace

    grid = _walled_room()
    task = GotoTask(np.array([5.0, 1.0, 1.0]))
    task._planner_for(grid)  # the task has planned on this map
    home = np.array([1.0, 1.0, 0.0])
    path = task.plan_home(np.array([5.0, 1.0, 1.0]), home)
    np.testing.assert_allclose(path[-1], home[:2])
    assert path[:, 1].max() > 3.0  # through the door, not straight through the wall
    # every leg but the last short approach is in the planner's free space
    cs = ConfigurationSpace(grid, task.planning.robot_radius_m, task.planning.check_margin_m)
    assert cs.path_is_free(path[:-1])
    assert np.hypot(*(path[-1] - path[-2])) <= 0.6 + 1e-9
    # flying it, the check for a blocked way home does not count that approach: else the
    # way home would be planned again every second
    flown = np.column_stack([path, np.ones(len(path))])
    assert task.path_blocked(flown, grid) and not task.home_path_blocked(flown, grid)
    # a 0.65 m door, closed at the check margin (0.7 m needed): out at the second pass's
    # path-check margin, as the explorer may have come in
    narrow = _walled_room()
    narrow.prob[73:76, 59:61] = 1.0
    task3 = GotoTask(np.array([5.0, 1.0, 1.0]))
    task3._planner_for(narrow)
    tight = ConfigurationSpace(narrow, task3.planning.robot_radius_m, task3.planning.check_margin_m)
    assert not tight.path_is_free(path[:-1])
    out = task3.plan_home(np.array([5.0, 1.0, 1.0]), home)
    assert out[:, 1].max() > 3.0
    half = 0.5 * task3.planning.narrow_margin_m
    assert ConfigurationSpace(narrow, task3.planning.robot_radius_m, half).path_is_free(out[:-1])
    # no way home at all: a mission error (the mission lands where it is), not a straight line
    shut = _walled_room()
    shut.prob[60:76, 59:61] = 1.0
    task2 = GotoTask(np.array([5.0, 1.0, 1.0]))
    task2._planner_for(shut)
    with pytest.raises(MissionError, match="no path home"):
        task2.plan_home(np.array([5.0, 1.0, 1.0]), home)


def test_the_braking_line_ends_where_the_planned_free_space_does() -> None:
    from nav.mission import GotoTask

    task = GotoTask(np.array([5.0, 1.0, 1.0]))
    task._planner_for(_walled_room())  # the latest map: the wall at x = 2.95-3.05 m
    clearance = task.planning.robot_radius_m + task.planning.margin_m  # 0.475 m
    # from x = 1.5 toward the wall: free up to the cell centres 0.475 m from the wall's
    free = task.free_distance(np.array([1.5, 1.5]), np.array([4.0, 1.5]))
    assert free == pytest.approx(2.95 - clearance - 1.5, abs=0.06)
    assert task.free_distance(np.array([1.5, 1.5]), np.array([2.0, 1.5])) == 0.5  # all free
    assert task.free_distance(np.array([2.8, 1.5]), np.array([2.0, 1.5])) == 0.0  # too close
    # 0.40 m from the wall: inside the safety margin (0.475 m), outside the check margin
    # (0.375 m): along the wall the line is measured in the check margin's free space
    along = task.free_distance(np.array([2.55, 1.5]), np.array([2.55, 2.0]))
    assert along == pytest.approx(0.5)
    assert task.free_distance(np.array([2.55, 1.5]), np.array([3.0, 1.5])) < 0.06  # toward it
    # flying east at 1 m/s: the braking line (0.5 m at 1 m/s^2) whole or cut at the margin,
    # but never shorter than the stop at hard_brake_mps2 (1.5 m/s^2: 1/3 m), even from
    # inside the margin; slower than moving_speed_mps, none
    m = Mission(task, MissionConfig())
    est = StateEstimate(0.0, np.array([1.4, 1.5, 1.0]), np.array([1.0, 0.0, 0.0]),
                        np.array([0, 0, 0, 1.0]), np.zeros(3))  # fmt: skip
    assert m._braking_point(est)[0] == pytest.approx(1.9)
    est.position[0] = 2.0  # 0.475 m before the margin
    assert m._braking_point(est)[0] == pytest.approx(2.95 - clearance, abs=0.06)
    for x in (2.3, 2.97 - clearance, 2.7):  # 0.175 m before it, at its edge, inside it
        est.position[0] = x
        assert m._braking_point(est)[0] == pytest.approx(x + 1.0 / 3.0)
    est.velocity[0] = 0.45
    assert m._braking_point(est) is None


class _NoRoomEast(_EastUntilBlocked):
    """:class:`_EastUntilBlocked` on a map with no room to brake: the vehicle is in a wall's
    margin on it (an estimate 0.3-0.6 m off in a warehouse aisle)."""

    def free_distance(self, start_xy, end_xy) -> float:  # noqa: ANN001
        return 0.0


def _reversal(hard_brake_mps2: float) -> tuple[float, float]:
    """(where the next path starts [m] east of the estimate at the replan, the top speed
    [m/s] back west after the stop) of the default vehicle and flight controller on its true
    state, flying east at 1 m/s when the path turns blocked with no room on the map to
    brake, and the next path goes north."""
    from true_state_flight import TrueStateFlight

    clock = [0.0]
    task = _NoRoomEast(clock, 9.0, 20.0, lambda p: np.array([p, [p[0], 8.0, 1.0]]))
    m = Mission(task, MissionConfig(hard_brake_mps2=hard_brake_mps2))
    flight = TrueStateFlight(tuple(HOME))
    trace = []  # (t, x, vx)
    for k in range(1600):  # 16 s at the position loop's 100 Hz
        t = clock[0] = k * 0.01
        est = flight.estimate(t)
        out = m.update(t, est)
        trace.append((t, est.position[0], est.velocity[0]))
        if out.armed:  # on the ground while aligning: the vehicle is held where it is
            flight.step(out.setpoint)
    tr = np.array(trace)
    i = int(np.searchsorted(tr[:, 0], task.times[1]))  # the replan
    assert tr[i, 2] == pytest.approx(1.0, abs=0.05)  # cruising east
    stop = i + int(np.argmax(tr[i:, 1]))
    return float(task.starts[1][0] - tr[i, 1]), float(-tr[stop:, 2].min())


def test_a_path_replaced_with_no_room_on_the_map_starts_past_the_vehicles_stop() -> None:
    # the vehicle flies on ~0.35 m whatever the map says; a next path from where it was
    # made the position loop fly it back (0.69 m/s, and 8 cm past the new path's line)
    start, back = _reversal(1.5)
    assert start == pytest.approx(1.0 / 3.0, abs=0.02)  # the stop at 1.5 m/s^2
    assert back < 0.35  # (0.24 m/s)
    start, back = _reversal(math.inf)  # no floor: the path starts where the vehicle is
    assert abs(start) < 1e-9 and back > 0.6


def _room_with_a_wide_door(crate: bool = False):  # noqa: ANN202
    """An 8 x 5 m room (0.05 m cells) split by a wall at x = 4 m with a door at y = 3-4.6 m;
    with ``crate``, a 0.8 m crate at x 4.6-5.4 m, y 2.2-3.0 m."""
    from maps.grid import OccupancyGrid

    s = np.zeros((100, 160))
    s[:2, :] = s[-2:, :] = 100
    s[:, :2] = s[:, -2:] = 100
    s[:60, 79:81] = 100
    if crate:
        s[44:60, 92:108] = 100
    return OccupancyGrid.from_states(s, 0.05)


def test_a_way_home_blocked_on_a_new_map_is_planned_again() -> None:
    from nav.mission import GotoTask
    from nav.planning import ConfigurationSpace

    # home (1, 1) and the goal (7, 1) on either side of the wall; the way home goes through
    # the door. Once the vehicle is on it, the map shows a crate on it: the rest of the way
    # home must go around the crate, as the map now shows it
    room, crated = _room_with_a_wide_door(), _room_with_a_wide_door(crate=True)
    crate_lo, crate_hi = np.array([4.6, 2.2]), np.array([5.4, 3.0])
    m = Mission(GotoTask(np.array([7.0, 1.0, 1.0])), MissionConfig(return_home=True))
    pos, t, grid = np.array([1.0, 1.0, 0.0]), 0.0, room
    first_home_path = None
    nearest_to_crate = math.inf
    while t < 120.0 and not m.finished:
        out = m.update(t, _estimate(t, pos), grid)
        if m.mode == Mode.RETURN_HOME and first_home_path is None:
            first_home_path = m._reference.points.copy()
            grid = crated  # the scans show the crate from here on
        if first_home_path is not None:
            p = out.setpoint.position[:2]
            gap = np.maximum(np.maximum(crate_lo - p, p - crate_hi), 0.0)
            nearest_to_crate = min(nearest_to_crate, float(np.hypot(*gap)))
        if out.armed:
            pos = out.setpoint.position.copy()
        t += 0.01
    assert m.finished and m.failure is None
    np.testing.assert_allclose(pos[:2], [1.0, 1.0], atol=0.05)  # landed at home
    planning = m.task.planning
    check = ConfigurationSpace(crated, planning.robot_radius_m, planning.check_margin_m)
    assert not check.path_is_free(first_home_path[:, :2])  # the crate is on the first way
    # the setpoints kept the vehicle's radius and the check margin from the crate, less a
    # cell (the configuration space is on cell centres)
    assert nearest_to_crate > planning.robot_radius_m + planning.check_margin_m - 0.05


class _EastTo8:
    """A path east to x = 8 m from wherever the vehicle is; records when it was asked."""

    def __init__(self, clock: list[float]) -> None:
        self.clock, self.times, self.starts = clock, [], []

    def next_path(self, position, grid):  # noqa: ANN001, ANN201
        self.times.append(self.clock[0])
        self.starts.append(np.array(position, float))
        return np.array([position, [8.0, position[1], 1.0]])


def test_a_vehicle_held_back_is_waited_for_then_given_a_new_path() -> None:
    # something only the vehicle meets (the guard braking it) holds it at x = 3 m: the
    # reference waits 0.6-0.85 m ahead instead of running on to x = 8, and once its clock
    # has stood pace_stall_s the task is asked again, from where the vehicle is
    cfg = MissionConfig()
    clock = [0.0]
    task = _EastTo8(clock)
    m = Mission(task, cfg)
    pos, t, held_at, lead = HOME.copy(), 0.0, None, []
    while len(task.times) < 2 and t < 40.0:
        clock[0] = t
        out = m.update(t, _estimate(t, pos))
        if m.mode == Mode.FLY:
            lead.append(out.setpoint.position[0] - pos[0])
        pos = out.setpoint.position.copy() if out.armed else pos
        if pos[0] > 3.0:
            pos[0], held_at = 3.0, held_at or t
        t += 0.01
    assert held_at is not None and len(task.times) == 2
    assert 0.6 <= max(lead) <= 0.85
    # the clock stops once the lead, growing at 1 m/s at most, is near 0.6 m (0.86 s after
    # the hold here), and stands pace_stall_s
    assert cfg.pace_stall_s + 0.55 < task.times[1] - held_at < cfg.pace_stall_s + 1.0
    np.testing.assert_allclose(task.starts[1][:2], [3.0, HOME[1]], atol=1e-9)
    # the clock ran slow from a lead of 0.35 m (0.35 s after the hold at 1 m/s) on
    assert m.stalls == 1 and 3.0 < m.paced_ticks * 0.01 < task.times[1] - held_at - 0.3


def _fly_through_a_jump(cfg: MissionConfig):  # noqa: ANN202
    """Fly east with a perfect follower whose estimate jumps 0.3 m north at x = 3 m; (task,
    mission, largest gap between setpoint and estimate [m], time of the jump [s])."""
    clock = [0.0]
    task = _EastTo8(clock)
    m = Mission(task, cfg)
    pos, t, offset, gap, jumped_at = HOME.copy(), 0.0, np.zeros(3), 0.0, math.nan
    while len(task.times) < 2 and t < 9.0:  # the jump comes at 6.8 s, x = 8 m after 11 s
        clock[0] = t
        if pos[0] > 3.0 and not offset.any():
            offset[1], jumped_at = 0.3, t
        out = m.update(t, _estimate(t, pos + offset))
        if m.mode == Mode.FLY:
            gap = max(gap, float(np.linalg.norm(out.setpoint.position - (pos + offset))))
        pos = out.setpoint.position - offset if out.armed else pos
        t += 0.01
    return task, m, gap, jumped_at


def test_a_jump_of_the_estimate_gives_a_new_path_from_where_it_now_is() -> None:
    # a pose correction moves the estimate 0.3 m north in one tick while flying east at
    # 1 m/s: the task is asked again from the new estimate, whose setpoints are no step away
    task, m, gap, jumped_at = _fly_through_a_jump(MissionConfig())
    assert len(task.times) == 2 and task.times[1] == jumped_at and m.jumps == 1
    np.testing.assert_allclose(task.starts[1][:2], [3.0, HOME[1] + 0.3], atol=0.02)
    assert gap < 0.05
    # kept, the path is 0.3 m from the estimate: a step for the position loop
    task, m, gap, _ = _fly_through_a_jump(MissionConfig(replan_jump_m=math.inf))
    assert len(task.times) == 1 and m.jumps == 0 and gap > 0.29


def _fly_held(m: Mission, hold_x: Callable[[Mission], float], until_s: float = 80.0):  # noqa: ANN202
    """Fly ``m`` with a perfect follower that cannot pass x = ``hold_x(m)`` [m] (something
    only the vehicle meets: the guard braking it). Returns the (n, 3) positions flown."""
    pos, t, flown = HOME.copy(), 0.0, []
    while t < until_s and not m.finished:
        out = m.update(t, _estimate(t, pos))
        if out.armed:
            pos = out.setpoint.position.copy()
            pos[0] = min(pos[0], hold_x(m))
        flown.append(pos.copy())
        t += 0.01
    return np.array(flown)


WAYPOINTS = np.array([[5.0, 2.0, 1.0], [5.0, 4.0, 1.0]])


def test_a_waypoint_path_held_back_flies_on_to_the_waypoints_left() -> None:
    # held at x = 2.5 m until the path is given up (its clock stood pace_stall_s), then let
    # go: the vehicle flies on from there through both waypoints (it had landed at the hold)
    m = Mission(WaypointTask(WAYPOINTS.copy()), MissionConfig())
    flown = _fly_held(m, lambda m: 2.5 if m.stalls == 0 else math.inf)
    assert m.finished and m.failure is None and m.stalls == 1
    for w in WAYPOINTS:
        assert np.linalg.norm(flown - w, axis=1).min() < 0.06  # a blended corner: 5 cm


def test_a_waypoint_held_back_from_twice_is_not_reachable() -> None:
    m = Mission(WaypointTask(WAYPOINTS.copy()), MissionConfig())
    flown = _fly_held(m, lambda m: 2.5)
    assert m.finished and m.stalls == 2
    assert m.failure == "waypoint 1 (5, 2, 1) not reached: held back 2.50 m from it twice"
    assert flown[:, 1].max() < HOME[1] + 1e-9  # never went on to the second waypoint


def test_a_jump_on_a_waypoint_path_flies_on_to_the_waypoints_left() -> None:
    # the estimate jumps 0.3 m north at x = 3 m: the path is given up and the vehicle flies
    # on from the new estimate through both waypoints (it had landed there)
    m = Mission(WaypointTask(np.array([[5.0, 2.0, 1.0], [5.0, 4.0, 1.0]])), MissionConfig())
    pos, t, offset, setpoints = HOME.copy(), 0.0, np.zeros(3), []
    while t < 60.0 and not m.finished:
        if pos[0] > 3.0:
            offset[1] = 0.3
        out = m.update(t, _estimate(t, pos + offset))
        pos = out.setpoint.position - offset if out.armed else pos
        setpoints.append(out.setpoint.position)
        t += 0.01
    assert m.finished and m.failure is None and m.jumps == 1
    assert np.linalg.norm(np.array(setpoints)[:, :2] - [5.0, 4.0], axis=1).min() < 1e-6


def _cells_from_walls(grid, xy: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """(n,) distance [m] from each world point (n, 2) to the nearest occupied cell centre."""
    from scipy.spatial import cKDTree

    occ = np.argwhere(grid.occupied_mask())[:, ::-1] + 0.5
    return cKDTree(grid.grid_to_world(occ)).query(xy)[0]


def test_a_waypoint_leg_past_a_door_jamb_is_flown_around_it_through_the_door() -> None:
    # the line from (3, 3.15) to (5, 3.15) passes 0.15 m from the door's jamb at (4, 3.0):
    # it is planned around through the door, with the planning margin; the leg before it,
    # clear of walls, stays one straight line
    grid = _room_with_a_wide_door()
    task = WaypointTask(np.array([[3.0, 3.15, 1.0], [5.0, 3.15, 1.0]]))
    path = task.next_path(np.array([1.0, 3.15, 1.0]), grid)
    assert path is not None
    np.testing.assert_allclose(path[:2], [[1.0, 3.15, 1.0], [3.0, 3.15, 1.0]])
    np.testing.assert_allclose(path[-1], [5.0, 3.15, 1.0])
    assert len(path) > 3 and np.all(path[:, 2] == 1.0)
    legs = zip(path[1:-1], path[2:], strict=True)
    dense = np.vstack([np.linspace(a, b, 50) for a, b in legs])[:, :2]
    cfg = task.planning
    assert _cells_from_walls(grid, dense).min() >= cfg.robot_radius_m + cfg.margin_m - 0.01
    assert not task.blocked_ahead(path, grid)  # the detour is clear of the check's band
    # straight, it would have passed the jamb at 0.15 m
    line = np.linspace([3.0, 3.15], [5.0, 3.15], 200)
    assert _cells_from_walls(grid, line).min() < 0.2


def test_a_waypoint_leg_with_no_way_around_is_flown_straight_and_not_checked_again() -> None:
    grid = _room_with_a_wide_door()
    closed = grid.prob.copy()
    closed[:, 79:81] = 1.0  # the door shut: the wall from y = 0 to 5 m
    from maps.grid import OccupancyGrid

    shut = OccupancyGrid(closed, grid.resolution, grid.origin)
    task = WaypointTask(np.array([[6.0, 2.0, 1.0]]))
    path = task.next_path(np.array([2.0, 2.0, 1.0]), shut)
    np.testing.assert_allclose(path, [[2.0, 2.0, 1.0], [6.0, 2.0, 1.0]])
    assert not task.blocked_ahead(path, shut)  # the guard stops it: no replanning each second
    # the same leg, handed out on the open map, is planned through the door; on the shut
    # map the check finds it blocked
    task = WaypointTask(np.array([[6.0, 2.0, 1.0]]))
    path = task.next_path(np.array([2.0, 2.0, 1.0]), grid)
    assert path[:, 1].max() > 3.0 and task.blocked_ahead(path, shut)


def test_a_wall_appearing_across_a_waypoint_leg_blocks_it_within_the_lookahead() -> None:
    grid = _room_with_a_wide_door()  # the leg along y = 1 m, x 4.5-7.5 m, is clear
    task = WaypointTask(np.array([[7.5, 1.0, 1.0]]))
    path = task.next_path(np.array([4.5, 1.0, 1.0]), grid)
    np.testing.assert_allclose(path, [[4.5, 1.0, 1.0], [7.5, 1.0, 1.0]])
    assert not task.blocked_ahead(path, grid)
    moved = grid.prob.copy()
    moved[10:30, 119:121] = 1.0  # a crate across it at x = 6 m, y 0.5-1.5 m
    from maps.grid import OccupancyGrid

    new = OccupancyGrid(moved, grid.resolution, grid.origin)
    assert task.blocked_ahead(path, new)
    # a leg that starts beyond the lookahead is not checked yet
    two = np.array([[5.5, 1.0, 1.0], [7.5, 1.0, 1.0]])
    near, far = WaypointTask(two.copy()), WaypointTask(two.copy(), lookahead_m=0.5)
    start = np.array([4.5, 1.0, 1.0])
    assert near.blocked_ahead(near.next_path(start, grid), new)
    assert not far.blocked_ahead(far.next_path(start, grid), new)


def test_a_waypoint_the_map_puts_in_a_jamb_is_passed_by_through_the_door() -> None:
    # the door's waypoint (4.0, 3.1) lies 0.05 m from the jamb at (4, 3.0) on this map (a
    # SLAM map 0.3-0.5 m off puts it there): the path is planned from the point before it
    # to the next waypoint, through the door, and it counts as reached at the plan's vertex
    # nearest it
    grid = _room_with_a_wide_door()
    waypoints = np.array([[3.0, 2.0, 1.0], [4.0, 3.1, 1.0], [5.0, 2.0, 1.0], [6.0, 2.0, 1.0]])
    task = WaypointTask(waypoints.copy())
    path = task.next_path(np.array([2.0, 2.0, 1.0]), grid)
    assert path is not None
    np.testing.assert_allclose(path[:2], [[2.0, 2.0, 1.0], [3.0, 2.0, 1.0]])
    np.testing.assert_allclose(path[-2:], waypoints[2:])
    assert not np.any(np.all(np.isclose(path, waypoints[1]), axis=1))  # passed by
    legs = zip(path[1:-2], path[2:-1], strict=True)
    dense = np.vstack([np.linspace(a, b, 50) for a, b in legs])[:, :2]
    cfg = task.planning
    assert _cells_from_walls(grid, dense).min() >= cfg.robot_radius_m + cfg.narrow_margin_m - 0.01
    assert not task.blocked_ahead(path, grid)
    row = task._rows[1]  # the plan's vertex nearest the door's waypoint
    assert 2 <= row < len(path) - 2
    nearest = np.linalg.norm(path[2:-2] - waypoints[1], axis=1).min()
    assert np.linalg.norm(path[row] - waypoints[1]) == pytest.approx(nearest)
    # given up before that vertex, the door's waypoint is handed back; after it, it is not
    # (the next path would fly back to it)
    for after, given in ((0, waypoints[1:]), (1, waypoints[2:])):
        task = WaypointTask(waypoints.copy())
        path = task.next_path(np.array([2.0, 2.0, 1.0]), grid)  # OMPL's plan may differ
        unreached_from = task._rows[1] + after
        task.resume(path[unreached_from:], path[unreached_from - 1], held_back=False)
        assert task.next_path(path[unreached_from - 1], grid) is not None
        np.testing.assert_allclose(task._given, given)


def test_a_last_waypoint_beside_a_wall_is_flown_as_given_and_not_checked_again() -> None:
    # (6, 0.25) is 0.15 m from the south wall's face: the guard stops the vehicle short
    grid = _room_with_a_wide_door()
    task = WaypointTask(np.array([[6.0, 0.25, 1.2]]))
    path = task.next_path(np.array([6.0, 2.5, 1.2]), grid)
    np.testing.assert_allclose(path, [[6.0, 2.5, 1.2], [6.0, 0.25, 1.2]])
    assert not task.blocked_ahead(path, grid)


def test_waypoints_beyond_the_map_built_so_far_are_flown_as_given() -> None:
    # a SLAM map does not reach everywhere yet: off it there are no walls to keep clear of
    grid = _room_with_a_wide_door()  # 8 x 5 m
    task = WaypointTask(np.array([[12.0, 1.0, 1.0], [20.0, 9.0, 1.0]]))
    path = task.next_path(np.array([10.0, 1.0, 1.0]), grid)
    np.testing.assert_allclose(path, [[10.0, 1.0, 1.0], [12.0, 1.0, 1.0], [20.0, 9.0, 1.0]])
    assert not task.blocked_ahead(path, grid)


@pytest.mark.parametrize("seed", range(6))
def test_a_fitted_waypoint_path_is_not_blocked_on_the_map_it_was_fitted_to(seed: int) -> None:
    """Whatever the waypoints, the path next_path hands out on a map is one blocked_ahead
    lets be on that map (else the mission replans it every second, and the vehicle, from
    rest at each new path, does not get on)."""
    grid = _room_with_a_wide_door(crate=True)
    rng = np.random.default_rng(seed)
    waypoints = np.column_stack([rng.uniform(0.3, 7.7, (12, 2)) * [1.0, 4.6 / 7.4], np.ones(12)])
    task = WaypointTask(waypoints, lookahead_m=6.0)
    position = np.array([1.0, 1.0, 1.0])
    while (path := task.next_path(position, grid)) is not None:
        assert not task.blocked_ahead(path, grid)
        # on along it: hand back all but the first waypoint left
        task.resume(path[task._rows[0] + 1 :], path[task._rows[0]], held_back=False)
        position = path[task._rows[0]] if len(task._rows) else position
        if not len(task._left):
            break


def test_a_detour_may_go_beyond_the_map_built_so_far() -> None:
    # a 4 x 4 m map, all unknown but for a wall at x = 2 m, y 0-3.5 m: the leg to (6, 1.5),
    # beyond the map's east edge, is planned around the wall's nearer, south end, which is
    # the map's edge: the detour leaves the map
    from maps.grid import OccupancyGrid

    states = np.full((80, 80), -1)
    states[:70, 39:41] = 100
    grid = OccupancyGrid.from_states(states, 0.05)
    task = WaypointTask(np.array([[6.0, 1.5, 1.0]]))
    path = task.next_path(np.array([1.0, 1.5, 1.0]), grid)
    assert path is not None and len(path) > 2
    np.testing.assert_allclose(path[-1], [6.0, 1.5, 1.0])
    assert path[:, 1].min() < -task.reach_m + 0.01
    assert not task.blocked_ahead(path, grid)


def test_a_waypoint_clear_of_walls_can_be_planned_to() -> None:
    # (4.28, 3.23) is 0.354 m from the door jamb's top cell centre (4.025, 2.975): clear of
    # walls for the task (reach_m 0.35 m), inside both planning margins' bands (0.475 and
    # 0.375 m); the detour's last margin, clear_m, is the task's own, so it plans to it
    grid = _room_with_a_wide_door()
    task = WaypointTask(np.zeros((0, 3)))
    b = np.array([4.28, 3.23, 1.0])
    assert not task._too_near(grid, b)
    assert task._leg_blocked(grid, np.array([2.0, 2.0, 1.0]), b)  # past the jamb at 0.08 m
    plan = task.detour(grid, np.array([2.0, 2.0, 1.0]), b)
    assert plan is not None
    np.testing.assert_allclose(plan[-1], b[:2])


def test_the_mission_config_sets_how_waypoints_are_fitted() -> None:
    from sim.scenario import load_config

    cfg = load_config(None, {})
    task = WaypointTask.flown(WAYPOINTS, cfg.mission)
    assert (task.lookahead_m, task.reach_m) == (4.0, pytest.approx(0.35))
    cfg.mission = MissionConfig(waypoint_lookahead_m=0.0)
    # flown as given: the leg past the door's jamb at 0.15 m stays one line
    task = WaypointTask.flown(np.array([[5.0, 3.15, 1.0]]), cfg.mission)
    path = task.next_path(np.array([3.0, 3.15, 1.0]), _room_with_a_wide_door())
    np.testing.assert_allclose(path, [[3.0, 3.15, 1.0], [5.0, 3.15, 1.0]])


def test_a_long_legs_far_part_is_judged_as_the_vehicle_comes_near_it() -> None:
    # along y = 4 m through the door, a crate at x = 7 m, 6.5 m from the leg's start: judged
    # on its first lookahead_m (4 m) the leg is clear, whole it is not, and from x = 3.5 m on
    # the crate is within the lookahead (the periodic check then finds it)
    from maps.grid import OccupancyGrid

    prob = _room_with_a_wide_door().prob.copy()
    prob[70:90, 139:141] = 1.0
    grid = OccupancyGrid(prob, 0.05)
    task = WaypointTask(np.zeros((0, 3)))
    a, b = np.array([0.5, 4.0, 1.0]), np.array([7.5, 4.0, 1.0])
    assert not task._leg_blocked(grid, a, b, task.lookahead_m)
    assert task._leg_blocked(grid, a, b)
    assert task._leg_blocked(grid, np.array([3.5, 4.0, 1.0]), b, task.lookahead_m)
    task = WaypointTask(b[None].copy())
    path = task.next_path(a, grid)
    np.testing.assert_allclose(path, [a, b])  # handed out straight
    assert task.blocked_ahead(np.array([[3.5, 4.0, 1.0], b]), grid)


def test_a_take_off_after_a_landing_aligns_again_and_flies():
    # the ground station's Take off after the mission landed 1 m from home: on the filter of
    # the touchdown the vehicle lost its height within a second and hit a wall
    from maps.floorplans import resolve_map
    from maps.io import read_map
    from sim.scenario import build_simulation, load_config

    cfg = load_config(None, {})
    sim = build_simulation(read_map(resolve_map("office")), (1.0, 7.5, 0.0),
                           WaypointTask(np.array([[2.0, 7.5, 1.0]])), cfg)  # fmt: skip
    sim.run(40.0)
    assert sim.mission.mode == Mode.LANDED
    sim.mission.command("takeoff")
    sim.run(sim.time_s + 8.0, stop_when_finished=False)
    est, truth = sim.navigator.estimate(), sim.vehicle.position
    assert sim.mission.mode == Mode.HOVER and est.healthy
    assert truth[2] == pytest.approx(cfg.mission.cruise_z_m, abs=0.1)
    np.testing.assert_allclose(truth[:2], [2.0, 7.5], atol=0.15)  # up where it had landed
    assert sim.record.collisions == 0


def test_a_ground_station_goal_in_a_wall_is_refused_and_the_vehicle_hovers():
    # the operator's goto fails, not the mission: it had landed and failed the run (exit 3)
    grid = _walled_room()
    m = Mission(WaypointTask(np.array([[1.5, 2.0, 1.0]])), MissionConfig(hover_s=100.0))
    pos, t = HOME.copy(), 0.0
    while m.mode != Mode.HOVER:
        out = m.update(t, _estimate(t, pos), grid)
        pos = out.setpoint.position.copy() if out.armed else pos
        t += 0.01
    m.command("goto", (3.0, 1.0, 1.0))  # in the dividing wall
    modes = set()
    for _ in range(500):
        t += 0.01
        out = m.update(t, _estimate(t, pos), grid)
        modes.add(out.mode)
    assert m.refusal is not None and "3.00, 1.00" in m.refusal
    assert m.failure is None and m.mode == Mode.HOVER and Mode.LAND not in modes
    np.testing.assert_allclose(out.setpoint.position, pos, atol=1e-6)  # where it was


def test_the_viewer_link_shows_the_operator_a_refusal_once():
    from types import SimpleNamespace

    from sim.commands.flight import ViewerLink

    shown: list[str] = []
    viewer = SimpleNamespace(poll_commands=list, show_refusal=shown.append, pace=lambda t: None)
    link = ViewerLink(viewer, 0.05)  # type: ignore[arg-type]
    mission = Mission(WaypointTask(np.zeros((0, 3))))
    sim = SimpleNamespace(mission=mission)
    mission.refusal = "goal (3.00, 1.00) lies in an obstacle"
    link(sim, 0.0)  # type: ignore[arg-type]
    link(sim, 0.1)  # type: ignore[arg-type]
    assert shown == ["goal (3.00, 1.00) lies in an obstacle"]
