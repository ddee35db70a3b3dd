"""Integral-backstepping laws: exact inversion, error dynamics, signs, rates, mismatch."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from control.allocation import Allocator
from control.attitude import (
    IntegralBacksteppingAttitude,
    euler_from_quaternion,
    quaternion_from_euler,
)
from control.flight_controller import FlightController
from control.params import AttitudeGains, ControlLimits
from control.position import IntegralBacksteppingPosition
from nav.msgs import Setpoint, StateEstimate
from sim.paper import run_figure
from sim.profiles import default_profile
from sim.vehicle import Vehicle, with_ideal_aerodynamics

PROF = default_profile()
P = PROF.nominal()


def _euler_rate_matrix(e: np.ndarray) -> np.ndarray:
    ph, th, _ = e
    return np.array(
        [
            [1, math.sin(ph) * math.tan(th), math.cos(ph) * math.tan(th)],
            [0, math.cos(ph), -math.sin(ph)],
            [0, math.sin(ph) / math.cos(th), math.cos(ph) / math.cos(th)],
        ]
    )


def test_attitude_torques_produce_the_commanded_euler_acceleration() -> None:
    """Zero errors: the law reduces to the feed-forward, which the torques must realise."""
    rng = np.random.default_rng(0)
    inertia = np.diag([P.ixx_kg_m2, P.iyy_kg_m2, P.izz_kg_m2])
    for _ in range(20):
        eta = rng.uniform(-0.6, 0.6, 3)
        w = rng.uniform(-3.0, 3.0, 3)
        omega_r = rng.uniform(-200.0, 200.0)
        dd = rng.uniform(-5.0, 5.0, 3)
        law = IntegralBacksteppingAttitude(P, limits=ControlLimits.unbounded())
        etad = _euler_rate_matrix(eta) @ w
        tau = np.array(law.update(*eta, *w, *eta, *etad, *dd, omega_r, 0.002))
        h_r = np.array([0.0, 0.0, -P.rotor_inertia_kg_m2 * omega_r])
        wd = np.linalg.solve(inertia, tau - np.cross(w, inertia @ w) - np.cross(w, h_r))
        h = 1e-6
        f = lambda e, ww: _euler_rate_matrix(e) @ ww  # noqa: E731
        num = (f(eta + etad * h, w + wd * h) - f(eta - etad * h, w - wd * h)) / (2 * h)
        np.testing.assert_allclose(num, dd, atol=1e-6)


def _linear_error_response(c1, c2, lam, e0, t):
    a = np.array([[0, 1, 0], [-lam, -c1, 1], [0, -1, -c2]])
    s = solve_ivp(lambda _, x: a @ x, (0, t[-1]), [0.0, e0, c1 * e0], t_eval=t, rtol=1e-10)
    return s.y[1]


def test_position_law_signs_and_eq28() -> None:
    pos = IntegralBacksteppingPosition(P, limits=ControlLimits.unbounded())
    g = P.gravity_m_s2
    z3 = (0.0, 0.0, 0.0)
    # at the setpoint with no feed-forward: hover, level
    assert pos.update(z3, z3, 0.0, z3, z3, z3, 0.01) == pytest.approx((0.0, 0.0, 0.0))
    # +x acceleration: pitch forward (positive pitch is nose down with z up)
    az, rd, pd = pos.update(z3, z3, 0.0, z3, z3, (1.0, 0.0, 0.0), 0.01)
    assert (az, rd) == pytest.approx((0.0, 0.0), abs=1e-12) and pd == pytest.approx(
        math.atan(1 / g)
    )
    # +y acceleration: negative roll (eq. 27 without the printed minus sign)
    az, rd, pd = pos.update(z3, z3, 0.0, z3, z3, (0.0, 1.0, 0.0), 0.01)
    assert rd == pytest.approx(-math.atan(1 / g)) and pd == pytest.approx(0.0, abs=1e-12)
    # yaw 90 deg: +x acceleration is the body's -y direction: positive roll
    _, rd, pd = pos.update(z3, z3, math.pi / 2, z3, z3, (1.0, 0.0, 0.0), 0.01)
    assert rd == pytest.approx(math.atan(1 / g)) and pd == pytest.approx(0.0, abs=1e-9)
    # the thrust direction of (rd, pd) is the requested acceleration (both axes at once)
    _, rd, pd = pos.update(z3, z3, 0.3, z3, z3, (2.0, -1.5, 0.5), 0.01)
    r = np.array(euler_to_matrix(rd, pd, 0.3))
    np.testing.assert_allclose(r[:, 2] / r[2, 2] * (g + 0.5), [2.0, -1.5, g + 0.5], atol=1e-9)


def euler_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()


def test_integrators_do_not_wind_up_when_bounded() -> None:
    lim = ControlLimits(max_tilt_rad=0.2, max_position_integral_m_s=1.0)
    pos = IntegralBacksteppingPosition(P, limits=lim)
    z3 = (0.0, 0.0, 0.0)
    for _ in range(1000):  # 50 m away: tilt-bounded the whole time
        pos.update(z3, z3, 0.0, (50.0, 0.0, 0.0), z3, z3, 0.01)
    assert pos.chi[0] == 0.0  # frozen while bounded
    att = IntegralBacksteppingAttitude(P, limits=ControlLimits(max_angle_integral_rad_s=0.3))
    for _ in range(2000):
        att.update(0, 0, 0, 0, 0, 0, 1e-3, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.002)
    assert att.chi[0] == pytest.approx(2000 * 0.002 * 1e-3)  # small error: integrates
    for _ in range(2000):
        att.update(0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.002)
    assert att.chi[0] <= 0.3  # clamped


def test_loop_rates_and_message_api() -> None:
    with pytest.raises(ValueError):
        FlightController(P, attitude_rate_hz=300)
    with pytest.raises(ValueError):
        FlightController(P, attitude_rate_hz=250, position_rate_hz=200)
    a = FlightController(P)
    b = FlightController(P)
    est = StateEstimate(0.0, np.array([0.1, -0.2, 0.9]), np.array([0.05, 0.0, -0.1]),
                        np.array(quaternion_from_euler(0.05, -0.02, 0.1)),
                        np.array([0.1, 0.2, -0.05]))  # fmt: skip
    sp = Setpoint(0.0, np.array([1.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.2)
    rpy = euler_from_quaternion(*est.quaternion)
    tup = (*est.position, *est.velocity, *rpy, *est.angular_velocity)
    spt = (1.0, 0.0, 1.0, 0, 0, 0, 0, 0, 0, 0.2, 0.0)
    outs = []
    for _ in range(20):
        oa = a.update(est, sp)
        ob = b.update_euler(tup, spt)
        np.testing.assert_allclose(oa, ob, rtol=1e-12)
        outs.append(oa)
    # the command changes only on attitude ticks (500 Hz of a 1 kHz tick)
    for k in range(1, 20, 2):
        np.testing.assert_array_equal(outs[k], outs[k - 1])
    assert a.attitude_reference[2] == 0.2


@pytest.mark.parametrize("mass,inertia", [(1.2, 1.2), (0.8, 0.8), (1.2, 0.8), (0.8, 1.2)])
def test_converges_with_mass_and_inertia_mismatch(mass: float, inertia: float) -> None:
    """The Fig. 8 flight (with the paper's disturbances) on a truth that is +-20 % off."""
    run = run_figure("fig8", ideal=False, truth=PROF.scaled(mass=mass, inertia=inertia))
    late = run.col("t") >= 18.0
    for name in ("x", "y", "z"):
        assert np.all(np.abs(run.col(name)[late] - 1.0) < 0.06), name
    for name in ("roll", "pitch"):
        assert np.all(np.abs(run.col(name)[late]) < 0.03), name  # ~ -bias +- noise


@pytest.mark.parametrize("mass,inertia", [(1.2, 1.2), (0.8, 0.8)])
def test_ideal_run_converges_with_mismatch(mass: float, inertia: float) -> None:
    run = run_figure("fig8", ideal=True, truth=PROF.scaled(mass=mass, inertia=inertia))
    late = run.col("t") >= 18.0
    for name in ("x", "y", "z"):
        assert np.all(np.abs(run.col(name)[late] - 1.0) < 0.05), name


@pytest.mark.parametrize("axis", [0, 1, 2])  # roll, pitch, yaw: (c1, c2, lam1) .. (c5, c6, lam3)
def test_closed_loop_attitude_follows_the_derived_error_dynamics(axis: int) -> None:
    """chi' = e1, e1' = -c1 e1 - lambda1 chi + e2, e2' = -e1 - c2 e2 (eq. 13, 17), with each
    axis's own gains, from a 0.4 rad error: the law inverts the rigid-body model exactly, so
    the angle follows the linear error dynamics (pitch with c3, c4 and yaw with c5, c6: a law
    with two axes' gains swapped fails here)."""
    g = AttitudeGains()
    c_a, c_b, lam = [(g.c1, g.c2, g.lam1), (g.c3, g.c4, g.lam2), (g.c5, g.c6, g.lam3)][axis]
    prof = with_ideal_aerodynamics(default_profile())
    eta0 = [0.0, 0.0, 0.0]
    eta0[axis] = 0.4
    veh = Vehicle(prof, quaternion=quaternion_from_euler(*eta0), floor_z=None,
                  ideal_motors=True, rotor_speeds=(prof.hover_rotor_speed_rad_s,) * 4)  # fmt: skip
    ctl = FlightController(prof.nominal(), attitude_gains=g, limits=ControlLimits.unbounded(),
                           mode="attitude")  # fmt: skip
    ctl.allocator = Allocator(ctl.params, 0.0, math.inf)
    sp = (0.0,) * 11
    angle = []
    for _ in range(3000):
        x = veh.state_tuple
        rpy = euler_from_quaternion(*x[6:10])
        angle.append(rpy[axis])
        veh.step_floats(*ctl.update_euler((*x[0:6], *rpy, *x[10:13]), sp))
    t = np.arange(3000) * 1e-3
    expected = -_linear_error_response(c_a, c_b, lam, -0.4, t)
    np.testing.assert_allclose(angle, expected, atol=2e-3)
    late = np.max(np.abs(np.array(angle[1000:]) - expected[1000:]))
    assert late < (2e-4, 2e-4, 1e-3)[axis]  # [rad] after 1 s (measured: yaw 0.5 mrad)
