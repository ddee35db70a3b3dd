"""The default vehicle and flight controller flown on the vehicle's true state: the closed
loop the mission and reference tests measure tracking on, without sensors or estimator."""

from __future__ import annotations

import numpy as np

from control.flight_controller import FlightController, euler_state, setpoint_tuple
from nav.msgs import Setpoint, StateEstimate
from sim.flight_ticks import fly
from sim.profiles import default_profile
from sim.vehicle import Vehicle


class TrueStateFlight:
    """The default vehicle, airborne (no floor) at ``position`` (3,) [m] in W with its rotors
    at hover speed, and the default flight controller on the vehicle's true state."""

    def __init__(self, position: tuple[float, float, float]) -> None:
        prof = default_profile()
        self.vehicle = Vehicle(prof, position=position, floor_z=None,
                               rotor_speeds=(prof.hover_rotor_speed_rad_s,) * 4)  # fmt: skip
        self.controller = FlightController(prof.nominal())

    def estimate(self, t: float) -> StateEstimate:
        """The true state as a perfect estimate stamped ``t`` [s]."""
        x = self.vehicle.state_tuple
        return StateEstimate(t, np.array(x[0:3]), np.array(x[3:6]), np.array(x[6:10]),
                             np.array(x[10:13]))  # fmt: skip

    def step(self, setpoint: Setpoint) -> None:
        """One position-loop period (0.01 s: 10 vehicle steps) toward ``setpoint``."""
        x = self.vehicle.state_tuple
        state = euler_state(x[0:3], x[3:6], x[6:10], x[10:13])
        fly(self.controller, self.vehicle, state, setpoint_tuple(setpoint), 10)
