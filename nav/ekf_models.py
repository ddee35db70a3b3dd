"""Pure math of the error-state EKF: quaternion helpers, IMU propagation, measurement models.

Everything here is a function of its arguments (filterpy style: ``predict(x, P, ...) -> x, P``);
the stateful filter with gating, health and delayed fusion is :mod:`nav.ekf`.

Nominal state ``x`` (16,), all in SI units::

    x[0:3]    p   position of the body origin in W [m]
    x[3:6]    v   velocity in W [m/s]
    x[6:10]   q   attitude world_from_body, quaternion [x, y, z, w] (Hamilton, scipy order)
    x[10:13]  bg  gyro bias in B [rad/s]
    x[13:16]  ba  accelerometer bias in B [m/s^2]

Error state ``dx`` (15,): ``dp, dv, dtheta, dbg, dba`` with the true state
``x_t = x (+) dx``: ``p_t = p + dp``, ``v_t = v + dv``, ``q_t = q (x) Exp(dtheta)`` (local,
body-frame attitude error, Solà 2017 sec. 5.3), ``bg_t = bg + dbg``, ``ba_t = ba + dba``.

The hot path (:func:`transition`, :func:`propagate_covariance`, :func:`innovation` and the
update's :func:`_correct`) is compiled (:mod:`nav.jit`): it runs at the IMU rate and again for
every step a late measurement replays, where numpy's per-call overhead on 15x15 arrays was
most of its cost.
"""

from __future__ import annotations

import math

import numpy as np

from nav.angles import wrap_angle, wrap_angle_f
from nav.jit import kernel

# Slices of the error state.
P_ = slice(0, 3)  # position error [m]
V_ = slice(3, 6)  # velocity error [m/s]
TH_ = slice(6, 9)  # attitude error, body frame [rad]
BG_ = slice(9, 12)  # gyro bias error [rad/s]
BA_ = slice(12, 15)  # accel bias error [m/s^2]

# --------------------------------------------------------------------------- quaternions


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a (x) b`` of two [x, y, z, w] quaternions (composition a after b)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    """``Exp(v)``: the unit quaternion [x, y, z, w] of rotation vector ``v`` (3,) [rad]."""
    vx, vy, vz = v
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-9:
        return _normalized(np.array([0.5 * vx, 0.5 * vy, 0.5 * vz, 1.0]))
    s = math.sin(0.5 * angle) / angle
    return np.array([s * vx, s * vy, s * vz, math.cos(0.5 * angle)])


def rotvec_from_quat(q: np.ndarray) -> np.ndarray:
    """``Log(q)``: the rotation vector (3,) [rad] of unit quaternion [x, y, z, w], angle <= pi."""
    qx, qy, qz, qw = q
    if qw < 0.0:
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    n = math.sqrt(qx * qx + qy * qy + qz * qz)
    if n < 1e-12:
        return np.array([2.0 * qx, 2.0 * qy, 2.0 * qz])
    angle = 2.0 * math.atan2(n, qw)
    return np.array([qx, qy, qz]) * (angle / n)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion [x, y, z, w]."""
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of unit quaternion [x, y, z, w] (world_from_body for the state)."""
    return np.array(_matrix_rows(*q))


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion [x, y, z, w] of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (Z-Y-X, angles in rad)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def euler_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] (Z-Y-X) of a (3, 3) rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def _normalized(q: np.ndarray) -> np.ndarray:
    return q / math.sqrt(float(q @ q))


