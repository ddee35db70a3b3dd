"""Flight commands: ``quadnav fly`` (waypoints), ``goto`` (a planned goal), ``explore``.

Every flight command takes the map, ``--start``, ``--lidar``, ``--vehicle``, ``--config``,
``--seed``, ``--localization`` and ``--out``; checks all input before it simulates anything;
runs the mission with a progress bar on stderr; and writes the contract's files through a
staging directory, so DIR is whole or untouched. A mission that fails exits 3.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from maps.errors import BadInputError, MissionError
from maps.floorplans import resolve_map
from maps.io import MapFile, read_map, safe_load_unique
from nav.explore import STRATEGIES
from nav.mission import GotoTask, Task, WaypointTask
from sim.faults import FAULTS, parse_faults
from sim.mission_run import MissionRun, configure_explore, explore_task
from sim.output import check_output_dir, staged_output_dir
from sim.run_outputs import write_run_outputs
from sim.runner import Simulation
from sim.scenario import (
    HEIGHTS_RULE,
    ScenarioConfig,
    build_simulation,
    check_cruise,
    flight_heights,
    load_config,
)
from sim.telemetry import ReplayWriter

if TYPE_CHECKING:
    from sim.viewer.live import LiveViewer


def parse_floats(text: str, flag: str, n_min: int, n_max: int) -> tuple[float, ...]:
    """'x,y[,z]' -> floats; BadInputError naming the flag on anything else. Spaces around a
    number are allowed, not inside one ('1 2' is not 12), nor Python's '1_000'."""
    try:
        if "_" in text:
            raise ValueError
        vals = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise BadInputError(flag, f"{text!r} is not a comma-separated list of numbers") from None
    if not n_min <= len(vals) <= n_max:
        want = f"{n_min}" if n_min == n_max else f"{n_min} to {n_max}"
        raise BadInputError(flag, f"{text!r} has {len(vals)} numbers, expected {want}")
    if not all(math.isfinite(v) for v in vals):
        raise BadInputError(flag, f"{text!r} contains a non-finite number")
    return vals


def parse_waypoints(text: str) -> np.ndarray:
    """'x,y,z x,y,z ...' -> (n, 3) [m]."""
    items = text.split()
    if not items:
        raise BadInputError("--waypoints", 'no waypoints given; use "x,y,z x,y,z ..."')
    return np.array([parse_floats(w, "--waypoints", 3, 3) for w in items])


def check_waypoints(
    waypoints: np.ndarray,
    map_file: MapFile,
    cfg: ScenarioConfig,
    flag: str = "--waypoints",
    unreachable: Callable[[str, str], Exception] = BadInputError,
) -> None:
    """Raise for a waypoint outside floor..ceiling (BadInputError), or inside a wall, off the
    map, in unknown space or closer to a wall than the body's radius (``unreachable(flag,
    message)``: BadInputError for waypoints, :func:`unreachable_goal` for a goal)."""
    from sim.world import World

    world = World(map_file.grid, map_file.environment)
    lo, hi = flight_heights(map_file, cfg)
    for i, (x, y, z) in enumerate(waypoints, 1):
        where = f"waypoint {i} ({x:g}, {y:g}, {z:g})"
        if not lo <= z <= hi:
            raise BadInputError(flag, f"{where}: z must lie between {lo:g} and {hi:g} m "
                                f"({HEIGHTS_RULE})")  # fmt: skip
        if int(map_file.grid.state_at(np.array([x, y]))) != 0:
            raise unreachable(flag, f"{where} is not in free space of the map")
        if world.clearance(np.array([x, y])) < cfg.body.radius_m:
            raise unreachable(flag, f"{where} is within {cfg.body.radius_m} m of a wall")


