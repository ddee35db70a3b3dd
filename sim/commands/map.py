"""``quadnav map check|show``: validate a map_server map and summarise it, or render it.

``MAP`` is a map YAML path or the name of a shipped map (``office``, ``corridor``,
``apartment``, ``warehouse``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from maps.errors import BadInputError
from maps.floorplans import SHIPPED_MAPS, resolve_map
from maps.io import MapFile, read_map
from sim.output import check_output_file, staged_output_file


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``quadnav map`` with its ``check`` and ``show`` subcommands."""
    parser = subparsers.add_parser(
        "map", help="validate, summarise or render a map", description=__doc__
    )
    sub = parser.add_subparsers(dest="map_command", required=True, parser_class=type(parser))
    map_help = f"map YAML file, or a shipped map: {', '.join(SHIPPED_MAPS)}"

    check = sub.add_parser(
        "check",
        help="validate a map and print a one-line summary",
        description="Validate a map and print a one-line summary (size, resolution, origin, "
        "free/occupied/unknown fractions of cells, classified as ROS map_server does).",
    )
    check.add_argument("map", metavar="MAP.yaml", help=map_help)
    check.add_argument(
        "--json",
        action="store_true",
        help='print {"width","height","resolution","origin","free","occupied","unknown"}',
    )
    check.set_defaults(func=run_check)

    show = sub.add_parser(
        "show",
        help="render a map to a PNG (or PDF, SVG, JPEG)",
        description="Render a map to an image (PNG, PDF, SVG or JPEG) in world coordinates [m].",
    )
    show.add_argument("map", metavar="MAP.yaml", help=map_help)
    show.add_argument(
        "--out", required=True, metavar="FILE.png",
        help="image to write; its suffix picks the format (.png .pdf .svg .jpg)",
    )  # fmt: skip
    show.add_argument("--dpi", type=int, default=150, help="resolution of the image [dots/inch]")
    show.set_defaults(func=run_show)


def summary(m: MapFile) -> dict:
    """The ``--json`` summary of a loaded map."""
    g = m.grid
    return {
        "width": g.width,
        "height": g.height,
        "resolution": g.resolution,
        "origin": list(g.origin),
        **m.fractions(),
    }


IMAGE_FORMATS = ("png", "pdf", "svg", "jpg", "jpeg")  # map show: the --out suffix picks one


def summary_line(m: MapFile) -> str:
    """The one-line human summary of a loaded map."""
    g = m.grid
    f = m.fractions()
    w_m, h_m = g.size_m
    ox, oy, oyaw = g.origin
    return (
        f"{m.yaml_path}: {g.width} x {g.height} cells ({w_m:.2f} x {h_m:.2f} m) at "
        f"{g.resolution:g} m/cell, origin ({ox:g}, {oy:g}, {oyaw:g} rad), {m.mode}; "
        f"free {100 * f['free']:.1f} %, occupied {100 * f['occupied']:.1f} %, "
        f"unknown {100 * f['unknown']:.1f} %"
    )


def run_check(args: argparse.Namespace) -> int:
    """``quadnav map check``."""
    m = read_map(resolve_map(args.map))
    if args.json:
        sys.stdout.write(json.dumps(summary(m)) + "\n")
    else:
        sys.stdout.write(summary_line(m) + "\n")
    return 0


def shade_image(m: MapFile) -> np.ndarray:
    """(H, W) float grey level per cell for display (row 0 = origin row): 1 free, 0 occupied,
    0.8 unknown, 1 - occupancy for the intermediate values of scale/raw maps."""
    d = m.data.astype(np.float64)
    img = np.where(d < 0, 205.0 / 255.0, 1.0 - np.clip(d, 0, 100) / 100.0)
    return img


def run_show(args: argparse.Namespace) -> int:
    """``quadnav map show``: the map in W (axes in metres), origin yaw honoured."""
    check_output_file(args.out)
    fmt = Path(args.out).suffix.lstrip(".").lower()
    if fmt not in IMAGE_FORMATS:
        raise BadInputError("--out", f"{args.out}: name a {', '.join(IMAGE_FORMATS)} file")
    if not 10 <= args.dpi <= 1200:
        raise BadInputError("--dpi", f"must be in 10..1200, got {args.dpi}")
    m = read_map(resolve_map(args.map))
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle
    from matplotlib.transforms import Affine2D

    g = m.grid
    ox, oy, oyaw = g.origin
    w_m, h_m = g.size_m
    aspect = h_m / w_m if w_m > 0 else 1.0
    fig = Figure(figsize=(8.0, max(2.5, min(12.0, 8.0 * aspect + 1.0))))
    ax = fig.add_subplot(1, 1, 1)
    # the image in the grid frame (extent in metres from the origin corner), then placed in W
    to_world = Affine2D().rotate(oyaw).translate(ox, oy) + ax.transData
    ax.imshow(
        shade_image(m),
        cmap="gray",
        vmin=0.0,
        vmax=1.0,
        origin="lower",
        extent=(0.0, w_m, 0.0, h_m),
        interpolation="nearest",
        transform=to_world,
    )
    corners = g.grid_to_world(np.array([[0, 0], [g.width, 0], [g.width, g.height], [0, g.height]]))
    ax.set_xlim(corners[:, 0].min(), corners[:, 0].max())
    ax.set_ylim(corners[:, 1].min(), corners[:, 1].max())
    ax.set_aspect("equal")
    for a in m.environment.magnetic_anomalies:
        ax.add_patch(Circle((a.x, a.y), a.radius_m, fill=False, ls="--", color="tab:red", lw=1.0))
        ax.annotate(
            f"{math.degrees(a.heading_offset_rad):.0f} deg",
            (a.x, a.y),
            color="tab:red",
            ha="center",
            va="center",
            fontsize=7,
        )
    ax.plot([0.0], [0.0], marker="+", color="tab:blue", ms=10)  # the world origin
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    f = m.fractions()
    ax.set_title(
        f"{m.yaml_path.name}: {w_m:.1f} x {h_m:.1f} m, {g.resolution:g} m/cell, "
        f"free {100 * f['free']:.0f} %, ceiling {m.environment.ceiling_z_m:g} m",
        fontsize=9,
    )
    fig.tight_layout()
    with staged_output_file(args.out) as tmp:
        fig.savefig(tmp, format=fmt, dpi=args.dpi)
    sys.stdout.write(f"wrote {args.out}\n")
    return 0
