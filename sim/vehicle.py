"""The quadrotor as it truly is: rigid body, rotors, motors and battery (paper eq. 1-3).

Truth model (no small-angle approximation anywhere):

* rigid body, state (p_W, v_W, q world_from_body [x, y, z, w], w_B)::

      p' = v
      m v' = R (F_rotor + F_drag,B) - m g z_W,     F_rotor = (0, 0, b sum O_i^2),
                                                   F_drag,B = -diag(k) R^T v
      q' = 1/2 q (x) (w, 0)
      I w' = tau - w x I w - w x h_r,              h_r = (0, 0, J_r (O1 - O2 + O3 - O4))

  with the rotor torques of eq. (6), corrected (control/allocation.py for the layout: 1 front,
  2 right, 3 rear, 4 left; 1 and 3 spin about +z_B)::

      tau_x = l b (O4^2 - O2^2)
      tau_y = l b (O3^2 - O1^2)
      tau_z = d (O2^2 + O4^2 - O1^2 - O3^2) - J_r (O1' - O2' + O3' - O4')

  The last term is the reaction to spinning the rotors up (zero with ideal motors).
  Inertia is diagonal (plus-frame symmetry). Fixed-step RK4, default 1 kHz.
* motors: command -> optional 8-bit quantization -> transport delay -> bounds
  [min, max * V_battery / V_full] (a command <= 0 stops the motor) -> first-order lag, solved
  exactly over the step (O(t) = u + (O0 - u) exp(-t / tau)); RK4 evaluates the wrench at the
  exact rotor speeds of each stage time.
* ground contact (``floor_z`` not None): resting on the floor is a state. While on the ground the
  vehicle stays put (level, zero velocity) until the thrust's vertical component exceeds its
  weight; reaching the floor in flight is a touchdown whose sink rate is recorded
  (``last_touchdown_speed_m_s``; ``hard_touchdowns`` counts those above the profile's limit).
* battery: 3S LiPo; electrical power = sum_i T_i^1.5 / (FoM eta sqrt(2 rho A)) + avionics
  (momentum theory), terminal voltage = OCV(SoC) - I R.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from sim.profiles import BatteryProfile, VehicleProfile

try:  # numba is optional: without it the step kernel runs as (slow) Python on the same arrays
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is absent
    HAVE_NUMBA = False


@dataclass(frozen=True, slots=True)
class BatteryState:
    """A snapshot of the pack."""

    soc: float  # [-] state of charge, 1 = full
    voltage_v: float  # [V] terminal voltage under the present load
    current_a: float  # [A]
    power_w: float  # [W] electrical power drawn
    energy_used_j: float  # [J] energy drawn from the cells since the start
    endurance_left_s: float  # [s] time to cut-off at the present power
    depleted: bool  # terminal voltage reached cut-off (or charge ran out)


class Battery:
    """LiPo pack: OCV(SoC) table, series resistance, coulomb counting.

    Parameters
    ----------
    profile
        Pack parameters.
    soc
        Initial state of charge [-].
    """

    def __init__(self, profile: BatteryProfile, soc: float = 1.0) -> None:
        self.profile = profile
        n = profile.cells
        self._soc_tab = list(profile.ocv_soc)
        self._v_tab = [v * n for v in profile.ocv_cell_v]  # [V] pack OCV
        self.capacity_c = profile.capacity_mah * 3.6  # [C]
        self.v_full = self._v_tab[-1]  # [V]
        self.v_cutoff = profile.cutoff_cell_v * n  # [V]
        self.r = profile.internal_resistance_ohm  # [Ohm]
        self.soc = float(soc)
        self.energy_used_j = 0.0
        self.power_w = 0.0
        self.current_a = 0.0
        self.voltage_v = self.ocv(self.soc)
        self.depleted = False

    def ocv(self, soc: float) -> float:
        """Pack open-circuit voltage [V] at state of charge ``soc`` (linear table)."""
        s, v = self._soc_tab, self._v_tab
        if soc <= s[0]:
            return v[0]
        if soc >= s[-1]:
            return v[-1]
        i = bisect.bisect_right(s, soc) - 1
        f = (soc - s[i]) / (s[i + 1] - s[i])
        return v[i] + f * (v[i + 1] - v[i])

    def _current(self, power_w: float, v_oc: float) -> float:
        """Current [A] with P = (V_oc - I R) I; the larger root of the quadratic is unphysical."""
        if self.r <= 0.0:
            return power_w / v_oc
        disc = v_oc * v_oc - 4.0 * self.r * power_w
        if disc < 0.0:  # more power than the pack can deliver: maximum-power point
            return v_oc / (2.0 * self.r)
        return (v_oc - math.sqrt(disc)) / (2.0 * self.r)

    def draw(self, power_w: float, dt: float) -> None:
        """Deliver ``power_w`` [W] for ``dt`` [s]."""
        v_oc = self.ocv(self.soc)
        i = self._current(power_w, v_oc)
        self.current_a = i
        self.power_w = power_w
        self.soc -= i * dt / self.capacity_c
        self.energy_used_j += v_oc * i * dt
        self.voltage_v = v_oc - i * self.r
        if self.voltage_v <= self.v_cutoff or self.soc <= 0.0:
            self.depleted = True
        if self.soc < 0.0:
            self.soc = 0.0

    def _soc_at_ocv(self, v: float) -> float:
        s, vt = self._soc_tab, self._v_tab
        if v <= vt[0]:
            return s[0]
        if v >= vt[-1]:
            return s[-1]
        i = bisect.bisect_right(vt, v) - 1
        return s[i] + (v - vt[i]) / (vt[i + 1] - vt[i]) * (s[i + 1] - s[i])

    def endurance_left_s(self, power_w: float | None = None) -> float:
        """Time [s] to cut-off at constant ``power_w`` [W] (default: the present power).

        The pack is empty where OCV(s) - I R = V_cut with I = P / V_cut; the charge between
        here and there is delivered at the mean terminal voltage over that SoC interval.
        """
        p = self.power_w if power_w is None else power_w
        if p <= 0.0:
            return math.inf
        if self.depleted:
            return 0.0
        s_empty = self._soc_at_ocv(self.v_cutoff + p * self.r / self.v_cutoff)
        if self.soc <= s_empty:
            return 0.0
        n = 32
        ds = (self.soc - s_empty) / n
        t = 0.0
        for k in range(n):  # dt = C ds / I(s), I from the quadratic at each SoC slice
            v_oc = self.ocv(s_empty + (k + 0.5) * ds)
            t += self.capacity_c * ds / self._current(p, v_oc)
        return t

    def state(self) -> BatteryState:
        """Snapshot of the pack."""
        return BatteryState(
            soc=self.soc,
            voltage_v=self.voltage_v,
            current_a=self.current_a,
            power_w=self.power_w,
            energy_used_j=self.energy_used_j,
            endurance_left_s=self.endurance_left_s(),
            depleted=self.depleted,
        )


def rotor_power_coefficient(profile: VehicleProfile) -> float:
    """k [W s^3]: electrical power per rotor k O^3 = (b O^2)^1.5 / (FoM eta sqrt(2 rho A))."""
    bat = profile.battery
    area = math.pi * profile.rotor_radius_m**2
    return profile.thrust_coefficient_n_s2**1.5 / (
        bat.figure_of_merit
        * bat.motor_efficiency
        * math.sqrt(2.0 * profile.air_density_kg_m3 * area)
    )


def hover_power_w(profile: VehicleProfile) -> float:
    """Electrical power [W] to hover: 4 (m g / 4)^1.5 / (FoM eta sqrt(2 rho A)) + avionics."""
    w = profile.hover_rotor_speed_rad_s
    return 4.0 * rotor_power_coefficient(profile) * w**3 + profile.battery.avionics_power_w


def hover_endurance_s(profile: VehicleProfile, dt: float = 1.0) -> float:
    """Hover time [s] from a full pack to cut-off, by stepping the battery at hover power."""
    bat = Battery(profile.battery)
    p = hover_power_w(profile)
    t = 0.0
    while not bat.depleted and t < 36000.0:
        bat.draw(p, dt)
        t += dt
    return t


class Vehicle:
    """The truth model of one quadrotor, advanced by :meth:`step` (see the module docstring).

    Parameters
    ----------
    profile
        True physical parameters.
    position, velocity
        (3,) initial position [m] and velocity [m/s] in W.
    quaternion
        (4,) initial world_from_body [x, y, z, w].
    angular_velocity
        (3,) initial body rates [rad/s].
    rotor_speeds
        (4,) initial rotor speeds [rad/s] (also fills the delay line); default 0.
    floor_z
        Floor height [m] in W, or None for free space (no ground contact).
    ideal_motors
        True: rotor speed = command instantly (no lag, delay, quantization, speed bounds
        other than >= 0), as in the paper's ideal simulation.
    dt
        Physics step [s] (default 1 ms).
    battery_soc
        Initial state of charge [-].
    """

    BATTERY_DECIMATION = 10  # physics steps per battery update

    def __init__(
        self,
        profile: VehicleProfile,
        position=(0.0, 0.0, 0.0),
        velocity=(0.0, 0.0, 0.0),
        quaternion=(0.0, 0.0, 0.0, 1.0),
        angular_velocity=(0.0, 0.0, 0.0),
        rotor_speeds=(0.0, 0.0, 0.0, 0.0),
        floor_z: float | None = 0.0,
        ideal_motors: bool = False,
        dt: float = 1e-3,
        battery_soc: float = 1.0,
    ) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.profile = profile
        self.floor_z = floor_z
        self.ideal_motors = ideal_motors
        self.dt = dt
        self.time_s = 0.0  # [s]
        self.battery = Battery(profile.battery, battery_soc)
        self._kp = rotor_power_coefficient(profile)
        self._avionics_w = profile.battery.avionics_power_w
        # [J] rotor + avionics energy since the last battery update (the kernel adds to it)
        self._energy = np.zeros(1)
        self._steps = 0
        mot = profile.motor
        self._tau = 0.0 if ideal_motors else mot.time_constant_s
        self._min_speed = 0.0 if ideal_motors else mot.min_speed_rad_s
        self._max_speed_full = math.inf if ideal_motors else mot.max_speed_rad_s
        self._max_speed = self._max_speed_full
        self._rotor_scale = (1.0, 1.0, 1.0, 1.0)  # [-] per-rotor top-speed factor (faults)
        self._max_speeds = (self._max_speed,) * 4  # [rad/s] per-rotor upper bounds now
        self._qlevels = 0 if ideal_motors else mot.quantization_levels
        n_delay = 0 if ideal_motors else int(round(mot.delay_s / dt))
        self._delay = n_delay
        self._exp_cache: tuple[float, float, float] | None = None
        self.last_touchdown_speed_m_s = 0.0  # [m/s] sink rate of the last touchdown
        self.max_touchdown_speed_m_s = 0.0  # [m/s] largest touchdown sink rate so far
        self.hard_touchdowns = 0  # touchdowns faster than the profile's limit
        self._const = _kernel_constants(profile, self._kp, self._avionics_w)
        self.set_state(position, velocity, quaternion, angular_velocity, rotor_speeds)
        _warm_up_kernel(self._const)

    # ----------------------------------------------------------------------------- state
    def set_state(
        self, position, velocity, quaternion, angular_velocity, rotor_speeds=None
    ) -> None:
        """Overwrite the rigid-body state (and the rotor speeds and delay line, if given)."""
        q = [float(v) for v in quaternion]
        n = math.sqrt(sum(v * v for v in q))
        if not n > 0.0:
            raise ValueError("quaternion must be non-zero")
        x = (
            [float(v) for v in position]
            + [float(v) for v in velocity]
            + [v / n for v in q]
            + [float(v) for v in angular_velocity]
        )
        if len(x) != 13:
            raise ValueError("position, velocity, angular_velocity need 3 values, quaternion 4")
        self._x = np.array(x)  # (13,) the kernel integrates it in place
        if rotor_speeds is not None:
            omega = [float(v) for v in rotor_speeds]
            self._omega = np.array(omega)  # (4,) [rad/s], updated in place by the kernel
            # (delay, 4) ring of the commands in transit [rad/s] (one unused row without delay)
            self._line = np.tile(self._omega, (max(self._delay, 1), 1))
            self._line_i = 0
        self._omega_dot = (0.0, 0.0, 0.0, 0.0)
        self.on_ground = False
        if self.floor_z is not None and self._x[2] <= self.floor_z:
            self._x[2] = self.floor_z
            self._settle_on_floor()

    def _settle_on_floor(self) -> None:
        x = self._x
        qx, qy, qz, qw = x[6:10].tolist()
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        x[3] = x[4] = x[5] = 0.0
        x[6] = x[7] = 0.0
        x[8] = math.sin(0.5 * yaw)
        x[9] = math.cos(0.5 * yaw)
        x[10] = x[11] = x[12] = 0.0
        self.on_ground = True

    @property
    def position(self) -> np.ndarray:
        """(3,) body origin in W [m]."""
        return self._x[0:3].copy()

    @property
    def velocity(self) -> np.ndarray:
        """(3,) velocity in W [m/s]."""
        return self._x[3:6].copy()

    @property
    def quaternion(self) -> np.ndarray:
        """(4,) world_from_body [x, y, z, w]."""
        return self._x[6:10].copy()

    @property
    def angular_velocity(self) -> np.ndarray:
        """(3,) body rates in B [rad/s]."""
        return self._x[10:13].copy()

    @property
    def rotor_speeds(self) -> np.ndarray:
        """(4,) actual rotor speeds [rad/s]."""
        return self._omega.copy()

    @property
    def state_tuple(self) -> tuple[float, ...]:
        """(13,) p_W, v_W, q [x, y, z, w], w_B as floats (the hot-path view)."""
        return tuple(self._x.tolist())

    def world_from_body(self) -> np.ndarray:
        """(3, 3) rotation matrix R (columns: body axes in W)."""
        return _rotation(*self._x[6:10].tolist())

    @property
    def specific_force(self) -> np.ndarray:
        """(3,) specific force (a - g) in B [m/s^2], what an ideal accelerometer reads now."""
        _, _, _, vx, vy, vz, qx, qy, qz, qw, _, _, _ = self._x.tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _rotation_rows(qx, qy, qz, qw)
        p = self.profile
        if self.on_ground:  # R^T (0, 0, g)
            g = p.gravity_m_s2
            return np.array([r20 * g, r21 * g, r22 * g])
        o1, o2, o3, o4 = self._omega.tolist()
        w2 = o1 * o1 + o2 * o2 + o3 * o3 + o4 * o4
        kx, ky, kz = p.linear_drag_n_s_m
        m = p.mass_kg
        # f = (-k * R^T v + (0, 0, b sum O^2)) / m
        fx = -kx * (r00 * vx + r10 * vy + r20 * vz)
        fy = -ky * (r01 * vx + r11 * vy + r21 * vz)
        fz = -kz * (r02 * vx + r12 * vy + r22 * vz) + p.thrust_coefficient_n_s2 * w2
        return np.array([fx / m, fy / m, fz / m])

    @property
    def angular_momentum(self) -> np.ndarray:
        """(3,) angular momentum of body + rotors about the CoM, in W [kg m^2/s]."""
        x = self._x.tolist()
        ix, iy, iz = self.profile.inertia_kg_m2
        o = self._omega.tolist()
        hz = self.profile.rotor_inertia_kg_m2 * (o[0] - o[1] + o[2] - o[3])
        h_b = np.array([ix * x[10], iy * x[11], iz * x[12] + hz])
        return _rotation(*x[6:10]) @ h_b

    def battery_state(self) -> BatteryState:
        """Snapshot of the battery (energy used, endurance left at the present power)."""
        return self.battery.state()

    # ----------------------------------------------------------------------------- step
    def step(self, rotor_speed_commands, dt: float | None = None) -> None:
        """Advance by ``dt`` [s] (default ``self.dt``) with (4,) rotor speed commands [rad/s]."""
        c = rotor_speed_commands
        self.step_floats(float(c[0]), float(c[1]), float(c[2]), float(c[3]), dt)

    def step_floats(
        self, c1: float, c2: float, c3: float, c4: float, dt: float | None = None
    ) -> None:
        """:meth:`step` with the four commands as floats (the hot path)."""
        h = self.dt if dt is None else dt
        h1, h2, h3, h4 = self._max_speeds
        # --- motor level: quantize, delay, bound (_motor_level)
        u1, u2, u3, u4, self._line_i = _motor_level(
            c1, c2, c3, c4, self._qlevels, self._max_speed_full, self._line, self._line_i,
            self._delay, self._min_speed, h1, h2, h3, h4,
        )  # fmt: skip
        # --- rotor speeds, wrench, energy and RK4 in one compiled kernel (_step_kernel)
        eh, ef, inv_tau = self.motor_lag(h)
        moved = _step_kernel(self._x, self._omega, self._energy, self._const, u1, u2, u3, u4, h,
                             eh, ef, inv_tau, self.on_ground)  # fmt: skip
        self._steps += 1
        self.after_steps(h, 1, moved)

    def motor_lag(self, h: float) -> tuple[float, float, float]:
        """``(exp(-h / (2 tau)), exp(-h / tau), 1 / tau)`` of the motors' first-order lag over a
        step of ``h`` [s] (zeros for ideal motors: the speed is the command), cached."""
        if not self._tau > 0.0:
            return 0.0, 0.0, 0.0
        ec = self._exp_cache
        if ec is None or ec[0] != h:
            ec = (h, math.exp(-0.5 * h / self._tau), math.exp(-h / self._tau))
            self._exp_cache = ec
        return ec[1], ec[2], 1.0 / self._tau

    def after_steps(self, h: float, n: int, moved: bool) -> None:
        """The bookkeeping after ``n`` steps of ``h`` [s] whose step count is already in
        ``_steps`` (one by :meth:`step_floats`, several by :func:`sim.flight_ticks.fly`, which
        stops at a battery update or below the floor): the battery when an update is due, the
        clock, and the ground (``moved``: the last step integrated the rigid body)."""
        if self._steps % self.BATTERY_DECIMATION == 0:  # power ~ Omega^3, from the kernel
            self._update_battery(h * self.BATTERY_DECIMATION)
        for _ in range(n):
            self.time_s += h
        # --- ground: the kernel left the state alone unless the thrust lifts the weight
        if not moved:
            return
        self.on_ground = False
        fz = self.floor_z
        x = self._x
        if fz is not None and x[2] < fz:
            sink = -float(x[5])
            self.last_touchdown_speed_m_s = sink
            if sink > self.max_touchdown_speed_m_s:
                self.max_touchdown_speed_m_s = sink
            if sink > self.profile.max_touchdown_speed_m_s:
                self.hard_touchdowns += 1
            x[2] = fz
            self._settle_on_floor()

    def _update_battery(self, period: float) -> None:
        bat = self.battery
        bat.draw(self._energy[0] / period, period)
        self._energy[0] = 0.0
        if not self.ideal_motors:  # the motors' top speed follows the sagged voltage
            self._max_speed = self._max_speed_full * max(bat.voltage_v, 0.0) / bat.v_full
            self._max_speeds = self._scaled_max_speeds()

    @property
    def rotor_max_speed_scale(self) -> tuple[float, float, float, float]:
        """Per-rotor factors [-] on the motors' top speed (1 = nominal; a degraded motor)."""
        return self._rotor_scale

    def set_rotor_max_speed_scale(self, rotor: int, scale: float) -> None:
        """Scale rotor ``rotor``'s (0-based, numbering as above) top speed by ``scale`` [-] in
        (0, 1]: its maximum thrust scales by ``scale**2`` (thrust = b Omega^2)."""
        if not 0 <= rotor < 4 or not 0.0 < scale <= 1.0:
            raise ValueError(f"rotor must be 0..3 and scale in (0, 1], got {rotor}, {scale}")
        s = list(self._rotor_scale)
        s[rotor] = float(scale)
        self._rotor_scale = (s[0], s[1], s[2], s[3])
        self._max_speeds = self._scaled_max_speeds()

    def _scaled_max_speeds(self) -> tuple[float, float, float, float]:
        m, (s1, s2, s3, s4) = self._max_speed, self._rotor_scale
        return (m * s1, m * s2, m * s3, m * s4)


