"""``quadnav paper fig7|fig8 [--ideal] --out DIR``: reproduce the paper's simulations."""

from __future__ import annotations

import argparse
import json
import math

from sim.commands import seed_argument
from sim.output import check_output_dir, staged_output_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``paper`` subcommand."""
    p = subparsers.add_parser(
        "paper",
        help="reproduce the paper's simulations (Fig. 7 attitude, Fig. 8 set-point flight)",
        description=(
            "Run the paper's Fig. 7 or Fig. 8 simulation on the full nonlinear truth model and "
            "write DIR/<fig>.csv (t,x,y,z,roll,pitch,yaw, then the commands) and DIR/<fig>.png. "
            "By default with the paper's disturbances (delayed, bounded motors; noisy, biased "
            "angles; bounded outputs); --ideal without them."
        ),
    )
    p.add_argument("figure", choices=["fig7", "fig8"], help="which figure to reproduce")
    p.add_argument("--ideal", action="store_true", help="without the paper's disturbances")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--seed", type=seed_argument, default=0, help="seed of the angle noise (default 0)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run one figure and write its CSV and PNG; print the metrics as one JSON line."""
    from sim.paper import fig7_metrics, fig8_metrics, plot_run, run_figure, write_csv

    check_output_dir(args.out)
    result = run_figure(args.figure, ideal=args.ideal, seed=args.seed)
    metrics = fig7_metrics(result) if args.figure == "fig7" else fig8_metrics(result)
    with staged_output_dir(args.out) as stage:
        write_csv(result, stage / f"{args.figure}.csv")
        plot_run(result, stage / f"{args.figure}.png")
    summary = {"figure": args.figure, "ideal": args.ideal, **metrics}
    # a time that never settles is inf in the metrics; strict JSON has no inf, so it is null
    print(json.dumps({k: _json_value(v) for k, v in summary.items()}))
    return 0


def _json_value(v: object) -> object:
    if isinstance(v, float):
        return round(v, 5) if math.isfinite(v) else None
    return v
