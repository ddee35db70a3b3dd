"""The flight controller's numeric core, compiled: the control laws and the two loop periods.

Everything the 1 kHz physics tick runs is here as scalar code over floats, float tuples and
small float64 arrays, decorated with :func:`nav.jit.kernel` (numba ``njit(cache=True)``; the
same code as plain Python without numba):

- :func:`attitude_torques`  attitude integral backstepping (paper eq. 9-18, corrected);
- :func:`position_commands` altitude and x/y integral backstepping (eq. 22-28, corrected);
- :func:`allocate_speeds`   saturating inverse of the allocation (eq. 6, corrected);
- :func:`position_period`, :func:`attitude_period`: one run of each loop of Fig. 6 for
  :class:`control.flight_controller.FlightController`, the second chaining the attitude law,
  the thrust of eq. (24) and the allocation in a single compiled call.

The classes (:class:`~control.attitude.IntegralBacksteppingAttitude`,
:class:`~control.position.IntegralBacksteppingPosition`, :class:`~control.allocation.Allocator`,
the flight controller) keep the parameters, the integrators and the API; they call these
functions. Integrators are (3,) float64 arrays updated in place; gains and bounds are packed
once into float64 arrays (:func:`attitude_constants`, :func:`position_constants`,
:func:`allocation_constants`, :func:`cascade_constants`) whose layouts are the index
constants below. Arrays, not tuples: numba unboxes a float64 array argument, whatever its
length, in the time of four or five tuple elements, and unboxing the arguments is most of the
cost of calls this small.

The laws live in one module because numba's on-disk cache of a kernel is invalidated only by
edits of the kernel's own file (numba issue #1833): split across files, the loop periods would
keep running a cached copy of a law edited elsewhere. The one kernel from another file is
:func:`nav.angles.wrap_angle` (``wrap_angle_f``).

The operations and their order are those of the earlier pure-Python controller, so numba
(``fastmath`` off) gives the Python results bit for bit. The one change: the horizontal
acceleration norm is ``sqrt(ax^2 + ay^2)`` instead of ``math.hypot``, whose CPython and C
library versions differ in the last bit; the two agree wherever the xy bound is not active.
"""

from __future__ import annotations

import math

import numpy as np

from control.params import AttitudeGains, ControlLimits, NominalParams, PositionGains
from nav.angles import wrap_angle_f
from nav.jit import kernel

SAT_ROLL_PITCH = 1  # allocation flag: roll/pitch torques were scaled down
SAT_YAW = 2  # allocation flag: yaw torque was reduced
SAT_THRUST = 4  # allocation flag: collective thrust was clipped

# Backstepping coefficients of one axis (backstepping_coefficients), five floats from these
# offsets in the attitude and position constants.
_ROLL, _PITCH, _YAW = 0, 5, 10
_X, _Y, _Z = 0, 5, 10
# attitude_constants: the three axes, then
_A_IX, _A_IY, _A_IZ, _A_JR = 15, 16, 17, 18  # [kg m^2] nominal inertia, rotor inertia J_r
_A_MAX_TXY, _A_MAX_TZ, _A_MAX_CHI = 19, 20, 21  # [N m] |U2|, |U3|; [N m] |U4|; [rad s] |chi|
# position_constants: the three axes, then
_P_G, _P_MAX_AZ, _P_MAX_AXY = 15, 16, 17  # [m/s^2] gravity, |a_z| and |(a_x, a_y)| bounds
_P_TAN_TILT, _P_MAX_CHI = 18, 19  # [-] tan(max tilt); [m s] |chi|
# allocation_constants
_S_MIN, _S_MAX = 0, 1  # [rad^2/s^2] squared speed bounds
_INV_4B, _INV_2LB, _INV_4D = 2, 3, 4  # 1/(4b) [1/(N s^2)], 1/(2lb), 1/(4d) [1/(N m s^2)]
# cascade_constants
C_MASS, C_G, C_ATT_DT, C_POS_DT = 0, 1, 2, 3  # [kg], [m/s^2], [s], [s]
# The flight controller's held values (cascade_held: zeros), written by the loop periods
H_ROLL_D, H_PITCH_D, H_YAW_D = 0, 1, 2  # [rad] attitude reference
H_YAW_RATE_D = 3  # [rad/s] yaw rate feed-forward
H_AZ = 4  # [m/s^2] desired vertical acceleration
H_MANUAL_ROLL, H_MANUAL_PITCH = 5, 6  # [rad] roll, pitch reference of mode "attitude"
H_SPEEDS = 7  # [rad/s] 7..10: rotor speed command
H_WRENCH = 11  # [N, N m, N m, N m] 11..14: the last U1..U4 request
H_SAT = 15  # allocation flags (SAT_*) of the last attitude period
_H_SIZE = 16


