"""Reader of CARMEN laser logs (.log, .clf, optionally gzip-compressed .gz).

Messages used (one a line, space separated):

- ``FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta ipc_timestamp hostname
  logger_timestamp``: a front laser scan of n ranges [m], beams evenly spread over 180 deg
  from -90 to +90 deg, and the robot pose at the scan (in the SLAM-corrected logs a
  reference trajectory, not odometry);
- ``ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp``.

``PARAM``, ``NEFF``, ``SYNC``, other message types and ``#`` comments are skipped. A malformed
FLASER or ODOM line raises :class:`maps.errors.BadInputError` naming the file and line.
"""

from __future__ import annotations

import gzip
import math
import os
from dataclasses import dataclass

import numpy as np

from maps.errors import BadInputError
from nav.msgs import LaserScan

FLASER_FOV_RAD = math.pi  # [rad] FLASER beams span 180 deg


@dataclass
class CarmenLog:
    """The scans and odometry of one log, in file order."""

    path: str
    stamps: np.ndarray  # (S,) ipc timestamps of the scans [s]
    ranges: list[np.ndarray]  # S arrays (n_k,) of ranges [m]
    poses: np.ndarray  # (S, 3) the FLASER pose x [m], y [m], theta [rad]
    odom_poses: np.ndarray  # (S, 3) the FLASER odom_x, odom_y, odom_theta [m, m, rad]
    odom: np.ndarray  # (M, 4) ODOM messages: t [s], x [m], y [m], theta [rad]

    def __len__(self) -> int:
        return len(self.ranges)

    @staticmethod
    def beam_angles(n: int) -> np.ndarray:
        """(n,) beam angles of an n-beam FLASER scan in the laser frame [rad]."""
        if n == 1:
            return np.zeros(1)
        return -0.5 * FLASER_FOV_RAD + FLASER_FOV_RAD * np.arange(n) / (n - 1)

    def scan(self, k: int, range_max_m: float = 80.0) -> LaserScan:  # [m] ranges above: none
        """Scan k as a nav.msgs.LaserScan (ranges >= range_max_m become nan, no return)."""
        r = self.ranges[k].astype(float)
        n = r.size
        r = np.where(r >= range_max_m, np.nan, r)
        inc = FLASER_FOV_RAD / (n - 1) if n > 1 else 0.0
        return LaserScan(float(self.stamps[k]), -0.5 * FLASER_FOV_RAD, inc, 0.0, range_max_m, r)

    def has_reference(self) -> bool:
        """True when the FLASER poses carry a trajectory (not all zero)."""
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


def read_carmen(path: str | os.PathLike) -> CarmenLog:
    """Read a CARMEN log.

    Raises
    ------
    BadInputError
        The file cannot be read, a FLASER/ODOM line is malformed (field ``line N``), or the
        log has no FLASER scan.
    """
    path = str(path)
    if not os.path.isfile(path):
        raise BadInputError(path, "no such file; pass a CARMEN .log/.clf/.gz log")
    stamps: list[float] = []
    ranges: list[np.ndarray] = []
    poses: list[tuple[float, float, float]] = []
    odom_poses: list[tuple[float, float, float]] = []
    odom: list[tuple[float, float, float, float]] = []
    try:
        with _open_text(path) as f:
            for lineno, line in enumerate(f, start=1):
                tok = line.split()
                if not tok or tok[0].startswith("#"):
                    continue
                kind = tok[0]
                if kind == "FLASER":
                    try:
                        n = int(tok[1])
                        if n < 1:
                            raise ValueError(f"the beam count must be at least 1, got {n}")
                        if len(tok) < 2 + n + 7:
                            raise ValueError(
                                f"{n} beams need at least {2 + n + 7} fields, got {len(tok)}"
                            )
                        r = np.array(tok[2 : 2 + n], dtype=float)
                        x, y, th, ox, oy, oth, ts = (float(v) for v in tok[2 + n : 2 + n + 7])
                    except (ValueError, IndexError) as exc:
                        raise BadInputError(
                            path, f"malformed FLASER message ({exc})", f"line {lineno}"
                        ) from None
                    vals = (x, y, th, ox, oy, oth, ts)
                    if not (np.isfinite(r).all() and all(math.isfinite(v) for v in vals)):
                        raise BadInputError(
                            path, "FLASER with a non-finite value", f"line {lineno}"
                        )
                    if (r < 0).any():
                        raise BadInputError(path, "FLASER with a negative range", f"line {lineno}")
                    ranges.append(r.astype(np.float32))
                    poses.append((x, y, th))
                    odom_poses.append((ox, oy, oth))
                    stamps.append(ts)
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
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise BadInputError(path, f"cannot read the log: {exc}") from None
    except UnicodeDecodeError as exc:
        raise BadInputError(path, f"not a text log: {exc}") from None
    if not ranges:
        raise BadInputError(path, "no FLASER scan in the log; is it a CARMEN laser log?")
    return CarmenLog(
        path=path,
        stamps=np.array(stamps),
        ranges=ranges,
        poses=np.array(poses).reshape(-1, 3),
        odom_poses=np.array(odom_poses).reshape(-1, 3),
        odom=np.array(odom, dtype=float).reshape(-1, 4),
    )
