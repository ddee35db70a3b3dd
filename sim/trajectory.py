"""Trajectories: TUM files and the absolute trajectory error (ATE) between two of them.

TUM format (what evo reads): one pose per line, ``t x y z qx qy qz qw``, space separated,
``#`` comments allowed. Poses are world_from_body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maps.errors import BadInputError
from nav.angles import yaw_from_quaternion
from nav.slam.offline import align_se2


@dataclass(frozen=True)
class Trajectory:
    """A stamped sequence of poses."""

    t: np.ndarray  # (n,) stamps [s], strictly increasing
    position: np.ndarray  # (n, 3) in W [m]
    quaternion: np.ndarray  # (n, 4) world_from_body [x, y, z, w]

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def yaw(self) -> np.ndarray:
        """(n,) heading [rad] (Z-Y-X yaw of each quaternion)."""
        return yaw_from_quaternion(self.quaternion)


def write_tum(path: Path, traj: Trajectory) -> None:
    """Write ``traj`` as a TUM file at ``path``."""
    data = np.column_stack([traj.t, traj.position, traj.quaternion])
    np.savetxt(path, data, fmt="%.6f", header="t x y z qx qy qz qw")


def read_tum(path: Path) -> Trajectory:
    """Read a TUM file; BadInputError names the file and line on malformed content."""
    rows = []
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInputError(str(path), f"cannot read TUM trajectory ({exc})") from None
    for no, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise BadInputError(str(path), "non-numeric value", f"line {no}") from None
        if len(vals) != 8:
            raise BadInputError(str(path), f"expected 8 values, got {len(vals)}", f"line {no}")
        rows.append(vals)
    if not rows:
        raise BadInputError(str(path), "no poses in TUM file")
    a = np.asarray(rows)
    return Trajectory(a[:, 0], a[:, 1:4], a[:, 4:8])


def associate(
    ref: Trajectory, est: Trajectory, max_dt: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i_ref, i_est) of poses whose stamps differ by at most ``max_dt`` [s]."""
    j = np.clip(np.searchsorted(est.t, ref.t), 1, max(len(est) - 1, 1))
    cand = np.stack([j - 1, j])
    cand = np.clip(cand, 0, len(est) - 1)
    dt = np.abs(est.t[cand] - ref.t[None, :])
    best = cand[np.argmin(dt, axis=0), np.arange(len(ref))]
    ok = np.abs(est.t[best] - ref.t) <= max_dt
    return np.nonzero(ok)[0], best[ok]


def ate_at_stamps(ref: Trajectory, stamps: np.ndarray, xy: np.ndarray) -> float:
    """Horizontal position RMSE [m] of the (n, 2) positions ``xy`` at ``stamps`` (n,) [s]
    against ``ref`` linearly interpolated there (no alignment: the shared map frame); poses
    outside ``ref``'s time span are left out (nan when none is inside)."""
    t = np.asarray(stamps, dtype=float)
    inside = (t >= ref.t[0]) & (t <= ref.t[-1])
    if not inside.any():
        return math.nan
    t, est = t[inside], np.asarray(xy, dtype=float)[inside]
    rx = np.interp(t, ref.t, ref.position[:, 0])
    ry = np.interp(t, ref.t, ref.position[:, 1])
    return float(np.sqrt(np.mean((est[:, 0] - rx) ** 2 + (est[:, 1] - ry) ** 2)))


@dataclass(frozen=True)
class TrajectoryError:
    """Errors of an estimated trajectory against a reference, over associated poses."""

    ate_rmse_m: float  # horizontal position RMSE [m]
    max_error_m: float  # largest horizontal position error [m]
    z_rmse_m: float  # altitude RMSE [m]
    yaw_rmse_deg: float  # heading RMSE [deg]
    n: int  # number of associated poses


def trajectory_error(
    ref: Trajectory, est: Trajectory, align: bool = False, max_dt: float = 0.02
) -> TrajectoryError:
    """ATE of ``est`` against ``ref``.

    With ``align`` the estimate is first moved by the best rigid SE(2) transform (for SLAM
    runs whose frame is arbitrary); without it the error is taken in the shared map frame.
    """
    i, j = associate(ref, est, max_dt)
    if len(i) == 0:
        raise BadInputError("trajectory", "no poses with matching stamps to compare")
    ref_xy, est_xy = ref.position[i, :2], est.position[j, :2]
    dyaw0 = 0.0
    if align:
        rot, tr = align_se2(est_xy, ref_xy)
        est_xy = est_xy @ rot.T + tr
        dyaw0 = float(np.arctan2(rot[1, 0], rot[0, 0]))
    e_xy = np.linalg.norm(ref_xy - est_xy, axis=1)
    e_z = ref.position[i, 2] - est.position[j, 2]
    e_yaw = np.angle(np.exp(1j * (est.yaw[j] + dyaw0 - ref.yaw[i])))
    return TrajectoryError(
        ate_rmse_m=float(np.sqrt(np.mean(e_xy**2))),
        max_error_m=float(e_xy.max()),
        z_rmse_m=float(np.sqrt(np.mean(e_z**2))),
        yaw_rmse_deg=float(np.degrees(np.sqrt(np.mean(e_yaw**2)))),
        n=len(i),
    )
