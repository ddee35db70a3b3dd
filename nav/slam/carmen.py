"""Reader of CARMEN laser logs (.log, .clf, optionally gzip-compressed .gz).

Messages used (one a line, space separated):

- ``FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta ipc_timestamp hostname
  logger_timestamp``: a front laser scan of n ranges [m], beams evenly spread over 180 deg
  from -90 to +90 deg, and the robot pose at the scan (in the SLAM-corrected logs a
  reference trajectory, not odometry);
- ``ROBOTLASER1 laser_type start_angle fov angular_resolution max_range accuracy
  remission_mode n r_1 .. r_n m v_1 .. v_m laser_x laser_y laser_theta robot_x robot_y
  robot_theta tv rv forward_safety side_safety turn_axis ipc_timestamp hostname
  logger_timestamp`` (the newer logger's front laser): beam i at ``start_angle + i *
  angular_resolution`` [rad], readings at or beyond ``max_range`` [m] are no return; the
  laser pose is the reference (the SLAM tracks the laser);
- ``RAWLASER1 laser_type start_angle fov angular_resolution max_range accuracy
  remission_mode n r_1 .. r_n m v_1 .. v_m ipc_timestamp hostname logger_timestamp``: the
  same scan without a pose;
- ``ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp``.

A log's scans are one kind of message: ROBOTLASER1 when it has any (the newer logger writes
each scan as RAWLASER1 and ROBOTLASER1 too, and often FLASER), else FLASER, else RAWLASER1.
``PARAM``, ``NEFF``, ``SYNC``, other message types and ``#`` comments are skipped. A malformed
line of a kind used raises :class:`maps.errors.BadInputError` naming the file and line.
"""

from __future__ import annotations

import gzip
import math
import os
import zlib
from dataclasses import dataclass

import numpy as np

from maps.errors import BadInputError
from nav.msgs import LaserScan

FLASER_FOV_RAD = math.pi  # [rad] FLASER beams span 180 deg
SCAN_KINDS = ("ROBOTLASER1", "FLASER", "RAWLASER1")  # the first a log has gives its scans


@dataclass
class CarmenLog:
    """The scans and odometry of one log, in file order."""

    path: str
    stamps: np.ndarray  # (S,) ipc timestamps of the scans [s]
    ranges: list[np.ndarray]  # S arrays (n_k,) of ranges [m]
    poses: np.ndarray  # (S, 3) the reference pose x [m], y [m], theta [rad] (zeros: none)
    odom_poses: np.ndarray  # (S, 3) the message's odometry pose [m, m, rad] (zeros: none)
    odom: np.ndarray  # (M, 4) ODOM messages: t [s], x [m], y [m], theta [rad]
    angle_min: np.ndarray  # (S,) first beam's angle in the laser frame [rad]
    angle_increment: np.ndarray  # (S,) angle between beams [rad]
    range_max: np.ndarray  # (S,) readings at or beyond are no return [m] (inf: none given)
    kind: str = "FLASER"  # the message the scans came from (SCAN_KINDS)

    def __len__(self) -> int:
        return len(self.ranges)

    @staticmethod
    def beam_angles(n: int) -> np.ndarray:
        """(n,) beam angles of an n-beam FLASER scan in the laser frame [rad]."""
        if n == 1:
            return np.zeros(1)
        return -0.5 * FLASER_FOV_RAD + FLASER_FOV_RAD * np.arange(n) / (n - 1)

    def angles(self, k: int) -> np.ndarray:
        """(n_k,) beam angles of scan k in the laser frame [rad]."""
        n = self.ranges[k].shape[0]
        if self.kind == "FLASER":
            return self.beam_angles(n)
        return float(self.angle_min[k]) + float(self.angle_increment[k]) * np.arange(n)

    def scan(self, k: int, range_max_m: float = 80.0) -> LaserScan:  # [m] ranges above: none
        """Scan k as a nav.msgs.LaserScan (ranges at or beyond ``range_max_m``, or the scan's
        own maximum, become nan: no return)."""
        r = self.ranges[k].astype(float)
        top = min(range_max_m, float(self.range_max[k]))
        r = np.where(r >= top, np.nan, r)
        return LaserScan(
            float(self.stamps[k]), float(self.angle_min[k]), float(self.angle_increment[k]),
            0.0, top, r,
        )  # fmt: skip

    def has_reference(self) -> bool:
        """True when the scans' poses carry a trajectory (not all zero)."""
        return bool(len(self) and np.abs(self.poses).sum() > 0)

    def has_odometry(self) -> bool:
        """True when the ODOM messages with a time stamp (> 0; the others cannot be put in
        time with the scans) carry motion (not all zero)."""
        od = self.odom[self.odom[:, 0] > 0]
        return bool(od.shape[0] and np.abs(od[:, 1:]).sum() > 0)


