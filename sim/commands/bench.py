"""``quadnav bench [--json]``: the stack's performance figures, each measured in this run."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable


def _physics() -> float:
    from sim.vehicle import measure_physics_steps_per_s

    return measure_physics_steps_per_s()


def _raycast() -> float:
    from sim.raycast import measure_raycast_rays_per_s

    return measure_raycast_rays_per_s()


def _scan_match() -> float:
    from nav.slam.matcher import measure_scan_match_scans_per_s

    return measure_scan_match_scans_per_s()


def _plan() -> float:
    from nav.planning import measure_plan_ms

    return measure_plan_ms()


def _mission() -> float:
    from sim.commands.flight import measure_mission_realtime_factor

    return measure_mission_realtime_factor()


BENCHMARKS: dict[str, tuple[Callable[[], float], str]] = {
    "physics_steps_per_s": (_physics, "closed-loop dynamics + control at 1 kHz, one core"),
    "raycast_rays_per_s": (_raycast, "URG-04LX scans, random free poses, shipped floorplan"),
    "scan_match_scans_per_s": (_scan_match, "683-beam scans, matcher alone"),
    "plan_ms": (_plan, "OMPL plan across a shipped floorplan"),
    "mission_realtime_factor": (_mission, "whole office explore mission, simulated s per wall s"),
}


def run(args: argparse.Namespace) -> int:
    """Measure each selected benchmark and print the figures."""
    keys = args.only or list(BENCHMARKS)
    results: dict[str, float] = {}
    for key in keys:
        fn, what = BENCHMARKS[key]
        if not args.json:
            sys.stderr.write(f"measuring {key} ({what}) ...\n")
        results[key] = round(float(fn()), 3)
        if not args.json:
            print(f"{key:26s} {results[key]:>14,.3f}")
    if args.json:
        print(json.dumps(results))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` subcommand."""
    p = sub.add_parser("bench", help="measure the performance figures", description=__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--only", nargs="+", choices=list(BENCHMARKS), metavar="KEY", help="measure only these"
    )
    p.set_defaults(func=run)
