"""Known-answer tests of the error-state EKF: helpers, Jacobians, gating, late fusion, start-up."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from scipy.spatial.transform import Rotation
from test_nav_ekf_consistency import (
    FIELD_W,
    IMU_DT,
    initial_covariance,
    run_filter,
    start_filter,
    synthetic_flight,
)

from nav import ekf_models as em
from nav.ekf import EkfConfig, ErrorStateEkf
from nav.msgs import CompassReading, ImuSample, PoseMeasurement, RangeReading

RNG = np.random.default_rng(7)


def _state(roll: float = 0.2, pitch: float = -0.15, yaw: float = 2.0) -> np.ndarray:
    x = np.zeros(16)
    x[0:3] = [1.0, 2.0, 1.3]
    x[3:6] = [0.3, -0.2, 0.1]
    x[6:10] = em.quat_from_euler(roll, pitch, yaw)
    x[10:13] = [0.01, -0.02, 0.03]
    x[13:16] = [0.1, -0.1, 0.05]
    return x


# --------------------------------------------------------------------------- helpers vs scipy


def test_quaternion_helpers_match_scipy() -> None:
    for _ in range(20):
        a, b = Rotation.random(2, random_state=RNG)
        qa, qb = a.as_quat(), b.as_quat()
        np.testing.assert_allclose(
            np.abs(em.quat_multiply(qa, qb) @ (a * b).as_quat()), 1.0, atol=1e-12
        )
        np.testing.assert_allclose(em.quat_to_matrix(qa), a.as_matrix(), atol=1e-12)
        v = RNG.normal(0.0, 1.0, 3)
        np.testing.assert_allclose(
            em.quat_to_matrix(em.quat_from_rotvec(v)),
            Rotation.from_rotvec(v).as_matrix(),
            atol=1e-12,
        )
        np.testing.assert_allclose(em.rotvec_from_quat(qa), a.as_rotvec(), atol=1e-9)
        yaw, pitch, roll = a.as_euler("ZYX")
        np.testing.assert_allclose(
            em.quat_to_matrix(em.quat_from_euler(roll, pitch, yaw)), a.as_matrix(), atol=1e-12
        )
        np.testing.assert_allclose(
            em.euler_from_matrix(a.as_matrix()), (roll, pitch, yaw), atol=1e-9
        )
    assert em.wrap_angle(3.5 * math.pi) == pytest.approx(-0.5 * math.pi)


# --------------------------------------------------------------------------- Jacobians


def _numeric_jacobian(fn, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """d fn(x (+) dx) / d dx by central differences."""
    cols = []
    for i in range(15):
        d = np.zeros(15)
        d[i] = eps
        cols.append((fn(em.inject_error(x, d)) - fn(em.inject_error(x, -d))) / (2 * eps))
    return np.array(cols).T


def test_transition_matrix_matches_finite_differences() -> None:
    x = _state()
    g0, a0 = np.array([0.3, -0.5, 0.8]), np.array([1.0, -0.5, 9.5])
    g1, a1 = g0 + 0.1, a0 + 0.2
    dt, Q = 0.005, np.zeros((15, 15))
    x1, F = em.transition(x, g0, a0, g1, a1, dt, 9.81)
    np.testing.assert_array_equal(em.predict(x, np.eye(15), g0, a0, g1, a1, dt, Q)[0], x1)

    def propagated_error(xp: np.ndarray) -> np.ndarray:
        return em.state_error(em.predict(xp, np.eye(15), g0, a0, g1, a1, dt, Q)[0], x1)

    numeric = _numeric_jacobian(propagated_error, x)
    # F is first order in dt: the dt^2 terms (dp/dtheta, dv/dbg, ...) are left out
    np.testing.assert_allclose(F, numeric, atol=3.0 * dt * dt * 10.0)
    # the dominant coupling (g dt ~ 0.05) agrees to 0.2 %
    np.testing.assert_allclose(F[3:6, 6:9], numeric[3:6, 6:9], atol=1e-4)


def test_compiled_covariance_steps_match_filterpy() -> None:
    x = _state()
    A = RNG.normal(0.0, 0.1, (15, 15))
    P = A @ A.T + initial_covariance()
    Q = em.process_noise(0.005, 2e-3, 3e-2, 1e-5, 1e-4)
    g0, a0 = np.array([0.3, -0.5, 0.8]), np.array([1.0, -0.5, 9.5])
    _, F = em.transition(x, g0, a0, g0 + 0.1, a0 + 0.2, 0.005, 9.81)
    _, P_filterpy = kf_predict(np.zeros(15), P, F, Q)
    np.testing.assert_allclose(em.propagate_covariance(P, F, Q), P_filterpy, rtol=1e-13)
    # the gate's S, K and NIS, and the Joseph update of every measurement size
    for m in (1, 2, 3, 4):
        H = RNG.normal(0.0, 1.0, (m, 15))
        R = np.diag(RNG.uniform(0.01, 0.1, m))
        y = RNG.normal(0.0, 0.1, m)
        S, K, nis = em.innovation(P, y, H, R)
        S_ref = H @ P @ H.T + R
        np.testing.assert_allclose(S, S_ref, rtol=1e-13)
        np.testing.assert_allclose(K, P @ H.T @ np.linalg.inv(S_ref), rtol=1e-10)
        assert nis == pytest.approx(y @ np.linalg.solve(S_ref, y), rel=1e-12)
        x1, P1, dx = em.update(x, P, y, H, R, K)
        dx_ref, P_joseph = kf_update(np.zeros(15), P, y, R, H)
        np.testing.assert_allclose(dx, dx_ref, rtol=1e-10, atol=1e-15)
        G = np.eye(15)
        G[6:9, 6:9] -= 0.5 * np.array([[0, -dx[8], dx[7]], [dx[8], 0, -dx[6]], [-dx[7], dx[6], 0]])
        np.testing.assert_allclose(P1, G @ P_joseph @ G.T, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(em.state_error(x1, x), dx, atol=1e-12)


def test_measurement_jacobians_match_finite_differences() -> None:
    x = _state()
    r = em.quat_to_matrix(x[6:10])
    # pose: h = (px, py, yaw)
    _, H, _ = em.pose_model(x, np.zeros(3), np.eye(3))
    num = _numeric_jacobian(
        lambda xx: np.array([xx[0], xx[1], em.euler_from_matrix(em.quat_to_matrix(xx[6:10]))[2]]),
        x,
    )
    np.testing.assert_allclose(H, num, atol=1e-7)
    # altimeter: h = (z - floor) / R22
    _, H, _ = em.altimeter_model(x, 1.0, 0.2, 0.02)
    num = _numeric_jacobian(
        lambda xx: np.array([(xx[2] - 0.2) / em.quat_to_matrix(xx[6:10])[2, 2]]), x
    )
    np.testing.assert_allclose(H, num, atol=1e-7)
    # compass: the innovation for an estimate x (-) d of the true x is H d
    declination = 0.15
    field_w = np.array([20.0 * math.sin(declination), 20.0 * math.cos(declination), -40.0])
    field_b = r.T @ field_w
    _, H, _, horizontal = em.compass_model(x, field_b, declination, 0.3, 0.01)
    assert horizontal == pytest.approx(20.0)
    # the estimate x (+) e has error -e, so y(x (+) e) = -H e
    num = -_numeric_jacobian(lambda xx: em.compass_model(xx, field_b, declination, 0.3, 0.01)[0], x)
    np.testing.assert_allclose(H, num, atol=1e-6)
    # the tilt compensation matters: with a dipping field H has roll/pitch terms
    assert np.abs(H[0, 6:8]).max() > 0.5
    # rotor drag: h = -mu (R^T v)_xy + ba_xy; the estimate x (+) e has innovation -H e
    mu = (0.14, 0.2)
    _, H, _ = em.drag_model(x, np.zeros(2), mu, 1e-4)
    num = -_numeric_jacobian(lambda xx: em.drag_model(xx, np.zeros(2), mu, 1e-4)[0], x)
    np.testing.assert_allclose(H, num, atol=1e-7)
    assert np.abs(H[:, 6:9]).max() > 0.01  # the attitude turns v into the body frame


def test_yaw_jacobian_is_the_euler_rate_row() -> None:
    roll, pitch = 0.3, -0.2
    r = em.quat_to_matrix(em.quat_from_euler(roll, pitch, 1.0))
    np.testing.assert_allclose(
        em.yaw_jacobian(r),
        [0.0, math.sin(roll) / math.cos(pitch), math.cos(roll) / math.cos(pitch)],
    )


def test_update_matches_filterpy_and_injects_on_the_manifold() -> None:
    x = _state()
    P = initial_covariance() * 4.0
    y, H, R = em.pose_model(x, np.array([1.05, 1.97, 2.03]), np.diag([4e-4, 4e-4, 1e-4]))
    x1, P1, dx = em.update(x, P, y, H, R)
    # independent computation of the linear part
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(dx, K @ y, atol=1e-12)
    _, P_joseph = kf_update(np.zeros(15), P, y, R, H)
    G = np.eye(15)
    G[6:9, 6:9] -= 0.5 * np.array([[0, -dx[8], dx[7]], [dx[8], 0, -dx[6]], [-dx[7], dx[6], 0]])
    np.testing.assert_allclose(P1, G @ P_joseph @ G.T, atol=1e-15)
    np.testing.assert_allclose(em.state_error(x1, x), dx, atol=1e-12)
    assert np.linalg.norm(x1[6:10]) == pytest.approx(1.0)


def test_dead_reckoning_on_exact_imu_follows_the_truth() -> None:
    config = EkfConfig()
    quiet = replace(
        config,
        gyro_noise_density=0.0,
        accel_noise_density=0.0,
        gyro_bias_random_walk=0.0,
        accel_bias_random_walk=0.0,
    )
    flight = synthetic_flight(0, 12.0, quiet, gyro_bias=np.zeros(3), accel_bias=np.zeros(3))
    ekf = start_filter(flight, config, initial_covariance(), None)
    for sample in flight.imu[1:]:
        ekf.add_imu(sample)
    err = em.state_error(flight.x[-1], ekf.state)
    assert np.abs(err[0:3]).max() < 1e-3  # [m] after 12 s of pure integration
    assert np.abs(err[6:9]).max() < 1e-5  # [rad]


# --------------------------------------------------------------------------- filter behaviour


def test_gyro_bias_recovered_within_ten_percent_after_30_s() -> None:
    config = EkfConfig()
    bias = np.full(3, 0.01)  # [rad/s]
    flight = synthetic_flight(
        3, 30.0, config, gyro_bias=bias, accel_bias=np.array([0.03, -0.02, 0.04])
    )
    P0 = initial_covariance()
    P0[9:12, 9:12] = np.eye(3) * 0.02**2  # bias unknown: zero estimate, 20 mrad/s std
    ekf = start_filter(flight, config, P0, None)
    run_filter(ekf, flight)
    estimated = ekf.state[10:13]
    true_now = flight.x[-1, 10:13]
    assert np.all(np.abs(estimated - true_now) < 0.1 * np.abs(bias)), estimated
    assert ekf.health.healthy


def test_gating_rejects_injected_outliers_and_counts_them() -> None:
    config = EkfConfig()
    flight = synthetic_flight(4, 8.0, config)
    pose_outliers = {60, 100}  # IMU indices of scans turned into 2 m jumps
    compass_outliers = {400, 800}  # 90 deg spikes
    for k in pose_outliers:
        m = flight.pose[k]
        flight.pose[k] = PoseMeasurement(m.stamp, m.pose + np.array([2.0, 0.0, 0.0]), m.covariance)
    rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    for k in compass_outliers:
        c = flight.compass[k]
        flight.compass[k] = CompassReading(c.stamp, rz @ c.field)
    ekf = start_filter(flight, config, initial_covariance(), None)
    verdicts: dict[float, bool] = {}

    def record(f: ErrorStateEkf, accepted: bool) -> None:
        verdicts[f.last_update["pose"].stamp] = accepted

    compass_verdicts = {}
    add_compass = ekf.add_compass

    def spy_compass(reading: CompassReading) -> bool:
        compass_verdicts[reading.stamp] = add_compass(reading)
        return compass_verdicts[reading.stamp]

    ekf.add_compass = spy_compass  # type: ignore[method-assign]
    run_filter(ekf, flight, pose_latency=10, on_pose=record)
    h = ekf.health
    for k in pose_outliers:
        assert verdicts[flight.t[k]] is False
    for k in compass_outliers:
        assert compass_verdicts[flight.t[k]] is False
    assert h.pose.rejected >= len(pose_outliers) and h.compass.rejected >= len(compass_outliers)
    # the normal ones pass (a 0.997 gate rejects ~0.3 % of good data)
    assert h.pose.rejected - len(pose_outliers) <= 1
    assert h.compass.rejected - len(compass_outliers) <= 3
    assert h.pose.accepted + h.pose.rejected == len(verdicts) == len(flight.pose) - 1  # last: late
    assert h.compass.accepted + h.compass.rejected == len(flight.compass) - 1  # k = 0: initial
    assert h.pose.last_nis == pytest.approx(ekf.last_update["pose"].nis)
    assert h.healthy


def test_consecutive_rejections_make_the_sensor_and_filter_unhealthy() -> None:
    config = EkfConfig(max_consecutive_rejections=3)
    flight = synthetic_flight(5, 3.0, config)
    ekf = start_filter(flight, config, initial_covariance(), None)
    n_bad = 0
    for k in range(1, len(flight.imu)):
        ekf.add_imu(flight.imu[k])
        if k in flight.compass:
            ekf.add_compass(flight.compass[k])
        if k in flight.altimeter:
            ekf.add_range(flight.altimeter[k])
        if k in flight.pose:
            m = flight.pose[k]
            if 200 <= k < 300:  # five 2 m jumps in a row
                m = PoseMeasurement(m.stamp, m.pose + np.array([0.0, 2.0, 0.0]), m.covariance)
                n_bad += 1
            ekf.add_pose(m)
            if k == 280:
                assert not ekf.health.pose.healthy and not ekf.health.healthy
                assert ekf.health.compass.healthy
                assert not ekf.estimate().healthy
    h = ekf.health
    assert h.pose.healthy and h.healthy  # good poses came back
    assert h.pose.rejected == n_bad == 5


def test_missing_pose_stream_times_out() -> None:
    config = EkfConfig(pose_timeout=0.5)
    flight = synthetic_flight(6, 2.0, config)
    flight.pose = {}
    ekf = start_filter(flight, config, initial_covariance(), None)
    run_filter(ekf, flight)
    assert not ekf.health.pose.healthy and not ekf.health.healthy
    assert ekf.health.compass.healthy and ekf.health.altimeter.healthy
    lenient = replace(config, required_sensors=("compass", "altimeter"))
    ekf2 = start_filter(flight, lenient, initial_covariance(), None)
    run_filter(ekf2, flight)
    assert ekf2.health.healthy

    # scans with nothing in range (skip_pose at 10 Hz) keep the stream usable: the filter
    # dead-reckons, healthy while its horizontal std stays below max_horizontal_std
    def open_space_scans(ekf: ErrorStateEkf, k: int) -> None:
        if k % 20 == 0:  # 10 Hz
            ekf.skip_pose(flight.t[k])

    ekf3 = start_filter(flight, config, initial_covariance(), None)
    run_filter(ekf3, flight, on_imu=open_space_scans)
    h = ekf3.health
    assert h.pose.healthy and h.healthy and h.pose.skipped == (len(flight.imu) - 1) // 20
    assert h.pose.accepted == 0 and math.sqrt(ekf3.covariance[0, 0]) > 0.05  # it grew
    tight = replace(config, max_horizontal_std=0.05)
    ekf4 = start_filter(flight, tight, initial_covariance(), None)
    run_filter(ekf4, flight, on_imu=open_space_scans)
    assert ekf4.health.pose.healthy and not ekf4.health.healthy


def test_altimeter_out_of_range_or_tilted_is_not_fused() -> None:
    config = EkfConfig()
    flight = synthetic_flight(8, 1.0, config)
    ekf = start_filter(flight, config, initial_covariance(), None)
    for k in range(1, 11):
        ekf.add_imu(flight.imu[k])
    x_before, p_before = ekf.state, ekf.covariance
    # no return, below min, above max (stamps within half an IMU period: fused as current)
    for dt, range_m in ((-2e-3, math.nan), (-1e-3, 0.05), (0.0, 3.5)):
        assert not ekf.add_range(RangeReading(ekf.stamp + dt, range_m, 0.1, 3.0))
    h = ekf.health.altimeter
    assert h.accepted == 0 and h.rejected == 0 and h.skipped == 3
    np.testing.assert_array_equal(ekf.state, x_before)
    np.testing.assert_array_equal(ekf.covariance, p_before)
    assert h.healthy  # out of range is not a fault (on the ground, above the range)
    # a valid range is fused ...
    assert ekf.add_range(RangeReading(ekf.stamp + 1e-4, 1.0, 0.1, 3.0))
    assert ekf.health.altimeter.accepted == 1
    # ... but not when the estimate is tilted beyond the limit
    tilted = ErrorStateEkf(config)
    tilted.initialize(
        0.0,
        np.array([0, 0, 1.0]),
        np.zeros(3),
        em.quat_from_euler(0.7, 0.0, 0.0),
        initial_covariance(),
    )
    assert not tilted.add_range(RangeReading(0.0, 1.3, 0.1, 3.0))
    assert tilted.health.altimeter.skipped == 1 and tilted.health.altimeter.accepted == 0


def test_late_pose_fused_at_its_stamp_equals_on_time_fusion() -> None:
    config = EkfConfig()
    flight = synthetic_flight(9, 10.0, config)
    latency = 12  # [IMU samples] 60 ms
    runs = {}
    for name, lat, restamp in (
        ("on_time", 0, False),
        ("late", latency, False),
        ("as_current", latency, True),
    ):
        ekf = start_filter(flight, config, initial_covariance(), None)
        idx, errors, _ = run_filter(
            ekf, flight, pose_latency=lat, restamp_late_poses=restamp, every=1
        )
        runs[name] = (idx, errors, ekf)
    idx, e_on, _ = runs["on_time"]
    _, e_late, ekf_late = runs["late"]
    _, e_cur, _ = runs["as_current"]
    # right after a late pose arrives both filters have seen the same data: same state
    arrivals = np.array([k + latency for k in flight.pose if k + latency <= idx[-1]]) - 1
    np.testing.assert_allclose(e_late[arrivals], e_on[arrivals], atol=1e-9)
    # fused as if it were current it is clearly worse (the vehicle moves ~7 cm in 60 ms)
    moving = idx * IMU_DT > 4.0
    rmse = {
        n: np.sqrt(np.mean(e[moving][:, 0:2] ** 2))
        for n, e in (("late", e_late), ("as_current", e_cur))
    }
    assert rmse["as_current"] > 2.0 * rmse["late"], rmse
    assert ekf_late.health.pose.accepted == len(arrivals)
    assert any(d.late for d in ekf_late.last_update.values())


def test_too_old_and_out_of_order_measurements_are_rejected_and_counted() -> None:
    config = EkfConfig(history_s=0.2)
    flight = synthetic_flight(10, 2.0, config)
    ekf = start_filter(flight, config, initial_covariance(), None)
    for k in range(1, 201):
        ekf.add_imu(flight.imu[k])  # filter at 1.0 s
    cov = np.diag([4e-4, 4e-4, 1e-4])
    truth = flight.x
    yaw = Rotation.from_quat(truth[:, 6:10]).as_euler("ZYX")[:, 0]

    def pose_at(k: int) -> PoseMeasurement:
        return PoseMeasurement(flight.t[k], np.array([truth[k, 0], truth[k, 1], yaw[k]]), cov)

    x_before = ekf.state
    assert not ekf.add_pose(pose_at(100))  # 0.5 s old > 0.2 s history
    assert ekf.health.pose.too_old == 1
    np.testing.assert_array_equal(ekf.state, x_before)
    assert ekf.add_pose(pose_at(180))  # 0.1 s late: fused by replay
    assert not ekf.add_pose(pose_at(170))  # older than the last pose: out of order
    h = ekf.health.pose
    assert (h.accepted, h.too_old, h.out_of_order) == (1, 1, 1)


def test_initialize_at_rest_recovers_level_heading_and_gyro_bias() -> None:
    config = EkfConfig(declination=0.1)
    rng = np.random.default_rng(11)
    roll, pitch, yaw = 0.04, -0.03, 1.2
    bg = np.array([0.01, -0.02, 0.005])  # [rad/s]
    ba = np.array([0.0, 0.0, 0.08])  # [m/s^2] along gravity: separable at rest
    r = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    rate, duration = 200.0, 2.0
    n = int(rate * duration)
    f = r.T @ np.array([0.0, 0.0, config.gravity]) + ba
    imu = [
        ImuSample(
            k / rate,
            bg + rng.normal(0.0, config.gyro_noise_density * math.sqrt(rate), 3),
            f + rng.normal(0.0, config.accel_noise_density * math.sqrt(rate), 3),
        )
        for k in range(n)
    ]
    field_w = np.array([20.0 * math.sin(0.1), 20.0 * math.cos(0.1), -40.0])
    compass = [
        CompassReading(k / 50.0, r.T @ field_w + rng.normal(0.0, config.compass_field_std, 3))
        for k in range(int(50 * duration))
    ]
    ekf = ErrorStateEkf(config)
    ekf.initialize_at_rest(imu, compass, np.array([1.0, 2.0, 0.05]))
    est = ekf.estimate()
    e_roll, e_pitch, e_yaw = em.euler_from_matrix(em.quat_to_matrix(est.quaternion))
    assert abs(e_roll - roll) < 2e-3 and abs(e_pitch - pitch) < 2e-3  # [rad]
    assert abs(em.wrap_angle(e_yaw - yaw)) < 1e-2  # [rad]
    np.testing.assert_allclose(ekf.state[10:13], bg, atol=3e-4)
    np.testing.assert_allclose(ekf.state[13:16], ba, atol=0.01)
    np.testing.assert_allclose(est.velocity, 0.0)
    np.testing.assert_allclose(est.angular_velocity, imu[-1].gyro - ekf.state[10:13])
    assert est.stamp == imu[-1].stamp and est.covariance.shape == (15, 15)
    # the covariance covers the actual attitude error
    x_true = np.concatenate(
        [[1.0, 2.0, 0.05], np.zeros(3), Rotation.from_matrix(r).as_quat(), bg, ba]
    )
    e = em.state_error(x_true, ekf.state)
    P = ekf.covariance
    assert e[6:9] @ np.linalg.solve(P[6:9, 6:9], e[6:9]) < 14.2  # chi2(3) 0.997
    # then it runs: a second at rest keeps it level
    for k in range(1, 201):
        s = ImuSample(imu[-1].stamp + k / rate, bg, f)
        ekf.add_imu(s)
    assert np.linalg.norm(ekf.estimate().velocity) < 0.01


def test_bad_inputs_raise() -> None:
    ekf = ErrorStateEkf(EkfConfig())
    with pytest.raises(RuntimeError):
        ekf.add_imu(ImuSample(0.0, np.zeros(3), np.array([0, 0, 9.81])))
    with pytest.raises(ValueError):
        ekf.initialize(0.0, np.zeros(3), np.zeros(3), np.array([0, 0, 0, 1.0]), np.eye(3))
    with pytest.raises(ValueError):
        EkfConfig(gate_probability=1.5)
    with pytest.raises(ValueError):
        EkfConfig(required_sensors=("gps",))
    ekf.initialize(1.0, np.zeros(3), np.zeros(3), np.array([0, 0, 0, 1.0]), np.eye(15))
    with pytest.raises(ValueError):
        ekf.add_imu(ImuSample(0.5, np.zeros(3), np.array([0, 0, 9.81])))


def test_field_constant_matches_the_compass_convention() -> None:
    # W +y is map north; a vehicle facing north (yaw = pi/2) sees the field on its +x axis
    r = em.quat_to_matrix(em.quat_from_euler(0.0, 0.0, 0.5 * math.pi))
    b = r.T @ FIELD_W
    assert b[0] == pytest.approx(20.0) and abs(b[1]) < 1e-12


def test_fading_memory_is_bounded_over_a_long_run_of_rejections() -> None:
    # aliased poses 20 m off for 3 s in a row (a front end locked onto the wrong rack bay):
    # P grows by 4x per rejection from the 3rd on, but by at most max_inflation in all, so
    # the filter never grows uncertain enough to take the alias (unbounded, it did)
    for cap, takes_alias in ((EkfConfig().max_inflation, False), (1e30, True)):
        config = EkfConfig(max_consecutive_rejections=100, max_inflation=cap)
        flight = synthetic_flight(5, 6.0, config)
        for k in range(200, 800):
            if k in flight.pose:
                m = flight.pose[k]
                flight.pose[k] = PoseMeasurement(m.stamp, m.pose + np.array([20.0, 0.0, 0.0]),
                                                 m.covariance)  # fmt: skip
        ekf = start_filter(flight, config, initial_covariance(), None)
        idx, errors, _ = run_filter(ekf, flight, every=1)
        worst = float(np.abs(errors[idx < 800, 0]).max())
        assert (worst > 5.0) == takes_alias, (cap, worst)


def _drag_cruise(mu: float, speed: float, duration: float, rng: np.random.Generator):
    """IMU samples of level cruise along W x at constant ``speed`` [m/s] with linear drag
    ``mu`` [1/s] on body x: the thrust tilt that balances drag and gravity, solved here.
    Returns (quaternion (4,), samples) with accel noise at the EKF's default density."""
    from scipy.optimize import brentq

    g = 9.81

    # pitch th (nose down for +x): f_B = (-mu v cos th, 0, T) with R_y(th) f_B = (0, 0, g)
    def residual(th: float) -> float:
        fx = -mu * speed * math.cos(th)
        thrust = -fx * math.cos(th) / math.sin(th)
        return -fx * math.sin(th) + thrust * math.cos(th) - g

    th = brentq(residual, 1e-6, 0.5)
    fx = -mu * speed * math.cos(th)
    thrust = -fx * math.cos(th) / math.sin(th)
    quat = Rotation.from_euler("y", th).as_quat()
    sigma = EkfConfig().accel_noise_density / math.sqrt(IMU_DT)
    samples = []
    for k in range(int(round(duration / IMU_DT)) + 1):
        accel = np.array([fx, 0.0, thrust]) + rng.normal(0.0, sigma, 3)
        samples.append(ImuSample(k * IMU_DT, np.zeros(3), accel))
    return quat, samples