def backstepping_coefficients(c_a: float, c_b: float, lam: float) -> tuple[float, ...]:
    """(c_a, 1 - c_a^2 + lam, c_a + c_b, c_a lam, lam) of one axis, see :func:`_command`."""
    return (c_a, 1.0 - c_a * c_a + lam, c_a + c_b, c_a * lam, lam)


def attitude_constants(
    params: NominalParams, gains: AttitudeGains, limits: ControlLimits
) -> np.ndarray:
    """(22,) gains and bounds of :func:`attitude_torques` (layout: the ``_A_*`` indices)."""
    g, lim = gains, limits
    return np.array(
        [
            *backstepping_coefficients(g.c1, g.c2, g.lam1),
            *backstepping_coefficients(g.c3, g.c4, g.lam2),
            *backstepping_coefficients(g.c5, g.c6, g.lam3),
            params.ixx_kg_m2,
            params.iyy_kg_m2,
            params.izz_kg_m2,
            params.rotor_inertia_kg_m2,
            lim.max_torque_xy_nm,
            lim.max_torque_z_nm,
            lim.max_angle_integral_rad_s,
        ]
    )


def position_constants(
    params: NominalParams, gains: PositionGains, limits: ControlLimits
) -> np.ndarray:
    """(20,) gains and bounds of :func:`position_commands` (layout: the ``_P_*`` indices)."""
    g, lim = gains, limits
    return np.array(
        [
            *backstepping_coefficients(g.c9, g.c10, g.lam5),
            *backstepping_coefficients(g.c11, g.c12, g.lam6),
            *backstepping_coefficients(g.c7, g.c8, g.lam4),
            params.gravity_m_s2,
            lim.max_accel_z_m_s2,
            lim.max_accel_xy_m_s2,
            math.tan(lim.max_tilt_rad),
            lim.max_position_integral_m_s,
        ]
    )


def allocation_constants(params: NominalParams, s_min: float, s_max: float) -> np.ndarray:
    """(5,) squared speed bounds [rad^2/s^2] and inverse coefficients of :func:`allocate_speeds`."""
    b = params.thrust_coefficient_n_s2
    return np.array(
        [
            s_min,
            s_max,
            1.0 / (4.0 * b),
            1.0 / (2.0 * params.arm_length_m * b),
            1.0 / (4.0 * params.drag_torque_coefficient_n_m_s2),
        ]
    )


def cascade_constants(params: NominalParams, attitude_dt: float, position_dt: float) -> np.ndarray:
    """(4,) nominal mass [kg], gravity [m/s^2] and the two loop periods [s] (``C_*``)."""
    return np.array([params.mass_kg, params.gravity_m_s2, attitude_dt, position_dt])


def cascade_held() -> np.ndarray:
    """(16,) zeros: the flight controller's held values at rest (``H_*`` indices)."""
    return np.zeros(_H_SIZE)


@kernel
def _command(k: np.ndarray, j: int, e_a: float, v_d: float, a_d: float, v: float,
             chi: float) -> float:  # fmt: skip
    """Second-derivative command of one integral-backstepping axis, coefficients ``k[j:j+5]``.

    ``(1 - c_a^2 + lambda) e_a + (c_a + c_b) e_b - c_a lambda chi + s''_d`` with the rate error
    ``e_b = c_a e_a + s'_d + lambda chi - s'`` (derivations: :func:`attitude_torques`,
    :func:`position_commands`); ``v_d``, ``a_d``, ``v`` are s'_d, s''_d, s'.
    """
    e_b = k[j] * e_a + v_d + k[j + 4] * chi - v
    return k[j + 1] * e_a + k[j + 2] * e_b - k[j + 3] * chi + a_d


