"""Batch evaluation: many maps x many seeds, in parallel worker processes (``quadnav eval``).

One run per (map, seed[, fault variant])::

    start     the free cell with the largest clearance, ties broken toward the map's centre
    task      fly: a tour through a few far-apart reachable points, joined by straight
              segments that stay in the inflated free space (deterministic per seed);
              goto: the tour's first (farthest) point; explore: frontier exploration
    run       build the simulation, install the faults, run (a wall-time limit per run)
    write     the run's own outputs to DIR/runs/<map>-seed<k>[-faults]/ (staged, whole or absent)
    collect   one row of results.csv, appended and flushed as soon as the run ends

A run that raises or times out is a row with ``failure`` set; the batch goes on. Rows already
in results.csv are skipped, so the same command resumes an interrupted batch. At the end
summary.json (per map and overall) and summary.png are written. With faults, every pair is run
twice, without and with the faults, so the summary gives ATE with and without faults.

The Python API is :func:`evaluate`; see docs/evaluation.md.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import signal
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from maps.errors import BadInputError
from maps.floorplans import resolve_map
from maps.grid import FREE
from maps.io import MapFile, read_map
from nav.planning import ConfigurationSpace, grid_shortest_path
from sim.faults import FaultSpec, parse_faults
from sim.output import check_output_dir, staged_output_dir, staged_output_file
from sim.run_outputs import json_safe
from sim.runner import use_one_core
from sim.scenario import (
    ScenarioConfig,
    check_cruise,
    config_sets,
    flight_heights,
    load_config,
)

MISSIONS = ("fly", "goto", "explore")
CSV_FIELDS = (
    "map",
    "seed",
    "faults",
    "ate_rmse_m",
    "max_error_m",
    "yaw_rmse_deg",
    "nees_mean",
    "fault_ate_rmse_m",
    "map_precision",
    "map_recall",
    "coverage",
    "slam_ate_rmse_m",
    "collisions",
    "completed",
    "safe",
    "sim_time_s",
    "wall_time_s",
    "failure",
)
TOUR_RADIUS_M = 0.25  # [m] vehicle radius of the tour's configuration space (PlanningConfig)
TOUR_MARGIN_M = 0.15  # [m] safety margin of the tour's configuration space
TOUR_CANDIDATES = 64  # [-] random reachable cells the tour's points are chosen from


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch (picklable: sent to a worker process)."""

    map_path: str  # the map YAML
    map_name: str  # its name in results (file stem)
    seed: int  # [-] the run's seed
    mission: str  # fly | goto | explore
    faults: tuple[FaultSpec, ...]  # () for the clean variant
    out_dir: str | None  # DIR/runs/<name>, or None: write no files
    timeout_s: float | None  # [s] wall-time limit of the run
    config_path: str | None  # --config YAML
    lidar: str | None  # scanner profile (None: the config's)
    tour_goals: int  # [-] far-apart points of a fly tour
    duration_s: float  # [s] exploration time (explore)
    cruise_z_m: float  # [m] cruise altitude in W (:func:`cruise_height`, decided per map)

    @property
    def key(self) -> tuple[str, int, str]:
        """(map, seed, faults) as results.csv spells them."""
        return (self.map_name, self.seed, faults_text(self.faults))

    @property
    def run_name(self) -> str:
        """Directory name of the run under DIR/runs."""
        name = f"{self.map_name}-seed{self.seed}"
        return f"{name}-faults" if self.faults else name