@pytest.mark.parametrize("drag_fusion", [True, False])
def test_rotor_drag_fusion_pulls_a_velocity_error_back(drag_fusion: bool) -> None:
    # after a well-aided phase the accel bias is known (2 mm/s^2); the velocity is 0.3 m/s off
    # and no pose arrives (a corridor the laser cannot see along): 10 s of drag readings alone
    mu, speed = 0.14, 1.0
    quat, samples = _drag_cruise(mu, speed, 10.0, np.random.default_rng(3))
    cfg = EkfConfig(drag_per_mass=(mu, mu) if drag_fusion else (0.0, 0.0))
    ekf = ErrorStateEkf(cfg)
    P0 = np.diag([0.01**2] * 3 + [0.3**2] * 3 + [0.003**2] * 3 + [1e-4**2] * 3 + [0.002**2] * 3)
    ekf.initialize(0.0, np.array([0.0, 0.0, 1.0]), np.array([speed - 0.3, 0.0, 0.0]), quat, P0,
                   imu=samples[0])  # fmt: skip
    for s in samples[1:]:
        ekf.add_imu(s)
    err = abs(ekf.state[3] - speed)
    if drag_fusion:
        # bound: the bias uncertainty seen as velocity, 0.002 / 0.14 = 0.014 m/s, plus noise
        assert err < 0.05, err
        assert ekf.last_update["drag"].accepted
    else:
        assert err > 0.25, err  # nothing observes the velocity