@kernel
def _integrate(chi: np.ndarray, i: int, e: float, dt: float, bound: float) -> None:
    """``chi[i] += e dt``, then clamped to [-bound, bound]."""
    v = chi[i] + e * dt
    chi[i] = bound if v > bound else (-bound if v < -bound else v)


@kernel
def _bounded(u: float, bound: float) -> tuple[float, bool]:
    """(``u`` clipped to [-bound, bound], whether it was clipped)."""
    if u > bound or u < -bound:
        return math.copysign(bound, u), True
    return u, False


@kernel
def attitude_torques(
    eta: tuple[float, float, float],
    w: tuple[float, float, float],
    eta_d: tuple[float, float, float],
    deta_d: tuple[float, float, float],
    ddeta_d: tuple[float, float, float],
    omega_r: float,
    dt: float,
    freeze: int,
    chi: np.ndarray,
    k: np.ndarray,
) -> tuple[float, float, float]:
    """Body torques (U2, U3, U4) [N m] of the attitude law; ``chi`` (3,) [rad s] is updated.

    Parameters
    ----------
    eta
        Measured Z-Y-X Euler angles (roll phi, pitch theta, yaw psi) of world_from_body [rad].
    w
        Measured body rates (p, q, r) in B [rad/s].
    eta_d, deta_d, ddeta_d
        Desired Euler angles [rad] and their first [rad/s] and second [rad/s^2] derivatives.
    omega_r
        Signed rotor speed sum O2 + O4 - O1 - O3 [rad/s] (of the last command).
    dt
        Loop period [s], for the integrators.
    freeze
        Allocation saturation flags of the last period (SAT_*): the roll and pitch
        integrators hold on SAT_ROLL_PITCH, the yaw integrator on SAT_YAW.
    chi
        (3,) integrals of the roll, pitch, yaw errors [rad s], updated in place.
    k
        (22,) :func:`attitude_constants`.

    Derivation (roll; pitch uses c3, c4, lambda2 and yaw c5, c6, lambda3 the same way).
    Tracking error and its integral (eq. 9)::

        e1 = phi_d - phi,   chi1 = int e1 dt,   de1/dt = dphi_d - dphi

    Virtual control for the roll rate (eq. 10) and the rate error (eq. 11, corrected indices)::

        dphi_v = c1 e1 + dphi_d + lambda1 chi1,   e2 = dphi_v - dphi

    so de1/dt = -c1 e1 - lambda1 chi1 + e2 (eq. 13). Differentiating e2 (eq. 12 corrected: the
    second derivative of phi_d, not the first)::

        de2/dt = c1 (e2 - c1 e1 - lambda1 chi1) + ddphi_d + lambda1 e1 - ddphi

    Requiring de2/dt = -c2 e2 - e1 (eq. 17) gives the Euler acceleration to produce::

        ddphi_c = (1 - c1^2 + lambda1) e1 + (c1 + c2) e2 - c1 lambda1 chi1 + ddphi_d

    and V = lambda1/2 chi1^2 + e1^2/2 + e2^2/2 has dV/dt = -c1 e1^2 - c2 e2^2 (eq. 19-21).
    The yaw law is the same with psi (the paper's eq. 18 drops ddpsi_d and the Coriolis term).

    It does not use the paper's small-angle shortcut (Euler rates = body rates): Euler rates
    are computed from body rates exactly and the Euler accelerations are mapped to torques
    through the exact rigid-body model, so the closed loop has exactly the linear error
    dynamics above at any attitude. From Euler to body torques (instead of
    phi'' = a1 theta' psi' + a2 theta' Omega_r + b1 U2 of eq. 8): body rates w = T eta' with
    the paper's T, so w' = T eta''_c + T' eta'::

        p' = phi'' - s(th) psi'' - c(th) th' psi'
        q' = c(ph) th'' + c(th) s(ph) psi'' - s(ph) ph' th'
             + (c(ph) c(th) ph' - s(ph) s(th) th') psi'
        r' = -s(ph) th'' + c(th) c(ph) psi'' - c(ph) ph' th'
             - (s(ph) c(th) ph' + c(ph) s(th) th') psi'

    and Euler's equation I w' = tau - w x I w - w x h with the rotor angular momentum
    h = (0, 0, -J_r Omega_r), Omega_r = O2 + O4 - O1 - O3 (rotors 1 and 3 spin about +z_B)::

        U2 = Ix p' + (Iz - Iy) q r - J_r Omega_r q
        U3 = Iy q' + (Ix - Iz) r p + J_r Omega_r p
        U4 = Iz r' + (Iy - Ix) p q

    At small angles this is the paper's eq. (16), (18) with b1 = 1/Ix, b2 = 1/Iy, b3 = 1/Iz,
    a2 = +J_r/Ix, a4 = -J_r/Iy (torques in N m, see docs/errata.md).

    Anti-windup: each integrator is clamped to ``max_angle_integral_rad_s`` and frozen while
    its axis torque is clipped or the allocation had to reduce that axis (``freeze``).
    """
    roll, pitch, yaw = eta
    p, q, r = w
    sph, cph = math.sin(roll), math.cos(roll)
    sth, cth = math.sin(pitch), math.cos(pitch)
    # Euler rates from body rates (eta' = T^-1 w)
    tth = sth / cth
    dph = p + (sph * q + cph * r) * tth
    dth = cph * q - sph * r
    dps = (sph * q + cph * r) / cth
    e_roll = eta_d[0] - roll
    e_pitch = eta_d[1] - pitch
    e_yaw = wrap_angle_f(eta_d[2] - yaw)
    # eq. (16) bracket, corrected, and its pitch and yaw counterparts
    ddph = _command(k, _ROLL, e_roll, deta_d[0], ddeta_d[0], dph, chi[0])
    ddth = _command(k, _PITCH, e_pitch, deta_d[1], ddeta_d[1], dth, chi[1])
    ddps = _command(k, _YAW, e_yaw, deta_d[2], ddeta_d[2], dps, chi[2])
    # body angular acceleration w' = T eta'' + T' eta'
    pd = ddph - sth * ddps - cth * dth * dps
    qd = cph * ddth + cth * sph * ddps - sph * dph * dth + (cph * cth * dph - sph * sth * dth) * dps
    rd = (
        -sph * ddth + cth * cph * ddps - cph * dph * dth - (sph * cth * dph + cph * sth * dth) * dps
    )
    ix, iy, iz = k[_A_IX], k[_A_IY], k[_A_IZ]
    hr = k[_A_JR] * omega_r
    u2 = ix * pd + (iz - iy) * q * r - hr * q  # eq. (16) corrected
    u3 = iy * qd + (ix - iz) * r * p + hr * p  # eq. (18) corrected
    u4 = iz * rd + (iy - ix) * p * q  # eq. (18) corrected (yaw terms restored)
    u2, clip_roll = _bounded(u2, k[_A_MAX_TXY])
    u3, clip_pitch = _bounded(u3, k[_A_MAX_TXY])
    u4, clip_yaw = _bounded(u4, k[_A_MAX_TZ])
    hold_rp = (freeze & SAT_ROLL_PITCH) != 0
    cmax = k[_A_MAX_CHI]
    if not (hold_rp or clip_roll):
        _integrate(chi, 0, e_roll, dt, cmax)
    if not (hold_rp or clip_pitch):
        _integrate(chi, 1, e_pitch, dt, cmax)
    if not ((freeze & SAT_YAW) != 0 or clip_yaw):
        _integrate(chi, 2, e_yaw, dt, cmax)
    return u2, u3, u4


