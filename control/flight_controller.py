"""The double loop of Fig. 6: position loop -> attitude loop -> allocation -> rotor speeds.

Call :meth:`FlightController.update` once per physics tick (default 1 kHz). The position loop
runs every ``physics_rate_hz / position_rate_hz`` ticks (default 100 Hz), the attitude loop and
the allocation every ``physics_rate_hz / attitude_rate_hz`` ticks (default 500 Hz); between
runs the last rotor command is held (zero-order hold), as on the flight board. Each loop run
is one compiled call (:func:`control.laws.position_period`, :func:`control.laws.attitude_period`).
"""

from __future__ import annotations

import numpy as np

from control.allocation import Allocator
from control.attitude import IntegralBacksteppingAttitude, euler_from_quaternion
from control.laws import (
    C_ATT_DT,
    C_POS_DT,
    H_MANUAL_PITCH,
    H_MANUAL_ROLL,
    H_PITCH_D,
    H_ROLL_D,
    H_SAT,
    H_WRENCH,
    H_YAW_D,
    attitude_period,
    cascade_constants,
    cascade_held,
    position_period,
)
from control.params import AttitudeGains, ControlLimits, NominalParams, PositionGains
from control.position import IntegralBacksteppingPosition
from nav.msgs import Setpoint, StateEstimate

MODES = ("position", "attitude")


def _divisor(physics_hz: int, rate_hz: int, name: str) -> int:
    if rate_hz <= 0 or physics_hz % rate_hz != 0:
        raise ValueError(f"{name} {rate_hz} Hz must be a positive divisor of {physics_hz} Hz")
    return physics_hz // rate_hz


