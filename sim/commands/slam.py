"""``quadnav slam LOG|BAG --out DIR``: offline SLAM on a recorded CARMEN laser log or ROS bag.

Writes DIR/estimate.tum, DIR/map.yaml + DIR/map.pgm, DIR/report.png and DIR/metrics.json
(with ``ate_rmse_m`` against the log's reference poses when it carries them).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from maps.errors import BadInputError
from maps.io import write_map
from nav.slam.carmen import CarmenLog, read_carmen
from nav.slam.mapper import WALL
from nav.slam.offline import (
    SlamConfig,
    SlamResult,
    align_se2,
    ate_rmse,
    beam_kinds,
    relative_pose_errors,
    run_slam,
)
from sim.output import check_output_dir, staged_output_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``slam`` subcommand."""
    p = subparsers.add_parser(
        "slam",
        help="offline SLAM on a CARMEN laser log or a ROS bag",
        description=(
            "Offline submap SLAM on a CARMEN log (FLASER, ROBOTLASER1 or RAWLASER1 scans, "
            "each with its own beam angles and maximum range) or a ROS bag (rosbag1 file, "
            "rosbag2 folder); laser only by default, a bag's IMU or a log's odometry when "
            "asked (--imu, --odometry)."
        ),
    )
    p.add_argument(
        "log", help="CARMEN log (.log, .clf, gzip-compressed .gz) or ROS bag (.bag, folder)"
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--odometry",
        action="store_true",
        help="use ODOM messages as the motion prior (for logs with real odometry)",
    )
    p.add_argument(
        "--imu",
        action="store_true",
        help="(bag) use its IMU's integrated gyro as the rotation prior between scans (the IMU "
        "frame taken as aligned with the scan frame about z)",
    )
    p.add_argument("--scan-topic", help="(bag) the LaserScan topic, when it has several")
    p.add_argument("--imu-topic", help="(bag) the Imu topic, when it has several (implies --imu)")
    p.add_argument(
        "--odom-topic", help="(bag) the Odometry topic, when it has several (with --odometry)"
    )
    p.add_argument(
        "--max-range", type=float, default=None, help="[m] returns beyond are free space only"
    )
    p.add_argument("--resolution", type=float, default=None, help="[m/cell] map resolution")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace) -> SlamConfig:
    cfg = SlamConfig()
    if args.max_range is not None:
        if not (math.isfinite(args.max_range) and args.max_range > 0.5):
            raise BadInputError("--max-range", f"must be a range > 0.5 m, got {args.max_range}")
        cfg.max_range_m = float(args.max_range)
        cfg.match_max_range_m = min(cfg.match_max_range_m, cfg.max_range_m)
    if args.resolution is not None:
        if not (math.isfinite(args.resolution) and 0.005 <= args.resolution <= 1.0):
            raise BadInputError(
                "--resolution", f"must be in [0.005, 1] m/cell, got {args.resolution}"
            )
        cfg.resolution_m = float(args.resolution)
    return cfg


def write_tum(path: Path, stamps: np.ndarray, poses: np.ndarray) -> None:
    """TUM trajectory ``t x y z qx qy qz qw`` of planar poses (z = 0, yaw about z)."""
    half = 0.5 * poses[:, 2]
    rows = np.column_stack(
        [stamps, poses[:, 0], poses[:, 1], np.zeros(len(poses)), np.zeros((len(poses), 2)),
         np.sin(half), np.cos(half)]
    )  # fmt: skip
    np.savetxt(path, rows, fmt="%.6f")