@kernel
def position_commands(
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    yaw: float,
    pos_d: tuple[float, float, float],
    vel_d: tuple[float, float, float],
    acc_d: tuple[float, float, float],
    dt: float,
    horizontal: bool,
    chi: np.ndarray,
    k: np.ndarray,
) -> tuple[float, float, float]:
    """Desired (vertical acceleration a_z [m/s^2], roll_d [rad], pitch_d [rad]).

    Parameters
    ----------
    pos, vel
        Measured position [m] and velocity [m/s] in W.
    yaw
        Measured yaw [rad].
    pos_d, vel_d, acc_d
        Setpoint position [m], velocity [m/s] and acceleration [m/s^2] in W.
    dt
        Loop period [s].
    horizontal
        False: x/y loops off (level attitude requested, their integrators held).
    chi
        (3,) integrals of the x, y, z errors [m s], updated in place.
    k
        (20,) :func:`position_constants`.

    Derivation (each axis s in {z, x, y}; gains (c7, c8, lambda4) for z, (c9, c10, lambda5)
    for x, (c11, c12, lambda6) for y). With the double integrator s'' = a_s::

        e_a = s_d - s,  chi = int e_a dt,  e_b = c_a e_a + s'_d + lambda chi - s'  (22-23, 25-26)
        de_a/dt = e_b - c_a e_a - lambda chi
        de_b/dt = c_a (e_b - c_a e_a - lambda chi) + s''_d + lambda e_a - a_s

    and de_b/dt = -c_b e_b - e_a (Lyapunov function as in eq. 19) gives::

        a_s = (1 - c_a^2 + lambda) e_a + (c_a + c_b) e_b - c_a lambda chi + s''_d

    The paper omits the feed-forward s''_d in eq. (24) and (27); it is restored here.

    Altitude: z'' = -g + cos(phi) cos(theta) U1 / m (eq. 8), so U1 = m (g + a_z) / (c(phi) c(theta))
    (eq. 24); the attitude loop evaluates this with the tilt of each attitude period.

    x/y: x'' = u_x U1/m, y'' = u_y U1/m (eq. 8). The paper writes U_x = m a_x / U1 and
    U_y = -m a_y / U1: the minus sign is a misprint (y'' has the same form as x''). Solving the
    three equations together at the desired attitude, the thrust per mass is the norm of the
    acceleration vector A = (a_x, a_y, g + a_z), so u_x = a_x / |A|, u_y = a_y / |A|, and
    (eq. 28, with cos(phi_d) where the paper prints cos(phi))::

        phi_d   = asin(u_x sin(psi) - u_y cos(psi))
        theta_d = asin((u_x cos(psi) + u_y sin(psi)) / cos(phi_d))

    which follow from u_x s(psi) - u_y c(psi) = s(phi), u_x c(psi) + u_y s(psi) = c(phi) s(theta).

    Bounds and anti-windup: |a_z| <= max_accel_z, |(a_x, a_y)| <= max_accel_xy and
    <= (g + a_z) tan(max_tilt) (direction kept); g + a_z >= 0.2 g. An axis integrator is frozen
    while its output is bounded, and clamped to ``max_position_integral_m_s``.
    """
    e_x = pos_d[0] - pos[0]
    e_y = pos_d[1] - pos[1]
    e_z = pos_d[2] - pos[2]
    ax = ay = 0.0
    if horizontal:  # eq. (26)-(27) bracket
        ax = _command(k, _X, e_x, vel_d[0], acc_d[0], vel[0], chi[0])
        ay = _command(k, _Y, e_y, vel_d[1], acc_d[1], vel[1], chi[1])
    az = _command(k, _Z, e_z, vel_d[2], acc_d[2], vel[2], chi[2])  # eq. (23)-(24) bracket
    g = k[_P_G]
    az, bounded_z = _bounded(az, k[_P_MAX_AZ])
    if g + az < 0.2 * g:
        az = -0.8 * g
        bounded_z = True
    axy = math.sqrt(ax * ax + ay * ay)
    amax = min(k[_P_MAX_AXY], (g + az) * k[_P_TAN_TILT])
    bounded_xy = axy > amax
    if bounded_xy:
        f = amax / axy
        ax *= f
        ay *= f
    cmax = k[_P_MAX_CHI]
    if horizontal and not bounded_xy:
        _integrate(chi, 0, e_x, dt, cmax)
        _integrate(chi, 1, e_y, dt, cmax)
    if not bounded_z:
        _integrate(chi, 2, e_z, dt, cmax)
    if not horizontal:
        return az, 0.0, 0.0
    norm = math.sqrt(ax * ax + ay * ay + (g + az) * (g + az))
    ux = ax / norm
    uy = ay / norm  # eq. (27) corrected: no minus sign
    sps, cps = math.sin(yaw), math.cos(yaw)
    s = ux * sps - uy * cps
    roll_d = math.asin(max(-1.0, min(1.0, s)))  # eq. (28)
    s = (ux * cps + uy * sps) / math.cos(roll_d)  # eq. (28) corrected: cos(phi_d)
    pitch_d = math.asin(max(-1.0, min(1.0, s)))
    return az, roll_d, pitch_d