@dataclass
class RunResult:
    """One row of results.csv (nan where a run did not produce the figure)."""

    map: str
    seed: int
    faults: str  # the fault specs, space-separated ("" for a clean run)
    ate_rmse_m: float = math.nan  # [m] airborne position ATE RMSE
    max_error_m: float = math.nan  # [m]
    yaw_rmse_deg: float = math.nan  # [deg]
    nees_mean: float = math.nan  # [-] mean 6-dof pose NEES
    fault_ate_rmse_m: float = math.nan  # [m] position RMSE inside the fault windows
    map_precision: float = math.nan  # [-] (mapping runs)
    map_recall: float = math.nan  # [-] (mapping runs)
    coverage: float = math.nan  # [-] (mapping runs)
    slam_ate_rmse_m: float = math.nan  # [m] the SLAM's final trajectory (mapping runs)
    collisions: int = 0  # [-]
    completed: bool = False  # the mission reported success
    safe: bool = False  # landed with no collision and no hard touchdown
    sim_time_s: float = math.nan  # [s]
    wall_time_s: float = math.nan  # [s]
    failure: str = ""  # why the run or the mission failed ("" when completed)

    @property
    def crashed(self) -> bool:
        """True when the run itself failed (exception, timeout), not only the mission."""
        return math.isnan(self.sim_time_s)

    def row(self) -> dict[str, str]:
        """The CSV row (empty cells for nan)."""
        out = {}
        for f in CSV_FIELDS:
            v = getattr(self, f)
            if isinstance(v, float):
                out[f] = "" if math.isnan(v) else f"{v:.6g}"
            elif isinstance(v, bool):
                out[f] = "true" if v else "false"
            else:
                out[f] = str(v)
        return out

    @classmethod
    def from_row(cls, row: dict[str, str], source: str) -> RunResult:
        """Parse a results.csv row; BadInputError naming ``source`` on a malformed one."""
        kw: dict[str, Any] = {}
        try:
            for f in dataclasses.fields(cls):
                text = row[f.name]
                if f.type == "float":
                    kw[f.name] = float(text) if text != "" else math.nan
                elif f.type == "int":
                    kw[f.name] = int(text)
                elif f.type == "bool":
                    if text not in ("true", "false"):
                        raise ValueError(text)
                    kw[f.name] = text == "true"
                else:
                    kw[f.name] = text
        except (KeyError, ValueError, TypeError) as exc:
            raise BadInputError(source, f"malformed row {row!r} ({exc})") from None
        return cls(**kw)


def faults_text(faults: Sequence[FaultSpec]) -> str:
    """Fault specs as one string (the ``faults`` column)."""
    return " ".join(str(f) for f in faults)


# --------------------------------------------------------------------------------- geometry
def default_start(map_file: MapFile) -> tuple[float, float, float]:
    """The free cell with the largest clearance (distance to the nearest cell that is not
    free), ties broken toward the map's centre; (x [m], y [m], yaw 0 [rad])."""
    grid = map_file.grid
    free = grid.states() == FREE
    if not free.any():
        raise BadInputError(str(map_file.yaml_path), "the map has no free cell to start from")
    clearance = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    best = np.argwhere(clearance >= clearance.max() - 1e-6)  # (k, 2) rows (iy, ix)
    h, w = free.shape
    d2 = (best[:, 0] + 0.5 - 0.5 * h) ** 2 + (best[:, 1] + 0.5 - 0.5 * w) ** 2
    iy, ix = best[int(np.argmin(d2))]
    x, y = grid.cell_to_world(np.array([[ix, iy]]))[0]
    return float(x), float(y), 0.0


