"""One mission run, the same for every command: wire it, run it, measure it.

``quadnav fly|goto|explore`` and ``quadnav eval`` both build a :class:`MissionRun`, run its
simulation (with a progress bar, a live viewer, or a wall-clock limit), and take its
:meth:`MissionRun.metrics`, so every run reports the same figures the same way.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from maps.io import MapFile
from nav.explore import FrontierExplorer
from nav.mission import ExploreTask, PlanningConfig, Task
from nav.navigator import SlamLocalizer
from sim.faults import FaultSpec, fault_window_ate, install_faults
from sim.map_quality import MapScorer
from sim.run_outputs import run_metrics
from sim.runner import Simulation, Subscriber
from sim.scenario import ScenarioConfig, build_simulation
from sim.trajectory import ate_at_stamps

RETURN_MARGIN_S = 240.0  # [s] simulated time allowed after an exploration deadline


def explore_task(strategy: str = "utility") -> ExploreTask:
    """A frontier-exploration task whose explorer sizes its configuration space as the
    planner does."""
    p = PlanningConfig()
    explorer = FrontierExplorer(
        robot_radius_m=p.robot_radius_m,
        margin_m=p.margin_m,
        strategy=strategy,
        narrow_margin_m=p.narrow_margin_m,
    )
    return ExploreTask(explorer, p)


def configure_explore(cfg: ScenarioConfig, duration_s: float | None) -> None:
    """Set ``cfg`` up for exploration: SLAM, return home when done, and with ``duration_s``
    [s] a deadline after the alignment plus room to fly home and land."""
    cfg.localization = "slam"
    deadline = math.inf if duration_s is None else cfg.mission.align_s + duration_s
    cfg.mission = dataclasses.replace(cfg.mission, return_home=True, task_deadline_s=deadline)
    if duration_s is not None:
        cfg.max_time_s = deadline + RETURN_MARGIN_S


class CoverageProbe:
    """A simulation hook sampling the map's coverage of the reachable free area at 1 Hz."""

    def __init__(self, scorer: MapScorer, period_s: float = 1.0) -> None:
        self.scorer = scorer
        self.period_s = period_s
        self.samples: list[list[float]] = []  # [t [s], coverage [-]]
        self._next = 0.0

    def __call__(self, sim: Simulation, t: float) -> None:
        if t >= self._next:
            self._next = t + self.period_s
            sim.coverage = self.scorer.coverage(sim.navigator.map())
            self.samples.append([round(t, 2), round(sim.coverage, 4)])


class MissionRun:
    """A wired mission: the simulation, its faults, and the scorer of the map it builds.

    Parameters
    ----------
    map_file, cfg, start, task
        As for :func:`sim.scenario.build_simulation`.
    faults
        Faults to inject (``--fault``).
    subscribers
        Frame/map receivers.
    task_factories
        Tasks the ground station may start by name.
    """

    def __init__(
        self,
        map_file: MapFile,
        cfg: ScenarioConfig,
        start: tuple[float, float, float],
        task: Task,
        faults: Sequence[FaultSpec] = (),
        subscribers: list[Subscriber] | None = None,
        task_factories: dict[str, Callable[[], Task]] | None = None,
    ) -> None:
        self.map_file = map_file
        self.cfg = cfg
        self.start = start
        self.sim = build_simulation(map_file, start, task, cfg, subscribers, task_factories)
        self.faults = list(faults)
        self.monitor = install_faults(self.sim, self.faults)
        radius = PlanningConfig().robot_radius_m  # [m] the body the area is reached by
        self.scorer = MapScorer(map_file.grid, np.array(start[:2]), radius)
        self.coverage = CoverageProbe(self.scorer)
        if cfg.localization == "slam":
            self.sim.hooks.append(self.coverage)

    def metrics(self) -> dict[str, Any]:
        """metrics.json of the run so far: trajectory errors, health, energy, faults, and for
        SLAM runs the map's coverage, precision and recall (with coverage over time) and
        ``slam_ate_rmse_m``: the SLAM's own trajectory (every scan's pose after the latest
        pose-graph optimization; after landing, with every loop closure) against the truth,
        where ``ate_rmse_m`` is the estimate flown on, as it was at each instant."""
        sim, cfg = self.sim, self.cfg
        rec = sim.record
        metrics = run_metrics(sim, rec)
        metrics.update(map=str(self.map_file.yaml_path), seed=cfg.seed,
                       localization=cfg.localization, start=list(self.start))  # fmt: skip
        metrics["faults"] = self.monitor.summary(sim)
        if self.faults:
            truth, est = rec.trajectory("truth"), rec.trajectory("estimate")
            metrics["fault_ate_rmse_m"] = fault_window_ate(
                truth.t, truth.position, est.position, self.faults
            )
        if cfg.localization == "slam":
            q = self.scorer.score(sim.navigator.map())
            metrics["coverage"] = round(q.coverage, 4)
            metrics["map_precision"] = round(q.map_precision, 4)
            metrics["map_recall"] = round(q.map_recall, 4)
            metrics["coverage_over_time"] = self.coverage.samples + [
                [round(rec.sim_time_s, 2), round(q.coverage, 4)]
            ]
            loc = sim.navigator.localizer
            if isinstance(loc, SlamLocalizer):
                stamps, poses = loc.trajectory()
                ate = ate_at_stamps(rec.trajectory("truth"), stamps, poses[:, :2])
                metrics["slam_ate_rmse_m"] = round(ate, 4)
        return metrics