@kernel
def allocate_speeds(
    u1: float, u2: float, u3: float, u4: float, k: np.ndarray
) -> tuple[float, float, float, float, int]:
    """Rotor speeds [rad/s] for thrust ``u1`` [N] and torques ``u2..u4`` [N m], saturated.

    Returns ``(omega1, omega2, omega3, omega4, saturation)``; ``saturation`` is 0 when the
    wrench fits, else the OR of SAT_ROLL_PITCH, SAT_YAW, SAT_THRUST for the parts that had to
    give way. ``k`` (5,) is :func:`allocation_constants`.

    Works on squared speeds s_i = Omega_i^2 bounded to [s_min, s_max]. In order:

    1. roll/pitch differential r = (-p, -a, p, a), a = U2/(2lb), p = U3/(2lb): if its spread
       2 max(|a|, |p|) exceeds the span s_max - s_min, scale it into the span (direction kept)
       and drop yaw;
    2. yaw differential (-y, y, -y, y), y = U4/(4d): the spread of r + k y is
       max(|a| + |p| + 2k|y|, 2 max(|a|, |p|)), so the largest yaw fraction that fits the span
       is k = (span - |a| - |p|) / (2|y|), clipped to [0, 1];
    3. collective c = U1/(4b): clipped to [s_min - min(d), s_max - max(d)] with d = r + k y, so
       thrust is what gives way when the attitude torques and the thrust do not fit together
       (the whole attitude, yaw included, keeps priority over collective thrust).
    """
    a = u2 * k[_INV_2LB]
    p = u3 * k[_INV_2LB]
    y = u4 * k[_INV_4D]
    c = u1 * k[_INV_4B]
    s_min = k[_S_MIN]
    s_max = k[_S_MAX]
    span = s_max - s_min
    saturated = 0
    aa = abs(a)
    ap = abs(p)
    m = aa if aa > ap else ap
    if 2.0 * m > span:  # 1. roll/pitch alone do not fit: scale them, no yaw
        f = span / (2.0 * m)
        a *= f
        p *= f
        aa *= f
        ap *= f
        y = 0.0
        saturated = SAT_ROLL_PITCH | SAT_YAW
    ay = abs(y)
    if aa + ap + 2.0 * ay > span:  # 2. yaw gives way only when the span cannot hold it
        y *= max(0.0, (span - aa - ap) / (2.0 * ay))
        saturated |= SAT_YAW
    d1 = -p - y
    d2 = -a + y
    d3 = p - y
    d4 = a + y
    lo = s_min - min(d1, d2, d3, d4)
    hi = s_max - max(d1, d2, d3, d4)
    if c < lo:  # 3. collective gives way
        c = lo
        saturated |= SAT_THRUST
    elif c > hi:
        c = hi
        saturated |= SAT_THRUST
    return (
        math.sqrt(max(c + d1, 0.0)),
        math.sqrt(max(c + d2, 0.0)),
        math.sqrt(max(c + d3, 0.0)),
        math.sqrt(max(c + d4, 0.0)),
        saturated,
    )


