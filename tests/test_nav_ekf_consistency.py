"""Statistical consistency of the error-state EKF on seeded synthetic flights (NEES and NIS).

The truth is kinematic: hover, then a figure-eight in x/y with altitude, roll, pitch and yaw
motion, all analytic in time, so the IMU samples are exact (plus seeded noise and biases).
:func:`synthetic_flight` and :func:`run_filter` are also used by tests/test_nav_ekf.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from nav.ekf import EkfConfig, ErrorStateEkf
from nav.ekf_models import state_error
from nav.msgs import CompassReading, ImuSample, PoseMeasurement, RangeReading

IMU_DT = 0.005  # [s] 200 Hz
COMPASS_EVERY = 4  # [IMU samples] 50 Hz
ALTIMETER_EVERY = 4  # [IMU samples] 50 Hz
POSE_EVERY = 20  # [IMU samples] 10 Hz
FIELD_W = np.array([0.0, 20.0, -40.0])  # [uT] north-pointing horizontal field, dipping down
POSE_STD = np.array([0.02, 0.02, 0.01])  # [m, m, rad] scan-match pose noise
RANGE_LIMITS = (0.1, 3.0)  # [m] altimeter valid range


@dataclass
class Flight:
    """A synthetic flight: truth at the IMU stamps and the sensor messages."""

    t: np.ndarray  # (n,) [s]
    x: np.ndarray  # (n, 16) true nominal state (p, v, q, bg, ba)
    imu: list[ImuSample]
    compass: dict[int, CompassReading]  # by IMU index
    altimeter: dict[int, RangeReading]  # by IMU index
    pose: dict[int, PoseMeasurement]  # by IMU index of the scan stamp


def _truth(t: np.ndarray, hover: float) -> tuple[np.ndarray, ...]:
    """Position, velocity, acceleration (W), quaternion and body rates of the kinematic truth."""
    ramp, omega = 2.0, 2.0 * math.pi / 10.0  # [s] speed-up time, [rad/s] figure-eight rate
    u = np.clip((t - hover) / ramp, 0.0, 1.0)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    ds = (30 * u**2 - 60 * u**3 + 30 * u**4) / ramp * ((t > hover) & (t < hover + ramp))
    integral = np.where(
        t < hover + ramp, ramp * (2.5 * u**4 - 3 * u**5 + u**6), 0.5 * ramp + (t - hover - ramp)
    )
    phi, dphi, ddphi = omega * integral, omega * s, omega * ds
    amp = np.array([2.0, 1.0, 0.2])  # [m] x, y, z amplitudes
    freq = np.array([1.0, 2.0, 1.0])  # multiples of the phase
    centre = np.array([1.0, 2.0, 1.0])  # [m]
    arg = np.outer(phi, freq)
    p = centre + amp * np.sin(arg)
    dp = amp * freq * np.cos(arg)
    ddp = -amp * freq**2 * np.sin(arg)
    v = dp * dphi[:, None]
    a = ddp * dphi[:, None] ** 2 + dp * ddphi[:, None]
    # Euler angles as functions of the phase: e = e0 + c sin(k phi)
    e0 = np.array([0.0, 0.0, 0.4])  # [rad] roll, pitch, yaw at rest
    ec = np.array([0.08, 0.06, 0.8])  # [rad]
    ek = np.array([2.0, 1.0, 1.0])
    earg = np.outer(phi, ek)
    eul = e0 + ec * np.sin(earg)
    deul = (ec * ek * np.cos(earg)) * dphi[:, None]
    roll, pitch, yaw = eul.T
    droll, dpitch, dyaw = deul.T
    w = np.stack(
        [
            droll - np.sin(pitch) * dyaw,
            np.cos(roll) * dpitch + np.sin(roll) * np.cos(pitch) * dyaw,
            -np.sin(roll) * dpitch + np.cos(roll) * np.cos(pitch) * dyaw,
        ],
        axis=1,
    )
    rot = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1))
    return p, v, a, rot, w


def synthetic_flight(
    seed: int,
    duration: float,
    config: EkfConfig,
    *,
    hover: float = 2.0,
    gyro_bias: np.ndarray | None = None,
    accel_bias: np.ndarray | None = None,
    bias_std: tuple[float, float] = (5e-4, 0.05),
    floor_z: float = 0.0,
) -> Flight:
    """Seeded truth and sensor messages for ``duration`` seconds at 200 Hz.

    Biases: given, or drawn from N(0, bias_std^2) per axis; both then random-walk with the
    config's densities. Noise: the config's densities (per sample std = density sqrt(rate)).
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration / IMU_DT)) + 1
    t = np.arange(n) * IMU_DT
    p, v, a, rot, w = _truth(t, hover)
    rate = 1.0 / IMU_DT
    bg0 = rng.normal(0.0, bias_std[0], 3) if gyro_bias is None else np.asarray(gyro_bias)
    ba0 = rng.normal(0.0, bias_std[1], 3) if accel_bias is None else np.asarray(accel_bias)
    bg = bg0 + np.cumsum(
        rng.normal(0.0, config.gyro_bias_random_walk * math.sqrt(IMU_DT), (n, 3)), axis=0
    )
    ba = ba0 + np.cumsum(
        rng.normal(0.0, config.accel_bias_random_walk * math.sqrt(IMU_DT), (n, 3)), axis=0
    )
    rmat = rot.as_matrix()
    specific = np.einsum("nji,nj->ni", rmat, a + np.array([0.0, 0.0, config.gravity]))
    gyro = w + bg + rng.normal(0.0, config.gyro_noise_density * math.sqrt(rate), (n, 3))
    accel = specific + ba + rng.normal(0.0, config.accel_noise_density * math.sqrt(rate), (n, 3))
    q = rot.as_quat()
    x = np.concatenate([p, v, q, bg, ba], axis=1)
    imu = [ImuSample(float(t[k]), gyro[k], accel[k]) for k in range(n)]
    field_b = np.einsum("nji,j->ni", rmat, FIELD_W)
    compass = {
        k: CompassReading(float(t[k]), field_b[k] + rng.normal(0.0, config.compass_field_std, 3))
        for k in range(0, n, COMPASS_EVERY)
    }
    ranges = (p[:, 2] - floor_z) / rmat[:, 2, 2]
    altimeter = {}
    for k in range(2, n, ALTIMETER_EVERY):
        r = float(ranges[k] + rng.normal(0.0, config.altimeter_std))
        if not RANGE_LIMITS[0] <= r <= RANGE_LIMITS[1]:
            r = math.nan
        altimeter[k] = RangeReading(float(t[k]), r, *RANGE_LIMITS)
    yaw = rot.as_euler("ZYX")[:, 0]
    cov = np.diag(POSE_STD**2)
    pose = {
        k: PoseMeasurement(
            float(t[k]),
            np.array([p[k, 0], p[k, 1], yaw[k]]) + rng.normal(0.0, POSE_STD),
            cov,
        )
        for k in range(POSE_EVERY, n, POSE_EVERY)
    }
    return Flight(t, x, imu, compass, altimeter, pose)


