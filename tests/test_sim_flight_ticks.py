"""The compiled stretch of ticks (sim.flight_ticks.fly) against the tick-by-tick path."""

from __future__ import annotations

import numpy as np
import pytest

from control.flight_controller import FlightController
from sim.flight_ticks import fly
from sim.profiles import default_profile
from sim.vehicle import Vehicle


def _pair(z: float, vz: float) -> tuple[tuple[FlightController, Vehicle], ...]:
    """Two identical controller + vehicle pairs, the vehicle at height ``z`` [m] moving at
    ``vz`` [m/s] above a floor at 0 (default profile: quantized, delayed motors, battery)."""
    prof = default_profile()
    out = []
    for _ in range(2):
        veh = Vehicle(prof, position=(0.3, -0.2, z), velocity=(0.2, 0.0, vz), floor_z=0.0,
                      rotor_speeds=(prof.hover_rotor_speed_rad_s,) * 4)  # fmt: skip
        out.append((FlightController(prof.nominal()), veh))
    return tuple(out)


def _state(veh: Vehicle) -> tuple[float, ...]:
    """The controller's float state of the vehicle's true state (a perfect estimate)."""
    from control.attitude import euler_from_quaternion

    x = veh.state_tuple
    return (*x[0:6], *euler_from_quaternion(x[6], x[7], x[8], x[9]), *x[10:13])


@pytest.mark.parametrize(("z", "vz", "goal_z"), [(1.0, 0.0, 2.0), (0.05, -0.6, -0.5)])
def test_fly_matches_tick_by_tick(z: float, vz: float, goal_z: float) -> None:
    """Bit for bit the same vehicle, rotor, delay-line, controller and battery states as
    update_euler + step_floats tick by tick, over stretches that cross battery updates (every
    10 steps) and, descending onto the floor, a touchdown (where fly stops early)."""
    (c1, v1), (c2, v2) = _pair(z, vz)
    setpoint = (1.0, 0.5, goal_z, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0)
    stops = 0
    for _ in range(120):  # 120 stretches of up to 7 ticks, the estimate held over each
        state = _state(v1)
        n = 7
        while n > 0 and not v2.on_ground:
            done = fly(c2, v2, state, setpoint, n)
            stops += done < n
            n -= done
        for _ in range(7):
            w = c1.update_euler(state, setpoint)
            v1.step_floats(*w)
        for _ in range(n):  # on the ground: the rest tick by tick, as the runner does
            v2.step_floats(*c2.update_euler(state, setpoint))
        np.testing.assert_array_equal(v2.state_tuple, v1.state_tuple)
        np.testing.assert_array_equal(v2.rotor_speeds, v1.rotor_speeds)
        np.testing.assert_array_equal(v2._line, v1._line)
        np.testing.assert_array_equal(c2._held, c1._held)
        np.testing.assert_array_equal(c2.attitude.chi, c1.attitude.chi)
        np.testing.assert_array_equal(c2.position.chi, c1.position.chi)
        assert (c2._tick, c2._speeds) == (c1._tick, c1._speeds)
        assert (v2.time_s, v2.on_ground) == (v1.time_s, v1.on_ground)
        assert v2.battery.soc == v1.battery.soc
    assert stops > 0  # battery updates (and the touchdown) did stop a stretch
    if goal_z < 0.0:
        assert v1.on_ground and v1.last_touchdown_speed_m_s > 0.0