def unreachable_goal(flag: str, message: str) -> MissionError:
    """The error of a goal the vehicle cannot be at: a mission that cannot be flown (exit 3)."""
    return MissionError(f"{flag}: {message}")


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """The flags every flight command takes."""
    p.add_argument("map", help="map YAML (ROS map_server) or a shipped map name")
    p.add_argument("--start", required=True, help="X,Y[,YAW] start on the floor [m, m, rad]")
    p.add_argument("--lidar", default=None, help="urg-04lx (default) or utm-30lx")
    p.add_argument("--vehicle", default=None, help="vehicle profile YAML (default: the paper's)")
    p.add_argument("--config", default=None, help="scenario YAML (keys of ScenarioConfig)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    p.add_argument("--fault", action="append", default=None, metavar="NAME@T0-T1",
                   help=f"fault from T0 to T1 [s] (repeatable): {', '.join(FAULTS)}")  # fmt: skip
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--bag", action="store_true",
                   help="also write the run as a rosbag2 folder DIR/bag/ (MCAP)")  # fmt: skip
    p.add_argument(
        "--viewer",
        action="store_true",
        help="show the run live in the browser (ground station); Ctrl-C ends it",
    )
    p.add_argument("--host", default=None, help="viewer interface (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="viewer port (default 8080)")
    p.add_argument("--speed", type=float, default=None,
                   help="viewer pacing: simulated s per wall s (default 1)")  # fmt: skip


_VIEWER_DEFAULTS = {"host": "127.0.0.1", "port": 8080, "speed": 1.0}


def _check_viewer_options(args: argparse.Namespace) -> None:
    """The viewer's options need ``--viewer`` (a run without it ignored them); fills in
    their defaults."""
    from sim.viewer.live import check_speed

    for name, default in _VIEWER_DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
        elif not args.viewer:
            raise BadInputError(f"--{name}", "sets up the live viewer; give --viewer too")
    check_speed(args.speed)  # before any work (the viewer starts after the simulation is built)


def prepare(
    args: argparse.Namespace, localization: str | None
) -> tuple[MapFile, ScenarioConfig, tuple[float, float, float]]:
    """Validate the common inputs: the map, the configuration, the start, the viewer's
    options."""
    check_output_dir(args.out)
    _check_viewer_options(args)
    parse_faults(getattr(args, "fault", None))  # validate before any work
    map_file = read_map(resolve_map(args.map))
    cfg = load_config(
        args.config,
        {"lidar": args.lidar, "vehicle": args.vehicle, "seed": args.seed,
         "localization": localization},
    )  # fmt: skip
    check_cruise(cfg.mission.cruise_z_m, map_file, cfg, str(args.config or map_file.yaml_path))
    s = parse_floats(args.start, "--start", 2, 3)
    start = (s[0], s[1], s[2] if len(s) > 2 else 0.0)
    return map_file, cfg, start


def execute(
    args: argparse.Namespace,
    map_file: MapFile,
    cfg: ScenarioConfig,
    start: tuple[float, float, float],
    task: Task,
    extra_metrics: Callable[[Simulation], dict] | None = None,
) -> int:
    """Build, run and write one mission; exit code 0, or 3 when it failed."""
    replay = ReplayWriter()
    run = MissionRun(
        map_file, cfg, start, task, parse_faults(getattr(args, "fault", None)),
        subscribers=[replay], task_factories={"explore": explore_task},
    )  # fmt: skip
    sim = run.sim
    with tempfile.TemporaryDirectory(prefix="quadnav-bag-") as bag_dir:
        bag = None
        if getattr(args, "bag", False):
            from sim.bag_recorder import BagRecorder

            bag = BagRecorder.for_simulation(Path(bag_dir) / "bag", sim)
        if getattr(args, "viewer", False):
            _run_with_viewer(sim, args, map_file, cfg.max_time_s)
        else:
            _run_with_progress(sim, cfg.max_time_s)
        metrics = run.metrics()
        if extra_metrics is not None:
            metrics.update(extra_metrics(sim))
        with staged_output_dir(args.out, optional=("bag",)) as stage:
            write_run_outputs(stage, sim, sim.record, metrics, replay)
            if bag is not None:
                shutil.move(bag.close(), stage / "bag")
    summary = {k: metrics.get(k) for k in ("completed", "ate_rmse_m", "collisions",
                                            "sim_time_s", "wall_time_s")}  # fmt: skip
    print(json.dumps(summary))
    if not metrics["completed"]:
        raise MissionError(f"{metrics['failure']} (outputs written to {args.out})")
    return 0


def measure_mission_realtime_factor(
    map_name: str = "office", max_sim_s: float = 900.0, warmup_s: float = 15.0
) -> float:
    """Simulated seconds per wall second of a whole explore mission (physics, sensors, EKF,
    SLAM, planning, control; headless) on a shipped floorplan: take-off, explore until no
    frontier is left, fly home and land, or ``max_sim_s`` [s]. The whole mission, because its
    cost grows with the map (the office's first 60 s ran 2x faster than the whole of it).

    The first ``warmup_s`` [s] of the same mission run before, untimed: they compile the numba
    kernels (once per install, cached on disk; 10-15 s of a first run), which is not the
    mission's speed."""
    import time

    from sim.eval import default_start

    map_file = read_map(resolve_map(map_name))
    start = default_start(map_file)
    cfg = load_config(None, {"localization": "slam"})
    configure_explore(cfg, None)
    build_simulation(map_file, start, explore_task(), cfg).run(warmup_s)
    sim = build_simulation(map_file, start, explore_task(), cfg)
    wall0 = time.perf_counter()
    sim.run(max_sim_s)
    return sim.time_s / (time.perf_counter() - wall0)


class ViewerLink:
    """A simulation hook joining the live viewer: ground-station commands in, pacing out.

    Runs at the telemetry rate (the viewer's frame rate), so one "step" in the viewer is one
    frame.
    """

    def __init__(self, viewer: LiveViewer, period_s: float) -> None:
        self.viewer = viewer
        self.period_s = period_s
        self._next = 0.0

    def __call__(self, sim: Simulation, t: float) -> None:
        if t < self._next:
            return
        self._next = t + self.period_s
        for cmd in self.viewer.poll_commands():
            sim.mission.command(cmd.kind, cmd.target, cmd.sticks)
        if sim.mission.refusal is not None:
            self.viewer.show_refusal(sim.mission.refusal)
            sim.mission.refusal = None
        self.viewer.pace(t)


def _run_with_viewer(
    sim: Simulation, args: argparse.Namespace, map_file: MapFile, max_time_s: float
) -> None:
    """Run live in the browser until Ctrl-C (or ``max_time_s``): the vehicle stays on the
    ground after landing, ready for ground-station commands."""
    from sim.viewer.live import LiveViewer

    viewer = LiveViewer(host=args.host, port=args.port, speed=args.speed)
    stop = threading.Event()

    def on_interrupt(*_: object) -> None:
        stop.set()
        viewer.pacer.close()  # release a paused run

    previous = signal.signal(signal.SIGINT, on_interrupt)
    try:
        sys.stderr.write(f"quadnav: viewer at {viewer.url} (Ctrl-C to stop)\n")
        viewer.set_floorplan(map_file.grid, map_file.environment)
        sim.subscribers.append(viewer)
        sim.hooks.append(ViewerLink(viewer, 1.0 / sim.rates.telemetry_hz))
        while not stop.is_set() and sim.time_s < max_time_s - 1e-9:
            sim.run(min(sim.time_s + 0.1, max_time_s), stop_when_finished=False)
        if stop.is_set():
            sys.stderr.write("quadnav: stopped; writing the outputs\n")
    finally:
        signal.signal(signal.SIGINT, previous)
        viewer.close()


def _run_with_progress(sim: Simulation, max_time_s: float) -> None:
    """Run the simulation in slices, with a progress bar of simulated time on stderr."""
    from tqdm import tqdm

    bar = tqdm(total=round(max_time_s), unit="sim s", file=sys.stderr, leave=False,
               disable=not sys.stderr.isatty(), dynamic_ncols=True)  # fmt: skip
    try:
        while sim.time_s < max_time_s - 1e-9 and not sim.mission.finished:
            before = sim.time_s
            sim.run(min(sim.time_s + 1.0, max_time_s))
            bar.update(round(sim.time_s - before))
            bar.set_postfix_str(str(sim.mission.mode))
    finally:
        bar.close()


def run_fly(args: argparse.Namespace) -> int:
    """``quadnav fly``: take off, fly the waypoints in straight lines, hover 2 s, land. Within
    4 m ahead, a line that passes within 0.35 m of a wall on the map being flown by, or a
    waypoint that near one, is planned around it on that map (``--config``: ``mission:
    {waypoint_lookahead_m: 0}`` flies them as given)."""
    map_file, cfg, start = prepare(args, args.localization)
    waypoints = parse_waypoints(args.waypoints)
    check_waypoints(waypoints, map_file, cfg)
    cfg.mission = _with_cruise(cfg, waypoints[0, 2])
    return execute(args, map_file, cfg, start, WaypointTask.flown(waypoints, cfg.mission))


def _with_cruise(cfg: ScenarioConfig, z: float):  # noqa: ANN202
    import dataclasses

    return dataclasses.replace(cfg.mission, cruise_z_m=float(z))


def run_goto(args: argparse.Namespace) -> int:
    """``quadnav goto``: take off, plan to the goal with OMPL, fly there, hover 2 s, land.

    An unreachable goal (in a wall, in unknown space, nearer a wall than the body's radius,
    or not connected) exits 3; a goal height outside floor..ceiling is bad input (2).
    """
    map_file, cfg, start = prepare(args, args.localization)
    g = parse_floats(args.goal, "--goal", 2, 3)
    goal = np.array([g[0], g[1], g[2] if len(g) > 2 else cfg.mission.cruise_z_m])
    check_waypoints(goal[None, :], map_file, cfg, flag="--goal", unreachable=unreachable_goal)
    cfg.mission = _with_cruise(cfg, goal[2])
    task = GotoTask(goal)
    if cfg.localization == "map":  # the goal must be reachable on the known map: say so now
        task.check_reachable(map_file.grid, np.array(start[:2]))
    return execute(args, map_file, cfg, start, task)


def run_explore(args: argparse.Namespace) -> int:
    """``quadnav explore``: map from scratch, fly to frontiers until none is reachable (or
    ``--duration`` runs out), return to the start and land. Writes coverage over time."""
    map_file, cfg, start = prepare(args, "slam")
    if args.duration is not None and not 0 < args.duration < math.inf:
        raise BadInputError("--duration", f"must be a finite time > 0 s, got {args.duration}")
    configure_explore(cfg, args.duration)
    if args.duration is None and "max_time_s" not in _config_keys(args.config):
        cfg.max_time_s = 1800.0
    task = explore_task(args.strategy)
    return execute(args, map_file, cfg, start, task,
                   extra_metrics=lambda sim: {"explore_decisions": task.decisions,
                                              "strategy": args.strategy})  # fmt: skip


def _config_keys(path: str | None) -> set[str]:
    """Top-level keys of a --config file (already validated by load_config)."""
    if path is None:
        return set()
    from pathlib import Path

    return set(safe_load_unique(Path(path).read_text()) or {})


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fly`` subcommand."""
    p = sub.add_parser("fly", help="fly waypoints on a map", description=run_fly.__doc__)
    add_common_arguments(p)
    p.add_argument("--waypoints", required=True, help='"x,y,z x,y,z ..." in the map frame [m]')
    p.add_argument("--localization", choices=["map", "slam"], default=None,
                   help="map: known floorplan (default); slam: map from scratch")  # fmt: skip
    p.set_defaults(func=run_fly)

    p = sub.add_parser("goto", help="plan and fly to a goal", description=run_goto.__doc__)
    add_common_arguments(p)
    p.add_argument("--goal", required=True, help="X,Y[,Z] goal in the map frame [m]")
    p.add_argument("--localization", choices=["map", "slam"], default=None,
                   help="map: known floorplan (default); slam: map from scratch")  # fmt: skip
    p.set_defaults(func=run_goto)

    p = sub.add_parser(
        "explore", help="explore a map from scratch", description=run_explore.__doc__
    )
    add_common_arguments(p)
    p.add_argument("--duration", type=float, default=None, help="exploration time limit [s]")
    p.add_argument(
        "--strategy",
        choices=STRATEGIES,
        default="utility",
        help="frontier choice: utility (gain vs cost, default) or nearest (baseline)",
    )
    p.set_defaults(func=run_explore)
