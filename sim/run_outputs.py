"""The files every flight run writes: trajectories, map, metrics, report figure, replay.

``write_run_outputs`` fills a (staging) directory with the contract's files::

    truth.tum, estimate.tum   TUM trajectories at the telemetry rate
    map.yaml, map.pgm         the flight software's map (ROS map_server, trinary)
    metrics.json              figures of the run (see :func:`run_metrics`)
    report.png                map with true and estimated paths, errors over time
    replay.npz                frames and map snapshots for ``quadnav view``
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import platform
from pathlib import Path
from typing import Any

import numpy as np

from maps.io import write_map
from sim.runner import RunRecord, Simulation
from sim.telemetry import ReplayWriter
from sim.trajectory import trajectory_error, write_tum

# the distributions a flight's numbers depend on, to the last bit: a closed loop with a laser
# amplifies a release's rounding differences, and the same code and seed flew a 385 s office
# explore on one install and 301.5 s on an earlier one (docs/planning.md, "Session 31")
SOFTWARE = ("quadnav", "numpy", "scipy", "numba", "ompl", "opencv-python-headless", "filterpy")


def software_versions() -> dict[str, str | None]:
    """The versions of Python and of :data:`SOFTWARE` installed (None: not installed), as
    the installed distributions say (an editable install of quadnav keeps the version it was
    installed with until it is installed again)."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in SOFTWARE:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def run_metrics(sim: Simulation, rec: RunRecord) -> dict[str, Any]:
    """The metrics of a finished run (truth against estimate, health, energy)."""
    truth, est = rec.trajectory("truth"), rec.trajectory("estimate")
    airborne = np.asarray(rec.t) >= sim.mission.config.align_s
    metrics: dict[str, Any] = {
        "sim_time_s": round(rec.sim_time_s, 3),
        "wall_time_s": round(rec.wall_time_s, 3),
        "realtime_factor": round(rec.sim_time_s / max(rec.wall_time_s, 1e-9), 2),
        "completed": bool(rec.completed),
        "failure": rec.failure,
        "collisions": int(rec.collisions),
        "collision_events": [[round(v, 3) for v in e] for e in rec.collision_events],
        "hard_touchdowns": int(sim.vehicle.hard_touchdowns),
        "distance_flown_m": round(rec.distance_flown_m, 3),
        "final_mode": str(sim.mission.mode),
        # [s] flight time with the setpoint moved by the proximity guard (nav.guard)
        "guard_s": round(sim.mission.guard.engaged_ticks / sim.rates.mission_hz, 2),
        "guard_events": [[round(v, 3) for v in e] for e in sim.mission.guard.events],
        # [s] flight time with the reference waiting for the vehicle (nav.reference
        # PacedReference), and the paths given up after it waited pace_stall_s
        "paced_s": round(sim.mission.paced_ticks / sim.rates.mission_hz, 2),
        "pace_stalls": int(sim.mission.stalls),
        # paths given up after a jump of the estimate (MissionConfig.replan_jump_m)
        "pose_jumps": int(sim.mission.jumps),
    }
    if airborne.sum() >= 2:
        idx = np.nonzero(airborne)[0]
        sub = lambda tr: type(tr)(tr.t[idx], tr.position[idx], tr.quaternion[idx])  # noqa: E731
        err = trajectory_error(sub(truth), sub(est), max_dt=1e-6)
        metrics.update(
            ate_rmse_m=round(err.ate_rmse_m, 4),
            max_error_m=round(err.max_error_m, 4),
            z_rmse_m=round(err.z_rmse_m, 4),
            yaw_rmse_deg=round(err.yaw_rmse_deg, 3),
        )
    else:
        metrics.update(ate_rmse_m=math.nan, max_error_m=math.nan, z_rmse_m=math.nan,
                       yaw_rmse_deg=math.nan)  # fmt: skip
    nees = np.asarray(rec.nees)
    metrics["nees_mean"] = round(float(nees.mean()), 3) if nees.size else math.nan
    metrics["nees_dof"] = 6
    bat = sim.vehicle.battery_state()
    metrics["energy_used_wh"] = round(bat.energy_used_j / 3600.0, 3)
    metrics["battery_soc"] = round(bat.soc, 4)
    metrics["endurance_left_s"] = round(bat.endurance_left_s, 1)
    nav = sim.navigator
    if nav.aligned:
        h = nav.ekf.health
        metrics["ekf_healthy"] = bool(h.healthy)
        metrics["ekf"] = {
            name: {
                "accepted": getattr(h, name).accepted,
                "rejected": getattr(h, name).rejected,
                "skipped": getattr(h, name).skipped,
                "too_old": getattr(h, name).too_old,
                "healthy": getattr(h, name).healthy,
            }
            for name in ("compass", "altimeter", "pose")
        }
    metrics["scans_matched"] = nav.scans_matched
    metrics["scans_unmatched"] = nav.scans_unmatched
    final = truth.position[-1]
    metrics["final_position_m"] = [round(float(v), 3) for v in final]
    metrics["software"] = software_versions()
    return metrics