class FlightController:
    """Integral-backstepping cascade from a state estimate and a setpoint to rotor speeds.

    Parameters
    ----------
    params
        Nominal vehicle (what the controller believes; the truth may differ).
    attitude_gains, position_gains, limits
        Gains and output bounds (defaults: the paper's Fig. 7/8 gains, flight bounds).
    physics_rate_hz, attitude_rate_hz, position_rate_hz
        Tick rate of :meth:`update` and the two loop rates; each loop rate must divide the one
        above it.
    mode
        ``"position"`` (full cascade) or ``"attitude"`` (the x/y loops are off: roll and pitch
        follow :meth:`set_attitude_reference`; altitude and yaw are still controlled).
    """

    def __init__(
        self,
        params: NominalParams,
        attitude_gains: AttitudeGains | None = None,
        position_gains: PositionGains | None = None,
        limits: ControlLimits | None = None,
        physics_rate_hz: int = 1000,
        attitude_rate_hz: int = 500,
        position_rate_hz: int = 100,
        mode: str = "position",
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.params = params
        self.limits = limits if limits is not None else ControlLimits()
        self.attitude = IntegralBacksteppingAttitude(params, attitude_gains, self.limits)
        self.position = IntegralBacksteppingPosition(params, position_gains, self.limits)
        self.allocator = Allocator(params)
        self.mode = mode
        self._att_div = _divisor(physics_rate_hz, attitude_rate_hz, "attitude rate")
        self._pos_div = _divisor(physics_rate_hz, position_rate_hz, "position rate")
        if self._pos_div % self._att_div != 0:
            raise ValueError("the position rate must divide the attitude rate")
        # (4,) mass, gravity, loop periods; (16,) what the loops hold (control.laws H_*)
        self._constants = cascade_constants(params, 1.0 / attitude_rate_hz, 1.0 / position_rate_hz)
        self._held = cascade_held()
        self.reset()

    @property
    def attitude_dt(self) -> float:
        """Attitude loop period [s]."""
        return float(self._constants[C_ATT_DT])

    @property
    def position_dt(self) -> float:
        """Position loop period [s]."""
        return float(self._constants[C_POS_DT])

    def reset(self) -> None:
        """Zero integrators and held outputs; the next update runs both loops."""
        self.attitude.reset()
        self.position.reset()
        self._tick = 0
        self._held[:] = 0.0  # reference, a_z, manual attitude, speeds, wrench, flags
        self._speeds = (0.0, 0.0, 0.0, 0.0)  # [rad/s] held rotor command

    def set_attitude_reference(self, roll: float, pitch: float) -> None:
        """Roll and pitch references [rad] used in ``mode="attitude"``."""
        self._held[H_MANUAL_ROLL] = float(roll)
        self._held[H_MANUAL_PITCH] = float(pitch)

    @property
    def attitude_reference(self) -> tuple[float, float, float]:
        """(roll_d, pitch_d, yaw_d) [rad] currently tracked by the attitude loop."""
        h = self._held
        return float(h[H_ROLL_D]), float(h[H_PITCH_D]), float(h[H_YAW_D])

    @property
    def wrench(self) -> tuple[float, float, float, float]:
        """[N, N m, N m, N m] the last U1..U4 request to the allocation."""
        u1, u2, u3, u4 = self._held[H_WRENCH : H_WRENCH + 4].tolist()
        return u1, u2, u3, u4

    @property
    def saturated(self) -> int:
        """Allocation saturation flags (control.allocation.SAT_*) of the last attitude period."""
        return int(self._held[H_SAT])

    @property
    def rotor_speeds(self) -> np.ndarray:
        """(4,) currently held rotor speed command [rad/s]."""
        return np.array(self._speeds)

    @property
    def next_update_runs_a_loop(self) -> bool:
        """True when the next :meth:`update` reads the estimate (else it returns the held one)."""
        return self._tick % self._att_div == 0

    def update(self, estimate: StateEstimate, setpoint: Setpoint) -> np.ndarray:
        """One physics tick: (4,) rotor speed commands [rad/s] (held between loop runs)."""
        if self._tick % self._att_div == 0:
            return np.array(
                self.update_arrays(
                    estimate.position,
                    estimate.velocity,
                    estimate.quaternion,
                    estimate.angular_velocity,
                    setpoint,
                )
            )
        self._tick += 1
        return np.array(self._speeds)

    def update_arrays(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        quaternion: np.ndarray,
        angular_velocity: np.ndarray,
        setpoint: Setpoint,
    ) -> tuple[float, float, float, float]:
        """As :meth:`update` from plain arrays; returns the four speeds [rad/s] as floats.

        Parameters
        ----------
        position, velocity
            (3,) in W [m], [m/s].
        quaternion
            (4,) world_from_body [x, y, z, w].
        angular_velocity
            (3,) body rates in B [rad/s].
        """
        if self._tick % self._att_div != 0:
            self._tick += 1
            return self._speeds
        state = euler_state(position, velocity, quaternion, angular_velocity)
        sp = None
        if self._tick % self._pos_div == 0:
            sp = setpoint_tuple(setpoint)
        return self.update_euler(state, sp)

    def update_euler(
        self,
        state: tuple[float, ...],
        setpoint: tuple[float, ...] | None,
    ) -> tuple[float, float, float, float]:
        """The hot path: one physics tick from plain floats.

        Parameters
        ----------
        state
            (x, y, z [m], vx, vy, vz [m/s] in W, roll, pitch, yaw [rad] Z-Y-X of
            world_from_body, p, q, r [rad/s] body rates).
        setpoint
            (x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate) in W, SI units (see
            :func:`setpoint_tuple`); needed only on position-loop ticks (else may be None).
        """
        k = self._tick
        self._tick = k + 1
        if k % self._att_div != 0:
            return self._speeds
        if k % self._pos_div == 0:
            if setpoint is None:
                raise ValueError("a setpoint is needed on position-loop ticks")
            position_period(
                state,
                tuple(map(float, setpoint)),  # one compiled signature for any number types
                self.mode == "position",
                self.position.chi,
                self.position.constants,
                self._constants,
                self._held,
            )
        self._speeds = attitude_period(
            state,
            self.attitude.chi,
            self.attitude.constants,
            self.allocator.constants,
            self._constants,
            self._held,
        )
        return self._speeds


def euler_state(
    position: np.ndarray,
    velocity: np.ndarray,
    quaternion: np.ndarray,
    angular_velocity: np.ndarray,
) -> tuple[float, ...]:
    """The state :meth:`FlightController.update_euler` takes, from (3,) position [m] and
    velocity [m/s] in W, the (4,) world_from_body quaternion [x, y, z, w] and (3,) body rates
    [rad/s]: (x, y, z, vx, vy, vz, roll, pitch, yaw, p, q, r) floats, Z-Y-X angles [rad]."""
    qx, qy, qz, qw = _floats(quaternion)
    roll, pitch, yaw = euler_from_quaternion(qx, qy, qz, qw)
    px, py, pz = _floats(position)
    vx, vy, vz = _floats(velocity)
    wx, wy, wz = _floats(angular_velocity)
    return (px, py, pz, vx, vy, vz, roll, pitch, yaw, wx, wy, wz)


def setpoint_tuple(sp: Setpoint) -> tuple[float, ...]:
    """(x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate) floats of a :class:`Setpoint`."""
    x, y, z = _floats(sp.position)
    vx, vy, vz = _floats(sp.velocity)
    ax, ay, az = _floats(sp.acceleration)
    return (x, y, z, vx, vy, vz, ax, ay, az, float(sp.yaw), float(sp.yaw_rate))


def _floats(v: np.ndarray | tuple[float, ...] | list[float]) -> list[float]:
    """Python floats of a short vector (``tolist`` for a float array: no per-element calls)."""
    if type(v) is np.ndarray and v.dtype == np.float64:
        return v.tolist()
    return [float(e) for e in v]