def tour_waypoints(
    map_file: MapFile,
    start_xy: tuple[float, float],
    seed: int,
    n_goals: int = 3,
    z_m: float = 1.0,
) -> np.ndarray:
    """A fly tour: (n, 3) waypoints [m] through ``n_goals`` far-apart reachable points.

    Points are chosen among ``TOUR_CANDIDATES`` random cells of the start's component of the
    configuration space (radius ``TOUR_RADIUS_M`` + margin ``TOUR_MARGIN_M``): the first at
    random among the farther half from the start, each next one farthest (Euclidean) from the
    points so far. Consecutive points are joined by the any-angle grid shortest path, so every
    straight segment stays in the inflated free space. The start itself is not included
    (take-off climbs over it). Deterministic for a given map, start and seed.
    """
    cs = ConfigurationSpace(map_file.grid, TOUR_RADIUS_M, TOUR_MARGIN_M)
    g0 = cs.to_grid(np.asarray(start_xy, dtype=float))
    cell = (int(g0[0]), int(g0[1]))
    if not (0 <= cell[0] < cs.width and 0 <= cell[1] < cs.height) or cs.blocked[cell[1], cell[0]]:
        raise BadInputError("--start", f"{start_xy} is not in the map's free space")
    label = cs.labels[cell[1], cell[0]]
    cells = np.argwhere(cs.labels == label)  # (k, 2) rows (iy, ix)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(cells), size=min(TOUR_CANDIDATES, len(cells)), replace=False)
    cand = cs.to_world(cells[pick][:, ::-1] + 0.5)  # (m, 2) [m]
    d_start = np.linalg.norm(cand - np.asarray(start_xy), axis=1)
    far = np.nonzero(d_start >= np.median(d_start))[0]
    points = [cand[int(rng.choice(far))]]
    for _ in range(n_goals - 1):
        ref = np.vstack([np.asarray(start_xy)[None, :], *points])
        d = np.min(np.linalg.norm(cand[:, None, :] - ref[None, :, :], axis=2), axis=1)
        points.append(cand[int(np.argmax(d))])
    legs = [np.asarray(start_xy, dtype=float)]
    for a, b in zip([legs[0], *points[:-1]], points, strict=True):
        path = grid_shortest_path(cs, a, b).path_xy
        legs.extend(path[1:])
    xy = np.asarray(legs[1:])
    keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6]
    xy = xy[keep]
    return np.column_stack([xy, np.full(len(xy), float(z_m))])


def cruise_height(map_file: MapFile, config: str | None, cfg: ScenarioConfig) -> float:
    """Cruise z [m] in W of a batch run: the scenario YAML's ``mission.cruise_z_m`` when
    ``config`` gives it, else 1 m over the map's floor or as high as
    :func:`sim.scenario.flight_heights` allows below that (BadInputError naming the config or
    the map when the height is outside them)."""
    if config_sets(config, "mission", "cruise_z_m"):
        z, src = cfg.mission.cruise_z_m, str(config)
    else:
        z = min(map_file.environment.floor_z_m + 1.0, flight_heights(map_file, cfg)[1])
        src = str(map_file.yaml_path)
    check_cruise(z, map_file, cfg, src)
    return float(z)


# --------------------------------------------------------------------------------- one run
class RunTimeout(Exception):
    """A run exceeded its wall-time limit."""


class WallClockLimit:
    """A simulation hook that raises :class:`RunTimeout` once ``limit_s`` [s] of wall time
    have passed (checked at the mission rate, in Python, so no C++ callback can swallow it)."""

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.deadline = time.perf_counter() + limit_s

    def __call__(self, sim: Any, t: float) -> None:  # noqa: ARG002 (hook signature)
        if time.perf_counter() > self.deadline:
            raise RunTimeout()


def _build_task(spec: RunSpec, map_file: MapFile, cfg: ScenarioConfig, start: tuple) -> Any:
    """The mission's task, with cfg adjusted for it (cruise height, exploration limits)."""
    from nav.mission import WaypointTask

    z = spec.cruise_z_m
    cfg.mission = dataclasses.replace(cfg.mission, cruise_z_m=z)
    if spec.mission == "fly":
        tour = tour_waypoints(map_file, start[:2], spec.seed, spec.tour_goals, z)
        return WaypointTask.flown(tour, cfg.mission)
    if spec.mission == "goto":
        from nav.mission import GotoTask

        goal = tour_waypoints(map_file, start[:2], spec.seed, 1, z)[-1]
        return GotoTask(goal)
    from sim.mission_run import configure_explore, explore_task

    configure_explore(cfg, spec.duration_s)
    return explore_task()


