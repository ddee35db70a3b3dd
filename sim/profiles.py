"""Vehicle profiles: the truth model's numbers, loaded from YAML into dataclasses.

A profile file (``sim/vehicles/*.yaml``) gives every physical number of one airframe with its
source. :func:`load_profile` validates it field by field and raises
:class:`~maps.errors.BadInputError` naming the file and the field for anything wrong.
The flight software never reads a profile directly: it gets
:class:`control.params.NominalParams` built from one (:meth:`VehicleProfile.nominal`), so the
truth and the controller's belief can differ (:meth:`VehicleProfile.scaled`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from control.params import NominalParams
from maps.errors import BadInputError
from maps.io import parse_yaml, yaml_float

PROFILE_DIR = Path(__file__).resolve().parent / "vehicles"
DEFAULT_PROFILE = PROFILE_DIR / "paper_quadrotor.yaml"


@dataclass(frozen=True)
class MotorProfile:
    """Brushless speed loop of one rotor (all four are identical)."""

    time_constant_s: float = 0.03  # [s] first-order lag of the speed loop
    delay_s: float = 0.004  # [s] transport delay of the command
    min_speed_rad_s: float = 100.0  # [rad/s] idle speed when armed (command 0 stops)
    max_speed_rad_s: float = 600.0  # [rad/s] at full battery voltage
    quantization_levels: int = 256  # [-] command levels over 0..max speed; 0 = off


@dataclass(frozen=True)
class BatteryProfile:
    """LiPo pack, momentum-theory power model."""

    cells: int = 3  # [-] cells in series
    capacity_mah: float = 2200.0  # [mAh]
    internal_resistance_ohm: float = 0.045  # [Ohm] whole pack
    cutoff_cell_v: float = 3.3  # [V] per cell, loaded terminal voltage at which the pack is empty
    figure_of_merit: float = 0.5  # [-] rotor figure of merit (ideal / actual induced power)
    motor_efficiency: float = 0.7  # [-] electrical to shaft power
    avionics_power_w: float = 5.0  # [W] boards and sensors
    ocv_soc: tuple[float, ...] = (
        0.0,
        0.05,
        0.1,
        0.2,
        0.3,
        0.4,
        0.5,
        0.6,
        0.7,
        0.8,
        0.9,
        1.0,
    )  # [-]
    ocv_cell_v: tuple[float, ...] = (
        3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.97, 4.06, 4.20,
    )  # fmt: skip  # [V] open-circuit cell voltage at ocv_soc


@dataclass(frozen=True)
class VehicleProfile:
    """The true physical parameters of one quadrotor (plus configuration)."""

    name: str = "paper_quadrotor"
    mass_kg: float = 0.71  # [kg]
    inertia_kg_m2: tuple[float, float, float] = (8.76e-3, 8.76e-3, 1.508e-2)  # [kg m^2] Ix,Iy,Iz
    arm_length_m: float = 0.225  # [m] centre to rotor hub
    thrust_coefficient_n_s2: float = 1.42e-5  # [N s^2] b in F = b Omega^2
    drag_torque_coefficient_n_m_s2: float = 2.35e-7  # [N m s^2] d in Q = d Omega^2
    rotor_inertia_kg_m2: float = 7.1e-5  # [kg m^2] J_r, rotor + motor bell about its axis
    rotor_radius_m: float = 0.127  # [m]
    linear_drag_n_s_m: tuple[float, float, float] = (0.10, 0.10, 0.05)  # [N s/m] body x, y, z
    gravity_m_s2: float = 9.81  # [m/s^2]
    air_density_kg_m3: float = 1.225  # [kg/m^3]
    max_touchdown_speed_m_s: float = 1.0  # [m/s] faster touchdowns are reported as hard
    motor: MotorProfile = field(default_factory=MotorProfile)
    battery: BatteryProfile = field(default_factory=BatteryProfile)

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which the four rotors carry the weight: sqrt(m g / 4 b) [rad/s]."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_coefficient_n_s2))

    def nominal(self) -> NominalParams:
        """The parameters a controller designed for this vehicle would use."""
        return NominalParams.from_profile(self)

    def scaled(self, mass: float = 1.0, inertia: float = 1.0) -> VehicleProfile:
        """A copy with mass and inertia multiplied by the given factors (mismatch studies)."""
        return dataclasses.replace(
            self,
            name=f"{self.name}(mass x{mass:g}, inertia x{inertia:g})",
            mass_kg=self.mass_kg * mass,
            inertia_kg_m2=tuple(i * inertia for i in self.inertia_kg_m2),  # type: ignore[arg-type]
        )


def _check_number(src: str, key: str, value: Any, positive: bool, allow_zero: bool) -> float:
    v = yaml_float(value)
    if v is None:
        raise BadInputError(src, f"must be a finite number, got {value!r}", key)
    if positive and (v < 0.0 or (v == 0.0 and not allow_zero)):
        raise BadInputError(src, f"must be {'>= 0' if allow_zero else '> 0'}, got {value!r}", key)
    return v


# field name -> (kind, positive, allow_zero); kind: "f" float, "i" int, "v3" 3-vector, "vn" list
_VEHICLE_FIELDS = {
    "mass_kg": ("f", True, False),
    "inertia_kg_m2": ("v3", True, False),
    "arm_length_m": ("f", True, False),
    "thrust_coefficient_n_s2": ("f", True, False),
    "drag_torque_coefficient_n_m_s2": ("f", True, False),
    "rotor_inertia_kg_m2": ("f", True, True),
    "rotor_radius_m": ("f", True, False),
    "linear_drag_n_s_m": ("v3", True, True),
    "gravity_m_s2": ("f", True, False),
    "air_density_kg_m3": ("f", True, False),
    "max_touchdown_speed_m_s": ("f", True, False),
}
_MOTOR_FIELDS = {
    "time_constant_s": ("f", True, True),
    "delay_s": ("f", True, True),
    "min_speed_rad_s": ("f", True, True),
    "max_speed_rad_s": ("f", True, False),
    "quantization_levels": ("i", True, True),
}
_BATTERY_FIELDS = {
    "cells": ("i", True, False),
    "capacity_mah": ("f", True, False),
    "internal_resistance_ohm": ("f", True, True),
    "cutoff_cell_v": ("f", True, False),
    "figure_of_merit": ("f", True, False),
    "motor_efficiency": ("f", True, False),
    "avionics_power_w": ("f", True, True),
    "ocv_soc": ("vn", True, True),
    "ocv_cell_v": ("vn", True, False),
}


def _parse_fields(src: str, prefix: str, data: Any, spec: dict) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise BadInputError(src, "must be a mapping of field: value", prefix.rstrip(".") or None)
    out: dict[str, Any] = {}
    for key, value in data.items():
        full = f"{prefix}{key}"
        if key not in spec:
            known = ", ".join(sorted(spec))
            raise BadInputError(src, f"unknown field (known: {known})", full)
        kind, positive, allow_zero = spec[key]
        if kind == "f":
            out[key] = _check_number(src, full, value, positive, allow_zero)
        elif kind == "i":
            if isinstance(value, bool) or not isinstance(value, int):
                raise BadInputError(src, f"must be an integer, got {value!r}", full)
            out[key] = int(_check_number(src, full, value, positive, allow_zero))
        else:
            if not isinstance(value, list | tuple) or (kind == "v3" and len(value) != 3):
                want = "a list of 3 numbers" if kind == "v3" else "a list of numbers"
                raise BadInputError(src, f"must be {want}, got {value!r}", full)
            out[key] = tuple(
                _check_number(src, f"{full}[{i}]", v, positive, allow_zero)
                for i, v in enumerate(value)
            )
    return out


def profile_from_dict(data: Any, source: str = "<profile>") -> VehicleProfile:
    """Build a :class:`VehicleProfile` from a parsed YAML mapping; missing fields keep defaults.

    Raises
    ------
    BadInputError
        For unknown fields, wrong types, non-finite or out-of-range values, naming ``source``
        and the field.
    """
    if not isinstance(data, dict):
        raise BadInputError(source, "a vehicle profile must be a YAML mapping")
    data = dict(data)
    name = data.pop("name", "unnamed")
    if not isinstance(name, str):
        raise BadInputError(source, f"must be a string, got {name!r}", "name")
    motor = _parse_fields(source, "motor.", data.pop("motor", {}) or {}, _MOTOR_FIELDS)
    battery = _parse_fields(source, "battery.", data.pop("battery", {}) or {}, _BATTERY_FIELDS)
    vehicle = _parse_fields(source, "", data, _VEHICLE_FIELDS)
    bat = BatteryProfile(**battery)
    if len(bat.ocv_soc) != len(bat.ocv_cell_v) or len(bat.ocv_soc) < 2:
        raise BadInputError(source, "ocv_soc and ocv_cell_v need the same length >= 2", "battery")
    if any(b <= a for a, b in zip(bat.ocv_soc, bat.ocv_soc[1:], strict=False)):
        raise BadInputError(source, "must increase strictly", "battery.ocv_soc")
    if bat.ocv_soc[0] != 0.0 or bat.ocv_soc[-1] != 1.0:
        raise BadInputError(source, "must run from 0.0 to 1.0", "battery.ocv_soc")
    if not 0.0 < bat.figure_of_merit <= 1.0:
        raise BadInputError(source, "must be in (0, 1]", "battery.figure_of_merit")
    if not 0.0 < bat.motor_efficiency <= 1.0:
        raise BadInputError(source, "must be in (0, 1]", "battery.motor_efficiency")
    if not bat.cutoff_cell_v < bat.ocv_cell_v[-1]:
        raise BadInputError(
            source, f"must be below the full cell's {bat.ocv_cell_v[-1]:g} V (battery.ocv_cell_v)",
            "battery.cutoff_cell_v",
        )  # fmt: skip
    mot = MotorProfile(**motor)
    if mot.quantization_levels == 1:
        raise BadInputError(source, "must be 0 (off) or at least 2", "motor.quantization_levels")
    if mot.min_speed_rad_s >= mot.max_speed_rad_s:
        raise BadInputError(source, "must be below motor.max_speed_rad_s", "motor.min_speed_rad_s")
    prof = VehicleProfile(name=name, motor=mot, battery=bat, **vehicle)
    if prof.hover_rotor_speed_rad_s >= mot.max_speed_rad_s:
        raise BadInputError(
            source, "the vehicle cannot hover: sqrt(m g / 4 b) exceeds it", "motor.max_speed_rad_s"
        )
    return prof


def load_profile(path: str | os.PathLike | None = None) -> VehicleProfile:
    """Load a vehicle profile YAML file (default: the paper's quadrotor).

    Raises
    ------
    BadInputError
        When the file cannot be read, is not YAML, or has a bad field.
    """
    p = Path(path) if path is not None else DEFAULT_PROFILE
    try:
        text = p.read_text()
    except OSError as exc:
        raise BadInputError(str(p), f"cannot read the vehicle profile ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise BadInputError(str(p), "not UTF-8 text, not a vehicle profile YAML") from None
    return profile_from_dict(parse_yaml(text, str(p), "not valid YAML ({})"), str(p))


def default_profile() -> VehicleProfile:
    """The paper's quadrotor with its laser (``sim/vehicles/paper_quadrotor.yaml``)."""
    return load_profile(DEFAULT_PROFILE)