@kernel
def _matrix_rows(x: float, y: float, z: float, w: float) -> tuple[tuple[float, ...], ...]:
    """Rows of the rotation matrix of [x, y, z, w] as float tuples (no numpy in the loop)."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
        (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
        (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
    )


@kernel
def _qmul_f(
    ax: float, ay: float, az: float, aw: float, bx: float, by: float, bz: float, bw: float
) -> tuple[float, float, float, float]:
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@kernel
def _exp_f(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-9:
        return 0.5 * vx, 0.5 * vy, 0.5 * vz, 1.0
    s = math.sin(0.5 * angle) / angle
    return s * vx, s * vy, s * vz, math.cos(0.5 * angle)


@kernel
def _unit_f(x: float, y: float, z: float, w: float) -> tuple[float, float, float, float]:
    """The quaternion (x, y, z, w) scaled to unit norm."""
    inv = 1.0 / math.sqrt(x * x + y * y + z * z + w * w)
    return x * inv, y * inv, z * inv, w * inv


# --------------------------------------------------------------------------- prediction


def process_noise(
    dt: float,
    gyro_noise_density: float,
    accel_noise_density: float,
    gyro_bias_random_walk: float,
    accel_bias_random_walk: float,
) -> np.ndarray:
    """Discrete process noise ``Q = Fi Qi Fi^T`` (15, 15) of one IMU step (Solà eq. 271).

    With the noise entering the velocity, attitude and the two biases directly (``Fi`` selects
    rows 3..15), ``Q`` is diagonal::

        Q = diag(0_3, Vi, Thetai, Omegai, Ai)
        Vi     = sigma_a^2  dt I3     velocity impulses        [m^2/s^2]
        Thetai = sigma_g^2  dt I3     attitude impulses        [rad^2]
        Omegai = sigma_bg^2 dt I3     gyro bias random walk    [rad^2/s^2]
        Ai     = sigma_ba^2 dt I3     accel bias random walk   [m^2/s^4]

    ``Vi`` is written in W and equals ``R Vi R^T`` because it is isotropic.

    Parameters
    ----------
    dt
        Step length [s].
    gyro_noise_density
        Gyro white noise sigma_g [rad/s/sqrt(Hz)].
    accel_noise_density
        Accelerometer white noise sigma_a [m/s^2/sqrt(Hz)].
    gyro_bias_random_walk
        sigma_bg [rad/s^2/sqrt(Hz)] (the bias's rate of change is white with this density).
    accel_bias_random_walk
        sigma_ba [m/s^3/sqrt(Hz)].
    """
    qv = accel_noise_density**2 * dt
    qt = gyro_noise_density**2 * dt
    qg = gyro_bias_random_walk**2 * dt
    qa = accel_bias_random_walk**2 * dt
    # (IMU stamps are sums of float periods: dt differs in the last bits from step to step, so
    # the filter's cache rarely hits and this runs at the IMU rate)
    return np.diag((0.0, 0.0, 0.0, qv, qv, qv, qt, qt, qt, qg, qg, qg, qa, qa, qa))


def predict(
    x: np.ndarray,
    P: np.ndarray,
    gyro0: np.ndarray,
    accel0: np.ndarray,
    gyro1: np.ndarray,
    accel1: np.ndarray,
    dt: float,
    Q: np.ndarray,
    gravity: float = 9.81,
) -> tuple[np.ndarray, np.ndarray]:
    """Propagate the nominal state and the error covariance over one IMU interval:
    :func:`transition`, then ``P1 = F P0 F^T + Q`` (:func:`propagate_covariance`).

    Parameters
    ----------
    x
        (16,) nominal state at the start of the interval (layout in the module docstring).
    P
        (15, 15) error covariance at the start of the interval.
    gyro0, accel0
        (3,) IMU sample at the start of the interval, in B [rad/s], [m/s^2] (specific force).
    gyro1, accel1
        (3,) IMU sample at the end of the interval, in B.
    dt
        Interval length [s] (> 0).
    Q
        (15, 15) discrete process noise for ``dt`` (:func:`process_noise`).
    gravity
        Magnitude of gravity [m/s^2]; W z is up, so g = (0, 0, -gravity).

    Returns
    -------
    x, P
        (16,) nominal state and (15, 15) covariance at the end of the interval.
    """
    x1, F = transition(x, gyro0, accel0, gyro1, accel1, dt, gravity)
    return x1, propagate_covariance(P, F, Q)


@kernel
def transition(
    x: np.ndarray,
    gyro0: np.ndarray,
    accel0: np.ndarray,
    gyro1: np.ndarray,
    accel1: np.ndarray,
    dt: float,
    gravity: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The nominal state at the end of one IMU interval and the error-state transition ``F``.

    Nominal state (Solà eq. 260, trapezoidal in the two samples bounding the interval):
    with ``w = (w0 + w1)/2 - bg`` and ``f_k = R_k (a_k - ba)``::

        q1 = q0 (x) Exp(w dt)                                     (body-frame increment)
        aW = (f_0 + f_1)/2 + g,        g = (0, 0, -gravity)         world acceleration
        p1 = p0 + v0 dt + aW dt^2 / 2
        v1 = v0 + aW dt
        bg, ba unchanged

    Error state (Solà eq. 269-270, local attitude error), ``dx1 = F dx0 + i`` with::

            | I   I dt   0             0      0      |
            | 0   I     -R0 [a]x dt    0     -R0 dt  |      a = (a0 + a1)/2 - ba  (body)
        F = | 0   0      Exp(w dt)^T  -I dt   0      |      R0 = R(q0)
            | 0   0      0             I      0      |
            | 0   0      0             0      I      |

    ``[a]x`` is the skew matrix of ``a``. The derivation: ``v_t' = R_t (a_m - ba_t) + g`` with
    ``R_t = R (I + [dtheta]x)`` and ``ba_t = ba + dba`` gives
    ``dv' = -R [a_m - ba]x dtheta - R dba``; the attitude error obeys
    ``dtheta' = -[w]x dtheta - dbg``, whose discrete transition is ``Exp(w dt)^T``.

    Arguments as :func:`predict` ((16,) ``x``, (3,) samples in B, ``dt`` [s], ``gravity``
    [m/s^2]); returns the (16,) state and the (15, 15) ``F``. A compiled kernel (it runs at
    the IMU rate and again for every step a late measurement replays).
    """
    bgx, bgy, bgz, bax, bay, baz = x[10], x[11], x[12], x[13], x[14], x[15]
    qx, qy, qz, qw = x[6], x[7], x[8], x[9]
    # bias-corrected mean rate and per-sample specific forces (body)
    wx = 0.5 * (gyro0[0] + gyro1[0]) - bgx
    wy = 0.5 * (gyro0[1] + gyro1[1]) - bgy
    wz = 0.5 * (gyro0[2] + gyro1[2]) - bgz
    f0x, f0y, f0z = accel0[0] - bax, accel0[1] - bay, accel0[2] - baz
    f1x, f1y, f1z = accel1[0] - bax, accel1[1] - bay, accel1[2] - baz
    # attitude: q1 = q0 (x) Exp(w dt)
    ex, ey, ez, ew = _exp_f(wx * dt, wy * dt, wz * dt)
    ux, uy, uz, uw = _qmul_f(qx, qy, qz, qw, ex, ey, ez, ew)
    nx, ny, nz, nw = _unit_f(ux, uy, uz, uw)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _matrix_rows(qx, qy, qz, qw)
    (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = _matrix_rows(nx, ny, nz, nw)
    awx = 0.5 * (r00 * f0x + r01 * f0y + r02 * f0z + s00 * f1x + s01 * f1y + s02 * f1z)
    awy = 0.5 * (r10 * f0x + r11 * f0y + r12 * f0z + s10 * f1x + s11 * f1y + s12 * f1z)
    awz = 0.5 * (r20 * f0x + r21 * f0y + r22 * f0z + s20 * f1x + s21 * f1y + s22 * f1z) - gravity
    hdt2 = 0.5 * dt * dt
    x1 = x.copy()
    x1[0] = x[0] + x[3] * dt + awx * hdt2
    x1[1] = x[1] + x[4] * dt + awy * hdt2
    x1[2] = x[2] + x[5] * dt + awz * hdt2
    x1[3] = x[3] + awx * dt
    x1[4] = x[4] + awy * dt
    x1[5] = x[5] + awz * dt
    x1[6], x1[7], x1[8], x1[9] = nx, ny, nz, nw
    # error-state transition F
    ax_ = 0.5 * (f0x + f1x)
    ay_ = 0.5 * (f0y + f1y)
    az_ = 0.5 * (f0z + f1z)
    m = -dt
    F = np.eye(15)
    # F[3:6, 6:9] = -R0 [a]x dt: the columns of R0 [a]x are az R[:,1] - ay R[:,2],
    # ax R[:,2] - az R[:,0], ay R[:,0] - ax R[:,1]
    rows = ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))
    for i in range(3):
        c0, c1, c2 = rows[i]
        F[3 + i, 6] = m * (az_ * c1 - ay_ * c2)
        F[3 + i, 7] = m * (ax_ * c2 - az_ * c0)
        F[3 + i, 8] = m * (ay_ * c0 - ax_ * c1)
        # F[3:6, 12:15] = -R0 dt
        F[3 + i, 12], F[3 + i, 13], F[3 + i, 14] = m * c0, m * c1, m * c2
    # F[6:9, 6:9] = Exp(w dt)^T
    e = _matrix_rows(ex, ey, ez, ew)
    for i in range(3):
        for j in range(3):
            F[6 + i, 6 + j] = e[j][i]
        F[i, 3 + i] = dt  # position from velocity
        F[6 + i, 9 + i] = m  # attitude from gyro bias
    return x1, F


