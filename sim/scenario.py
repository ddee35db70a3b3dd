"""Scenario: the one factory that knows the shape of a run's configuration.

A :class:`ScenarioConfig` (defaults, overridden by ``--config FILE.yaml`` and by flags) and a
map file become a wired :class:`sim.runner.Simulation`: the true world, vehicle and sensors,
and the flight software (navigator, mission, controller) configured from the sensors'
datasheet values and the nominal vehicle, never from the truth (the nominal vehicle and the
rotor-drag coefficient the EKF uses are the profile's own, as a controller designer and a
drag identification from flight logs would have them; the EKF takes the coefficient as 10 %
uncertain).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.flight_controller import FlightController
from maps.errors import BadInputError
from maps.grid import FREE, OccupancyGrid
from maps.io import MapFile, parse_yaml, yaml_float
from nav.ekf import EkfConfig, ErrorStateEkf
from nav.ekf_models import quat_from_euler
from nav.guard import GuardConfig
from nav.mission import Mission, MissionConfig, Task
from nav.navigator import MapLocalizer, Navigator, NavigatorConfig, SlamLocalizer
from sim.profiles import VehicleProfile, load_profile
from sim.runner import Rates, Simulation, Subscriber
from sim.sensors.altimeter import Altimeter, AltimeterConfig
from sim.sensors.compass import Compass, CompassConfig
from sim.sensors.imu import Imu, ImuConfig
from sim.sensors.lidar import LIDAR_PROFILES, Lidar, LidarMount
from sim.vehicle import Vehicle
from sim.world import BodyShape, World


@dataclass
class ScenarioConfig:
    """Everything a run can be configured with (``--config`` YAML keys are these fields)."""

    lidar: str = "urg-04lx"  # scanner profile name
    vehicle: str | None = None  # vehicle profile YAML (None: the paper's quadrotor)
    localization: str = "map"  # "map" (known floorplan) or "slam"
    seed: int = 0  # the run's random seed
    max_time_s: float = 600.0  # [s] simulated time limit
    match_latency_s: float = 0.05  # [s] scan stamp -> pose measurement available
    mission: MissionConfig = field(default_factory=MissionConfig)
    guard: GuardConfig = field(default_factory=GuardConfig)  # the proximity guard (nav.guard)
    imu: ImuConfig = field(default_factory=ImuConfig)
    compass: CompassConfig = field(default_factory=CompassConfig)
    altimeter: AltimeterConfig = field(default_factory=AltimeterConfig)
    rates: Rates = field(default_factory=Rates)
    body: BodyShape = field(default_factory=BodyShape)

    def __post_init__(self) -> None:
        if self.lidar not in LIDAR_PROFILES:
            raise BadInputError("--lidar", f"unknown scanner {self.lidar!r}; one of "
                                f"{', '.join(sorted(LIDAR_PROFILES))}")  # fmt: skip
        if self.localization not in ("map", "slam"):
            raise BadInputError("--localization", "must be 'map' or 'slam'")


_NESTED = {
    "mission": MissionConfig,
    "guard": GuardConfig,
    "imu": ImuConfig,
    "compass": CompassConfig,
    "altimeter": AltimeterConfig,
    "rates": Rates,
    "body": BodyShape,
}


# [m] how far inside the IR altimeter's range a flight height must stay (the range along a
# body tilted by 15 deg is 3.5 % longer; noise): above the range the height is not measured,
# and an office goto at a cruise of 1.5 m (the altimeter's whole range) climbed to 2.57 m,
# 13 cm under the ceiling, and "landed" 1.5 m above the floor
ALTIMETER_MARGIN_M = 0.2
SURFACE_MARGIN_M = 0.3  # [m] from the floor and from the ceiling
HEIGHTS_RULE = (
    f"{SURFACE_MARGIN_M:g} m from floor and ceiling, and {ALTIMETER_MARGIN_M:g} m inside the "
    "altimeter's range"
)


def flight_heights(map_file: MapFile, cfg: ScenarioConfig) -> tuple[float, float]:
    """The (lowest, highest) height [m] in W a waypoint or the cruise may have on
    ``map_file`` (:data:`HEIGHTS_RULE`); BadInputError naming the map when none is left."""
    env = map_file.environment
    lo = env.floor_z_m + SURFACE_MARGIN_M
    hi = min(env.ceiling_z_m - SURFACE_MARGIN_M,
             env.floor_z_m + cfg.altimeter.max_range_m - ALTIMETER_MARGIN_M)  # fmt: skip
    if lo > hi:
        raise BadInputError(
            str(map_file.yaml_path), f"a floor at {env.floor_z_m:g} m and a ceiling at "
            f"{env.ceiling_z_m:g} m leave no height to fly at ({HEIGHTS_RULE})",
            "quadnav.ceiling_z_m",
        )  # fmt: skip
    return lo, hi


def check_cruise(z: float, map_file: MapFile, cfg: ScenarioConfig, src: str) -> None:
    """BadInputError (``src``, ``mission.cruise_z_m``) unless the cruise height ``z`` [m]
    lies within :func:`flight_heights`."""
    lo, hi = flight_heights(map_file, cfg)
    if not lo <= z <= hi:
        raise BadInputError(
            src, f"the cruise altitude {z:g} m must lie between {lo:g} and {hi:g} m on "
            f"{Path(map_file.yaml_path).name} ({HEIGHTS_RULE})", "mission.cruise_z_m",
        )  # fmt: skip


def config_sets(path: str | Path | None, section: str, key: str) -> bool:
    """True when the scenario YAML at ``path`` (already read by :func:`load_config`) gives
    ``section.key`` itself, rather than leaving it to its default."""
    if path is None:
        return False
    data = parse_yaml(Path(path).read_text(), str(path)) or {}
    return isinstance(data.get(section), dict) and key in data[section]


def load_config(path: str | Path | None, overrides: dict[str, Any]) -> ScenarioConfig:
    """Defaults, then the YAML file at ``path`` (if any), then non-None ``overrides``.

    Raises BadInputError naming the file and key for unknown keys, wrong types or numbers
    out of range, or the vehicle profile when it cannot be loaded.
    """
    data: dict[str, Any] = {}
    src = str(path) if path is not None else "--config"
    if path is not None:
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise BadInputError(src, f"cannot read the config ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise BadInputError(src, "not a YAML file") from None
        loaded = parse_yaml(text, src, "not a YAML file ({})")
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise BadInputError(src, "the config must be a YAML mapping of keys to values")
        data = dict(loaded)
    flags = {k: v for k, v in overrides.items() if v is not None}
    data.update(flags)
    kwargs: dict[str, Any] = {}
    known = {f.name: f for f in dataclasses.fields(ScenarioConfig)}
    for key, value in data.items():
        if key not in known:
            raise BadInputError(src, f"unknown key; known: {', '.join(known)}", key)
        if key in _NESTED:
            kwargs[key] = _nested(_NESTED[key], value, src, key)
        elif key in flags:  # a command-line flag: named as the user typed it
            flag = "--" + key.replace("_", "-")
            kwargs[key] = _typed(known[key].type, value, flag, key, None)
        else:
            kwargs[key] = _typed(known[key].type, value, src, key, key)
    try:
        cfg = ScenarioConfig(**kwargs)
    except BadInputError as exc:
        key = exc.source.removeprefix("--").replace("-", "_")
        if key in data and key not in flags:  # the file's key, not the flag it names
            raise BadInputError(src, exc.message, key) from None
        raise
    except (TypeError, ValueError) as exc:
        raise BadInputError(src, str(exc)) from None
    if cfg.vehicle is not None:  # readable and valid before any run (each would fail)
        load_profile(cfg.vehicle)
    return cfg


def _nested(cls: type, value: Any, src: str, key: str) -> Any:
    """One nested config dataclass from a mapping, with every key checked."""
    if not isinstance(value, dict):
        raise BadInputError(src, "must be a mapping", key)
    names = {f.name: f for f in dataclasses.fields(cls)}
    kw = {}
    for k, v in value.items():
        if k not in names:
            raise BadInputError(src, f"unknown key; known: {', '.join(names)}", f"{key}.{k}")
        default = getattr(cls(), k)
        if isinstance(default, tuple):
            if not isinstance(v, list | tuple) or len(v) != len(default):
                raise BadInputError(src, f"must be a list of {len(default)}", f"{key}.{k}")
            v = tuple(_number(x, src, f"{key}.{k}") for x in v)
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise BadInputError(src, "must be true or false", f"{key}.{k}")
        elif isinstance(default, int | float):
            v = _number(v, src, f"{key}.{k}")
            if isinstance(default, int):
                if v != int(v):
                    raise BadInputError(src, "must be an integer", f"{key}.{k}")
                v = int(v)
            _check_sign(v, src, f"{key}.{k}", f"{key}.{k}")
            _check_range(v, src, f"{key}.{k}")
        kw[k] = v
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise BadInputError(src, str(exc), key) from None


# Config numbers that may be negative (angles of the Earth's field); every other number is
# a size, rate, time, speed, acceleration or noise level and may not be (a tuple is a signed
# bias or offset). Those in _POSITIVE may not be zero either: a zero radius, rate, speed or
# range turns a check off or divides by zero. Measured cause: ``body: {radius_m: -1}`` flew
# 2 cm from a wall with every clearance check and the collision count off, exit 0.
_SIGNED = {"compass.declination_rad", "compass.inclination_rad"}
_POSITIVE = {
    "max_time_s", "body.radius_m", "mission.cruise_z_m", "mission.climb_speed_mps",
    "mission.land_speed_mps", "mission.max_speed_mps", "mission.max_accel_mps2",
    "mission.moving_speed_mps", "mission.hard_brake_mps2", "mission.max_yaw_rate_radps",
    "mission.manual_speed_mps", "mission.manual_climb_mps", "mission.manual_yaw_rate_radps",
    "guard.radius_m", "guard.brake_mps2", "guard.reach_m", "guard.spacing_m",
    "guard.iterations", "imu.rate_hz", "imu.gyro_range", "imu.accel_range", "imu.adc_bits",
    "compass.rate_hz", "compass.field_strength_uT", "altimeter.rate_hz",
    "altimeter.max_range_m", *(f"rates.{f.name}" for f in dataclasses.fields(Rates)),
}  # fmt: skip


# Config numbers with bounds beyond their sign: (lowest, highest), both allowed. A 1-bit IMU
# reads only full scale (the filter failed with a LinAlgError, exit 1); a low-battery
# fraction of 5 sent every mission home at take-off (exit 3, as if the battery were flat).
_RANGES = {
    "mission.low_battery_fraction": (0.0, 1.0),
    "imu.adc_bits": (8, 32),
}


def _check_range(v: float, src: str, key: str) -> None:
    """BadInputError (``src``, field ``key``) unless ``v`` lies in ``_RANGES[key]`` (if any)."""
    lo, hi = _RANGES.get(key, (-math.inf, math.inf))
    if not lo <= v <= hi:
        raise BadInputError(src, f"must lie in [{lo:g}, {hi:g}], got {v:g}", key)


def _check_sign(v: float, src: str, key: str, shown: str | None) -> None:
    """BadInputError (``src``, field ``shown``) unless ``v`` has the sign config number
    ``key`` allows."""
    if key in _SIGNED:
        return
    if key in _POSITIVE and not v > 0:
        raise BadInputError(src, f"must be > 0, got {v:g}", shown)
    if v < 0:
        raise BadInputError(src, f"must be >= 0, got {v:g}", shown)


def _number(v: Any, src: str, key: str | None) -> float:
    """A finite config number (a numeric string too: YAML reads ``1e-5`` as one)."""
    out = yaml_float(v)
    if out is None:
        raise BadInputError(src, f"must be a finite number, got {v!r}", key)
    return out


def _typed(annotation: Any, v: Any, src: str, key: str, shown: str | None) -> Any:
    """Config value ``v`` of top-level ``key`` checked against its type ``annotation``; an
    error names ``src`` and the field ``shown`` (None for a command-line flag)."""
    ann = str(annotation)
    if ann.startswith("int"):
        if isinstance(v, bool) or not isinstance(v, int):
            raise BadInputError(src, f"must be an integer, got {v!r}", shown)
        _check_sign(v, src, key, shown)
        return v
    if ann.startswith("float"):
        f = _number(v, src, shown)
        _check_sign(f, src, key, shown)
        return f
    if not (v is None or isinstance(v, str)):
        raise BadInputError(src, f"must be a string, got {v!r}", shown)
    return v


# Indoor compass heading noise fused at 50 Hz (docs/ekf.md, "Closed-loop consistency"):
# indoor field disturbances (steel, cables) bend the heading by degrees over metres, an error
# correlated over seconds; fused as white noise at 50 Hz it counts ~100 times over, and through
# the tilt compensation it pulls roll and pitch. 0.1 rad keeps the 3-sigma gate (0.3 rad)
# below gross anomalies (30-60 deg). PX4's EKF2_HEAD_NOISE default is 0.3 rad.
INDOOR_HEADING_STD_RAD = 0.1  # [rad]


def ekf_config_for(
    cfg: ScenarioConfig, floor_z_m: float, vehicle: VehicleProfile | None = None
) -> EkfConfig:
    """The EKF's noise model from the sensors' datasheet values (what an engineer knows),
    with the indoor compass heading noise (:data:`INDOOR_HEADING_STD_RAD`). The altimeter
    noise is the sensor's sigma at 1 m (its noise grows with r^2; the cruise range is ~1 m).
    With a ``vehicle``, its linear drag per unit mass (identified from flight logs on a real
    vehicle, as PX4's EKF2_MCOEF is) turns on the rotor-drag fusion."""
    imu = cfg.imu
    mu = (0.0, 0.0)
    if vehicle is not None:
        kx, ky, _ = vehicle.linear_drag_n_s_m
        mu = (kx / vehicle.mass_kg, ky / vehicle.mass_kg)
    return EkfConfig(
        gyro_noise_density=imu.gyro_noise_density,
        accel_noise_density=imu.accel_noise_density,
        gyro_bias_random_walk=imu.gyro_bias_rw,
        accel_bias_random_walk=imu.accel_bias_rw,
        declination=cfg.compass.declination_rad,
        compass_field_std=cfg.compass.noise_uT,
        compass_heading_std=INDOOR_HEADING_STD_RAD,
        altimeter_std=cfg.altimeter.sigma_at_1m_m,
        floor_z=floor_z_m,
        drag_per_mass=mu,
        # heading is also observed by scan matching: a compass rejected inside an indoor field
        # anomaly is flagged, but does not make the whole estimate unhealthy
        required_sensors=("altimeter", "pose"),
    )


def map_lattice(grid: OccupancyGrid) -> tuple[float, float]:
    """(x, y) [m] a cell corner of ``grid`` for the SLAM map to share its cells: its origin,
    or (0, 0) for a rotated grid (whose cells no yaw-0 map can share)."""
    x, y, yaw = grid.origin
    return (x, y) if yaw == 0.0 else (0.0, 0.0)


def build_simulation(
    map_file: MapFile,
    start: tuple[float, float, float],
    task: Task,
    cfg: ScenarioConfig,
    subscribers: list[Subscriber] | None = None,
    task_factories: dict[str, Callable[[], Task]] | None = None,
) -> Simulation:
    """Wire one run.

    Parameters
    ----------
    map_file
        The floorplan: the true world, and (``localization="map"``) the flight software's map.
    start
        (x [m], y [m], yaw [rad]) of the vehicle resting on the floor.
    task
        What the mission flies once airborne.
    cfg
        The scenario configuration.
    subscribers
        Frame/map receivers (viewer, replay writer).
    task_factories
        Tasks the ground station may start by name (see :class:`nav.mission.Mission`).
    """
    rng = np.random.default_rng(cfg.seed)
    env = map_file.environment
    world = World(map_file.grid, env)
    rest_z = env.floor_z_m + cfg.body.below_m  # [m] body origin height when resting
    x0, y0, yaw0 = start
    check_start(world, (x0, y0), cfg.body, map_file)
    truth = load_profile(cfg.vehicle)
    vehicle = vehicle_at_rest(truth, (x0, y0, rest_z), yaw0)
    lidar_profile = LIDAR_PROFILES[cfg.lidar]
    mount = LidarMount()
    rates = dataclasses.replace(cfg.rates, lidar_hz=int(round(lidar_profile.rate_hz)))
    ekf = ErrorStateEkf(ekf_config_for(cfg, env.floor_z_m, truth))
    if cfg.localization == "map":
        localizer: MapLocalizer | SlamLocalizer = MapLocalizer(map_file.grid)
    else:
        localizer = SlamLocalizer(
            np.array([x0, y0, yaw0]),
            map_file.grid.resolution,
            lidar_profile.range_max_m,
            scan_rate_hz=lidar_profile.rate_hz,
            map_lattice_xy=map_lattice(map_file.grid),
        )
    navigator = Navigator(
        ekf,
        localizer,
        np.array([x0, y0, rest_z]),
        NavigatorConfig(
            align_s=cfg.mission.align_s * 0.9,
            match_latency_s=cfg.match_latency_s,
            laser_height_m=mount.offset_m[2],
            floor_z_m=env.floor_z_m,
            ceiling_z_m=env.ceiling_z_m,
        ),
        cfg.guard,
    )
    mission = Mission(task, cfg.mission, task_factories, cfg.guard, flight_heights(map_file, cfg))
    try:
        controller = FlightController(
            truth.nominal(),
            physics_rate_hz=rates.physics_hz,
            position_rate_hz=rates.mission_hz,
        )
    except ValueError as exc:  # its loop rates do not divide the physics rate
        raise BadInputError("rates", str(exc)) from None
    return Simulation(
        world=world,
        vehicle=vehicle,
        imu=Imu(cfg.imu, rng),
        compass=Compass(cfg.compass, env.magnetic_anomalies),
        altimeter=Altimeter(cfg.altimeter, world),
        lidar=Lidar(lidar_profile, world, mount),
        navigator=navigator,
        mission=mission,
        controller=controller,
        rng=rng,
        rates=rates,
        body=cfg.body,
        subscribers=subscribers,
    )


def vehicle_at_rest(
    profile: VehicleProfile, position: tuple[float, float, float], yaw: float
) -> Vehicle:
    """The truth model resting on the floor at ``position`` (3,) [m] facing ``yaw`` [rad]."""
    return Vehicle(
        profile,
        position=position,
        quaternion=quat_from_euler(0.0, 0.0, yaw),
        floor_z=position[2],
    )


def check_start(world: World, xy: tuple[float, float], body: BodyShape, map_file: MapFile) -> None:
    """BadInputError unless the start is a free cell of the map with the body clear of walls."""
    state = int(map_file.grid.state_at(np.asarray(xy, dtype=float)))
    if state != FREE:
        raise BadInputError(
            "--start", f"({xy[0]:.2f}, {xy[1]:.2f}) is not a free cell of {map_file.yaml_path}"
        )
    if world.clearance(np.asarray(xy, dtype=float)) < body.radius_m:
        raise BadInputError(
            "--start",
            f"({xy[0]:.2f}, {xy[1]:.2f}) is inside or within {body.radius_m} m of a wall "
            f"of {map_file.yaml_path}",
        )