@kernel
def position_period(
    state: tuple[float, ...],
    setpoint: tuple[float, ...],
    horizontal: bool,
    chi: np.ndarray,
    k: np.ndarray,
    kc: np.ndarray,
    held: np.ndarray,
) -> None:
    """One run of the position loop: the attitude reference and a_z into ``held``.

    ``state`` and ``setpoint`` are those of
    :meth:`control.flight_controller.FlightController.update_euler` (floats);
    ``chi`` (3,) and ``k`` (20,) the position loop's integrators and constants
    (:func:`position_commands`), ``kc`` (4,) :func:`cascade_constants`, ``held`` (16,) the
    controller's held values (``H_*``). With ``horizontal`` False the roll and pitch
    references are the manual ones held at ``H_MANUAL_ROLL``, ``H_MANUAL_PITCH``.
    """
    px, py, pz, vx, vy, vz, roll, pitch, yaw, wx, wy, wz = state
    xd, yd, zd, vxd, vyd, vzd, axd, ayd, azd, yawd, yawrated = setpoint
    az, rd, pd = position_commands(
        (px, py, pz),
        (vx, vy, vz),
        yaw,
        (xd, yd, zd),
        (vxd, vyd, vzd),
        (axd, ayd, azd),
        kc[C_POS_DT],
        horizontal,
        chi,
        k,
    )
    if not horizontal:
        rd = held[H_MANUAL_ROLL]
        pd = held[H_MANUAL_PITCH]
    held[H_AZ] = az
    held[H_ROLL_D] = rd
    held[H_PITCH_D] = pd
    held[H_YAW_D] = yawd
    held[H_YAW_RATE_D] = yawrated


