"""Integral-backstepping attitude control (paper eq. 9-18, corrected; see docs/errata.md).

The law works on the Z-Y-X Euler angles (roll phi, pitch theta, yaw psi) of world_from_body and
returns body torques U2, U3, U4 [N m]. It does not use the paper's small-angle shortcut
(Euler rates = body rates): Euler rates are computed from body rates exactly and the desired
Euler accelerations are mapped to torques through the exact rigid-body model, so the closed
loop has exactly the linear error dynamics of the derivation at any attitude. The law and its
derivation are :func:`control.laws.attitude_torques` (compiled); this module holds its state.
"""

from __future__ import annotations

import math

import numpy as np

from control.laws import attitude_constants, attitude_torques
from control.params import AttitudeGains, ControlLimits, NominalParams


def euler_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (roll, pitch, yaw) [rad] of a world_from_body quaternion [x, y, z, w]."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_from_euler(
    roll: float, pitch: float, yaw: float
) -> tuple[float, float, float, float]:
    """world_from_body quaternion [x, y, z, w] of Z-Y-X Euler angles [rad] (R = Rz Ry Rx)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


class IntegralBacksteppingAttitude:
    """Roll, pitch and yaw integral-backstepping loops with anti-windup (eq. 9-18 corrected).

    Holds the gains, the bounds and the integrators ``chi`` ((3,) float64 [rad s], the
    integrals of the roll, pitch and yaw errors); the law, its derivation and the anti-windup
    are :func:`control.laws.attitude_torques`. Each integrator is clamped to
    ``limits.max_angle_integral_rad_s`` and frozen while its axis torque is clipped or the
    allocation had to reduce that axis.
    """

    def __init__(
        self,
        params: NominalParams,
        gains: AttitudeGains | None = None,
        limits: ControlLimits | None = None,
    ) -> None:
        self.params = params
        self.gains = gains if gains is not None else AttitudeGains()
        self.limits = limits if limits is not None else ControlLimits()
        self.chi = np.zeros(3)  # [rad s] integrals of the roll, pitch, yaw errors
        # (22,) gains and bounds packed for the compiled law
        self.constants = attitude_constants(self.params, self.gains, self.limits)

    def reset(self) -> None:
        """Zero the integrators."""
        self.chi = np.zeros(3)

    def update(
        self,
        roll: float,
        pitch: float,
        yaw: float,
        p: float,
        q: float,
        r: float,
        roll_d: float,
        pitch_d: float,
        yaw_d: float,
        droll_d: float,
        dpitch_d: float,
        dyaw_d: float,
        ddroll_d: float,
        ddpitch_d: float,
        ddyaw_d: float,
        omega_r: float,
        dt: float,
        freeze: int = 0,
    ) -> tuple[float, float, float]:
        """Body torques (U2, U3, U4) [N m] for the measured and desired attitude, updating
        ``chi``: :func:`control.laws.attitude_torques` with its tuples spread out (roll, pitch,
        yaw and their body rates p, q, r; the references and their two derivatives) and this
        loop's integrators and constants. ``freeze`` holds the allocation's saturation flags
        (control.allocation.SAT_*) of the last period.
        """
        f = float  # one compiled signature, whatever number types the caller passes
        return attitude_torques(
            (f(roll), f(pitch), f(yaw)),
            (f(p), f(q), f(r)),
            (f(roll_d), f(pitch_d), f(yaw_d)),
            (f(droll_d), f(dpitch_d), f(dyaw_d)),
            (f(ddroll_d), f(ddpitch_d), f(ddyaw_d)),
            f(omega_r),
            f(dt),
            int(freeze),
            self.chi,
            self.constants,
        )
