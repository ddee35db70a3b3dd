"""``quadnav eval``: batch localization/mapping accuracy over maps x seeds (see sim/eval.py).

Writes DIR/results.csv (a row per run, appended as runs end), DIR/summary.json,
DIR/summary.png and DIR/runs/<map>-seed<k>/ (each run's own outputs). Rerunning the same
command resumes an interrupted batch. Exit code 0 when the batch ran (the results say how the
runs went; a failed run is a row with its reason), 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys

from sim.commands import int_at_least, positive_float
from sim.faults import FAULTS, parse_faults


def run_eval(args: argparse.Namespace) -> int:
    """``quadnav eval``: every map x seed in parallel worker processes."""
    from sim.eval import evaluate, summarize

    faults = parse_faults(args.fault)
    results = evaluate(
        args.maps,
        args.seeds,
        mission=args.mission,
        faults=faults,
        workers=args.workers,
        out=args.out,
        timeout_s=args.timeout,
        config=args.config,
        lidar=args.lidar,
        tour_goals=args.tour_goals,
        duration_s=args.duration,
        progress=sys.stderr.isatty(),
    )
    overall = summarize(results)["overall"]
    keys = ("runs", "failed_runs", "completion_rate", "safe_rate", "collisions",
            "ate_rmse_m_median", "ate_rmse_m_mean")  # fmt: skip
    line = {k: overall[k] for k in keys}
    if faults:
        line["ate_rmse_m_median_clean"] = overall["clean"]["ate_rmse_m_median"]
        line["ate_rmse_m_median_faulted"] = overall["faulted"]["ate_rmse_m_median"]
    print(json.dumps({k: (None if isinstance(v, float) and v != v else v)
                      for k, v in line.items()}))  # fmt: skip
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``eval`` subcommand."""
    p = sub.add_parser("eval", help="batch accuracy evaluation over maps x seeds",
                       description=__doc__.splitlines()[0])  # fmt: skip
    p.add_argument("--maps", nargs="+", required=True,
                   help="map YAML files or shipped map names")  # fmt: skip
    p.add_argument("--seeds", type=int_at_least(1), required=True, help="N: seeds 0..N-1")
    p.add_argument("--mission", choices=["fly", "goto", "explore"], default="fly",
                   help="fly: a tour of far-apart points (default); goto: a far goal; "
                   "explore: frontier exploration")  # fmt: skip
    p.add_argument("--fault", action="append", default=None, metavar="NAME@T0-T1",
                   help=f"fault from T0 to T1 [s] (repeatable; each pair also runs without): "
                   f"{', '.join(FAULTS)}")  # fmt: skip
    p.add_argument("--workers", type=int_at_least(1), default=None,
                   help="worker processes (default: all cores)")  # fmt: skip
    p.add_argument("--timeout", type=positive_float, default=None,
                   help="wall-time limit per run [s]")  # fmt: skip
    p.add_argument("--config", default=None, help="scenario YAML (keys of ScenarioConfig)")
    p.add_argument("--lidar", default=None, help="urg-04lx (default) or utm-30lx")
    p.add_argument("--tour-goals", type=int_at_least(1), default=3,
                   help="far-apart points of a fly tour (default 3)")  # fmt: skip
    p.add_argument("--duration", type=positive_float, default=120.0,
                   help="exploration time [s] (explore; default 120)")  # fmt: skip
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=run_eval)