def test_compass_heading_is_the_readings_own_tilt_compensated_yaw() -> None:
    # the filter believes yaw 0.3 with the true roll and pitch; the field read at yaw 0.5:
    # the reading's own heading is 0.5, whatever the filter's yaw
    roll, pitch = 0.08, -0.05
    ekf = ErrorStateEkf(EkfConfig(declination=0.0))
    q_est = em.quat_from_euler(roll, pitch, 0.3)
    ekf.initialize(0.0, np.zeros(3), np.zeros(3), q_est, np.eye(15) * 1e-4)
    r_true = em.quat_to_matrix(em.quat_from_euler(roll, pitch, 0.5))
    yaw, std = ekf.compass_heading(CompassReading(0.0, r_true.T @ FIELD_W))
    assert yaw == pytest.approx(0.5, abs=1e-9)
    cfg = EkfConfig()
    expected = math.hypot(cfg.compass_heading_std, cfg.compass_field_std / 20.0)  # |u_xy| 20
    assert std == pytest.approx(expected, rel=1e-3)
    # no usable horizontal field: no heading
    assert ekf.compass_heading(CompassReading(0.0, np.array([0.0, 0.0, -40.0]))) is None


@pytest.mark.parametrize("consider_std", [1.0, 0.0])
def test_pose_update_leaves_a_degenerate_direction_alone(consider_std: float) -> None:
    """A scan matched along an aisle: its position std is capped (10 m) along a direction
    1.1 deg off the filter's uncertain x axis. A 2 cm innovation across the aisle must move
    y, and with the consider update neither x nor vx (without it x jumps by 15 cm)."""
    config = replace(EkfConfig(), pose_consider_std=consider_std)
    ekf = ErrorStateEkf(config)
    P = np.diag(np.r_[0.3**2, 0.01**2, 0.01**2, [0.1**2] * 3, [0.01**2] * 3, [1e-6] * 6])
    P[0, 3] = P[3, 0] = 0.5 * 0.3 * 0.1  # position and velocity along x correlated
    ekf.initialize(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0, 0, 0, 1.0]), P)
    tilt = 0.02  # [rad]
    d = np.array([math.cos(tilt), math.sin(tilt)])
    cov = np.diag([1e-4, 1e-4, 1e-6])
    cov[:2, :2] += 10.0**2 * np.outer(d, d)
    assert ekf.add_pose(PoseMeasurement(0.0, np.array([0.0, 0.02, 0.0]), cov))
    x = ekf.state
    assert x[1] > 0.005  # across the aisle: y moves toward the measurement
    if consider_std > 0:
        assert abs(float(d @ x[0:2])) < 1e-9 and abs(float(d @ (x[3:5] - [1.0, 0.0]))) < 1e-9
        assert ekf.covariance[0, 0] == pytest.approx(0.3**2, rel=1e-3)  # not learnt
    else:
        assert x[0] < -0.05  # the leak the consider update removes: 15 cm here


