"""The proximity guard: setpoints kept clear of the laser's returns, whatever the map says."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from maps.grid import OccupancyGrid
from maps.io import read_map, write_map
from nav.guard import GuardConfig, ProximityGuard, ScanObstacles
from nav.mission import Mission, MissionConfig, Mode, WaypointTask
from nav.msgs import Setpoint, StateEstimate
from sim.run_outputs import run_metrics
from sim.scenario import build_simulation, load_config


def _wall(x: float, y0: float = -2.0, y1: float = 2.0, step: float = 0.02) -> np.ndarray:
    """(n, 2) returns along the vertical wall x = ``x`` [m]."""
    y = np.arange(y0, y1 + step / 2, step)
    return np.column_stack([np.full_like(y, x), y])


def _returns(points: np.ndarray) -> ScanObstacles:
    """The returns ``points`` (n, 2) in W, every one kept (one scan taken at the origin)."""
    obs = ScanObstacles(GuardConfig(reach_m=100.0, spacing_m=0.0))
    obs.add(0.0, np.zeros(3), np.asarray(points, dtype=float))
    return obs


def _estimate(p=(0.0, 0.0), v=(0.0, 0.0)) -> StateEstimate:
    return StateEstimate(0.0, np.array([*p, 1.0]), np.array([*v, 0.0]),
                         np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))  # fmt: skip


def _setpoint(p, v=(0.0, 0.0), a=(0.0, 0.0)) -> Setpoint:
    return Setpoint(0.0, np.array([*p, 1.0]), np.array([*v, 0.0]), np.array([*a, 0.0]), 0.3)


def test_a_setpoint_clear_of_every_disc_passes_as_the_same_object() -> None:
    guard = ProximityGuard(GuardConfig(radius_m=0.3, brake_mps2=1.5))
    sp = _setpoint((0.5, 0.0), v=(1.0, 0.0))
    assert guard.apply(sp, _estimate(), _returns(_wall(0.81))) is sp  # 0.31 m from the wall
    assert guard.engaged_ticks == 0


def test_a_setpoint_near_a_wall_is_pushed_to_the_radius_without_feed_forward_into_it() -> None:
    guard = ProximityGuard(GuardConfig(radius_m=0.3, brake_mps2=1.5))
    sp = _setpoint((0.5, 0.2), v=(0.4, 0.3), a=(0.5, -0.2))
    out = guard.apply(sp, _estimate((0.5, 0.2)), _returns(_wall(0.6)))  # 0.1 m from the wall
    assert out.position[0] == pytest.approx(0.3, abs=1e-9)  # 0.3 m short of x = 0.6
    assert out.position[1] == pytest.approx(0.2) and out.position[2] == sp.position[2]
    np.testing.assert_allclose(out.velocity, [0.0, 0.3, 0.0], atol=1e-12)  # along the wall kept
    np.testing.assert_allclose(out.acceleration, [0.0, -0.2, 0.0], atol=1e-12)
    assert out.yaw == sp.yaw and guard.engaged_ticks == 1


def test_a_vehicle_within_the_radius_gets_no_feed_forward_toward_the_nearest_return() -> None:
    # at rest 0.25 m from the wall x = 0.6 m, the setpoint 0.35 m from it: its position is
    # kept, its feed-forward loses what points at the wall; pointing away, it passes whole
    guard = ProximityGuard(GuardConfig(radius_m=0.3, brake_mps2=1.5))
    wall = _returns(_wall(0.6))
    sp = _setpoint((0.25, 0.5), v=(0.3, 0.3), a=(0.2, 0.1))
    out = guard.apply(sp, _estimate((0.35, 0.0)), wall)
    np.testing.assert_allclose(out.position, sp.position)
    np.testing.assert_allclose(out.velocity, [0.0, 0.3, 0.0], atol=1e-12)
    np.testing.assert_allclose(out.acceleration, [0.0, 0.1, 0.0], atol=1e-12)
    assert guard.engaged_ticks == 1
    away = _setpoint((0.25, 0.5), v=(-0.3, 0.3), a=(-0.2, 0.1))
    assert guard.apply(away, _estimate((0.35, 0.0)), wall) is away
    assert guard.apply(sp, _estimate((0.29, 0.0)), wall) is sp  # 0.31 m from the wall
    assert guard.engaged_ticks == 1


def test_a_vehicle_that_cannot_stop_before_the_first_return_ahead_is_braked() -> None:
    cfg = GuardConfig(radius_m=0.3, brake_mps2=1.5)
    guard = ProximityGuard(cfg)
    wall = _wall(1.0)  # 1.0 m ahead: the disc's free run is 0.7 m
    sp = _setpoint((0.5, 0.0), v=(1.0, 0.2), a=(0.5, 0.0))
    # at 1.2 m/s the stop takes 0.2 m of response (0.2 s of the reference's 1 m/s along the
    # motion) and 0.48 m at 1.5 m/s^2: 0.68 m fits, nothing changes
    assert guard.apply(sp, _estimate(v=(1.2, 0.0)), _returns(wall)) is sp
    # a reference turning away (nothing along the motion) has begun the brake: at 1.3 m/s
    # the stop is 0.56 m and fits; still running on at 1 m/s, it is 0.76 m and does not
    turning = _setpoint((0.5, 0.0), v=(0.0, 1.0))
    assert guard.apply(turning, _estimate(v=(1.3, 0.0)), _returns(wall)) is turning
    # the setpoint is then drawn back to the free run, 0.7 m ahead of the vehicle at most
    # (it is 0.5 m ahead: it stays), without feed-forward along the motion
    out = guard.apply(sp, _estimate(v=(1.3, 0.0)), _returns(wall))
    np.testing.assert_allclose(out.position, sp.position)
    np.testing.assert_allclose(out.velocity, [0.0, 0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(out.acceleration, [0.0, 0.0, 0.0], atol=1e-12)
    # a post 1.0 m ahead, the setpoint 0.8 m ahead and 0.4 m aside (clear of the post's
    # disc): drawn back along the motion to the 0.7 m of free run
    post = np.array([[1.0, 0.0]])
    out = guard.apply(_setpoint((0.8, 0.4)), _estimate(v=(1.5, 0.0)), _returns(post))
    np.testing.assert_allclose(out.position[:2], [0.7, 0.4], atol=1e-12)
    # a wall beside the motion (0.35 m across) is not ahead: passing it at speed is fine
    beside = np.column_stack([np.linspace(0.0, 3.0, 151), np.full(151, 0.35)])
    assert guard.apply(sp, _estimate(v=(1.5, 0.0)), _returns(beside)) is sp


def test_braking_drops_the_feed_forward_toward_the_return_that_stops_the_vehicle() -> None:
    # a post 0.6 m ahead and 0.2 m aside at 1.2 m/s: the free run is 0.6 - sqrt(0.3^2 -
    # 0.2^2) = 0.38 m, the stop 0.64 m. The feed-forward loses what points along the motion
    # and toward the post (office seed 21: the path's feed-forward across the motion, kept,
    # pushed the braked vehicle into a block's corner)
    post = np.array([[0.6, 0.2]])
    out = ProximityGuard().apply(_setpoint((0.2, 0.0), v=(0.8, 0.6), a=(0.3, 0.4)),
                                 _estimate(v=(1.2, 0.0)), _returns(post))  # fmt: skip
    toward = post[0] / np.hypot(*post[0])
    for vec in (out.velocity[:2], out.acceleration[:2]):
        assert vec[0] <= 1e-12 and vec @ toward <= 1e-12
    assert out.velocity[1] > 0.5  # the rest, across, stays
    # rule 2's disc can be narrower than rule 1's: at 0.15 m the post 0.2 m aside is passed
    narrow = ProximityGuard(GuardConfig(stop_radius_m=0.15))
    sp = _setpoint((0.2, -0.15), v=(1.0, 0.0))  # 0.5 m from the post: rule 1 holds
    assert narrow.apply(sp, _estimate(v=(1.2, 0.0)), _returns(post)) is sp


def test_a_setpoint_beyond_a_wall_is_brought_back_to_the_vehicles_side() -> None:
    # the vehicle hovers 0.6 m from a wall; the reference runs through it and is 0.6 m beyond
    # (farther than the radius from every return: rule 1 alone let it go; whole warehouse,
    # nearest-frontier seed 2, flew at it and over a rack's corner)
    guard = ProximityGuard(GuardConfig(radius_m=0.3))
    wall = _returns(_wall(0.6))
    out = guard.apply(_setpoint((1.2, 0.0), v=(0.5, 0.2)), _estimate(), wall)
    np.testing.assert_allclose(out.position[:2], [0.3, 0.0], atol=1e-6)
    np.testing.assert_allclose(out.velocity, [0.0, 0.2, 0.0], atol=1e-12)
    # seen obliquely: back on the near side, 0.3 m from the wall, near where the line crosses
    out = guard.apply(_setpoint((1.2, 0.6)), _estimate(), wall)
    assert out.position[0] == pytest.approx(0.3, abs=1e-3) and 0.0 < out.position[1] < 0.3
    # past the wall's end (y <= 2 m) the line does not cross it: nothing changes
    sp = _setpoint((1.2, 3.0))
    assert guard.apply(sp, _estimate((0.0, 2.5)), wall) is sp
    # off (behind_m 0), the setpoint beyond the wall passes as before
    sp = _setpoint((1.2, 0.0))
    assert ProximityGuard(GuardConfig(behind_m=0.0)).apply(sp, _estimate(), wall) is sp


def test_a_setpoint_in_a_corner_leaves_both_walls_discs() -> None:
    corner = np.vstack([_wall(1.0, -2.0, 1.0), np.column_stack([np.linspace(-2, 1, 151),
                                                                 np.full(151, 1.0)])])  # fmt: skip
    guard = ProximityGuard(GuardConfig(radius_m=0.3))
    out = guard.apply(_setpoint((0.9, 0.85)), _estimate((0.5, 0.5)), _returns(corner))
    d = np.hypot(*(corner - out.position[:2]).T).min()
    assert d >= 0.3 - 1e-6
    assert out.position[0] <= 0.7 + 1e-6 and out.position[1] <= 0.7 + 1e-6


def test_the_guard_is_off_at_radius_zero_and_with_no_returns() -> None:
    sp = _setpoint((0.5, 0.0))
    off = ProximityGuard(GuardConfig(radius_m=0.0))
    assert off.apply(sp, _estimate(), _returns(_wall(0.55))) is sp
    assert ProximityGuard().apply(sp, _estimate(), _returns(np.zeros((0, 2)))) is sp


def test_returns_move_with_the_filters_corrections_and_expire() -> None:
    obs = ScanObstacles(GuardConfig(reach_m=2.5, memory_s=1.0))
    body = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 0.0]])  # the last is beyond reach
    obs.add(10.0, np.array([1.0, 1.0, math.pi / 2]), body)
    np.testing.assert_allclose(obs.world(), [[1.0, 2.0], [-1.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(obs.near(), [1.0, 1.0, 1.0], atol=1e-12)  # scanner, nearest
    # the filter's pose jumps by +0.5 m in x and turns by 90 deg about its own position
    obs.move(np.array([1.0, 1.0, math.pi / 2]), np.array([1.5, 1.0, math.pi]))
    np.testing.assert_allclose(obs.world(), [[0.5, 1.0], [1.5, -1.0]], atol=1e-12)
    np.testing.assert_allclose(obs.near(), [1.5, 1.0, 1.0], atol=1e-12)
    obs.add(10.5, np.array([0.0, 0.0, 0.0]), np.array([[0.5, 0.0]]))
    assert len(obs.world()) == 3  # the first scan is still within memory
    obs.add(11.2, np.array([0.0, 0.0, 0.0]), np.array([[0.7, 0.0]]))
    np.testing.assert_allclose(obs.world(), [[0.5, 0.0], [0.7, 0.0]], atol=1e-12)


@pytest.mark.parametrize(
    "bad",
    [{"radius_m": -0.1}, {"brake_mps2": 0.0}, {"iterations": 0}, {"behind_m": -0.1},
     {"radius_m": 0.05, "behind_m": 0.1}, {"response_s": -0.1}],
)  # fmt: skip
def test_a_bad_guard_config_is_refused(bad) -> None:
    with pytest.raises(ValueError):
        GuardConfig(**bad)


def _room(path: Path) -> Path:
    """A 6 m x 3 m room at 5 cm per cell, 0.2 m walls, on the known map."""
    res, wall = 0.05, 4
    states = np.zeros((int(3.0 / res) + 2 * wall, int(6.0 / res) + 2 * wall), dtype=np.int8)
    states[:wall, :] = states[-wall:, :] = states[:, :wall] = states[:, -wall:] = 100
    write_map(path, OccupancyGrid.from_states(states, res, (-wall * res, -wall * res, 0.0)))
    return path


def _fly_to_wall(tmp_path: Path, start_x: float, goal_x: float, duration_s: float,
                 radius_m: float | None = None):  # fmt: skip
    """A waypoint flight along y = 1.5 m of :func:`_room` from ``start_x`` to ``goal_x`` [m]
    at 1 m, on the known map (seed 2), for ``duration_s`` [s] (``radius_m``: the guard's,
    None for the default). Returns (simulation, record, (n,) true x [m])."""
    map_file = read_map(_room(tmp_path / "room.yaml"))
    cfg = load_config(None, {"localization": "map", "seed": 2})
    if radius_m is not None:
        cfg.guard = dataclasses.replace(cfg.guard, radius_m=radius_m)
    task = WaypointTask(np.array([[goal_x, 1.5, 1.0]]), lookahead_m=0.0)  # flown as given
    sim = build_simulation(map_file, (start_x, 1.5, 0.0), task, cfg)
    record = sim.run(duration_s)
    return sim, record, np.asarray(record.truth)[:, 0]


@pytest.mark.parametrize("radius", [0.30, 0.0])
def test_a_waypoint_into_a_wall_is_stopped_short_of_it(tmp_path: Path, radius: float) -> None:
    """Waypoints are flown straight, unplanned: the last lies 0.2 m from the east wall
    (x = 6 m), inside the body's 0.225 m. With the guard the vehicle stops clear of the wall;
    without it (radius 0) it touches the wall, so the test can fail, and the run, whose
    mission reached its waypoint and landed, is not completed."""
    sim, record, truth_x = _fly_to_wall(tmp_path, 1.0, 5.8, 25.0, radius_m=radius)
    if radius > 0.0:
        assert record.collisions == 0 and record.completed, record.failure
        assert truth_x.max() < 6.0 - 0.225 and truth_x.max() > 6.0 - 0.36
        assert sim.mission.guard.engaged_ticks > 0 and len(sim.mission.guard.events) >= 1
    else:
        assert record.collisions > 0 and sim.mission.finished and sim.mission.failure is None
        m = run_metrics(sim, record)  # metrics.json: the touch fails the run
        assert not m["completed"] and m["failure"] == f"{record.collisions} collision(s)"


@pytest.mark.parametrize("start_x", [5.0, 5.2])
def test_a_vehicle_still_accelerating_toward_a_wall_stops_clear_of_it(
    tmp_path: Path, start_x: float
) -> None:
    """A waypoint 0.05 m from the east wall (x = 6 m), 0.8-1 m ahead: the reference
    accelerates at 1 m/s^2 and the vehicle, catching up, reaches 1.07 m/s. Rule 2 must
    brake early enough for the loop's response: with the kinematic stop alone
    (response_s 0) it braked 0.30 m before the disc touched, flew 0.41 m and hit the wall
    from 5.0 m and from 5.2 m."""
    sim, record, truth_x = _fly_to_wall(tmp_path, start_x, 5.95, 10.0)
    assert record.collisions == 0
    assert truth_x.max() < 6.0 - 0.24  # the body (0.225 m) and a margin short of the face
    assert len(sim.mission.guard.events) >= 1


def test_manual_sticks_into_a_wall_stop_the_hold_point_at_the_radius() -> None:
    """Remote control flight: full forward stick toward a wall 1 m ahead moves the hold
    point to the guard's radius and no further, and pulling back moves it at once (at the
    acceleration limit, from rest: the guard stopped it)."""
    home = np.array([1.0, 2.0, 0.1])
    m = Mission(WaypointTask(np.array([[1.0, 2.0, 1.0]])), MissionConfig(hover_s=100.0))
    wall = _returns(_wall(2.0, 0.0, 4.0))
    pos, t = home.copy(), 0.0

    def step(pos: np.ndarray) -> np.ndarray:
        est = StateEstimate(t, pos, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))
        return m.update(t, est, obstacles=wall).setpoint.position.copy()

    while m.mode != Mode.HOVER:
        pos = step(pos)
        t += 0.01
    for _ in range(300):  # 3 s of full forward stick at 0.8 m/s, facing +x
        m.command("manual", sticks=(0.0, 1.0, 0.0, 0.0))
        pos = step(pos)
        t += 0.01
    assert m.mode == Mode.MANUAL
    assert pos[0] == pytest.approx(2.0 - GuardConfig().radius_m, abs=1e-6)
    for _ in range(50):  # 0.5 s back
        m.command("manual", sticks=(0.0, -1.0, 0.0, 0.0))
        pos = step(pos)
        t += 0.01
    back = 0.5 * MissionConfig().max_accel_mps2 * 0.5**2  # 0.125 m in 0.5 s from rest
    assert pos[0] == pytest.approx(2.0 - GuardConfig().radius_m - back, abs=0.02)


def test_a_dense_scan_is_thinned_to_the_spacing_and_cut_at_the_reach() -> None:
    obs = ScanObstacles(GuardConfig(reach_m=2.0, spacing_m=0.04))
    y = np.arange(-1.0, 1.0001, 0.01)  # a wall 1 m ahead, one return per centimetre
    obs.add(0.0, np.zeros(3), np.vstack([np.column_stack([np.full_like(y, 1.0), y]),
                                         [[2.5, 0.0]]]))  # fmt: skip
    kept = obs.world()
    assert kept[0] == pytest.approx([1.0, -1.0]) and np.all(kept[:, 0] == 1.0)
    gaps = np.diff(kept[:, 1])
    assert gaps.min() >= 0.04 - 1e-9 and gaps.max() <= 0.05 + 1e-9  # 2.5 m away: cut