def run_one(spec: RunSpec) -> RunResult:
    """Run one map/seed (in a worker process); never raises for a failed run."""
    result = RunResult(spec.map_name, spec.seed, faults_text(spec.faults))
    wall0 = time.perf_counter()
    try:
        _run_into(spec, result)
    except RunTimeout:
        result.failure = f"timed out after {spec.timeout_s:g} s wall time"
    except Exception as exc:  # noqa: BLE001 - recorded as a failed run; the batch goes on
        result.failure = f"crashed: {type(exc).__name__}: {exc}".replace("\n", " ")
    if math.isnan(result.wall_time_s):
        result.wall_time_s = round(time.perf_counter() - wall0, 3)
    return result


def _run_into(spec: RunSpec, result: RunResult) -> None:
    from sim.mission_run import MissionRun
    from sim.run_outputs import write_run_outputs
    from sim.telemetry import ReplayWriter

    wall0 = time.perf_counter()
    map_file = read_map(spec.map_path)
    cfg = load_config(spec.config_path, {"seed": spec.seed, "lidar": spec.lidar})
    start = default_start(map_file)
    task = _build_task(spec, map_file, cfg, start)
    replay = ReplayWriter() if spec.out_dir is not None else None
    run = MissionRun(map_file, cfg, start, task, spec.faults,
                     subscribers=[replay] if replay is not None else None)  # fmt: skip
    sim = run.sim
    if spec.timeout_s is not None:
        sim.hooks.append(WallClockLimit(spec.timeout_s - (time.perf_counter() - wall0)))
    rec = sim.run(cfg.max_time_s)
    metrics = run.metrics()
    metrics["mission"] = spec.mission
    if spec.out_dir is not None:
        with staged_output_dir(spec.out_dir) as stage:
            write_run_outputs(stage, sim, rec, metrics, replay)
    for name in ("ate_rmse_m", "max_error_m", "yaw_rmse_deg", "nees_mean", "fault_ate_rmse_m",
                 "map_precision", "map_recall", "coverage", "slam_ate_rmse_m"):  # fmt: skip
        v = metrics.get(name)
        setattr(result, name, float(v) if v is not None else math.nan)
    result.collisions = int(metrics["collisions"])
    result.completed = bool(metrics["completed"])
    result.safe = (result.collisions == 0 and metrics["final_mode"] == "landed"
                   and metrics["hard_touchdowns"] == 0)  # fmt: skip
    result.sim_time_s = float(metrics["sim_time_s"])
    result.failure = metrics["failure"] or ""
    result.wall_time_s = round(time.perf_counter() - wall0, 3)


# --------------------------------------------------------------------------------- the batch
def _worker_init() -> None:
    """Workers leave Ctrl-C to the parent (which stops them), so none prints a traceback;
    each runs on one core (:func:`sim.runner.use_one_core`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    use_one_core()


def plan_runs(
    maps: Sequence[str | os.PathLike],
    seeds: int | Iterable[int],
    mission: str = "fly",
    faults: Sequence[FaultSpec | str] = (),
    out: str | os.PathLike | None = None,
    timeout_s: float | None = None,
    config: str | os.PathLike | None = None,
    lidar: str | None = None,
    tour_goals: int = 3,
    duration_s: float = 120.0,
) -> list[RunSpec]:
    """Validate a batch's inputs (BadInputError naming the flag or file) and list its runs."""
    if mission not in MISSIONS:
        raise BadInputError("--mission", f"unknown mission {mission!r}; one of {MISSIONS}")
    seed_list = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if isinstance(seeds, int) and seeds < 1:
        raise BadInputError("--seeds", f"must be at least 1, got {seeds}")
    if not seed_list:
        raise BadInputError("--seeds", "no seeds given")
    if timeout_s is not None and not timeout_s > 0:
        raise BadInputError("--timeout", f"must be > 0 s, got {timeout_s}")
    if tour_goals < 1:
        raise BadInputError("--tour-goals", f"must be at least 1, got {tour_goals}")
    if not duration_s > 0:
        raise BadInputError("--duration", f"must be > 0 s, got {duration_s}")
    specs = tuple(f if isinstance(f, FaultSpec) else parse_faults([f])[0] for f in faults)
    if not maps:
        raise BadInputError("--maps", "no maps given")
    config = None if config is None else str(config)
    cfg = load_config(config, {"lidar": lidar})  # validate first
    names: dict[str, str] = {}
    cruise: dict[str, float] = {}  # [m] per map name
    for m in maps:
        map_file = read_map(resolve_map(str(m)))  # BadInputError names the file
        default_start(map_file)
        name = Path(map_file.yaml_path).stem
        cruise[name] = cruise_height(map_file, config, cfg)
        if name in names and names[name] != str(map_file.yaml_path):
            raise BadInputError(
                "--maps", f"two maps named {name!r}: {names[name]} and {map_file.yaml_path}"
            )
        names[name] = str(map_file.yaml_path)
    runs_dir = Path(out) / "runs" if out is not None else None
    variants = [(), specs] if specs else [()]
    runs = []
    for name, yaml_path in names.items():
        for seed in seed_list:
            for v in variants:
                spec = RunSpec(yaml_path, name, seed, mission, v, None, timeout_s, config,
                               lidar, tour_goals, duration_s, cruise[name])  # fmt: skip
                if runs_dir is not None:
                    spec = dataclasses.replace(spec, out_dir=str(runs_dir / spec.run_name))
                runs.append(spec)
    return runs