def test_fading_memory_leaves_a_direction_the_refused_poses_do_not_see() -> None:
    """Hovering in a rack aisle along x (x std 0.3 m, across 1 cm): scan matches see only y
    (std 10 m along x) and say y is 0.1 m off, a jump the gate refuses. The fading memory
    must open the gate across the aisle without touching x: multiplying all of P by 4 per
    refusal took x past max_horizontal_std (1 m) and the filter reported itself unhealthy."""
    config = EkfConfig()
    ekf = ErrorStateEkf(config)
    P = np.diag(np.r_[0.3**2, 0.01**2, 0.01**2, [0.01**2] * 3, [0.003**2] * 3, [1e-6] * 6])
    ekf.initialize(0.0, np.zeros(3), np.zeros(3), np.array([0, 0, 0, 1.0]), P)
    cov = np.diag([10.0**2, 0.01**2, 1e-4])
    hover = ImuSample(0.0, np.zeros(3), np.array([0.0, 0.0, config.gravity]))
    verdicts = []
    for k in range(1, 11):
        t = 0.025 * k
        for j in range(5):
            ekf.add_imu(replace(hover, stamp=t - 0.005 * (4 - j)))
        verdicts.append(ekf.add_pose(PoseMeasurement(t, np.array([0.0, 0.1, 0.0]), cov)))
        assert ekf.estimate().healthy, k
        assert math.sqrt(ekf.covariance[0, 0]) < 0.31, k  # along the aisle: not inflated
    first = verdicts.index(True)
    assert 3 <= first <= 7 and not any(verdicts[:first]), verdicts  # refused, then let in
    assert ekf.state[1] > 0.05  # across the aisle the estimate took the measurement


