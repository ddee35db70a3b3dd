"""Integral-backstepping altitude and x/y position control (paper eq. 22-28, corrected).

Outputs for the attitude loop: the desired vertical acceleration (from which the attitude loop
forms U1 with the current tilt, eq. 24) and the desired roll and pitch (eq. 28). The law and
its derivation are :func:`control.laws.position_commands` (compiled); this module holds its
state.
"""

from __future__ import annotations

import numpy as np

from control.laws import position_commands, position_constants
from control.params import ControlLimits, NominalParams, PositionGains


class IntegralBacksteppingPosition:
    """Altitude (eq. 22-24) and x/y (eq. 25-28) integral-backstepping loops.

    Holds the gains, the bounds and the integrators ``chi`` ((3,) float64 [m s], the integrals
    of the x, y, z errors); the law, its derivation, the bounds and the anti-windup are
    :func:`control.laws.position_commands`: |a_z| <= max_accel_z, |(a_x, a_y)| <= max_accel_xy
    and <= (g + a_z) tan(max_tilt) (direction kept), g + a_z >= 0.2 g; an axis integrator is
    frozen while its output is bounded, and clamped to ``max_position_integral_m_s``.
    """

    def __init__(
        self,
        params: NominalParams,
        gains: PositionGains | None = None,
        limits: ControlLimits | None = None,
    ) -> None:
        self.params = params
        self.gains = gains if gains is not None else PositionGains()
        self.limits = limits if limits is not None else ControlLimits()
        self.chi = np.zeros(3)  # [m s] integrals of the x, y, z errors
        # (20,) gains and bounds packed for the compiled law
        self.constants = position_constants(self.params, self.gains, self.limits)

    def reset(self) -> None:
        """Zero the integrators."""
        self.chi = np.zeros(3)

    def update(
        self,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        yaw: float,
        pos_d: tuple[float, float, float],
        vel_d: tuple[float, float, float],
        acc_d: tuple[float, float, float],
        dt: float,
        horizontal: bool = True,
    ) -> tuple[float, float, float]:
        """Desired (vertical acceleration a_z [m/s^2], roll_d [rad], pitch_d [rad]), updating
        ``chi``: :func:`control.laws.position_commands` (its parameters are these) with this
        loop's integrators and constants."""
        return position_commands(
            _vec3(pos),
            _vec3(vel),
            float(yaw),
            _vec3(pos_d),
            _vec3(vel_d),
            _vec3(acc_d),
            float(dt),
            bool(horizontal),
            self.chi,
            self.constants,
        )


def _vec3(v: tuple[float, float, float]) -> tuple[float, float, float]:
    """The three components as Python floats (one compiled signature for any number types)."""
    x, y, z = v
    return float(x), float(y), float(z)