def evaluate(
    maps: Sequence[str | os.PathLike],
    seeds: int | Iterable[int],
    mission: str = "fly",
    faults: Sequence[FaultSpec | str] = (),
    workers: int | None = None,
    out: str | os.PathLike | None = None,
    timeout_s: float | None = None,
    config: str | os.PathLike | None = None,
    lidar: str | None = None,
    tour_goals: int = 3,
    duration_s: float = 120.0,
    progress: bool = False,
) -> list[RunResult]:
    """Run every map x seed (x {clean, faulted} when ``faults``) and return the results.

    Parameters
    ----------
    maps
        Map YAML paths or shipped map names (``"office"``).
    seeds
        N (seeds 0..N-1) or the seeds themselves.
    mission
        ``fly`` (a tour), ``goto`` (a far goal) or ``explore``.
    faults
        :class:`sim.faults.FaultSpec` or ``"NAME@T0-T1"`` strings.
    workers
        Worker processes (default: all cores).
    out
        Batch directory: results.csv (appended as runs end; existing rows are skipped, so a
        rerun resumes), summary.json, summary.png and runs/<map>-seed<k>/. None: no files.
    timeout_s
        Wall-time limit per run [s] (None: none).
    config, lidar
        As for ``quadnav fly`` (``--config``, ``--lidar``).
    tour_goals
        Far-apart points of a fly tour.
    duration_s
        Exploration time [s] (explore).
    progress
        Show a tqdm progress bar on stderr.

    Returns
    -------
    One :class:`RunResult` per run of the batch (resumed rows included), in batch order.
    """
    runs = plan_runs(maps, seeds, mission, faults, out, timeout_s, config, lidar, tour_goals,
                     duration_s)  # fmt: skip
    done: dict[tuple[str, int, str], RunResult] = {}
    csv_path = None
    if out is not None:
        out_dir = check_output_dir(out)
        csv_path = out_dir / "results.csv"
        _check_batch(out_dir, runs)
        done = read_results(csv_path) if csv_path.exists() else {}
    todo = [r for r in runs if r.key not in done]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    if workers is not None and workers < 1:
        raise BadInputError("--workers", f"must be at least 1, got {workers}")
    from tqdm import tqdm

    bar = tqdm(total=len(runs), initial=len(runs) - len(todo), unit="run", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)  # fmt: skip
    writer = _ResultsWriter(csv_path) if csv_path is not None else None
    try:
        for res in _run_all(todo, n_workers):
            done[(res.map, res.seed, res.faults)] = res
            if writer is not None:
                writer.write(res)
            bar.update(1)
            bar.set_postfix_str(f"{res.map} seed {res.seed}: ATE {res.ate_rmse_m * 100:.1f} cm")
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    results = [done[r.key] for r in runs]
    if out is not None:
        out_dir = Path(out)
        summary = summarize(results)
        with staged_output_file(out_dir / "summary.json") as tmp:
            tmp.write_text(json.dumps(json_safe(summary), indent=2) + "\n")
        with staged_output_file(out_dir / "summary.png") as tmp:
            write_summary_figure(tmp, results)
    return results