def _filter_at(roll: float, pitch: float, yaw: float) -> ErrorStateEkf:
    ekf = ErrorStateEkf(EkfConfig())
    ekf.initialize(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(3),
                   em.quat_from_euler(roll, pitch, yaw), np.eye(15) * 1e-4)  # fmt: skip
    return ekf


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw", "fused"),
    [
        (0.7, 0.0, 0.0, False),  # rolled 40 deg: beyond altimeter_max_tilt (30 deg)
        (0.0, 0.7, 0.0, False),  # pitched 40 deg: the same tilt, about the other axis
        (0.0, -0.7, 1.0, False),
        (0.0, 0.0, 1.2, True),  # level at any yaw: tilt 0
        (0.0, 0.0, -2.5, True),
        (0.3, 0.3, 0.5, True),  # cos(tilt) = cos(0.3)^2 = 0.913 > cos(30 deg) = 0.866
    ],
)
def test_the_altimeter_tilt_check_is_the_tilt_about_any_axis(roll, pitch, yaw, fused) -> None:
    """The tilt of body z from W z has cos(tilt) = R22 = cos(roll) cos(pitch), whatever the
    yaw: the range is fused only within altimeter_max_tilt."""
    ekf = _filter_at(roll, pitch, yaw)
    height = 1.0 / (np.cos(roll) * np.cos(pitch))  # the exact range: innovation 0
    assert ekf.add_range(RangeReading(0.0, height, 0.1, 3.0)) is fused
    h = ekf.health.altimeter
    assert (h.accepted, h.skipped) == ((1, 0) if fused else (0, 1))