def initial_covariance() -> np.ndarray:
    """(15, 15) prior of the consistency runs (errors are drawn from it).

    Attitude and gyro bias at the accuracy of the at-rest alignment (a few mrad, <1 mrad/s);
    with 10 mrad attitude errors the first-order vertical channel (g dtheta^2 / 2 is ignored)
    turns overconfident while the altimeter pins the vertical acceleration (docs/ekf.md).
    """
    std = np.concatenate(
        [np.full(3, 0.05), np.full(3, 0.05), np.full(3, 0.003), np.full(3, 5e-4), np.full(3, 0.05)]
    )
    return np.diag(std**2)


def start_filter(
    flight: Flight, config: EkfConfig, P0: np.ndarray, rng: np.random.Generator | None
) -> ErrorStateEkf:
    """A filter started at the flight's first sample, its error drawn from P0 (biases: zero)."""
    ekf = ErrorStateEkf(config)
    x0 = flight.x[0]
    e = np.zeros(15) if rng is None else rng.multivariate_normal(np.zeros(15), P0)
    q_est = (Rotation.from_quat(x0[6:10]) * Rotation.from_rotvec(-e[6:9])).as_quat()
    ekf.initialize(
        flight.t[0],
        x0[0:3] - e[0:3],
        x0[3:6] - e[3:6],
        q_est,
        P0,
        gyro_bias=np.zeros(3),
        accel_bias=np.zeros(3),
        imu=flight.imu[0],
    )
    return ekf