def _run_all(todo: list[RunSpec], n_workers: int) -> Iterable[RunResult]:
    """Results as runs finish, up to ``n_workers`` at a time, each run in a process of its
    own forked from this one: OMPL's random generator is process-wide and takes its seed only
    once, so a fresh process per run gives what ``quadnav explore|goto --seed`` gives alone
    (reusing a worker would continue the previous run's stream), and a process that dies
    takes down its own run only, recorded as failed."""
    queue = list(todo)
    active: dict[Future, tuple[ProcessPoolExecutor, RunSpec]] = {}
    try:
        while queue or active:
            while queue and len(active) < n_workers:
                spec = queue.pop(0)
                pool = ProcessPoolExecutor(1, initializer=_worker_init)
                active[pool.submit(run_one, spec)] = (pool, spec)
            finished, _ = wait(set(active), return_when=FIRST_COMPLETED)
            for f in finished:
                pool, spec = active.pop(f)
                pool.shutdown(wait=True)
                try:
                    yield f.result()
                except BrokenProcessPool:
                    died = "worker process died (killed or out of memory)"
                    yield RunResult(spec.map_name, spec.seed, faults_text(spec.faults),
                                    failure=died)  # fmt: skip
    except BaseException:
        for pool, _ in active.values():
            _stop(pool)
        raise


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what has not started, terminate the running workers."""
    pool.shutdown(wait=False, cancel_futures=True)
    for p in list(getattr(pool, "_processes", {}).values()):  # no public API for this
        p.terminate()


class _ResultsWriter:
    """Appends rows to results.csv, flushed at once, so they survive an interrupt."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        new = not path.exists() or path.stat().st_size == 0
        self._f = path.open("a", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=CSV_FIELDS)
        if new:
            self._w.writeheader()
            self._f.flush()

    def write(self, res: RunResult) -> None:
        self._w.writerow(res.row())
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


def read_results(path: str | os.PathLike) -> dict[tuple[str, int, str], RunResult]:
    """The rows of a results.csv by (map, seed, faults); BadInputError for a malformed file."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None:
                return {}
            if tuple(reader.fieldnames) != CSV_FIELDS:
                raise BadInputError(str(path), "not a quadnav eval results.csv (other columns)")
            rows = [RunResult.from_row(r, str(path)) for r in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise BadInputError(str(path), f"cannot read the results ({exc})") from None
    return {(r.map, r.seed, r.faults): r for r in rows}


def _check_batch(out_dir: Path, runs: list[RunSpec]) -> None:
    """Record the batch's settings in DIR/batch.json; refuse to resume a different batch."""
    r = runs[0]
    settings = {
        "mission": r.mission,
        "faults": faults_text(next((s.faults for s in runs if s.faults), ())),
        "config": r.config_path,
        "lidar": r.lidar,
        "tour_goals": r.tour_goals,
        "duration_s": r.duration_s,
    }
    path = out_dir / "batch.json"
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            raise BadInputError(str(path), "not a quadnav eval batch file") from None
        if old != settings:
            diff = ", ".join(k for k in settings if old.get(k) != settings[k])
            raise BadInputError("--out", f"{out_dir} holds a batch with other settings ({diff}); "
                                "use another directory")  # fmt: skip
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    with staged_output_file(path) as tmp:
        tmp.write_text(json.dumps(settings, indent=2) + "\n")