def _rotation_rows(
    qx: float, qy: float, qz: float, qw: float
) -> tuple[tuple[float, float, float], ...]:
    """Rows of the world_from_body rotation of a unit quaternion [x, y, z, w], as floats."""
    return (
        (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
        (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
        (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)),
    )


def _rotation(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """(3, 3) world_from_body rotation of a unit quaternion [x, y, z, w]."""
    return np.array(_rotation_rows(qx, qy, qz, qw))


# ---------------------------------------------------------------------------- compiled step
# Layout of the kernel's constant vector (_kernel_constants).
_C_B, _C_LB, _C_D, _C_JR, _C_KP, _C_AVI, _C_MINV, _C_G = range(8)
_C_KX, _C_KY, _C_KZ, _C_IXI, _C_IYI, _C_IZI, _C_IZY, _C_IXZ, _C_IYX, _C_DRAG, _C_MG = range(8, 19)


def _kernel_constants(profile: VehicleProfile, kp: float, avionics_w: float) -> np.ndarray:
    """(19,) the truth parameters :func:`_step_kernel` needs, in the ``_C_*`` layout."""
    p = profile
    b = p.thrust_coefficient_n_s2
    kx, ky, kz = p.linear_drag_n_s_m
    ix, iy, iz = p.inertia_kg_m2
    drag = 1.0 if (kx != 0.0 or ky != 0.0 or kz != 0.0) else 0.0
    return np.array(
        [
            b,  # [N s^2]
            p.arm_length_m * b,  # [N m s^2]
            p.drag_torque_coefficient_n_m_s2,  # [N m s^2]
            p.rotor_inertia_kg_m2,  # [kg m^2]
            kp,  # [W s^3] rotor power coefficient
            avionics_w,  # [W]
            1.0 / p.mass_kg,  # [1/kg]
            p.gravity_m_s2,  # [m/s^2]
            kx,  # [N s/m]
            ky,  # [N s/m]
            kz,  # [N s/m]
            1.0 / ix,  # [1/(kg m^2)]
            1.0 / iy,  # [1/(kg m^2)]
            1.0 / iz,  # [1/(kg m^2)]
            iz - iy,  # [kg m^2]
            ix - iz,  # [kg m^2]
            iy - ix,  # [kg m^2]
            drag,  # [-] 1: aerodynamic drag on
            p.mass_kg * p.gravity_m_s2,  # [N] weight
        ]
    )


def _deriv_into(x, thrust, tx, ty, tz, hz, c, out):  # noqa: ANN001, ANN202 (numba kernel)
    """The rigid-body derivative (module docstring) of the (13,) state ``x`` into ``out``.

    ``thrust`` [N] along z_B, torques ``tx, ty, tz`` [N m] in B, rotor angular momentum
    ``hz`` [kg m^2/s] along z_B; ``c`` the ``_C_*`` constants::

        p' = v
        v' = R (F_B / m) - g z_W,   F_B = (0, 0, T) - diag(k) R^T v   (only R's third
                                    column is needed without drag)
        q' = 1/2 q (x) (w, 0)
        w' = I^-1 (tau - w x I w - w x (0, 0, h_z))       (I diagonal)
    """
    vx, vy, vz = x[3], x[4], x[5]
    qx, qy, qz, qw = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    m_inv = c[_C_MINV]
    r02 = 2.0 * (qx * qz + qw * qy)
    r12 = 2.0 * (qy * qz - qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    if c[_C_DRAG] != 0.0:
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        fx = -c[_C_KX] * (r00 * vx + r10 * vy + r20 * vz)  # F_B = -k R^T v
        fy = -c[_C_KY] * (r01 * vx + r11 * vy + r21 * vz)
        fz = thrust - c[_C_KZ] * (r02 * vx + r12 * vy + r22 * vz)
        ax = (r00 * fx + r01 * fy + r02 * fz) * m_inv
        ay = (r10 * fx + r11 * fy + r12 * fz) * m_inv
        az = (r20 * fx + r21 * fy + r22 * fz) * m_inv - c[_C_G]
    else:
        tm = thrust * m_inv
        ax = r02 * tm
        ay = r12 * tm
        az = r22 * tm - c[_C_G]
    out[0] = vx
    out[1] = vy
    out[2] = vz
    out[3] = ax
    out[4] = ay
    out[5] = az
    out[6] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[7] = 0.5 * (qw * wy + qz * wx - qx * wz)
    out[8] = 0.5 * (qw * wz + qx * wy - qy * wx)
    out[9] = -0.5 * (qx * wx + qy * wy + qz * wz)
    out[10] = (tx - c[_C_IZY] * wy * wz - wy * hz) * c[_C_IXI]
    out[11] = (ty - c[_C_IXZ] * wz * wx + wx * hz) * c[_C_IYI]
    out[12] = (tz - c[_C_IYX] * wx * wy) * c[_C_IZI]


def _motor_level(c1, c2, c3, c4, levels, full, line, line_i, delay, lo, h1, h2, h3, h4):  # noqa: ANN001, ANN202, E501
    """The motor level of four speed commands [rad/s]: rounded to ``levels`` steps over
    0..``full`` [rad/s] (0: no quantization), delayed ``delay`` steps through the ring
    ``line`` (delay, 4) (updated in place at row ``line_i``), bounded to ``[lo, h_i]``
    (a command <= 0 stops the rotor). Returns the four bounded commands and the next
    ``line_i``."""
    if levels:
        k = (levels - 1) / full
        inv = 1.0 / k
        c1 = np.rint(c1 * k) * inv
        c2 = np.rint(c2 * k) * inv
        c3 = np.rint(c3 * k) * inv
        c4 = np.rint(c4 * k) * inv
    if delay:
        o1, o2, o3, o4 = line[line_i, 0], line[line_i, 1], line[line_i, 2], line[line_i, 3]
        line[line_i, 0], line[line_i, 1], line[line_i, 2], line[line_i, 3] = c1, c2, c3, c4
        line_i = (line_i + 1) % delay
        c1, c2, c3, c4 = o1, o2, o3, o4
    u1 = 0.0 if c1 <= 0.0 else (lo if c1 < lo else (h1 if c1 > h1 else c1))
    u2 = 0.0 if c2 <= 0.0 else (lo if c2 < lo else (h2 if c2 > h2 else c2))
    u3 = 0.0 if c3 <= 0.0 else (lo if c3 < lo else (h3 if c3 > h3 else c3))
    u4 = 0.0 if c4 <= 0.0 else (lo if c4 < lo else (h4 if c4 > h4 else c4))
    return u1, u2, u3, u4, line_i


def _step_kernel(x, omega, energy, c, u1, u2, u3, u4, h, eh, ef, inv_tau, on_ground):  # noqa: ANN001, ANN202, E501
    """One physics step after the motor level: rotor lag, wrench, energy, ground check, RK4.

    Updates in place: ``x`` (13,) the rigid-body state, ``omega`` (4,) rotor speeds [rad/s]
    (exact first-order lag towards the bounded commands ``u1..u4`` [rad/s]:
    ``O(t) = u + (O0 - u) exp(-t / tau)``, with ``eh = exp(-h / (2 tau))``, ``ef = exp(-h /
    tau)``, ``inv_tau = 1 / tau``; ``inv_tau = 0``: ideal motors, O = u), ``energy[0]`` [J]
    (rotor power ``kp sum O^3`` at the step's end plus avionics, times ``h`` [s]). RK4
    evaluates the wrench (module docstring) at the rotor speeds of the stage times 0, h/2,
    h. On the ground the rigid body stays put unless the thrust's vertical component exceeds
    the weight. Returns True when the rigid body was integrated.
    """
    o1, o2, o3, o4 = omega[0], omega[1], omega[2], omega[3]
    st = np.empty((3, 4))
    if inv_tau > 0.0:
        st[0, 0], st[0, 1], st[0, 2], st[0, 3] = o1, o2, o3, o4
        st[1, 0] = u1 + (o1 - u1) * eh
        st[1, 1] = u2 + (o2 - u2) * eh
        st[1, 2] = u3 + (o3 - u3) * eh
        st[1, 3] = u4 + (o4 - u4) * eh
        st[2, 0] = u1 + (o1 - u1) * ef
        st[2, 1] = u2 + (o2 - u2) * ef
        st[2, 2] = u3 + (o3 - u3) * ef
        st[2, 3] = u4 + (o4 - u4) * ef
    else:
        for i in range(3):
            st[i, 0], st[i, 1], st[i, 2], st[i, 3] = u1, u2, u3, u4
    b, lb, dd, jr = c[_C_B], c[_C_LB], c[_C_D], c[_C_JR]
    wr = np.empty((3, 5))
    for i in range(3):
        s1, s2, s3, s4 = st[i, 0], st[i, 1], st[i, 2], st[i, 3]
        q1, q2, q3, q4 = s1 * s1, s2 * s2, s3 * s3, s4 * s4
        # spin-up reaction: -J_r sum(spin_i * O_i'), O_i' = (u_i - O_i) / tau
        react = -jr * inv_tau * ((u1 - s1) - (u2 - s2) + (u3 - s3) - (u4 - s4))
        wr[i, 0] = b * (q1 + q2 + q3 + q4)
        wr[i, 1] = lb * (q4 - q2)
        wr[i, 2] = lb * (q3 - q1)
        wr[i, 3] = dd * (q2 + q4 - q1 - q3) + react
        wr[i, 4] = jr * (s1 - s2 + s3 - s4)
    e1, e2, e3, e4 = st[2, 0], st[2, 1], st[2, 2], st[2, 3]
    omega[0], omega[1], omega[2], omega[3] = e1, e2, e3, e4
    energy[0] += (c[_C_KP] * (e1 * e1 * e1 + e2 * e2 * e2 + e3 * e3 * e3 + e4 * e4 * e4)
                  + c[_C_AVI]) * h  # fmt: skip
    if on_ground:
        r22 = 1.0 - 2.0 * (x[6] * x[6] + x[7] * x[7])
        if wr[2, 0] * r22 <= c[_C_MG]:
            return False
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    xa = np.empty(n)
    _deriv_into(x, wr[0, 0], wr[0, 1], wr[0, 2], wr[0, 3], wr[0, 4], c, k1)
    hh = 0.5 * h
    for i in range(n):
        xa[i] = x[i] + hh * k1[i]
    _deriv_into(xa, wr[1, 0], wr[1, 1], wr[1, 2], wr[1, 3], wr[1, 4], c, k2)
    for i in range(n):
        xa[i] = x[i] + hh * k2[i]
    _deriv_into(xa, wr[1, 0], wr[1, 1], wr[1, 2], wr[1, 3], wr[1, 4], c, k3)
    for i in range(n):
        xa[i] = x[i] + h * k3[i]
    _deriv_into(xa, wr[2, 0], wr[2, 1], wr[2, 2], wr[2, 3], wr[2, 4], c, k4)
    h6 = h / 6.0
    for i in range(n):
        x[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    inv_n = 1.0 / math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    x[6] *= inv_n
    x[7] *= inv_n
    x[8] *= inv_n
    x[9] *= inv_n
    return True


if HAVE_NUMBA:
    _jit = njit(cache=True, nogil=True, error_model="numpy")
    _deriv_into = _jit(_deriv_into)
    _step_kernel = _jit(_step_kernel)
    _motor_level = _jit(_motor_level)


def _warm_up_kernel(const: np.ndarray) -> None:
    """Compile (or load from numba's cache) the step kernel now, on scratch state, so that the
    one-time cost is paid at construction and not inside the first simulated millisecond."""
    x = np.zeros(13)
    x[9] = 1.0
    _step_kernel(x, np.zeros(4), np.zeros(1), const, 1.0, 1.0, 1.0, 1.0, 1e-3, 0.5, 0.25,
                 1.0, False)  # fmt: skip


def with_ideal_aerodynamics(profile: VehicleProfile) -> VehicleProfile:
    """A copy without aerodynamic drag (the paper's model, eq. 7)."""
    return dataclasses.replace(profile, linear_drag_n_s_m=(0.0, 0.0, 0.0))


def measure_physics_steps_per_s(duration_s: float = 2.0) -> float:
    """Closed-loop physics + control steps per wall second, measured now (``quadnav bench``).

    Runs the default vehicle (disturbed motors, drag, battery) at 1 kHz under the full
    integral-backstepping cascade (position 100 Hz, attitude 500 Hz) flying a 1 m step, for
    about ``duration_s`` wall seconds, and returns steps / elapsed wall time.
    """
    from control.flight_controller import FlightController
    from sim.profiles import default_profile

    prof = default_profile()
    veh = Vehicle(prof, position=(0.0, 0.0, 1.0), floor_z=None,
                  rotor_speeds=(prof.hover_rotor_speed_rad_s,) * 4)  # fmt: skip
    ctl = FlightController(prof.nominal())
    sp = (1.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    from control.attitude import euler_from_quaternion

    steps = 0
    t0 = time.perf_counter()
    elapsed = 0.0
    while elapsed < duration_s:
        for _ in range(500):
            x = veh._x.tolist()
            rpy = euler_from_quaternion(x[6], x[7], x[8], x[9])
            o = ctl.update_euler(
                (x[0], x[1], x[2], x[3], x[4], x[5], *rpy, x[10], x[11], x[12]), sp
            )
            veh.step_floats(o[0], o[1], o[2], o[3])
        steps += 500
        elapsed = time.perf_counter() - t0
    return steps / elapsed