def run_filter(
    ekf: ErrorStateEkf,
    flight: Flight,
    *,
    pose_latency: int = 0,
    restamp_late_poses: bool = False,
    every: int = 20,
    on_pose=None,
    on_imu=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feed a flight to the filter; poses arrive ``pose_latency`` IMU samples after their stamp.

    ``restamp_late_poses`` gives a late pose its arrival time as stamp (fused as if current);
    ``on_pose(ekf, accepted)`` is called after each pose, ``on_imu(ekf, k)`` after IMU sample k.
    Returns the IMU indices sampled every ``every`` steps, the (m, 15) errors and (m, 15, 15)
    covariances there.
    """
    idx, errors, covs = [], [], []
    for k in range(1, len(flight.imu)):
        ekf.add_imu(flight.imu[k])
        if on_imu is not None:
            on_imu(ekf, k)
        if k in flight.compass:
            ekf.add_compass(flight.compass[k])
        if k in flight.altimeter:
            ekf.add_range(flight.altimeter[k])
        scan = k - pose_latency
        if scan in flight.pose:
            meas = flight.pose[scan]
            if restamp_late_poses:
                meas = PoseMeasurement(flight.t[k], meas.pose, meas.covariance)
            accepted = ekf.add_pose(meas)
            if on_pose is not None:
                on_pose(ekf, accepted)
        if k % every == 0:
            idx.append(k)
            errors.append(state_error(flight.x[k], ekf.state))
            covs.append(ekf.covariance)
    return np.array(idx), np.array(errors), np.array(covs)


def _nees(errors: np.ndarray, covs: np.ndarray, dims: np.ndarray) -> np.ndarray:
    e = errors[..., dims]
    c = covs[..., dims[:, None], dims[None, :]]
    return np.einsum("...i,...i->...", e, np.linalg.solve(c, e[..., None])[..., 0])


def test_nees_and_nis_are_consistent_over_seeds() -> None:
    """Average NEES (full 15 states and position+yaw) and pose NIS inside 95 % chi2 bounds."""
    config = EkfConfig()
    P0 = initial_covariance()
    seeds, duration = 20, 15.0
    full, posyaw, nis = [], [], []
    for seed in range(seeds):
        flight = synthetic_flight(seed, duration, config)
        ekf = start_filter(flight, config, P0, np.random.default_rng(1000 + seed))

        def record(f: ErrorStateEkf, accepted: bool) -> None:
            nis.append(f.last_update["pose"].nis)

        _, errors, covs = run_filter(ekf, flight, pose_latency=12, on_pose=record)
        full.append(_nees(errors, covs, np.arange(15)))
        # position and yaw: yaw error ~ world-z attitude error; use body dtheta_z at small tilt
        posyaw.append(_nees(errors, covs, np.array([0, 1, 2, 8])))
        assert ekf.health.pose.accepted >= 0.98 * len(flight.pose)
    full_avg = np.mean(full, axis=0)  # (times,) average over seeds
    posyaw_avg = np.mean(posyaw, axis=0)
    for avg, dof in ((full_avg, 15), (posyaw_avg, 4)):
        lo = chi2.ppf(0.025, dof * seeds) / seeds
        hi = chi2.ppf(0.975, dof * seeds) / seeds
        inside = np.mean((avg >= lo) & (avg <= hi))
        assert lo <= avg.mean() <= hi, (dof, avg.mean(), lo, hi)
        assert inside >= 0.8, (dof, inside)  # measured: 98 % (15 dof), 85 % (4 dof)
    nis_arr = np.array(nis)
    m = nis_arr.size
    lo, hi = chi2.ppf(0.025, 3 * m) / m, chi2.ppf(0.975, 3 * m) / m
    assert lo <= nis_arr.mean() <= hi, (nis_arr.mean(), lo, hi)
