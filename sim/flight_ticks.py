"""The physics ticks between two events, control and physics in one compiled call.

Four of every five 1 kHz ticks carry no sensor sample, mission update, telemetry row or
collision check (the event rates divide 200 Hz): on them the runner only runs the flight
controller on the held estimate and setpoint and steps the vehicle. Done in Python, that
bookkeeping cost more than the compiled laws and the RK4 step it wraps (a tenth of a whole
explore mission). :func:`fly` runs such a stretch of ticks in one call of :func:`_fly_kernel`,
which chains the same compiled pieces in the same order as the per-tick path:

- the controller's tick (:meth:`control.flight_controller.FlightController.update_euler`):
  the position loop (:func:`control.laws.position_period`) every ``pos_div`` ticks, the
  attitude loop and the allocation (:func:`control.laws.attitude_period`) every ``att_div``;
- the vehicle's step (:meth:`sim.vehicle.Vehicle.step_floats`): the motor level
  (``_motor_level``) and the rotor lag, wrench and RK4 step (``_step_kernel``).

So the states are those of the per-tick path bit for bit (tests/test_sim_vehicle.py). The
kernel stops after a step that makes a battery update due or puts the body below the floor;
the vehicle's Python bookkeeping (:meth:`sim.vehicle.Vehicle.after_steps`) then does exactly
what it does after a single step. This module reads and writes both objects' loop state: it
is the one place outside their classes that does.

Not cached on disk (unlike :func:`nav.jit.kernel`): numba's cache of a function notices edits
of its own file only, and this one compiles the laws and the vehicle step of two other files
into itself; it compiles once per process instead (about a second).
"""

from __future__ import annotations

from control.flight_controller import FlightController
from control.laws import H_SPEEDS, attitude_period, position_period
from sim.vehicle import HAVE_NUMBA, Vehicle, _motor_level, _step_kernel


def _fly_kernel(n, tick, att_div, pos_div, state, setpoint, horizontal, a_chi, a_k, al_k, kc,
                held, p_chi, p_k, x, omega, energy, vconst, levels, full, line, line_i, delay,
                lo, h1, h2, h3, h4, h, eh, ef, inv_tau, steps, decimation, floor_z):  # fmt: skip  # noqa: ANN001, ANN202, E501
    """Up to ``n`` ticks of controller and vehicle (arguments: the controller's loop state
    and the vehicle's arrays and motor constants, see :func:`fly`); stops early after a step
    that makes ``steps`` a multiple of ``decimation`` or leaves ``x[2]`` below ``floor_z``.
    Returns (ticks run, the controller's tick, the delay line's index, the step count)."""
    done = 0
    while done < n:
        k = tick
        tick += 1
        if k % att_div == 0:
            if k % pos_div == 0:
                position_period(state, setpoint, horizontal, p_chi, p_k, kc, held)
            attitude_period(state, a_chi, a_k, al_k, kc, held)
        u1, u2, u3, u4, line_i = _motor_level(
            held[H_SPEEDS], held[H_SPEEDS + 1], held[H_SPEEDS + 2], held[H_SPEEDS + 3],
            levels, full, line, line_i, delay, lo, h1, h2, h3, h4,
        )  # fmt: skip
        _step_kernel(x, omega, energy, vconst, u1, u2, u3, u4, h, eh, ef, inv_tau, False)
        steps += 1
        done += 1
        if steps % decimation == 0 or x[2] < floor_z:
            break
    return done, tick, line_i, steps


if HAVE_NUMBA:
    from numba import njit

    _fly_kernel = njit(nogil=True, error_model="numpy")(_fly_kernel)


def fly(
    controller: FlightController,
    vehicle: Vehicle,
    state: tuple[float, ...],
    setpoint: tuple[float, ...],
    n: int,
) -> int:
    """Run up to ``n`` ticks of ``controller`` (on the held ``state`` and ``setpoint`` of
    :meth:`~control.flight_controller.FlightController.update_euler`, floats) and
    ``vehicle`` (airborne: ``vehicle.on_ground`` False) at the vehicle's step; returns the
    ticks run (fewer than ``n`` after a battery update or a touchdown)."""
    c, v = controller, vehicle
    h = v.dt
    h1, h2, h3, h4 = v._max_speeds
    eh, ef, inv_tau = v.motor_lag(h)
    floor = -float("inf") if v.floor_z is None else float(v.floor_z)
    done, c._tick, v._line_i, v._steps = _fly_kernel(
        n, c._tick, c._att_div, c._pos_div, state, setpoint, c.mode == "position",
        c.attitude.chi, c.attitude.constants, c.allocator.constants, c._constants, c._held,
        c.position.chi, c.position.constants, v._x, v._omega, v._energy, v._const,
        v._qlevels, v._max_speed_full, v._line, v._line_i, v._delay, v._min_speed,
        h1, h2, h3, h4, h, eh, ef, inv_tau, v._steps, v.BATTERY_DECIMATION, floor,
    )  # fmt: skip
    held = c._held
    c._speeds = (
        float(held[H_SPEEDS]),
        float(held[H_SPEEDS + 1]),
        float(held[H_SPEEDS + 2]),
        float(held[H_SPEEDS + 3]),
    )
    v.after_steps(h, done, True)
    return done