# --------------------------------------------------------------------------------- summary
def _stats(rows: Sequence[RunResult]) -> dict[str, Any]:
    ate = np.array([r.ate_rmse_m for r in rows if not math.isnan(r.ate_rmse_m)])
    slam = np.array([r.slam_ate_rmse_m for r in rows if not math.isnan(r.slam_ate_rmse_m)])
    return {
        "runs": len(rows),
        "failed_runs": sum(r.crashed for r in rows),
        "completion_rate": round(sum(r.completed for r in rows) / len(rows), 4) if rows else None,
        "safe_rate": round(sum(r.safe for r in rows) / len(rows), 4) if rows else None,
        "collisions": int(sum(r.collisions for r in rows)),
        "runs_with_collisions": int(sum(r.collisions > 0 for r in rows)),
        "ate_rmse_m_median": float(np.median(ate)) if ate.size else math.nan,
        "ate_rmse_m_mean": float(np.mean(ate)) if ate.size else math.nan,
        "ate_rmse_m_max": float(np.max(ate)) if ate.size else math.nan,
        "slam_ate_rmse_m_median": float(np.median(slam)) if slam.size else math.nan,
        "failures": [
            f"{r.map} seed {r.seed}{' (faults)' if r.faults else ''}: {r.failure}"
            for r in rows
            if r.failure
        ],  # fmt: skip
    }


def summarize(results: Sequence[RunResult]) -> dict[str, Any]:
    """summary.json: per map and overall statistics; with faults, also split clean/faulted."""
    maps = sorted({r.map for r in results})
    with_faults = any(r.faults for r in results)

    def block(rows: Sequence[RunResult]) -> dict[str, Any]:
        b = _stats(rows)
        if with_faults:
            b["clean"] = _stats([r for r in rows if not r.faults])
            b["faulted"] = _stats([r for r in rows if r.faults])
        return b

    return {
        "overall": block(results),
        "per_map": {m: block([r for r in results if r.map == m]) for m in maps},
        "faults": next((r.faults for r in results if r.faults), ""),
    }


def write_summary_figure(path: Path, results: Sequence[RunResult]) -> None:
    """summary.png: ATE per run by map (clean / faulted), and collisions and completion."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    maps = sorted({r.map for r in results})
    fig = Figure(figsize=(max(6.0, 1.6 * len(maps) + 3.0), 7.0))
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(2, 1, gridspec_kw={"height_ratios": [2, 1]})
    variants = [("clean", False, "tab:blue"), ("faulted", True, "tab:red")]
    used = [v for v in variants if any(bool(r.faults) == v[1] for r in results)]
    width = 0.8 / max(len(used), 1)
    for k, (label, faulted, color) in enumerate(used):
        for i, m in enumerate(maps):
            rows = [r for r in results if r.map == m and bool(r.faults) == faulted]
            ate = np.array([r.ate_rmse_m for r in rows if not math.isnan(r.ate_rmse_m)]) * 100
            x = i + (k - (len(used) - 1) / 2) * width
            if ate.size:
                ax.scatter(np.full(ate.size, x), ate, color=color, s=18, alpha=0.7,
                           label=label if i == 0 else None)  # fmt: skip
                ax.hlines(np.median(ate), x - 0.4 * width, x + 0.4 * width, color=color, lw=2)
            ax2.bar(x, sum(r.collisions for r in rows), width * 0.8, color=color)
            comp = np.mean([r.completed for r in rows]) if rows else 0.0
            ax2.text(x, 0.02, f"{100 * comp:.0f}%", ha="center", va="bottom", fontsize=8,
                     transform=ax2.get_xaxis_transform())  # fmt: skip
    ax.set_xticks(range(len(maps)), maps)
    ax.set_ylabel("ATE RMSE [cm]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3, axis="y")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    n = len(results)
    ates = [r.ate_rmse_m for r in results if not math.isnan(r.ate_rmse_m)]
    med = float(np.median(ates)) if ates else math.nan
    ax.set_title(f"{n} runs: median ATE {100 * med:.2f} cm, "
                 f"{sum(r.collisions for r in results)} collisions")  # fmt: skip
    ax2.set_xticks(range(len(maps)), maps)
    ax2.set_ylabel("collisions")
    ax2.set_ylim(0, max(1, max((r.collisions for r in results), default=0)) * 1.2 + 0.5)
    ax2.set_title("collisions per map (bars) and completion rate (labels)", fontsize=9)
    ax2.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