def test_fading_memory_inflates_by_exactly_max_inflation_in_all() -> None:
    """Poses 100 m off are refused every time. From the inflate_after_rejections-th (3rd)
    rejection on, P is multiplied by inflation_factor (4) per rejection "up to max_inflation
    (256) in all": 4 inflations, 4^4 = 256, then no more. Without IMU samples nothing else
    changes P."""
    cfg = EkfConfig()
    defaults = (cfg.inflate_after_rejections, cfg.inflation_factor, cfg.max_inflation)
    assert defaults == (3, 4.0, 256.0)
    ekf = ErrorStateEkf(cfg)
    P0 = np.eye(15) * 1e-4
    ekf.initialize(0.0, np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), P0)
    cov = np.diag([0.01**2, 0.01**2, 1e-4])  # well constrained: no consider direction
    scale = []
    for k in range(1, 11):
        assert not ekf.add_pose(PoseMeasurement(0.01 * k, np.array([100.0, 0.0, 0.0]), cov))
        scale.append(ekf.covariance[0, 0] / P0[0, 0])
    np.testing.assert_allclose(scale, [1, 1, 4, 16, 64, 256, 256, 256, 256, 256], rtol=1e-12)
    np.testing.assert_allclose(ekf.covariance, 256.0 * P0, rtol=1e-12)