def _open_text(path: str):
    """Open a plain or gzip-compressed text file (by content, not by extension)."""
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="utf-8", errors="replace")
    return open(path, encoding="utf-8", errors="replace")


_Pose = tuple[float, float, float]
# one scan as read: ranges (n,) [m], reference pose, odometry pose, (angle_min [rad],
# angle_increment [rad], range_max [m]), stamp [s]
_Parsed = tuple[np.ndarray, _Pose, _Pose, _Pose, float]


class _Scans:
    """The scans of one message kind as read: columns of the future :class:`CarmenLog`."""

    def __init__(self) -> None:
        self.stamps: list[float] = []
        self.ranges: list[np.ndarray] = []
        self.poses: list[_Pose] = []
        self.odom_poses: list[_Pose] = []
        self.geometry: list[_Pose] = []  # angle_min, increment, range_max

    def add(self, parsed: _Parsed) -> None:
        ranges, pose, odom_pose, geometry, stamp = parsed
        self.ranges.append(ranges.astype(np.float32))
        self.poses.append(pose)
        self.odom_poses.append(odom_pose)
        self.geometry.append(geometry)
        self.stamps.append(stamp)


_NO_POSE: _Pose = (0.0, 0.0, 0.0)


def _flaser(tok: list[str]) -> _Parsed:
    """(ranges, pose, odometry pose, geometry, stamp) of a FLASER line's tokens."""
    n = int(tok[1])
    if n < 1:
        raise ValueError(f"the beam count must be at least 1, got {n}")
    if len(tok) < 2 + n + 7:
        raise ValueError(f"{n} beams need at least {2 + n + 7} fields, got {len(tok)}")
    r = np.array(tok[2 : 2 + n], dtype=float)
    x, y, th, ox, oy, oth, ts = (float(v) for v in tok[2 + n : 2 + n + 7])
    inc = FLASER_FOV_RAD / (n - 1) if n > 1 else 0.0
    return r, (x, y, th), (ox, oy, oth), (-0.5 * FLASER_FOV_RAD, inc, math.inf), ts


def _laser1(tok: list[str]) -> _Parsed:
    """(ranges, pose, odometry pose, geometry, stamp) of a ROBOTLASER1 or RAWLASER1 line's
    tokens (a RAWLASER1 has no pose: zeros)."""
    start, _fov, inc, max_range = (float(v) for v in tok[2:6])
    n = int(tok[8])
    if n < 1:
        raise ValueError(f"the beam count must be at least 1, got {n}")
    if not (math.isfinite(inc) and inc > 0.0):
        raise ValueError(f"the angular resolution must be > 0, got {tok[4]}")
    if not max_range > 0.0:
        raise ValueError(f"the maximum range must be > 0, got {tok[5]}")
    r = np.array(tok[9 : 9 + n], dtype=float)
    if len(r) < n:
        raise ValueError(f"{n} beams, got {len(r)} ranges")
    m = int(tok[9 + n])
    if m < 0:
        raise ValueError(f"the remission count must be >= 0, got {m}")
    j = 10 + n + m  # past the remissions
    robot = tok[0] == "ROBOTLASER1"
    need = j + (12 if robot else 1)
    if len(tok) < need:
        raise ValueError(
            f"{n} beams and {m} remissions need at least {need} fields, got {len(tok)}"
        )
    if robot:
        laser: _Pose = (float(tok[j]), float(tok[j + 1]), float(tok[j + 2]))
        odom: _Pose = (float(tok[j + 3]), float(tok[j + 4]), float(tok[j + 5]))
        ts = float(tok[j + 11])
    else:
        laser, odom, ts = _NO_POSE, _NO_POSE, float(tok[j])
    return r, laser, odom, (start, inc, max_range), ts