@kernel
def propagate_covariance(P: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``F P F^T + Q`` (filterpy's ``kalman.predict(0, P, F, Q)`` on the zero-mean error
    state) of (15, 15) arrays, skipping F's zeros (45 of its 225 entries are not): a compiled
    kernel, a fifth of the dense products' operations and no per-call overhead."""
    n = P.shape[0]
    FP = np.zeros((n, n))
    for i in range(n):
        for k in range(n):
            f = F[i, k]
            if f != 0.0:
                for j in range(n):
                    FP[i, j] += f * P[k, j]
    out = Q.copy()
    for j in range(n):
        for k in range(n):
            f = F[j, k]
            if f != 0.0:
                for i in range(n):
                    out[i, j] += FP[i, k] * f
    return out


# --------------------------------------------------------------------------- update core


def inject_error(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Nominal state ``x (+) dx`` (Solà eq. 282-283): additive except ``q (x) Exp(dtheta)``.

    Parameters
    ----------
    x
        (16,) nominal state.
    dx
        (15,) error-state mean (dp [m], dv [m/s], dtheta [rad] in B, dbg [rad/s], dba [m/s^2]).
    """
    return _inject(np.asarray(x, dtype=float), np.asarray(dx, dtype=float))


@kernel
def _inject(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """:func:`inject_error`, compiled."""
    out = x.copy()
    out[0:6] += dx[0:6]
    ex, ey, ez, ew = _exp_f(dx[6], dx[7], dx[8])
    qx, qy, qz, qw = _qmul_f(x[6], x[7], x[8], x[9], ex, ey, ez, ew)
    out[6], out[7], out[8], out[9] = _unit_f(qx, qy, qz, qw)
    out[10:16] += dx[9:15]
    return out


@kernel
def innovation(
    P: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """The gate's and the update's shared part: ``S = H P H^T + R``, the gain
    ``K = P H^T S^-1`` and ``NIS = y^T S^-1 y``.

    Parameters
    ----------
    P
        (15, 15) error covariance.
    y
        (m,) innovation.
    H
        (m, 15) measurement Jacobian.
    R
        (m, m) measurement noise.

    Returns
    -------
    S, K, nis
        (m, m) innovation covariance, (15, m) gain, the normalized innovation squared.
    """
    n, m = P.shape[0], y.shape[0]
    PHt = np.zeros((n, m))
    for i in range(n):
        for k in range(n):
            p = P[i, k]
            for a in range(m):
                PHt[i, a] += p * H[a, k]
    S = R.copy()
    for a in range(m):
        for b in range(m):
            for k in range(n):
                S[a, b] += H[a, k] * PHt[k, b]
    if m == 1:  # the scalar compass/altimeter updates: one division
        S_inv = np.empty((1, 1))
        S_inv[0, 0] = 1.0 / S[0, 0]
    else:
        S_inv = np.linalg.inv(S)
    K = np.zeros((n, m))
    for i in range(n):
        for a in range(m):
            for b in range(m):
                K[i, a] += PHt[i, b] * S_inv[b, a]
    nis = 0.0
    for a in range(m):
        for b in range(m):
            nis += y[a] * S_inv[a, b] * y[b]
    return S, K, nis


def update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    K: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Error-state Kalman update, injection and reset.

    The error state has zero mean before the update, so the Kalman correction is filterpy's
    ``kalman.update(0, P, y, R, H)`` with the innovation ``y = z - h(x)`` as the measurement:
    ``K = P H^T S^-1`` (:func:`innovation`), ``dx = K y`` and the Joseph form
    ``P+ = (I - K H) P (I - K H)^T + K R K^T``. Then ``x (+) dx`` (:func:`inject_error`) and
    the reset ``G P+ G^T`` (Solà eq. 285-287), which filterpy does not know about: after
    injecting ``dtheta`` the new error is ``dtheta - dtheta_hat`` in the new body frame, and to
    first order ``G_theta = I - [dtheta_hat / 2]x``, the identity elsewhere. Compiled
    (:func:`_correct`): at the IMU rate of the compass, the altimeter and the replays the
    numpy version's per-call overhead was most of its 40 us.

    Parameters
    ----------
    x
        (16,) nominal state.
    P
        (15, 15) error covariance.
    y
        (m,) innovation (angles already wrapped).
    H
        (m, 15) Jacobian of the measurement w.r.t. the error state.
    R
        (m, m) measurement noise covariance.
    K
        (15, m) gain if already computed (by the gate, :func:`innovation`).

    Returns
    -------
    x, P, dx
        Corrected (16,) state, (15, 15) covariance and the (15,) applied correction.
    """
    if K is None:
        K = innovation(P, y, H, R)[1]
    return _correct(x, P, y, H, R, K)


@kernel
def _correct(
    x: np.ndarray, P: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`update` with its gain. The Joseph product is evaluated in factors of the
    measurement's size m: ``M = (I - K H) P = P - K (H P)``, then
    ``M (I - K H)^T = M - (M H^T) K^T``, plus ``(K R) K^T``."""
    n, m = P.shape[0], y.shape[0]
    dx = K @ y
    HP = H @ P
    M = P - K @ HP
    MHt = M @ np.ascontiguousarray(H.T)
    KR = K @ R
    P1 = M.copy()
    for i in range(n):
        for j in range(n):
            s = 0.0
            for a in range(m):
                s += KR[i, a] * K[j, a] - MHt[i, a] * K[j, a]
            P1[i, j] += s
    # reset: rows 6:9 by G_theta, then columns 6:9 by G_theta^T
    hx, hy, hz = 0.5 * dx[6], 0.5 * dx[7], 0.5 * dx[8]
    G = ((1.0, hz, -hy), (-hz, 1.0, hx), (hy, -hx, 1.0))
    rows = P1[6:9, :].copy()
    for r in range(3):
        for j in range(n):
            P1[6 + r, j] = G[r][0] * rows[0, j] + G[r][1] * rows[1, j] + G[r][2] * rows[2, j]
    cols = P1[:, 6:9].copy()
    for i in range(n):
        for r in range(3):
            P1[i, 6 + r] = cols[i, 0] * G[r][0] + cols[i, 1] * G[r][1] + cols[i, 2] * G[r][2]
    return _inject(x, dx), 0.5 * (P1 + P1.T), dx


# --------------------------------------------------------------------------- measurement models


def yaw_jacobian(r: np.ndarray) -> np.ndarray:
    """(3,) derivative of yaw = atan2(R10, R00) w.r.t. the body-frame attitude error.

    ``R (x) Exp(dtheta)`` moves the first column ``c0 = R e_x`` by ``-R [e_x]x dtheta =
    R[:,1] dtheta_z - R[:,2] dtheta_y``, and
    ``d yaw = (R00 dR10 - R10 dR00) / (R00^2 + R10^2)``, so::

        d yaw / d dtheta = (0, R10 R02 - R00 R12, R00 R11 - R10 R01) / (R00^2 + R10^2)
                         = (0, sin(roll), cos(roll)) / cos(pitch)        (Z-Y-X angles)

    Parameters
    ----------
    r
        (3, 3) rotation matrix world_from_body.
    """
    den = r[0, 0] ** 2 + r[1, 0] ** 2
    return np.array(
        [
            0.0,
            (r[1, 0] * r[0, 2] - r[0, 0] * r[1, 2]) / den,
            (r[0, 0] * r[1, 1] - r[1, 0] * r[0, 1]) / den,
        ]
    )


def pose_model(
    x: np.ndarray, pose: np.ndarray, covariance: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planar pose measurement ``z = (px, py, yaw)`` (scan matching).

    ``h(x) = (p_x, p_y, atan2(R10, R00))``; ``H`` has ones on dp_x, dp_y and the
    :func:`yaw_jacobian` on dtheta. The yaw innovation is wrapped to [-pi, pi).

    Parameters
    ----------
    x
        (16,) nominal state.
    pose
        (3,) measured x [m], y [m], yaw [rad] of the body in W.
    covariance
        (3, 3) measurement covariance [m^2, m^2, rad^2].

    Returns
    -------
    y, H, R
        (3,) innovation, (3, 15) Jacobian, (3, 3) noise.
    """
    r = np.array(_matrix_rows(*x[6:10].tolist()))
    yaw = math.atan2(r[1, 0], r[0, 0])
    y = np.array([pose[0] - x[0], pose[1] - x[1], wrap_angle(float(pose[2]) - yaw)])
    H = np.zeros((3, 15))
    H[0, 0] = 1.0
    H[1, 1] = 1.0
    H[2, TH_] = yaw_jacobian(r)
    return y, H, np.asarray(covariance, dtype=float)


def rest_model(
    x: np.ndarray, rest_z: float, velocity_std: float, height_std: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resting on the floor: ``z = (v_x, v_y, v_z, p_z) = (0, 0, 0, rest_z)``.

    ``h(x) = (v, p_z)``, linear: ``H`` has ones on dv and dp_z.

    Returns
    -------
    y, H, R
        (4,) innovation, (4, 15) Jacobian, (4, 4) noise.
    """
    y = np.array([-x[3], -x[4], -x[5], rest_z - x[2]])
    H = np.zeros((4, 15))
    H[0, 3] = H[1, 4] = H[2, 5] = 1.0
    H[3, 2] = 1.0
    R = np.diag([velocity_std**2] * 3 + [height_std**2])
    return y, H, R


def drag_model(
    x: np.ndarray,
    accel_xy: np.ndarray,
    drag_per_mass: tuple[float, float],
    variance: float,
    coefficient_rel_std: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotor drag: the accelerometer's body x/y reading in flight (multirotor drag fusion).

    The rotors push along body z only, so in flight the specific force along body x and y is
    the aerodynamic drag ``-mu v_B`` (linear rotor/parasitic drag per unit mass, ``mu = k/m``
    [1/s]); the accelerometer reads it plus its bias:
    ``h(x) = -mu (R^T v)_xy + ba_xy``. Under ``R (x) Exp(dtheta)``,
    ``R_t^T v_t = v_B + R^T dv + [v_B]x dtheta`` (first order), so::

        d h_i / d dv     = -mu_i (R^T)_i
        d h_i / d dtheta = -mu_i ([v_B]x)_i
        d h_i / d dba    = e_i

    Not valid on the ground (the floor's reaction has body x/y components when tilted).

    Parameters
    ----------
    x
        (16,) nominal state.
    accel_xy
        (2,) mean accelerometer reading along body x, y over a short window [m/s^2].
    drag_per_mass
        (mu_x, mu_y) [1/s].
    variance
        Noise variance of the mean [m^2/s^4] (sensor noise over the window plus model error).
    coefficient_rel_std
        Relative error of ``mu`` [-]: adds ``(coefficient_rel_std mu_i v_B,i)^2`` per axis (an
        identified coefficient is off by ~10 %; the drag it predicts is off in proportion).

    Returns
    -------
    y, H, R
        (2,) innovation, (2, 15) Jacobian, (2, 2) noise.
    """
    mu_x, mu_y = (float(m) for m in drag_per_mass)
    a = np.asarray(accel_xy, dtype=float)
    return _drag(x, float(a[0]), float(a[1]), mu_x, mu_y, float(variance),
                 float(coefficient_rel_std))  # fmt: skip


@kernel
def _drag(
    x: np.ndarray, ax: float, ay: float, mu_x: float, mu_y: float, variance: float, rel: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`drag_model`, compiled (it runs at 20 Hz and in every replay)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _matrix_rows(x[6], x[7], x[8], x[9])
    vx, vy, vz = x[3], x[4], x[5]
    # v_B = R^T v
    bx = r00 * vx + r10 * vy + r20 * vz
    by = r01 * vx + r11 * vy + r21 * vz
    bz = r02 * vx + r12 * vy + r22 * vz
    y = np.empty(2)
    y[0] = ax - (-mu_x * bx + x[13])
    y[1] = ay - (-mu_y * by + x[14])
    H = np.zeros((2, 15))
    H[0, 3], H[0, 4], H[0, 5] = -mu_x * r00, -mu_x * r10, -mu_x * r20
    H[1, 3], H[1, 4], H[1, 5] = -mu_y * r01, -mu_y * r11, -mu_y * r21
    # -mu_i ([v_B]x)_i: rows (0, -bz, by) and (bz, 0, -bx)
    H[0, 7], H[0, 8] = mu_x * bz, -mu_x * by
    H[1, 6], H[1, 8] = -mu_y * bz, mu_y * bx
    H[0, 12] = H[1, 13] = 1.0
    R = np.zeros((2, 2))
    R[0, 0] = variance + (rel * mu_x * bx) ** 2
    R[1, 1] = variance + (rel * mu_y * by) ** 2
    return y, H, R


def altimeter_model(
    x: np.ndarray, range_m: float, floor_z: float, std: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IR altimeter range along the body -z axis to a horizontal floor.

    ``h(x) = (p_z - floor_z) / R22`` with ``R22 = cos(roll) cos(pitch)`` (the world z
    component of the body z axis). Under ``R (x) Exp(dtheta)`` the body z axis moves by
    ``-R [e_z]x dtheta``, so ``dR22 = R20 dtheta_y - R21 dtheta_x`` and::

        d h / d dp_z     = 1 / R22
        d h / d dtheta   = -(p_z - floor_z) / R22^2 * (-R21, R20, 0)

    Parameters
    ----------
    x
        (16,) nominal state.
    range_m
        Measured range [m].
    floor_z
        Floor height in W [m].
    std
        Range noise standard deviation [m].

    Returns
    -------
    y, H, R
        (1,) innovation, (1, 15) Jacobian, (1, 1) noise.
    """
    px, py, pz, _, _, _, qx, qy, qz, qw = x[0:10].tolist()
    _, _, (r20, r21, r22) = _matrix_rows(qx, qy, qz, qw)
    height = pz - floor_z
    H = np.zeros((1, 15))
    k = -height / (r22 * r22)
    H.put((2, 6, 7), (1.0 / r22, -k * r21, k * r20))
    y = np.array([range_m - height / r22])
    return y, H, np.array([[std * std]])


def compass_model(
    x: np.ndarray,
    field_b: np.ndarray,
    declination: float,
    field_std: float,
    heading_std: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Tilt-compensated compass heading, with the tilt compensation in the Jacobian.

    The body field is rotated into W with the estimated attitude, ``u = R m_B`` (this is the
    tilt compensation with the estimated roll and pitch, followed by the estimated yaw). Its
    horizontal azimuth (clockwise from W +y, north) ``az(u) = atan2(u_x, u_y)`` equals the
    declination ``D`` for the true attitude, and for a yaw error ``e`` (true yaw = estimated
    + e) it reads ``D + e``. The innovation is therefore::

        y = wrap(az(R m_B) - D) = psi_m - psi_hat

    where ``psi_m`` is the classic tilt-compensated heading. Linearising ``az(R_t m_B) = D``
    with ``R_t = R (x) Exp(dtheta)``, ``R_t m_B = u - R [m_B]x dtheta``, and
    ``d az / d u = (u_y, -u_x, 0) / (u_x^2 + u_y^2)`` gives::

        H_theta = (d az / d u)[:2] (R [m_B]x)[:2, :]

    which is the yaw Jacobian plus the sensitivity of the tilt compensation to roll/pitch
    errors (the vertical field leaking into the horizontal). The noise is
    ``heading_std^2 + field_std^2 / |u_xy|^2`` (field noise isotropic in B).

    Parameters
    ----------
    x
        (16,) nominal state.
    field_b
        (3,) measured magnetic flux density in B [uT].
    declination
        Angle from W +y (map north) to magnetic north, positive towards +x (east) [rad].
    field_std
        Per-axis field noise standard deviation [uT].
    heading_std
        Heading noise floor (residual hard/soft iron, local disturbances) [rad].

    Returns
    -------
    y, H, R, horizontal
        (1,) innovation [rad], (1, 15) Jacobian, (1, 1) noise [rad^2], and ``|u_xy|`` [uT],
        the horizontal field strength (callers reject weak fields).
    """
    return _compass(x, np.asarray(field_b, dtype=float), declination, field_std, heading_std)


@kernel
def _compass(
    x: np.ndarray, field_b: np.ndarray, declination: float, field_std: float, heading_std: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """:func:`compass_model`, compiled (it runs at the compass rate and in every replay)."""
    (r00, r01, r02), (r10, r11, r12), _ = _matrix_rows(x[6], x[7], x[8], x[9])
    mx, my, mz = field_b[0], field_b[1], field_b[2]
    ux = r00 * mx + r01 * my + r02 * mz
    uy = r10 * mx + r11 * my + r12 * mz
    h2 = ux * ux + uy * uy
    y = np.empty(1)
    y[0] = wrap_angle_f(math.atan2(ux, uy) - declination)
    # R [m]x, first two rows: row i of R times the columns of [m]x
    a0, a1, a2 = r01 * mz - r02 * my, r02 * mx - r00 * mz, r00 * my - r01 * mx
    b0, b1, b2 = r11 * mz - r12 * my, r12 * mx - r10 * mz, r10 * my - r11 * mx
    H = np.zeros((1, 15))
    H[0, 6] = (uy * a0 - ux * b0) / h2
    H[0, 7] = (uy * a1 - ux * b1) / h2
    H[0, 8] = (uy * a2 - ux * b2) / h2
    R = np.empty((1, 1))
    R[0, 0] = heading_std * heading_std + field_std * field_std / max(h2, 1e-12)
    return y, H, R, math.sqrt(h2)


def state_error(x_true: np.ndarray, x_est: np.ndarray) -> np.ndarray:
    """Error state ``x_true (-) x_est`` (15,) in the filter's convention (for tests and eval).

    ``dtheta = Log(q_est^-1 (x) q_true)`` (body frame); the other components are differences.
    """
    dx = np.empty(15)
    dx[0:6] = x_true[0:6] - x_est[0:6]
    dx[TH_] = rotvec_from_quat(quat_multiply(quat_conjugate(x_est[6:10]), x_true[6:10]))
    dx[9:15] = x_true[10:16] - x_est[10:16]
    return dx