def _report(path: Path, result: SlamResult, ref: np.ndarray | None, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = result.grid
    st = g.states()
    img = np.where(st == 100, 0, np.where(st == 0, 255, 205)).astype(np.uint8)
    ox, oy, _ = g.origin
    ext = [ox, ox + g.width * g.resolution, oy, oy + g.height * g.resolution]
    ncols = 2 if ref is not None else 1
    fig, axes = plt.subplots(
        1, ncols, figsize=(9 * ncols, 8), gridspec_kw={"width_ratios": [3, 1.4][:ncols]}
    )
    ax = axes[0] if ncols == 2 else axes
    ax.imshow(img, cmap="gray", origin="lower", extent=ext, vmin=0, vmax=255)
    ax.plot(result.poses[:, 0], result.poses[:, 1], "r-", lw=0.6, label="SLAM estimate")
    if ref is not None:
        rot, t = align_se2(ref[:, :2], result.poses[:, :2])
        r = ref[:, :2] @ rot.T + t
        ax.plot(r[:, 0], r[:, 1], "b-", lw=0.4, alpha=0.7, label="log reference (aligned)")
        rot, t = align_se2(result.poses[:, :2], ref[:, :2])
        err = np.linalg.norm(result.poses[:, :2] @ rot.T + t - ref[:, :2], axis=1)
        axes[1].plot(err, "k-", lw=0.6)
        axes[1].set_xlabel("scan")
        axes[1].set_ylabel("position error after SE(2) alignment [m]")
        axes[1].grid(True, alpha=0.3)
    # zoom to the observed area
    known = np.nonzero(st != -1)
    if known[0].size:
        r0, r1 = known[0].min(), known[0].max() + 1
        c0, c1 = known[1].min(), known[1].max() + 1
        ax.set_xlim(ox + c0 * g.resolution, ox + c1 * g.resolution)
        ax.set_ylim(oy + r0 * g.resolution, oy + r1 * g.resolution)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _check_bag_flags(args: argparse.Namespace, bag: bool) -> None:
    """BadInputError for a bag's flag on a CARMEN log, or ``--odom-topic`` without
    ``--odometry``."""
    bag_flags = {"--imu": args.imu, "--scan-topic": args.scan_topic,
                 "--imu-topic": args.imu_topic, "--odom-topic": args.odom_topic}  # fmt: skip
    for flag, given in bag_flags.items():
        if given and not bag:
            raise BadInputError(flag, f"only for a ROS bag; {args.log} is a CARMEN log")
    if args.odom_topic is not None and not args.odometry:
        raise BadInputError("--odom-topic", "names the odometry for --odometry, which is not given")


MIN_RETURNS = 10  # [-] a scan with fewer returns in range has nothing to match


def _check_matchable(log: CarmenLog, cfg: SlamConfig, src: str) -> None:
    """BadInputError unless at least two scans have ``MIN_RETURNS`` returns within the
    SLAM's range: a log of 1-beam scans, of zeros or of max-range readings gave a
    stationary trajectory and an empty map with exit 0."""
    good = sum(
        int(np.count_nonzero(beam_kinds(r, cfg.min_range_m, min(cfg.max_range_m, top)) == WALL))
        >= MIN_RETURNS
        for r, top in zip(log.ranges, log.range_max, strict=True)
    )
    if good < 2:
        raise BadInputError(
            src,
            f"{good} of {len(log)} scans have {MIN_RETURNS} or more returns within "
            f"{cfg.min_range_m:g}-{cfg.max_range_m:g} m: nothing to match",
        )


def _stamps_back(stamps: np.ndarray, src: str) -> int:
    """The number of scans stamped before the scan ahead of them in the log, with a warning
    on stderr when there are any (the Intel log has 4, by up to 0.86 s). The SLAM takes the
    scans in the log's order, and estimate.tum keeps it."""
    step = np.diff(np.asarray(stamps, dtype=float))
    back = np.flatnonzero(step < 0.0)
    if back.size:
        k = int(back[0])
        sys.stderr.write(
            f"quadnav: warning: {src}: {back.size} scans' time stamps go back (the first, scan "
            f"{k + 2} of {step.size + 1}, by {-step[k]:.3f} s); estimate.tum keeps the log's "
            "order\n"
        )
    return int(back.size)


def _relative_errors(est: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """The relative pose error between consecutive scans against the log's reference
    (:func:`relative_pose_errors`): mean and standard deviation of the translational [m] and
    rotational [deg] error, as SLAM papers report on these logs (Kümmerle et al. 2009)."""
    if len(est) < 2:
        return {}
    trans, rot = relative_pose_errors(est, ref)
    rot = np.degrees(rot)
    return {
        "rpe_trans_mean_m": round(float(trans.mean()), 4),
        "rpe_trans_std_m": round(float(trans.std()), 4),
        "rpe_rot_mean_deg": round(float(rot.mean()), 3),
        "rpe_rot_std_deg": round(float(rot.std()), 3),
    }


def run(args: argparse.Namespace) -> int:
    """Read the log, run the SLAM, write the outputs whole."""
    check_output_dir(args.out)
    cfg = _config(args)
    from sim.rosbag_io import BagScanLog, is_bag, read_scan_log, run_bag_slam

    bag = is_bag(args.log)
    use_imu = args.imu or args.imu_topic is not None
    _check_bag_flags(args, bag)
    log: BagScanLog | CarmenLog
    if bag:
        log = read_scan_log(
            args.log, scan_topic=args.scan_topic, imu_topic=args.imu_topic,
            odom_topic=args.odom_topic, use_odometry=args.odometry, use_imu=use_imu,
        )  # fmt: skip
    else:
        log = read_carmen(args.log)
    if args.odometry and not log.has_odometry():
        raise BadInputError(
            args.log, "--odometry: the log has no odometry motion (all zero, or no time stamps)"
        )
    if use_imu and not (isinstance(log, BagScanLog) and log.has_imu()):
        raise BadInputError(args.log, "--imu: the bag has no Imu topic covering two scans")
    if isinstance(log, CarmenLog):
        _check_matchable(log, cfg, args.log)
    stamps_back = _stamps_back(log.stamps, args.log)
    progress = None
    if not args.no_progress:
        from tqdm import tqdm

        progress = tqdm(total=len(log), unit="scan", file=sys.stderr, disable=None, leave=False)
    try:
        if isinstance(log, CarmenLog):
            result = run_slam(log, cfg, use_odometry=args.odometry, progress=progress)
        else:
            result = run_bag_slam(
                log, cfg, use_odometry=args.odometry, use_imu=use_imu, progress=progress
            )
    finally:
        if progress is not None:
            progress.close()
    n = len(log)
    metrics: dict[str, object] = {
        "log": str(Path(args.log).resolve()),
        "scans": n,
        "wall_time_s": round(result.wall_time_s, 3),
        "scans_per_s": round(n / max(result.wall_time_s, 1e-9), 2),
        "odometry": bool(args.odometry),
        "imu": use_imu,
        "max_range_m": cfg.max_range_m,
        "resolution_m": cfg.resolution_m,
        "submaps": result.n_submaps,
        "nodes": result.n_nodes,
        "loop_closures": result.n_loop_closures,
        "match_failures": result.n_match_failures,
        "stamps_back": stamps_back,
    }
    ref = log.poses if log.has_reference() else None
    if ref is not None:
        metrics["ate_rmse_m"] = round(ate_rmse(result.poses[:, :2], ref[:, :2]), 4)
        metrics.update(_relative_errors(result.poses, ref))
    title = f"{Path(args.log).name}: {n} scans, {result.n_loop_closures} loop closures" + (
        f", ATE {metrics['ate_rmse_m']:.3f} m" if ref is not None else ""
    )
    with staged_output_dir(args.out) as stage:
        write_tum(stage / "estimate.tum", result.stamps, result.poses)
        write_map(stage / "map.yaml", result.grid)
        _report(stage / "report.png", result, ref, title)
        (stage / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    keys = ("scans", "match_failures", "wall_time_s", "scans_per_s")
    summary = ", ".join(f"{k} {metrics[k]}" for k in keys)
    if "ate_rmse_m" in metrics:
        summary += f", ate_rmse_m {metrics['ate_rmse_m']}"
    print(f"slam: {summary} -> {args.out}")
    return 0