def json_safe(obj: Any) -> Any:
    """NaN/inf -> None, recursively, so metrics.json is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def write_run_outputs(
    out: Path,
    sim: Simulation,
    rec: RunRecord,
    metrics: dict[str, Any],
    replay: ReplayWriter | None,
) -> None:
    """Write the contract's files for a finished run into ``out`` (a staging directory)."""
    write_tum(out / "truth.tum", rec.trajectory("truth"))
    write_tum(out / "estimate.tum", rec.trajectory("estimate"))
    grid = sim.navigator.map()
    write_map(out / "map.yaml", grid, environment=sim.world.environment)
    (out / "metrics.json").write_text(json.dumps(json_safe(metrics), indent=2) + "\n")
    write_report(out / "report.png", sim, rec, metrics)
    if replay is not None:
        replay.write(out / "replay.npz")


def write_report(path: Path, sim: Simulation, rec: RunRecord, metrics: dict[str, Any]) -> None:
    """Map with the true and estimated paths, position error over time, (explore) coverage."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    truth, est = rec.trajectory("truth"), rec.trajectory("estimate")
    coverage = metrics.get("coverage_over_time")
    rows = 3 if coverage else 2
    fig = Figure(figsize=(8, 4 + 2.5 * rows))
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(rows, 1, height_ratios=[3] + [1] * (rows - 1))
    ax = fig.add_subplot(gs[0])
    grid = sim.navigator.map()
    states = grid.states()
    img = np.full(states.shape, 0.75)
    img[states == 0] = 1.0
    img[states == 100] = 0.0
    h, w = states.shape
    ox, oy, _ = grid.origin
    ext = (ox, ox + w * grid.resolution, oy, oy + h * grid.resolution)
    ax.imshow(img, cmap="gray", origin="lower", extent=ext, vmin=0, vmax=1)
    ax.plot(truth.position[:, 0], truth.position[:, 1], "g-", lw=1.2, label="truth")
    ax.plot(est.position[:, 0], est.position[:, 1], "r--", lw=1.0, label="estimate")
    for _, x, y in rec.collision_events:
        ax.plot(x, y, "kx", ms=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)
    ate = metrics.get("ate_rmse_m")
    ax.set_title(
        f"{sim.mission.__class__.__name__}: ATE {ate if ate is not None else 'n/a'} m, "
        f"collisions {metrics['collisions']}, completed {metrics['completed']}"
    )
    ax2 = fig.add_subplot(gs[1])
    e_xy = np.linalg.norm(truth.position[:, :2] - est.position[:, :2], axis=1)
    e_z = np.abs(truth.position[:, 2] - est.position[:, 2])
    ax2.plot(truth.t, 100 * e_xy, label="horizontal")
    ax2.plot(truth.t, 100 * e_z, label="altitude")
    ax2.set_ylabel("error [cm]")
    ax2.set_xlabel("t [s]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    if coverage:
        ax3 = fig.add_subplot(gs[2])
        c = np.asarray(coverage)
        ax3.plot(c[:, 0], 100 * c[:, 1])
        ax3.set_ylabel("coverage [%]")
        ax3.set_xlabel("t [s]")
        ax3.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
