"""``quadnav scan MAP.yaml --pose X Y YAW ... --out FILE.json``: one simulated laser scan.

The pose is that of the laser itself (level unless ``--roll``/``--pitch`` are given), angles
in radians. The scan is cast in 3D through the map's 2.5D world (walls from the floor to the
ceiling given in the map's ``quadnav:`` section). Writes ``{"angles": [...], "ranges": [...]}``
(radians in the sensor frame, metres, ``null`` for no return) plus the profile's name and
limits and the pose.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from maps.errors import BadInputError
from sim.commands import seed_argument
from sim.output import check_output_file, staged_output_file
from sim.raycast import rotation_zyx
from sim.sensors.lidar import LIDAR_PROFILES, Lidar, LidarMount
from sim.world import World

DEFAULT_HEIGHT_M = 1.0  # [m] laser height above the floor when --z is not given


def _finite(value: float, flag: str) -> float:
    if not math.isfinite(value):
        raise BadInputError(flag, f"must be a finite number, got {value}")
    return float(value)


def run(args: argparse.Namespace) -> int:
    """Cast one scan and write it as JSON."""
    from maps.floorplans import resolve_map
    from maps.io import read_map

    check_output_file(args.out)
    x, y, yaw = (_finite(v, "--pose") for v in args.pose)
    roll = _finite(args.roll, "--roll")
    pitch = _finite(args.pitch, "--pitch")
    mapfile = read_map(resolve_map(args.map))
    env = mapfile.environment
    z = env.floor_z_m + DEFAULT_HEIGHT_M if args.z is None else _finite(args.z, "--z")
    if not env.floor_z_m < z < env.ceiling_z_m:
        raise BadInputError(
            "--z",
            f"{z} m is not between the map's floor ({env.floor_z_m} m) and ceiling "
            f"({env.ceiling_z_m} m)",
        )
    world = World(mapfile.grid, env)
    if not mapfile.grid.in_bounds(mapfile.grid.world_to_cell(np.array([x, y]))):
        raise BadInputError("--pose", f"({x}, {y}) lies off the map {args.map}")
    if world.is_blocked(np.array([x, y])):
        raise BadInputError("--pose", f"({x}, {y}) lies in an occupied cell of {args.map}")
    lidar = Lidar(LIDAR_PROFILES[args.lidar], world, LidarMount(), noiseless=args.noiseless)
    rng = np.random.default_rng(args.seed)
    scan = lidar.scan_from_sensor_pose(
        0.0, np.array([x, y, z]), rotation_zyx(roll, pitch, yaw), rng
    )
    doc = {
        "lidar": args.lidar,
        "pose": {"x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw},
        "range_min": scan.range_min,
        "range_max": scan.range_max,
        "angles": [float(a) for a in scan.angles],
        "ranges": [None if math.isnan(r) else float(r) for r in scan.ranges],
    }
    with staged_output_file(args.out) as tmp:
        tmp.write_text(json.dumps(doc) + "\n")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``scan`` subcommand."""
    p = sub.add_parser(
        "scan",
        help="simulate one laser scan on a map",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("map", metavar="MAP.yaml", help="ROS map_server map, or a shipped map's name")
    p.add_argument(
        "--pose",
        nargs=3,
        type=float,
        required=True,
        metavar=("X", "Y", "YAW"),
        help="laser position in the map frame [m] and heading [rad]",
    )
    p.add_argument("--z", type=float, default=None, help="laser height [m] (floor + 1 m)")
    p.add_argument("--roll", type=float, default=0.0, help="laser roll [rad] (0)")
    p.add_argument("--pitch", type=float, default=0.0, help="laser pitch [rad] (0)")
    p.add_argument(
        "--lidar", choices=sorted(LIDAR_PROFILES), default="urg-04lx", help="scanner profile"
    )
    p.add_argument(
        "--noiseless", action="store_true", help="exact ranges: no noise, dropouts or rounding"
    )
    p.add_argument("--seed", type=seed_argument, default=0, help="random seed (0)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="output JSON file")
    p.set_defaults(func=run)