_PARSERS = {"FLASER": _flaser, "ROBOTLASER1": _laser1, "RAWLASER1": _laser1}


def _check_scan(path: str, kind: str, parsed: _Parsed, lineno: int) -> None:
    """BadInputError unless a parsed scan's numbers are finite and its ranges >= 0."""
    r, pose, odom, geometry, ts = parsed
    vals = (*pose, *odom, *geometry[:2], ts)
    if not (np.isfinite(r).all() and all(math.isfinite(v) for v in vals)):
        raise BadInputError(path, f"{kind} with a non-finite value", f"line {lineno}")
    if (r < 0).any():
        raise BadInputError(path, f"{kind} with a negative range", f"line {lineno}")


def read_carmen(path: str | os.PathLike) -> CarmenLog:
    """Read a CARMEN log: its scans of the first of :data:`SCAN_KINDS` it has, and its ODOM.

    Raises
    ------
    BadInputError
        The file cannot be read, a scan or ODOM line is malformed (field ``line N``), or the
        log has no laser scan.
    """
    path = str(path)
    if not os.path.isfile(path):
        what = (
            "a folder, but no ROS bag (no metadata.yaml, .mcap or .db3 in it)"
            if os.path.isdir(path)
            else "not a regular file"
            if os.path.exists(path)
            else "no such file"
        )
        raise BadInputError(path, f"{what}; pass a CARMEN .log/.clf/.gz log or a ROS bag")
    scans = {kind: _Scans() for kind in SCAN_KINDS}
    odom: list[tuple[float, float, float, float]] = []
    try:
        with _open_text(path) as f:
            for lineno, line in enumerate(f, start=1):
                tok = line.split()
                if not tok or tok[0].startswith("#"):
                    continue
                kind = tok[0]
                if kind in _PARSERS:
                    try:
                        parsed = _PARSERS[kind](tok)
                    except (ValueError, IndexError) as exc:
                        raise BadInputError(
                            path, f"malformed {kind} message ({exc})", f"line {lineno}"
                        ) from None
                    _check_scan(path, kind, parsed, lineno)
                    scans[kind].add(parsed)
                elif kind == "ODOM":
                    try:
                        if len(tok) < 8:
                            raise ValueError(f"expected 10 fields, got {len(tok)}")
                        x, y, th = float(tok[1]), float(tok[2]), float(tok[3])
                        ts = float(tok[7])
                    except (ValueError, IndexError) as exc:
                        raise BadInputError(
                            path, f"malformed ODOM message ({exc})", f"line {lineno}"
                        ) from None
                    odom.append((ts, x, y, th))
    except (OSError, EOFError, gzip.BadGzipFile, zlib.error) as exc:  # zlib: corrupt data
        raise BadInputError(path, f"cannot read the log: {exc}") from None
    except UnicodeDecodeError as exc:
        raise BadInputError(path, f"not a text log: {exc}") from None
    kind = next((k for k in SCAN_KINDS if scans[k].ranges), None)
    if kind is None:
        raise BadInputError(
            path, "no laser scan (FLASER, ROBOTLASER1, RAWLASER1) in the log; is it a CARMEN log?"
        )
    got = scans[kind]
    geometry = np.array(got.geometry, dtype=float).reshape(-1, 3)
    return CarmenLog(
        path=path,
        stamps=np.array(got.stamps),
        ranges=got.ranges,
        poses=np.array(got.poses).reshape(-1, 3),
        odom_poses=np.array(got.odom_poses).reshape(-1, 3),
        odom=np.array(odom, dtype=float).reshape(-1, 4),
        angle_min=geometry[:, 0],
        angle_increment=geometry[:, 1],
        range_max=geometry[:, 2],
        kind=kind,
    )
