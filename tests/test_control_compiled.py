"""The compiled controller (control.laws under numba) gives the plain-Python results bit for bit.

The reference is the same source run as Python: every kernel of the control package swapped
for its ``py_func``, which is what :func:`nav.jit.kernel` runs where numba is missing (and the
operations of the controller before it was compiled; see control.laws). Random states and
setpoints, with bounds tight enough that every saturation and anti-windup branch runs.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from control.allocation import SAT_ROLL_PITCH, SAT_THRUST, SAT_YAW, Allocator
from control.attitude import IntegralBacksteppingAttitude
from control.flight_controller import FlightController
from control.params import ControlLimits
from control.position import IntegralBacksteppingPosition
from nav.jit import HAVE_NUMBA
from sim.profiles import default_profile

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="without numba both runs are Python")

P = default_profile().nominal()
TIGHT = ControlLimits(
    max_tilt_rad=0.2,
    max_accel_xy_m_s2=1.0,
    max_accel_z_m_s2=1.0,
    max_torque_xy_nm=0.3,
    max_torque_z_nm=0.02,
    max_angle_integral_rad_s=0.05,
    max_position_integral_m_s=0.2,
)
WINDUP = ControlLimits(max_angle_integral_rad_s=0.004, max_position_integral_m_s=0.02)


@contextmanager
def _plain_python() -> Iterator[None]:
    """Every compiled kernel the control modules refer to replaced by its Python function."""
    with pytest.MonkeyPatch.context() as mp:
        for name, module in list(sys.modules.items()):
            if name == "control" or name.startswith("control."):
                for attr, obj in list(vars(module).items()):
                    py_func = getattr(obj, "py_func", None)
                    if py_func is not None:
                        mp.setattr(module, attr, py_func)
        yield


def _both(run: Callable[[], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``run()`` as plain Python and compiled."""
    with _plain_python():
        reference = run()
    return reference, run()


def _flight(seed: int, limits: ControlLimits, mode: str, speeds: tuple[float, float] | None
            ) -> np.ndarray:  # fmt: skip
    """(600, 18) speeds, wrench, flags, reference, integrators of 600 ticks from random input;
    ``speeds``: (min, max) rotor speeds [rad/s] of the allocation, None for the vehicle's."""
    rng = np.random.default_rng(seed)
    ctl = FlightController(P, limits=limits, mode=mode)
    if speeds is not None:
        ctl.allocator = Allocator(P, *speeds)
    ctl.set_attitude_reference(*rng.uniform(-0.5, 0.5, 2))
    offset = rng.uniform(-0.5, 0.5, 3)  # [m] a lasting position error: integrators wind up
    rows = []
    for scale in (0.05, 0.5, 3.0):  # near the setpoint .. far off: bounds and saturation
        for _ in range(200):
            setpoint = rng.normal(0.0, scale, 11)
            setpoint[9] = rng.uniform(-4.0, 4.0)  # yaw [rad]
            state = rng.normal(0.0, scale, 12)
            state[0:3] += setpoint[0:3] + offset
            state[6:8] = np.clip(state[6:8], -1.2, 1.2)  # roll, pitch [rad]
            state[8] += setpoint[9] + 0.2  # yaw [rad], wrapped by the law
            o = ctl.update_euler(tuple(state.tolist()), tuple(setpoint.tolist()))
            rows.append((*o, *ctl.wrench, ctl.saturated, *ctl.attitude_reference,
                         *ctl.attitude.chi, *ctl.position.chi))  # fmt: skip
    return np.array(rows)


HOVER = P.hover_rotor_speed_rad_s
NARROW = (0.9 * HOVER, 1.1 * HOVER)  # [rad/s] little room: the allocation saturates


@pytest.mark.parametrize(
    "seed,limits,mode,speeds",
    [
        (0, ControlLimits(), "position", None),
        (1, TIGHT, "position", NARROW),
        (2, TIGHT, "attitude", NARROW),
        (3, ControlLimits.unbounded(), "position", (0.0, math.inf)),
        (4, ControlLimits(), "attitude", None),
        (5, WINDUP, "position", None),
        (6, WINDUP, "attitude", None),
    ],
)
def test_flight_controller_matches_plain_python(
    seed: int, limits: ControlLimits, mode: str, speeds: tuple[float, float] | None
) -> None:
    reference, compiled = _both(lambda: _flight(seed, limits, mode, speeds))
    np.testing.assert_array_equal(compiled, reference)
    if speeds == NARROW:  # the allocation saturated in every way, the torques were clipped
        flags = compiled[:, 8].astype(int)
        for flag in (SAT_ROLL_PITCH, SAT_YAW, SAT_THRUST):
            assert np.any(flags & flag), flag
        assert np.any(np.abs(compiled[:, 5:7]) == limits.max_torque_xy_nm)
        assert np.any(np.abs(compiled[:, 7]) == limits.max_torque_z_nm)
    if limits is WINDUP:  # integrators reached their clamp
        assert np.any(np.abs(compiled[:, 12:15]) == limits.max_angle_integral_rad_s)
        if mode == "position":
            assert np.any(np.abs(compiled[:, 15:18]) == limits.max_position_integral_m_s)


def _laws(limits: ControlLimits) -> np.ndarray:
    """(400, 17) outputs and integrators of the three classes on random input."""
    rng = np.random.default_rng(7)
    att = IntegralBacksteppingAttitude(P, limits=limits)
    pos = IntegralBacksteppingPosition(P, limits=limits)
    alloc = Allocator(P)
    rows = []
    for i in range(400):
        a = rng.normal(0.0, 0.5, 16)
        a[:2] = np.clip(a[:2], -1.2, 1.2)
        u = att.update(*a.tolist(), 0.002, int(rng.integers(0, 8)))
        v = rng.normal(0.0, 3.0, 16).tolist()
        az_rp = pos.update(tuple(v[0:3]), tuple(v[3:6]), v[6], tuple(v[7:10]),
                           tuple(v[10:13]), tuple(v[13:16]), 0.01, i % 3 != 0)  # fmt: skip
        o = alloc.allocate(*rng.uniform([-2, -1, -1, -0.2], [30, 1, 1, 0.2]).tolist())
        rows.append((*u, *az_rp, *o, *att.chi, *pos.chi))
    return np.array(rows)


@pytest.mark.parametrize("limits", [ControlLimits(), TIGHT, ControlLimits.unbounded()])
def test_laws_match_plain_python(limits: ControlLimits) -> None:
    reference, compiled = _both(lambda: _laws(limits))
    np.testing.assert_array_equal(compiled, reference)


def test_the_reference_is_plain_python() -> None:
    """Inside _plain_python no compiled kernel is reachable from the control modules."""
    import control.flight_controller as fc
    import control.laws as laws

    with _plain_python():
        assert not hasattr(fc.attitude_period, "py_func")
        assert not any(hasattr(v, "py_func") for v in vars(laws).values())
    assert hasattr(fc.attitude_period, "py_func")
