"""Control allocation of the plus-configuration quadrotor: paper eq. (6) corrected, and inverse.

Rotor layout (body x forward, y left, z up; arm length l):

    rotor 1 front (+x), rotor 2 right (-y), rotor 3 rear (-x), rotor 4 left (+y);
    rotors 1 and 3 spin counter-clockwise seen from above (spin vector +z_B),
    rotors 2 and 4 clockwise (spin vector -z_B).

With F_i = b Omega_i^2 and the rotor drag torque Q_i = d Omega_i^2 acting on the body against
the rotor's spin, the torques about the body axes are tau = sum(r_i x F_i z_B) + sum(-s_i Q_i z_B):

    U1 = b (O1^2 + O2^2 + O3^2 + O4^2)             [N]    collective thrust along +z_B
    U2 = l b (O4^2 - O2^2)                         [N m]  roll torque about +x_B  (left rotor lifts)
    U3 = l b (O3^2 - O1^2)                         [N m]  pitch torque about +y_B (rear rotor lifts,
                                                          nose goes down, vehicle accelerates +x)
    U4 = d (O2^2 + O4^2 - O1^2 - O3^2)             [N m]  yaw torque about +z_B

The paper prints U2 = b(O4^2 + O2^2) and U3 = b(O3^2 + O1^2) (plus signs, no arm length) and
calls d = beta b with beta a "thrust/weight ratio" (it is the drag/thrust ratio); see
docs/errata.md. The inverse of this matrix is exact:

    O1^2 = U1/(4b) - U3/(2lb) - U4/(4d)       O2^2 = U1/(4b) - U2/(2lb) + U4/(4d)
    O3^2 = U1/(4b) + U3/(2lb) - U4/(4d)       O4^2 = U1/(4b) + U2/(2lb) + U4/(4d)
"""

from __future__ import annotations

import numpy as np

from control.laws import SAT_ROLL_PITCH as SAT_ROLL_PITCH  # the saturation flags (re-exported)
from control.laws import SAT_THRUST as SAT_THRUST
from control.laws import SAT_YAW as SAT_YAW
from control.laws import allocate_speeds, allocation_constants
from control.params import NominalParams

SPIN = (1.0, -1.0, 1.0, -1.0)  # [-] rotor spin direction along z_B (rotors 1..4)


def mixer_matrix(params: NominalParams) -> np.ndarray:
    """(4, 4) matrix M with [U1, U2, U3, U4] = M @ Omega^2 (eq. 6 corrected).

    Units: rows give [N], [N m], [N m], [N m] per (rad/s)^2.
    """
    b = params.thrust_coefficient_n_s2
    d = params.drag_torque_coefficient_n_m_s2
    lb = params.arm_length_m * b
    return np.array(
        [
            [b, b, b, b],
            [0.0, -lb, 0.0, lb],
            [-lb, 0.0, lb, 0.0],
            [-d, d, -d, d],
        ]
    )


def wrench_from_rotor_speeds(params: NominalParams, speeds: np.ndarray) -> np.ndarray:
    """Thrust and torques [U1, U2, U3, U4] from rotor speeds.

    Parameters
    ----------
    speeds
        (..., 4) rotor speeds Omega_1..4 [rad/s].

    Returns
    -------
    (..., 4) [N, N m, N m, N m].
    """
    s = np.asarray(speeds, dtype=float)
    return (s * s) @ mixer_matrix(params).T


def rotor_speeds_from_wrench(params: NominalParams, wrench: np.ndarray) -> np.ndarray:
    """Exact inverse of :func:`wrench_from_rotor_speeds`, without saturation.

    Parameters
    ----------
    wrench
        (..., 4) [U1 N, U2 N m, U3 N m, U4 N m].

    Returns
    -------
    (..., 4) rotor speeds [rad/s]; nan where a squared speed would be negative.
    """
    w = np.asarray(wrench, dtype=float)
    sq = w @ np.linalg.inv(mixer_matrix(params)).T
    with np.errstate(invalid="ignore"):
        return np.where(sq >= 0.0, np.sqrt(np.maximum(sq, 0.0)), np.nan)


class Allocator:
    """Wrench -> rotor speeds with saturation that keeps attitude authority before thrust.

    Works on squared speeds Omega_i^2 bounded to [Omega_min^2, Omega_max^2]; roll/pitch are
    kept first, yaw gives way next and the collective thrust last (the algorithm:
    :func:`control.laws.allocate_speeds`, compiled). Saturation flags: :data:`SAT_ROLL_PITCH`,
    :data:`SAT_YAW`, :data:`SAT_THRUST`.
    """

    def __init__(self, params: NominalParams, min_speed_rad_s: float | None = None,
                 max_speed_rad_s: float | None = None) -> None:  # fmt: skip
        lo = params.min_speed_rad_s if min_speed_rad_s is None else min_speed_rad_s
        hi = params.max_speed_rad_s if max_speed_rad_s is None else max_speed_rad_s
        if not 0.0 <= lo < hi:
            raise ValueError(f"need 0 <= min speed < max speed, got {lo}, {hi}")
        self.params = params
        self.s_min = lo * lo  # [rad^2/s^2]
        self.s_max = hi * hi  # [rad^2/s^2]
        # (5,) bounds and inverse coefficients packed for the compiled allocation
        self.constants = allocation_constants(params, self.s_min, self.s_max)

    def allocate(
        self, u1: float, u2: float, u3: float, u4: float
    ) -> tuple[float, float, float, float, int]:
        """Rotor speeds [rad/s] for thrust ``u1`` [N] and torques ``u2..u4`` [N m].

        Returns ``(omega1, omega2, omega3, omega4, saturation)``; ``saturation`` is 0 when the
        wrench fits, else the OR of :data:`SAT_ROLL_PITCH`, :data:`SAT_YAW`, :data:`SAT_THRUST`
        for the parts that had to give way (per-axis anti-windup uses it).
        """
        return allocate_speeds(float(u1), float(u2), float(u3), float(u4), self.constants)