@kernel
def attitude_period(
    state: tuple[float, ...],
    chi: np.ndarray,
    k: np.ndarray,
    ka: np.ndarray,
    kc: np.ndarray,
    held: np.ndarray,
) -> tuple[float, float, float, float]:
    """One run of the attitude loop and the allocation: the new rotor speeds [rad/s].

    ``state`` is that of :meth:`control.flight_controller.FlightController.update_euler`
    (floats); ``chi`` (3,) and ``k`` (22,) the attitude loop's integrators and constants
    (:func:`attitude_torques`), ``ka`` (5,) :func:`allocation_constants`, ``kc`` (4,)
    :func:`cascade_constants`, ``held`` (16,) the controller's held values (``H_*``): the
    reference and a_z are read, the speeds, the wrench and the saturation flags written.
    The thrust is eq. (24), U1 = m (g + a_z) / (cos(phi) cos(theta)), with the tilt factor
    floored at 0.2 (beyond ~78 deg of tilt the altitude law is meaningless).
    """
    px, py, pz, vx, vy, vz, roll, pitch, yaw, wx, wy, wz = state
    w1 = held[H_SPEEDS]
    w2 = held[H_SPEEDS + 1]
    w3 = held[H_SPEEDS + 2]
    w4 = held[H_SPEEDS + 3]
    u2, u3, u4 = attitude_torques(
        (roll, pitch, yaw),
        (wx, wy, wz),
        (held[H_ROLL_D], held[H_PITCH_D], held[H_YAW_D]),
        (0.0, 0.0, held[H_YAW_RATE_D]),
        (0.0, 0.0, 0.0),
        w2 + w4 - w1 - w3,
        kc[C_ATT_DT],
        int(held[H_SAT]),
        chi,
        k,
    )
    tilt = math.cos(roll) * math.cos(pitch)
    if tilt < 0.2:
        tilt = 0.2
    u1 = kc[C_MASS] * (kc[C_G] + held[H_AZ]) / tilt  # eq. (24)
    o1, o2, o3, o4, sat = allocate_speeds(u1, u2, u3, u4, ka)
    held[H_SAT] = sat
    held[H_WRENCH] = u1
    held[H_WRENCH + 1] = u2
    held[H_WRENCH + 2] = u3
    held[H_WRENCH + 3] = u4
    held[H_SPEEDS] = o1
    held[H_SPEEDS + 1] = o2
    held[H_SPEEDS + 2] = o3
    held[H_SPEEDS + 3] = o4
    return o1, o2, o3, o4
