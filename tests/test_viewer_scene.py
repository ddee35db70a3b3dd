"""The viewer without a browser: wall geometry, uncertainty ellipsoids, map texture, the
ground-station queue and sticks, pacing, the replay slider, binding and bad run directories.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from maps.environment import Environment
from maps.errors import BadInputError
from maps.grid import OccupancyGrid
from sim.cli import main
from sim.telemetry import Frame, MapSnapshot, ReplayWriter
from sim.viewer.live import LiveViewer, NullViewer, Pacer, server_url, start_server, stop_server
from sim.viewer.replay import ReplayViewer, frame_index_at, load_run, serve_replay
from sim.viewer.scene import (
    map_texture,
    quadrotor_rotor_positions,
    uncertainty_ellipsoid,
    wall_boxes,
    wall_mesh,
)
from sim.viewer.station import (
    CommandQueue,
    GroundCommand,
    GroundStation,
    StationConfig,
    floor_point,
    telemetry_markdown,
)


# ---------------------------------------------------------------------------- synthetic data
def room_grid() -> OccupancyGrid:
    """A 12 m x 8 m room at 0.05 m: outer walls, an interior wall, a block near the origin."""
    occ = np.zeros((160, 240), bool)
    occ[:3, :] = occ[-3:, :] = True
    occ[:, :3] = occ[:, -3:] = True
    occ[:100, 120:123] = True  # interior wall from the south wall 5 m north, at x = 5 m
    occ[20:40, 30:50] = True  # a 1 m x 1 m block
    return OccupancyGrid(np.where(occ, 1.0, 0.0), 0.05, (-1.0, -2.0, 0.0))


def make_frame(t: float, x: float | None = None) -> Frame:
    """A frame of a vehicle circling at 1 m height (position x overridable)."""
    pos = np.array([2.0 + np.cos(t) if x is None else x, 1.0 + np.sin(t), 1.0])
    yaw = Rotation.from_euler("z", t).as_quat()
    scan = np.c_[np.linspace(0.0, 8.0, 40), np.full(40, 5.5), np.full(40, 1.0)]
    return Frame(
        stamp=t,
        truth_position=pos,
        truth_quaternion=yaw,
        est_position=pos + 0.05,
        est_quaternion=yaw,
        est_position_cov=np.diag([0.01, 0.004, 0.001]),
        rotor_speeds=np.full(4, 400.0),
        scan_points=scan,
        setpoint=pos + [0.3, 0.0, 0.0],
        mode="explore",
        battery_v=11.5,
        battery_remaining=0.8,
        speed_mps=1.0,
        ekf_healthy=True,
        gate_counts={"scan": (10, 1), "compass": (50, 0)},
        coverage=0.4,
        path=np.array([[2.0, 1.0, 1.0], [5.0, 1.0, 1.0], [5.0, 4.0, 1.0]]),
        frontiers=np.array([[8.0, 3.0], [9.0, -1.0]]),
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------- walls
def test_wall_boxes_cover_exactly_the_occupied_cells() -> None:
    rng = np.random.default_rng(3)
    occ = rng.random((40, 50)) < 0.3
    boxes = wall_boxes(occ)
    cover = np.zeros(occ.shape, int)
    for x0, y0, x1, y1 in boxes:
        cover[y0:y1, x0:x1] += 1
    assert np.array_equal(cover, occ.astype(int))  # every occupied cell exactly once


def test_wall_mesh_of_an_l_shaped_wall() -> None:
    # an L: a 4-cell row plus 2 cells above its left end -> 2 boxes
    occ = np.zeros((5, 6), bool)
    occ[1, 1:5] = True
    occ[2:4, 1] = True
    grid = OccupancyGrid(np.where(occ, 1.0, 0.0), 0.5, (10.0, 20.0, 0.0))
    env = Environment(floor_z_m=-0.5, ceiling_z_m=2.5)
    v, f = wall_mesh(grid, env)
    assert len(wall_boxes(occ)) == 2
    assert v.shape == (16, 3) and f.shape == (24, 3)
    assert np.allclose(v.min(axis=0), [10.5, 20.5, -0.5])
    assert np.allclose(v.max(axis=0), [12.5, 22.0, 2.5])
    # closed, outward-wound surface: divergence theorem volume = cells x area x height
    tri = v[f].astype(float)
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume == pytest.approx(6 * 0.25 * 3.0)


def test_wall_mesh_follows_the_map_yaw() -> None:
    occ = np.zeros((3, 3), bool)
    occ[0, 2] = True  # cell (ix=2, iy=0) spans x in [2, 3] m along the grid's x axis
    grid = OccupancyGrid(np.where(occ, 1.0, 0.0), 1.0, (0.0, 0.0, np.pi / 2))
    v, _ = wall_mesh(grid, Environment())
    # yaw 90 deg: grid x runs along world +y, grid y along world -x
    assert np.allclose(v[:, :2].min(axis=0), [-1.0, 2.0])
    assert np.allclose(v[:, :2].max(axis=0), [0.0, 3.0])


def test_wall_mesh_of_a_large_map_stays_small() -> None:
    occ = np.zeros((600, 800), bool)  # 40 m x 30 m at 0.05 m
    occ[:4], occ[-4:], occ[:, :4], occ[:, -4:] = True, True, True, True
    for x in range(100, 800, 100):
        occ[:450, x : x + 3] = True
    yy, xx = np.mgrid[:600, :800]
    for cx in range(60, 780, 80):  # round pillars
        occ[(xx - cx) ** 2 + (yy - 520) ** 2 < 36] = True
    v, f = wall_mesh(OccupancyGrid(np.where(occ, 1.0, 0.0), 0.05), Environment())
    assert len(v) < 5000  # 53k occupied cells, a few hundred boxes


# ---------------------------------------------------------------------------- vehicle
def test_rotor_positions_plus_configuration() -> None:
    p = quadrotor_rotor_positions(0.225)
    expected = [[0.225, 0, 0], [0, 0.225, 0], [-0.225, 0, 0], [0, -0.225, 0]]
    assert np.allclose(p, expected)


def test_uncertainty_ellipsoid_axes_of_a_rotated_covariance() -> None:
    sig = np.array([0.1, 0.2, 0.05])  # [m] standard deviations along the principal axes
    rot = Rotation.from_euler("z", 30, degrees=True)
    cov = rot.as_matrix() @ np.diag(sig**2) @ rot.as_matrix().T
    semi, wxyz = uncertainty_ellipsoid(cov, n_sigma=3.0)
    assert np.allclose(semi, 3 * np.sort(sig))
    r = Rotation.from_quat([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]).as_matrix()
    # each ellipsoid axis i, scaled by its semi-axis, lies on the 3-sigma surface of cov
    for i in range(3):
        x = r[:, i] * semi[i]
        assert x @ np.linalg.solve(cov, x) == pytest.approx(9.0)
    # the longest axis (0.6 m) points along the rotated body y: 120 deg from world x
    assert abs(abs(r[:, 2] @ rot.apply([0, 1, 0])) - 1) < 1e-9


def test_uncertainty_ellipsoid_degenerate_and_bad_input() -> None:
    semi, _ = uncertainty_ellipsoid(np.diag([0.0, 0.01, -1e-18]), 3.0, min_axis_m=0.01)
    assert np.allclose(semi, [0.01, 0.01, 0.3])
    with pytest.raises(ValueError):
        uncertainty_ellipsoid(np.eye(2))


def test_map_texture_colours_and_transparency() -> None:
    prob = np.array([[0.0, 1.0], [np.nan, 0.5]])
    tex = map_texture(OccupancyGrid(prob, 0.1))
    assert tex.shape == (2, 2, 4)
    assert tuple(tex[0, 0]) == (214, 230, 250, 255)  # free, row 0 = origin row kept
    assert tuple(tex[0, 1]) == (28, 42, 92, 255)  # occupied
    assert tex[1, 0, 3] == 0 and tex[1, 1, 3] == 0  # unknown: nan and between thresholds


# ---------------------------------------------------------------------------- station
def test_ground_command_validation() -> None:
    GroundCommand("goto", target=(1.0, 2.0, 1.0))
    GroundCommand("manual", sticks=(0.0, 0.5, -1.0, 1.0))
    with pytest.raises(ValueError):
        GroundCommand("fly_away")
    with pytest.raises(ValueError):
        GroundCommand("goto")
    with pytest.raises(ValueError):
        GroundCommand("manual", sticks=(0.0, 0.0, 0.0, 1.5))
    with pytest.raises(ValueError):
        GroundCommand("land", sticks=(0.0, 0.0, 0.0, 0.0))


def test_command_queue_is_fifo_thread_safe_and_merges_sticks() -> None:
    q = CommandQueue()

    def producer(k: int) -> None:
        for _ in range(500):
            q.put(GroundCommand("land" if k else "takeoff"))

    threads = [threading.Thread(target=producer, args=(k,)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = q.drain()
    assert len(got) == 1000 and sum(c.kind == "land" for c in got) == 500
    assert q.drain() == []
    for s in (0.1, 0.2, 0.3):
        q.put(GroundCommand("manual", sticks=(s, 0.0, 0.0, 0.0)))
    q.put(GroundCommand("land"))
    q.put(GroundCommand("manual", sticks=(0.0, 0.0, 0.0, 0.0)))
    assert q.drain() == [
        GroundCommand("manual", sticks=(0.3, 0.0, 0.0, 0.0)),
        GroundCommand("land"),
        GroundCommand("manual", sticks=(0.0, 0.0, 0.0, 0.0)),
    ]


def test_floor_point_of_click_rays() -> None:
    assert floor_point((1.0, 2.0, 10.0), (0.0, 0.0, -1.0), 0.0) == (1.0, 2.0)
    x, y = floor_point((0.0, 0.0, 3.0), (1.0, 1.0, -1.0), 1.0)
    assert (x, y) == pytest.approx((2.0, 2.0))
    assert floor_point((0.0, 0.0, 3.0), (0.0, 0.0, 1.0), 0.0) is None  # at the sky
    assert floor_point((0.0, 0.0, 3.0), (1.0, 0.0, 0.0), 0.0) is None  # along the floor


def test_telemetry_markdown_shows_the_frame() -> None:
    text = telemetry_markdown(make_frame(0.0), floor_z_m=0.2)
    for expected in ("explore", "11.50 V", "(80 %)", "0.85 m", "1.00 m/s", "healthy",
                     "compass 50/0", "scan 10/1", "40.0 %"):  # fmt: skip
        assert expected in text


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def server():
    s = start_server("127.0.0.1", free_port())
    yield s
    stop_server(s)


def test_station_buttons_goal_pick_and_sticks(server) -> None:
    clock = _Clock()
    goals = []
    st = GroundStation(server, floor_z_m=0.5, on_goal=goals.append, clock=clock,
                       config=StationConfig(stick_timeout_s=2.0))  # fmt: skip
    st.buttons["takeoff"].value = True  # a server-side "click" runs the same callbacks
    st.buttons["land"].value = True
    assert [c.kind for c in st.poll_commands()] == ["takeoff", "land"]
    # pick a goal on the floor: arm, then a ray from (3, 4, 10.5) straight down
    st.pick_button.value = True
    assert st.pick_button.disabled
    st.floor_clicked((3.0, 4.0, 10.5), (0.0, 0.0, -2.0))
    assert st.poll_commands() == [GroundCommand("goto", target=(3.0, 4.0, 1.5))]
    assert goals == [(3.0, 4.0, 1.5)] and not st.pick_button.disabled
    # sticks are locked until manual control is on
    st.sticks[0].value = 0.5
    assert st.stick_values == (0.0, 0.0, 0.0, 0.0) and st.poll_commands() == []
    st.manual.value = True
    st.sticks[1].value = 0.4
    st.sticks[3].value = -0.2
    assert st.poll_commands() == [GroundCommand("manual", sticks=(0.0, 0.4, 0.0, -0.2))]
    clock.t += 1.9
    assert st.poll_commands() == []  # still held
    clock.t += 0.2  # 2.1 s without input: spring back to hover
    assert st.poll_commands() == [GroundCommand("manual", sticks=(0.0, 0.0, 0.0, 0.0))]
    assert st.stick_values == (0.0, 0.0, 0.0, 0.0)
    st.sticks[2].value = 1.0
    st.release_button.value = True
    assert st.poll_commands()[-1].sticks == (0.0, 0.0, 0.0, 0.0)
    # a mission command ends manual control
    st.sticks[0].value = -0.3
    st.buttons["explore"].value = True
    cmds = st.poll_commands()
    assert cmds[-1] == GroundCommand("explore") and not st.manual.value
    assert st.stick_values == (0.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------------------- live
def test_pacer_holds_the_requested_speed() -> None:
    clock = _Clock()
    slept: list[float] = []

    def sleep(dt: float) -> None:
        slept.append(dt)
        clock.t += dt

    p = Pacer(speed=2.0, clock=clock, sleep=sleep)
    for k in range(11):  # 10 sim s at 2x -> 5 wall s
        p.pace(k * 1.0)
    assert sum(slept) == pytest.approx(5.0)
    p.speed = 0.5  # re-anchors: the next 2 sim s take 4 wall s
    slept.clear()
    for k in range(10, 13):
        p.pace(k * 1.0)
    assert sum(slept) == pytest.approx(4.0)
    p.speed = math.inf
    slept.clear()
    for k in range(13, 100):
        p.pace(k * 1.0)
    assert slept == []


def test_pacer_forgives_lag_instead_of_bursting() -> None:
    clock = _Clock()
    p = Pacer(speed=1.0, clock=clock, sleep=lambda dt: setattr(clock, "t", clock.t + dt))
    p.pace(0.0)
    clock.t += 5.0  # the simulation stalled for 5 s of wall time
    p.pace(0.1)
    t0 = clock.t
    p.pace(0.2)  # paced from the new anchor: 0.1 s, not a 4.8 s burst of no sleep
    assert clock.t - t0 == pytest.approx(0.1)


def test_pacer_pause_and_single_step() -> None:
    p = Pacer(speed=math.inf)
    p.pause()
    done = []

    def runner() -> None:
        for k in range(3):
            p.pace(float(k))
            done.append(k)

    th = threading.Thread(target=runner, daemon=True)
    th.start()
    time.sleep(0.3)
    assert done == []  # blocked while paused
    p.step()
    deadline = time.monotonic() + 2
    while not done and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)
    assert done == [0]  # exactly one tick per step
    p.resume()
    th.join(2)
    assert done == [0, 1, 2]


def test_live_viewer_binds_localhost_and_reports_real_port() -> None:
    port = free_port()
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", port))
    blocker.listen()
    try:
        v = LiveViewer(port=port)
        try:
            assert v.server.get_host() == "127.0.0.1"
            assert v.server.get_port() != port  # busy: viser moved on, and the URL says so
            assert v.url == f"http://127.0.0.1:{v.server.get_port()}"
            v.set_floorplan(room_grid(), Environment())
            assert v.scene.wall_vertex_count == 8 * len(wall_boxes(room_grid().occupied_mask()))
            v.publish_map(MapSnapshot(0.0, room_grid()))
            for k in range(5):
                v.publish(make_frame(0.1 * k, x=1.0 + k))
                v.pace(0.1 * k)
            v.station.buttons["return_home"].value = True
            assert v.poll_commands() == [GroundCommand("return_home")]
            assert v.scene.frames_drawn >= 1
            assert v.scene.trail_points == 5  # frames drawn or skipped all extend the trail
        finally:
            v.close()
    finally:
        blocker.close()
    default = inspect_default_host()
    assert default == "127.0.0.1"


def inspect_default_host() -> str:
    import inspect

    return inspect.signature(LiveViewer).parameters["host"].default


def test_scene_draws_a_frame_and_survives_a_diverged_covariance(server) -> None:
    from dataclasses import replace

    from sim.viewer.scene import SceneView

    scene = SceneView(server)
    scene.update(make_frame(0.0, x=3.0))
    assert scene._cov.visible and scene._cov.scale == pytest.approx(
        (3 * 0.001**0.5, 3 * 0.004**0.5, 3 * 0.01**0.5)  # 3 sigma, ascending
    )
    assert scene._scan.points.shape == (40, 3) and scene._path.points.shape == (2, 2, 3)
    assert np.allclose(scene._frontiers.points[:, 2], 0.05)  # on the floor
    scene.update(replace(make_frame(0.1, x=3.0), est_position_cov=np.full((3, 3), np.nan)))
    assert not scene._cov.visible
    assert scene.frames_drawn == 2


def test_trail_chunks_form_one_unbroken_polyline(server) -> None:
    from sim.viewer.scene import SceneConfig, SceneView

    scene = SceneView(server, SceneConfig(trail_chunk_points=10, trail_min_step_m=0.05))
    pts = np.c_[np.arange(35) * 0.1, np.zeros(35), np.ones(35)]

    def segments() -> np.ndarray:
        t = scene._trail
        parts = [h.points for h in t._chunks] + ([t._handle.points] if t._handle else [])
        return np.concatenate(parts)

    for k, p in enumerate(pts):
        scene.add_trail_point(p, draw=k % 3 == 0 or k == 34)
        scene.add_trail_point(p + 0.01)  # moved less than 0.05 m: not a new point
    seg = segments()
    assert len(seg) == 34 and np.allclose(seg[:, 0], pts[:-1]) and np.allclose(seg[:, 1], pts[1:])
    scene.reset_trail(pts[:23])  # a replay seek rebuilds it the same way
    seg = segments()
    assert len(seg) == 22 and np.allclose(seg[:, 1], pts[1:23])


def test_null_viewer_does_nothing() -> None:
    v = NullViewer(port=1)
    v.set_floorplan(room_grid(), Environment())
    v.publish(make_frame(0.0))
    v.publish_map(MapSnapshot(0.0, room_grid()))
    v.pace(1e9)
    assert v.poll_commands() == [] and v.url == ""
    v.close()


def test_bad_port_is_bad_input() -> None:
    with pytest.raises(BadInputError, match="--port"):
        start_server("127.0.0.1", 70000)


@pytest.mark.parametrize("host", ["192.0.2.1", "999.1.1.1"])
def test_a_host_that_cannot_be_listened_on_is_bad_input_not_a_hang(host: str) -> None:
    # an address of no interface here (TEST-NET-1) and no address at all: viser would retry
    # the next port forever
    with pytest.raises(BadInputError, match="--host"):
        start_server(host, free_port())


def test_a_busy_last_port_is_bad_input_not_a_hang() -> None:
    # viser counts on past 65535 and waits there
    import socket

    with socket.socket() as busy:
        try:
            busy.bind(("127.0.0.1", 65535))
        except OSError:
            pytest.skip("port 65535 is taken on this machine")
        busy.listen()
        with pytest.raises(BadInputError, match="--port: no free port from 65535 to 65535"):
            start_server("127.0.0.1", 65535)


# ---------------------------------------------------------------------------- replay
def write_run(tmp_path: Path, n: int = 30) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    w = ReplayWriter()
    for k in range(n):
        w.publish(make_frame(0.1 * k, x=float(k)))
        if k in (0, 20):
            g = room_grid()
            if k == 0:
                g.prob[:, 120:] = np.nan
            w.publish_map(MapSnapshot(0.1 * k, g))
    w.write(tmp_path / "replay.npz")
    return tmp_path


def test_frame_index_at_picks_the_latest_frame_not_after_t() -> None:
    stamps = np.array([0.0, 0.1, 0.2, 0.30000001, 0.4])
    assert frame_index_at(stamps, -5.0) == 0
    assert frame_index_at(stamps, 0.0) == 0
    assert frame_index_at(stamps, 0.15) == 1
    assert frame_index_at(stamps, 0.2) == 2
    assert frame_index_at(stamps, 0.3) == 2
    assert frame_index_at(stamps, 99.0) == 4


def test_replay_slider_shows_the_right_frame_trail_and_map(tmp_path: Path) -> None:
    run = load_run(write_run(tmp_path))
    assert run.source == "replay map" and run.floorplan is not None
    v = ReplayViewer(run, port=free_port())
    try:
        assert v.index == 0
        v.slider.value = 1.25  # frames every 0.1 s: frame 12 (x = 12 m)
        assert v.index == 12
        assert v.scene._quad.position[0] == pytest.approx(12.0)
        assert v.scene.trail_points == 13
        assert v._map_stamp == 0.0
        v.slider.value = 2.05
        assert v.index == 20 and v._map_stamp == pytest.approx(2.0)
        v.slider.value = 0.31  # back in time: the trail is rebuilt to frame 3
        assert v.index == 3 and v.scene.trail_points == 4 and v._map_stamp == 0.0
        v.toggle_play()
        v.speed = 2.0
        v.advance(0.5)  # 1 s of replay
        assert v.index == 13
        v.advance(100.0)
        assert v.index == 29 and not v.playing
    finally:
        v.close()


def test_bad_run_directories(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="no such run directory"):
        load_run(tmp_path / "nope")
    with pytest.raises(BadInputError, match="replay.npz: missing"):
        load_run(tmp_path)
    (tmp_path / "replay.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(BadInputError, match="replay"):
        load_run(tmp_path)
    good = write_run(tmp_path / "good")
    data = (good / "replay.npz").read_bytes()
    (tmp_path / "replay.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(BadInputError, match="replay"):
        load_run(tmp_path)


def test_replay_walls_come_from_the_run_map_yaml(tmp_path: Path) -> None:
    from maps.io import write_map

    run_dir = write_run(tmp_path)
    write_map(run_dir / "map.yaml", room_grid(), environment=Environment(0.0, 3.0))
    run = load_run(run_dir)
    assert run.source == "map.yaml" and run.environment.ceiling_z_m == 3.0
    assert np.array_equal(run.floorplan.occupied_mask(), room_grid().occupied_mask())
    (run_dir / "map.yaml").write_text("image: map.pgm\nresolution: -1\n")
    with pytest.raises(BadInputError, match="map.yaml"):
        load_run(run_dir)


def test_view_command_exit_codes(tmp_path: Path, capsys) -> None:
    assert main(["view", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing" in err and "Traceback" not in err


def test_serve_replay_returns_when_stopped(tmp_path: Path) -> None:
    stop = threading.Event()
    seen = []

    def ready(viewer: ReplayViewer) -> None:
        seen.append(viewer.url)
        assert viewer.server.get_host() == "127.0.0.1"
        stop.set()

    serve_replay(write_run(tmp_path), port=free_port(), stop_event=stop, on_ready=ready)
    assert len(seen) == 1 and seen[0].startswith("http://127.0.0.1:")


def test_server_url_of_a_wildcard_bind() -> None:
    s = start_server("0.0.0.0", free_port())
    try:
        assert server_url(s) == f"http://127.0.0.1:{s.get_port()}"
    finally:
        stop_server(s)


def test_headless_runs_do_not_import_viser() -> None:
    import subprocess
    import sys

    code = (
        "import sys; from sim.viewer import NullViewer, GroundCommand; "
        "NullViewer().pace(1.0); print('viser' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
