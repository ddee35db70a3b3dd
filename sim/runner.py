"""The runner: the composition root and the only owner of time and truth.

One physics tick (1 kHz by default)::

    sensors    IMU / compass / altimeter / laser from the true state, at their rates
    navigate   the navigator fuses them (EKF, scan matching, SLAM): the flight software's belief
    mission    at the position-loop rate, the mission turns the belief into a setpoint
    control    the flight controller turns belief + setpoint into four rotor speeds
    physics    the vehicle (motors, rigid body, battery) advances one step
    check      collisions against the true world
    record     at the telemetry rate: truth and estimate trajectories, frames for the viewer

The flight software (navigator, mission, controller) sees only sensor messages; the truth is
read here and by the evaluation at the end.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from threadpoolctl import threadpool_limits

from control.flight_controller import FlightController, euler_state, setpoint_tuple
from maps.grid import OccupancyGrid
from nav import ekf_models as em
from nav.mission import Mission, Mode
from nav.msgs import (
    CompassReading,
    ImuSample,
    LaserScan,
    RangeReading,
    Setpoint,
    StateEstimate,
)
from nav.navigator import Navigator
from sim.flight_ticks import fly
from sim.sensors.altimeter import Altimeter
from sim.sensors.compass import Compass
from sim.sensors.imu import Imu
from sim.sensors.lidar import Lidar
from sim.telemetry import Frame, MapSnapshot
from sim.trajectory import Trajectory
from sim.vehicle import Vehicle
from sim.world import BodyShape, World


def use_one_core() -> None:
    """Run this process's BLAS/LAPACK (numpy's and scipy's OpenBLAS) on one thread.

    A simulation is a single-threaded program: its matrices are small (15x15 in the EKF,
    sparse pose graphs), where BLAS threads only add hand-offs, and where another process
    keeps the second core busy (an ``eval`` batch, the test workers) their spinning
    competes with the work. A whole office explore ran 6.8 -> 7.7-8.3 times faster than
    real time with one core busy elsewhere; its pose-graph optimizations took 3 s instead
    of 9 (single ones 1.2 s instead of 0.1). Process-wide and lasting; the ``quadnav``
    command, the ``eval`` workers and the tests call it.
    """
    threadpool_limits(limits=1)


class Subscriber(Protocol):
    """Receives what the run publishes (the live viewer, the replay writer)."""

    def publish(self, frame: Frame) -> None:
        """One telemetry frame."""
        ...

    def publish_map(self, snapshot: MapSnapshot) -> None:
        """A new map snapshot."""
        ...


class SensorTap(Protocol):
    """Receives every sensor message the flight software gets, and the estimate at the
    telemetry rate (the bag recorder)."""

    def record_imu(self, sample: ImuSample) -> None: ...
    def record_compass(self, reading: CompassReading) -> None: ...
    def record_range(self, reading: RangeReading) -> None: ...
    def record_scan(self, scan: LaserScan) -> None: ...
    def record_estimate(self, estimate: StateEstimate) -> None: ...


@dataclass(frozen=True)
class Rates:
    """Tick rates [Hz]; each must divide the physics rate."""

    physics_hz: int = 1000  # [Hz]
    imu_hz: int = 200  # [Hz]
    compass_hz: int = 50  # [Hz]
    altimeter_hz: int = 50  # [Hz]
    lidar_hz: int = 10  # [Hz]
    mission_hz: int = 100  # [Hz] mission / setpoint updates (the position-loop rate)
    telemetry_hz: int = 20  # [Hz] trajectory logging and viewer frames
    collision_hz: int = 100  # [Hz]
    map_snapshot_hz: float = 1.0  # [Hz] at most this often

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            rate = getattr(self, f.name)
            if not rate > 0:
                raise ValueError(f"{f.name} must be > 0, got {rate}")
            if f.name not in ("physics_hz", "map_snapshot_hz"):  # "at most": need not divide
                self.divisor(rate, f.name)

    def divisor(self, rate_hz: float, name: str) -> int:
        """Physics ticks per tick of ``rate_hz``; ValueError unless it divides evenly."""
        div = self.physics_hz / rate_hz
        if abs(div - round(div)) > 1e-9 or div < 1:
            raise ValueError(f"{name} ({rate_hz} Hz) must divide the physics rate")
        return int(round(div))


@dataclass
class RunRecord:
    """What a run leaves for the evaluation (arrays at the telemetry rate)."""

    t: list[float] = field(default_factory=list)
    truth: list[tuple[float, ...]] = field(default_factory=list)  # p(3), q(4), v(3)
    estimate: list[tuple[float, ...]] = field(default_factory=list)  # p(3), q(4), v(3)
    nees: list[float] = field(default_factory=list)  # pose NEES (6 dof) per tick
    collisions: int = 0
    collision_events: list[tuple[float, float, float]] = field(default_factory=list)
    distance_flown_m: float = 0.0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    completed: bool = False
    failure: str | None = None

    def trajectory(self, which: str) -> Trajectory:
        """The recorded ``truth`` or ``estimate`` trajectory."""
        a = np.asarray(getattr(self, which), dtype=float).reshape(-1, 10)
        return Trajectory(np.asarray(self.t), a[:, 0:3], a[:, 3:7])


class Simulation:
    """A closed-loop run: world, vehicle, sensors, flight software, subscribers.

    Parameters
    ----------
    world
        The true world (floorplan, floor, ceiling).
    vehicle
        The truth model, resting at its start.
    imu, compass, altimeter, lidar
        Sensor models.
    navigator, mission, controller
        The flight software.
    rng
        The run's one random generator.
    rates
        Tick rates.
    body
        Collision shape.
    subscribers
        Receive frames and map snapshots.
    """

    def __init__(
        self,
        world: World,
        vehicle: Vehicle,
        imu: Imu,
        compass: Compass,
        altimeter: Altimeter,
        lidar: Lidar,
        navigator: Navigator,
        mission: Mission,
        controller: FlightController,
        rng: np.random.Generator,
        rates: Rates | None = None,
        body: BodyShape | None = None,
        subscribers: list[Subscriber] | None = None,
    ) -> None:
        self.world = world
        self.vehicle = vehicle
        self.imu = imu
        self.compass = compass
        self.altimeter = altimeter
        self.lidar = lidar
        self.navigator = navigator
        self.mission = mission
        self.controller = controller
        self.rng = rng
        self.rates = rates or Rates()
        self.body = body or BodyShape()
        self.subscribers = list(subscribers or [])
        self.record = RunRecord()
        self.hooks: list = []  # callables (sim, t) run at the mission rate (faults, viewer)
        self.taps: list[SensorTap] = []  # receive every sensor message and the estimate
        r = self.rates
        self._div = {
            "imu": r.divisor(r.imu_hz, "IMU rate"),
            "compass": r.divisor(r.compass_hz, "compass rate"),
            "altimeter": r.divisor(r.altimeter_hz, "altimeter rate"),
            "lidar": r.divisor(r.lidar_hz, "lidar rate"),
            "mission": r.divisor(r.mission_hz, "mission rate"),
            "telemetry": r.divisor(r.telemetry_hz, "telemetry rate"),
            "collision": r.divisor(r.collision_hz, "collision rate"),
        }
        # ticks with none of these events only run the controller and the physics
        self._event_div = math.gcd(*self._div.values())
        self.dt = 1.0 / r.physics_hz
        self.tick = 0
        self.last_scan: LaserScan | None = None
        self.lidar_enabled = True  # faults may switch sensors off
        self.coverage = float("nan")  # [-] explored fraction, set by a coverage probe
        self._setpoint: Setpoint | None = None
        # the controller's float views of the latest estimate and setpoint (euler_state,
        # setpoint_tuple), converted once per new object instead of at every tick
        self._held_estimate: StateEstimate | None = None
        self._held_state: tuple[float, ...] = ()
        self._held_setpoint: Setpoint | None = None
        self._held_setpoint_tuple: tuple[float, ...] = ()
        self._armed = False
        self._mode = Mode.ALIGN  # the mission's mode at the last mission tick
        self._in_contact = False
        self._settled = False  # navigator.finish() done (after the mission finished)
        self._last_map_stamp = -math.inf
        self._last_map_obj: OccupancyGrid | None = None
        self._last_pos = vehicle.position

    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
        return self.tick * self.dt

    # ------------------------------------------------------------------ the loop
    def run(self, max_time_s: float, stop_when_finished: bool = True) -> RunRecord:
        """Run until the mission finishes (landed) or ``max_time_s`` [s] of simulated time."""
        wall0 = time.perf_counter()
        n_max = int(round(max_time_s * self.rates.physics_hz))
        while self.tick < n_max:
            self.step()
            if stop_when_finished and self.mission.finished:
                break
            self._coast(n_max)
        if stop_when_finished and self.mission.finished and not self._settled:
            self.navigator.finish()  # landed: the flight software settles its map
            self._settled = True
        rec = self.record
        rec.sim_time_s = self.time_s
        rec.wall_time_s += time.perf_counter() - wall0
        # a run that touched an obstacle did not complete, whatever the mission reported
        # (the contract's exit code 3)
        rec.completed = (self.mission.finished and self.mission.failure is None
                         and rec.collisions == 0)  # fmt: skip
        rec.failure = self.mission.failure or (
            f"{rec.collisions} collision(s)" if rec.collisions else None
        )
        if not self.mission.finished and rec.failure is None:
            rec.failure = f"mission not finished within {max_time_s:g} s (mode {self.mission.mode})"
        return rec

    def step(self) -> None:
        """One physics tick (see the module docstring)."""
        k = self.tick
        if k % self._event_div:  # no sensor, mission, telemetry or collision event
            self._fly()
            self.tick = k + 1
            return
        t, d = k * self.dt, self._div
        veh, nav = self.vehicle, self.navigator
        taps = self.taps
        if k % d["imu"] == 0:
            sample = self.imu.measure(t, veh.specific_force, veh.angular_velocity)
            nav.add_imu(sample)
            for tap in taps:
                tap.record_imu(sample)
        if k % d["compass"] == 0:
            reading = self.compass.measure(t, veh.position, veh.world_from_body(), self.rng)
            nav.add_compass(reading)
            for tap in taps:
                tap.record_compass(reading)
        if k % d["altimeter"] == 0:
            rng_reading = self.altimeter.measure(t, veh.position, veh.world_from_body(), self.rng)
            nav.add_range(rng_reading)
            for tap in taps:
                tap.record_range(rng_reading)
        if k % d["lidar"] == 0 and self.lidar_enabled:
            scan = self.lidar.scan(t, veh.position, veh.world_from_body(), self.rng)
            self.last_scan = scan
            nav.add_scan(scan)
            for tap in taps:
                tap.record_scan(scan)
        if k % d["mission"] == 0:
            for hook in self.hooks:
                hook(self, t)
            est = nav.estimate()
            out = self.mission.update(t, est, nav.map(), veh.battery.soc, nav.obstacles)
            home = self.mission.home
            if out.mode == Mode.ALIGN and self._mode == Mode.LANDED and home is not None:
                # a take-off after a landing (the ground station): align again where it rests
                nav.realign(np.array([est.position[0], est.position[1], home[2]]))
            self._mode = out.mode
            self._setpoint = out.setpoint
            if out.armed and not self._armed:
                self.controller.reset()
            if out.armed != self._armed:
                nav.set_resting(None if out.armed or home is None else float(home[2]))
            self._armed = out.armed
        if k % d["telemetry"] == 0:
            self._record(t)  # truth and estimate of the same instant, before the step
        self._fly()
        self.tick += 1
        if k % d["collision"] == 0:
            self._check_collision(t)

    def _fly(self) -> None:
        """The controller's tick on the current estimate and setpoint, and the physics step
        (rotors off while disarmed)."""
        held = self._controller_inputs()
        if held is None:
            self.vehicle.step_floats(0.0, 0.0, 0.0, 0.0)
            return
        c1, c2, c3, c4 = self.controller.update_euler(*held)
        self.vehicle.step_floats(c1, c2, c3, c4)

    def _coast(self, n_max: int) -> None:
        """The ticks from now to the next event tick (at most to tick ``n_max``): in flight,
        controller and physics in one compiled call (:func:`sim.flight_ticks.fly`, the same
        states as tick by tick); on the ground or disarmed, tick by tick."""
        n = min(-self.tick % self._event_div, n_max - self.tick)
        held = self._controller_inputs() if n > 0 else None
        while n > 0 and held is not None and not self.vehicle.on_ground:
            done = fly(self.controller, self.vehicle, held[0], held[1], n)
            self.tick += done
            n -= done
        for _ in range(n):
            self.step()

    def _controller_inputs(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """The controller's float views of the current estimate and setpoint
        (:func:`~control.flight_controller.euler_state`, ``setpoint_tuple``), converted once
        per new object; None while disarmed."""
        sp = self._setpoint
        if not (self._armed and sp is not None):
            return None
        est = self.navigator.estimate()
        if est is not self._held_estimate:
            self._held_estimate = est
            self._held_state = euler_state(
                est.position, est.velocity, est.quaternion, est.angular_velocity
            )
        if sp is not self._held_setpoint:
            self._held_setpoint, self._held_setpoint_tuple = sp, setpoint_tuple(sp)
        return self._held_state, self._held_setpoint_tuple

    # ------------------------------------------------------------------ checks and records
    def _check_collision(self, t: float) -> None:
        """Count contacts with walls, the ceiling or the map edge (rising edges)."""
        c = self.world.check_collision(self.vehicle.position, self.body)
        contact = c.wall or c.ceiling or c.outside
        if contact and not self._in_contact:
            self.record.collisions += 1
            p = self.vehicle.position
            self.record.collision_events.append((t, float(p[0]), float(p[1])))
        self._in_contact = contact

    def _record(self, t: float) -> None:
        veh, est = self.vehicle, self.navigator.estimate()
        rec = self.record
        x = veh.state_tuple  # p_W, v_W, q, w_B as floats
        p = veh.position
        rec.t.append(t)
        rec.truth.append(x[0:3] + x[6:10] + x[3:6])
        rec.estimate.append(
            tuple(est.position.tolist() + est.quaternion.tolist() + est.velocity.tolist())
        )
        rec.distance_flown_m += math.hypot(x[0] - self._last_pos[0], x[1] - self._last_pos[1])
        self._last_pos = p
        for tap in self.taps:
            tap.record_estimate(est)
        if self.navigator.aligned:
            rec.nees.append(pose_nees(p, veh.quaternion, est.position, est.quaternion,
                                      est.covariance))  # fmt: skip
        if not self.subscribers:
            return
        frame = self._frame(t, est)
        grid = self.navigator.map()
        for s in self.subscribers:
            s.publish(frame)
        if grid is not self._last_map_obj and t - self._last_map_stamp >= 1.0 / (
            self.rates.map_snapshot_hz
        ):
            self._last_map_obj, self._last_map_stamp = grid, t
            for s in self.subscribers:
                s.publish_map(MapSnapshot(t, grid))

    def _frame(self, t: float, est) -> Frame:  # noqa: ANN001 (StateEstimate)
        veh = self.vehicle
        bat = veh.battery_state()
        health = self.navigator.ekf.health if self.navigator.aligned else None
        gates = {}
        if health is not None:
            for name in ("compass", "altimeter", "pose"):
                h = getattr(health, name)
                gates[name] = [h.accepted, h.rejected]
        sp = self._setpoint.position if self._setpoint is not None else veh.position
        return Frame(
            stamp=t,
            truth_position=veh.position,
            truth_quaternion=veh.quaternion,
            est_position=est.position,
            est_quaternion=est.quaternion,
            est_position_cov=est.covariance[0:3, 0:3],
            rotor_speeds=veh.rotor_speeds,
            scan_points=self._scan_points_world(),
            setpoint=np.asarray(sp),
            mode=str(self.mission.mode),
            battery_v=bat.voltage_v,
            battery_remaining=bat.soc,
            speed_mps=float(np.linalg.norm(veh.velocity[:2])),
            ekf_healthy=bool(est.healthy),
            gate_counts=gates,
            coverage=self.coverage,
            path=self.mission.path,
        )

    def _scan_points_world(self) -> np.ndarray:
        """(n, 3) returns of the last scan in W [m], from the true sensor pose (for display)."""
        scan = self.last_scan
        if scan is None:
            return np.zeros((0, 3))
        ok = np.isfinite(scan.ranges)
        a, r = scan.angles[ok], scan.ranges[ok]
        pts_s = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)])
        p, rot = self.lidar.sensor_pose(self.vehicle.position, self.vehicle.world_from_body())
        return pts_s @ rot.T + p


def pose_nees(
    p_true: np.ndarray,
    q_true: np.ndarray,
    p_est: np.ndarray,
    q_est: np.ndarray,
    cov: np.ndarray,
) -> float:
    """Normalised estimation error squared of the 6-dof pose (position and attitude).

    The error state is ``[dp, dtheta]`` with ``dp = p_true - p_est`` and ``dtheta`` the
    body-frame rotation vector with ``q_true = q_est (x) Exp(dtheta)`` (the EKF's convention);
    ``NEES = e^T P^-1 e`` with P the matching 6x6 block (indices 0:3 and 6:9).
    """
    q_est = np.asarray(q_est, dtype=float)
    q_true = np.asarray(q_true, dtype=float)
    dth = em.rotvec_from_quat(em.quat_multiply(em.quat_conjugate(q_est), q_true))
    e = np.concatenate([np.asarray(p_true) - p_est, dth])
    block = np.asarray(cov).take(_POSE_BLOCK)
    return float(e @ np.linalg.solve(block, e))


_POSE = np.r_[0:3, 6:9]  # position and attitude rows of the (15, 15) error covariance
_POSE_BLOCK = _POSE[:, None] * 15 + _POSE[None, :]  # (6, 6) their block's flat indices
